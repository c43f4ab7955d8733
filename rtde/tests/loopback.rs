//! Client ↔ server over loopback TCP.

#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

use std::sync::Arc;
use std::time::{Duration, Instant};

use s2s_rtde::client::{
    Backoff, Client, ClientConfig, ClientConnectError, ClientSetupError, ConnectOptions,
    Connection, LinkState,
};
use s2s_rtde::server::{Clock, ManualClock, Server, ServerConfig, WallClock};
use s2s_rtde::servo_contract as sc;
use s2s_rtde::{InputState, RobotState, Value};

fn server() -> Server {
    server_with(Arc::new(WallClock::default()))
}

/// A server on a free loopback port on `clock`.
fn server_with(clock: Arc<dyn Clock>) -> Server {
    let cfg = ServerConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..Default::default()
    };
    Server::bind(cfg, clock).unwrap()
}

/// A server on a simulated clock starting at `t0_ns`, and the clock.
fn manual_server(t0_ns: u64) -> (Arc<ManualClock>, Server) {
    let clock = Arc::new(ManualClock::new(t0_ns));
    (clock.clone(), server_with(clock))
}

fn config(server: &Server) -> ClientConfig {
    let mut c = ClientConfig::new("127.0.0.1");
    c.port = server.local_addr().port();
    c
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let end = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < end, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn negotiation_and_recipes_over_a_raw_connection() {
    let s = server();
    let mut c = Connection::connect(s.local_addr(), &ConnectOptions::default()).unwrap();
    c.negotiate_protocol_version().unwrap();
    let v = c.controller_version().unwrap();
    assert_eq!((v.major, v.minor), (5, 15));
    // asking twice is fine
    assert_eq!(c.controller_version().unwrap(), v);
    let out = c
        .setup_outputs(
            125.0,
            &[
                "timestamp",
                "actual_q",
                "output_int_register_24",
                "input_double_register_30",
            ],
        )
        .unwrap();
    assert_eq!(out.id(), 1);
    assert_eq!(out.payload_len(), 8 + 48 + 4 + 8);
    let err = c
        .setup_outputs(125.0, &["timestamp", "no_such_thing", "actual_qq"])
        .unwrap_err();
    assert_eq!(
        err,
        ClientSetupError::NotFound {
            names: vec!["no_such_thing".into(), "actual_qq".into()]
        }
    );
    for bad in [0.0, -5.0, 501.0, f64::NAN] {
        let err = c.setup_outputs(bad, &["timestamp"]).unwrap_err();
        assert!(
            matches!(err, ClientSetupError::Refused { .. }),
            "{bad}: {err:?}"
        );
    }
    let inp = c
        .setup_inputs(&["input_int_register_24", "input_double_register_24"])
        .unwrap();
    assert_eq!(inp.id(), 1);
    // the same connection may reuse its inputs in another recipe
    let inp2 = c.setup_inputs(&["input_int_register_24"]).unwrap();
    assert_eq!(inp2.id(), 2);
    // another connection may not
    let mut c2 = Connection::connect(s.local_addr(), &ConnectOptions::default()).unwrap();
    c2.negotiate_protocol_version().unwrap();
    let err = c2
        .setup_inputs(&["input_int_register_25", "input_int_register_24", "nope"])
        .unwrap_err();
    assert_eq!(
        err,
        ClientSetupError::NotFound {
            names: vec!["nope".into()]
        }
    );
    let err = c2
        .setup_inputs(&["input_int_register_25", "input_int_register_24"])
        .unwrap_err();
    assert_eq!(
        err,
        ClientSetupError::InUse {
            names: vec!["input_int_register_24".into()]
        }
    );
    // after the owner leaves, the input is free again
    drop(c);
    wait_until("release", Duration::from_secs(3), || s.clients() == 1);
    c2.setup_inputs(&["input_int_register_24"]).unwrap();

    // streaming and input application on the raw connection
    let mut c3 = Connection::connect(s.local_addr(), &ConnectOptions::default()).unwrap();
    c3.negotiate_protocol_version().unwrap();
    let out = c3
        .setup_outputs(500.0, &["timestamp", "input_double_register_40"])
        .unwrap();
    let inp = c3.setup_inputs(&["input_double_register_40"]).unwrap();
    c3.start().unwrap();
    let mut inputs = InputState::default();
    inputs.input_double_registers[40] = 2.5;
    c3.send_inputs(&inp, &inputs).unwrap();
    let mut st = RobotState::default();
    wait_until("echo", Duration::from_secs(3), || {
        c3.recv_data(&out, &mut st).unwrap();
        st.input_double_registers[40] == 2.5
    });
    assert_eq!(s.io().inputs.input_double_registers[40], 2.5);
    c3.pause().unwrap();
    c3.start().unwrap();
    c3.recv_data(&out, &mut st).unwrap();
}

#[test]
fn streaming_at_500_hz_with_pause_and_restart() {
    let s = server();
    let mut cfg = config(&s);
    cfg.outputs = vec!["timestamp".into(), "actual_q".into(), "robot_mode".into()];
    let client = Client::connect(cfg).unwrap();
    assert_eq!(client.output_recipe().frequency(), 500.0); // e-Series default
    s.update(|st| st.actual_q[0] = 1.25);
    let mut st = RobotState::default();
    let first = client
        .wait_newer(0, &mut st, Duration::from_secs(2))
        .unwrap();
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let n = client.packets() - first.seq;
    let dt = t0.elapsed().as_secs_f64();
    let rate = n as f64 / dt;
    // a loose behaviour check, not a timing assertion: the recipe streams
    // near its frequency, clearly above 125 Hz and not unthrottled (the
    // exact per-period behaviour is checked in simulated time below)
    assert!(rate > 200.0 && rate < 800.0, "rate {rate} Hz");
    client.latest(&mut st).unwrap();
    assert_eq!(st.actual_q[0], 1.25);
    assert_eq!(st.robot_mode, 7);

    client.pause().unwrap();
    assert_eq!(client.link_state(), LinkState::Paused);
    let after_pause = client.packets();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(client.packets(), after_pause, "data after the pause reply");
    client.start().unwrap();
    assert!(
        client
            .wait_newer(after_pause, &mut st, Duration::from_secs(2))
            .is_some()
    );
    client.pause().unwrap();
    client.start().unwrap();
    assert_eq!(client.link_state(), LinkState::Streaming);
}

#[test]
fn frequency_follows_the_request_and_cb3_defaults_to_125() {
    let mut cfg = ServerConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..Default::default()
    };
    cfg.controller_version.major = 3;
    cfg.max_frequency = 125.0;
    let s = Server::bind(cfg, Arc::new(WallClock::default())).unwrap();
    let client = Client::connect(config(&s)).unwrap();
    assert_eq!(client.output_recipe().frequency(), 125.0);
    let mut st = RobotState::default();
    let a = client
        .wait_newer(0, &mut st, Duration::from_secs(2))
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let rate = (client.packets() - a.seq) as f64 / a.received.elapsed().as_secs_f64();
    assert!(rate > 30.0 && rate < 250.0, "rate {rate}");
    let mut cfg = config(&s);
    cfg.frequency = Some(500.0);
    let err = Client::connect(cfg).unwrap_err();
    assert!(
        matches!(
            err,
            ClientConnectError::Setup(ClientSetupError::Refused { .. })
        ),
        "{err}"
    );
}

#[test]
fn inputs_reach_the_server_and_come_back_as_outputs() {
    let s = server();
    let mut cfg = config(&s);
    cfg.outputs = vec![
        "timestamp".into(),
        sc::PROGRAM_STATE.name.into(),
        "input_int_register_24".into(),
        "actual_digital_output_bits".into(),
        "target_speed_fraction".into(),
    ];
    cfg.inputs = vec![
        sc::COMMAND_INPUTS.iter().map(|s| s.to_string()).collect(),
        vec![
            "standard_digital_output_mask".into(),
            "standard_digital_output".into(),
        ],
        vec!["speed_slider_mask".into(), "speed_slider_fraction".into()],
    ];
    let client = Client::connect(cfg).unwrap();
    let cmd = client.input_recipe(0).unwrap();
    let mut inputs = InputState::default();
    sc::PC_HEARTBEAT.set(&mut inputs, 41);
    sc::MODE.set(&mut inputs, sc::Mode::Servo as i32);
    sc::TARGET_POSE[0].set(&mut inputs, -0.3);
    client.send(cmd, &inputs).unwrap();
    let io = s.wait_io(0, Duration::from_secs(2));
    assert_eq!(sc::MODE.get(&io.inputs), 1);
    // watchdog emulation: the heartbeat register's last write time is known
    assert!(io.int_register_write_ns[24] > 0);
    assert_eq!(io.int_register_write_ns[24], io.last_package_ns);
    assert_eq!(io.int_register_write_ns[30], 0);
    assert_eq!(sc::TARGET_POSE[0].get(&io.inputs), -0.3);
    // digital outputs with mask semantics
    let dio = client.input_recipe(1).unwrap();
    client
        .send_values(dio, &[Value::Uint8(0b0000_0101), Value::Uint8(0b0000_0111)])
        .unwrap();
    client
        .send_values(dio, &[Value::Uint8(0b0000_0010), Value::Uint8(0b0000_0000)])
        .unwrap();
    let io = s.wait_io(2, Duration::from_secs(2));
    assert_eq!(io.standard_digital_outputs, 0b0000_0101);
    // wrong value types are a typed error, nothing is sent
    assert!(
        client
            .send_values(dio, &[Value::Double(1.0), Value::Uint8(0)])
            .is_err()
    );
    let slider = client.input_recipe(2).unwrap();
    client
        .send_values(slider, &[Value::Uint32(1), Value::Double(0.5)])
        .unwrap();
    s.wait_io(3, Duration::from_secs(2));
    s.update(|st| sc::PROGRAM_STATE.set(st, 2));
    let mut st = RobotState::default();
    wait_until("mirror", Duration::from_secs(2), || {
        client.latest(&mut st);
        st.input_int_registers[24] == 41
            && st.target_speed_fraction == 0.5
            && sc::PROGRAM_STATE.get(&st) == 2
    });
    assert_eq!(st.actual_digital_output_bits, 0b101);
}

#[test]
fn reconnects_after_the_server_drops_the_connection() {
    let s = server();
    let mut cfg = config(&s);
    cfg.inputs = vec![vec!["input_int_register_30".into()]];
    cfg.reconnect = Some(Backoff {
        initial: Duration::from_millis(20),
        max: Duration::from_millis(200),
        max_attempts: None,
    });
    let client = Client::connect(cfg).unwrap();
    let mut st = RobotState::default();
    client
        .wait_newer(0, &mut st, Duration::from_secs(2))
        .unwrap();
    for round in 1..=3u64 {
        s.drop_clients();
        wait_until("reconnect", Duration::from_secs(5), || {
            client.stats().reconnects == round
        });
        let n = client.packets();
        assert!(
            client
                .wait_newer(n, &mut st, Duration::from_secs(2))
                .is_some()
        );
        // the input recipe works after the reconnect (ids replayed)
        let h = client.input_recipe(0).unwrap();
        client
            .send_values(h, &[Value::Int32(round as i32)])
            .unwrap();
        wait_until("input", Duration::from_secs(2), || {
            s.io().inputs.input_int_registers[30] == round as i32
        });
    }
    assert!(client.stats().link_losses >= 3);
}

#[test]
fn a_paused_client_stays_paused_across_a_reconnect() {
    let s = server();
    let client = Client::connect(config(&s)).unwrap();
    client.pause().unwrap();
    s.drop_clients();
    wait_until("reconnect", Duration::from_secs(5), || {
        client.stats().reconnects == 1
    });
    let n = client.packets();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(client.packets(), n);
    assert_eq!(client.link_state(), LinkState::Paused);
    client.start().unwrap();
    let mut st = RobotState::default();
    assert!(
        client
            .wait_newer(n, &mut st, Duration::from_secs(2))
            .is_some()
    );
}

#[test]
fn manual_clock_streams_in_simulated_time() {
    let (clock, s) = manual_server(0);
    let mut cc = config(&s);
    cc.outputs = vec!["timestamp".into()];
    cc.frequency = Some(100.0);
    cc.data_timeout = None;
    let client = Client::connect(cc).unwrap();
    let mut st = RobotState::default();
    // first package right after start
    let first = client
        .wait_newer(0, &mut st, Duration::from_secs(2))
        .unwrap();
    // with the clock standing still nothing more is sent
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(client.packets(), first.seq);
    // 1 s of simulated time in 1 ms steps, lockstep: after each 10 ms
    // period the "simulator" waits for the package of that period
    for k in 1..=1000u64 {
        s.step(&clock, k * 1_000_000, |st| st.timestamp = k as f64 * 1e-3);
        if k % 10 == 0 {
            let want = first.seq + k / 10;
            wait_until("stream", Duration::from_secs(2), || {
                client.packets() >= want
            });
            assert_eq!(client.packets(), want, "more than one package per period");
        }
    }
    wait_until("last", Duration::from_secs(2), || {
        client.packets() >= first.seq + 100
    });
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(client.packets(), first.seq + 100);
    client.latest(&mut st).unwrap();
    // every package carries the state of its step
    assert!((st.timestamp - 1.0).abs() < 1e-9, "{}", st.timestamp);
}

#[test]
fn a_silent_stream_counts_as_a_lost_link() {
    // a simulated clock that never moves: after the first package, silence
    let (_clock, s) = manual_server(0);
    let mut cc = config(&s);
    cc.data_timeout = Some(Duration::from_millis(200));
    let client = Client::connect(cc).unwrap();
    wait_until("data timeout", Duration::from_secs(5), || {
        client.stats().link_losses >= 1
    });
    assert_eq!(
        client.last_error(),
        Some(s2s_rtde::client::LinkError::Timeout(
            s2s_rtde::PackageType::DataPackage
        ))
    );
    wait_until("reconnect", Duration::from_secs(5), || {
        client.stats().reconnects >= 1
    });
}

#[test]
fn an_input_only_client_works() {
    let s = server();
    let mut cfg = config(&s);
    cfg.outputs.clear();
    cfg.inputs = vec![vec!["input_int_register_33".into()]];
    let client = Client::connect(cfg).unwrap();
    client
        .send_values(client.input_recipe(0).unwrap(), &[Value::Int32(-9)])
        .unwrap();
    let io = s.wait_io(0, Duration::from_secs(2));
    assert_eq!(io.inputs.input_int_registers[33], -9);
    std::thread::sleep(Duration::from_millis(1200));
    assert_eq!(client.stats().link_losses, 0);
}

#[test]
fn each_client_streams_at_its_own_frequency_in_simulated_time() {
    let (clock, s) = manual_server(0);
    let client_at = |hz: f64| {
        let mut cc = config(&s);
        cc.outputs = vec!["timestamp".into()];
        cc.frequency = Some(hz);
        cc.data_timeout = None;
        Client::connect(cc).unwrap()
    };
    let fast = client_at(100.0);
    let slow = client_at(25.0);
    let mut st = RobotState::default();
    let f0 = fast
        .wait_newer(0, &mut st, Duration::from_secs(2))
        .unwrap()
        .seq;
    let s0 = slow
        .wait_newer(0, &mut st, Duration::from_secs(2))
        .unwrap()
        .seq;
    // 400 ms of simulated time in 1 ms steps, lockstep on both clients
    for k in 1..=400u64 {
        s.step(&clock, k * 1_000_000, |st| st.timestamp = k as f64 * 1e-3);
        if k % 10 == 0 {
            let want = f0 + k / 10;
            wait_until("fast", Duration::from_secs(2), || fast.packets() >= want);
        }
        if k % 40 == 0 {
            let want = s0 + k / 40;
            wait_until("slow", Duration::from_secs(2), || slow.packets() >= want);
        }
    }
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(fast.packets(), f0 + 40);
    assert_eq!(slow.packets(), s0 + 10);
    assert_eq!(s.stats().periods_skipped, 0);

    // a jump of 10 periods sends one package and counts 9 skipped periods
    // (never a burst of 10)
    let skipped = s.stats().periods_skipped;
    let before = fast.packets();
    s.step(&clock, 500_000_000, |st| st.timestamp = 0.5);
    wait_until("jump", Duration::from_secs(2), || fast.packets() > before);
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(fast.packets(), before + 1);
    // fast: due at 410 ms, now 500 ms -> 9 skipped; slow: due at 440 ms -> 1
    assert_eq!(s.stats().periods_skipped - skipped, 9 + 1);
}

#[test]
fn streaming_survives_the_simulated_clock_going_back() {
    let (clock, s) = manual_server(5_000_000_000);
    let mut cc = config(&s);
    cc.frequency = Some(100.0);
    cc.data_timeout = None;
    let client = Client::connect(cc).unwrap();
    let mut st = RobotState::default();
    let first = client
        .wait_newer(0, &mut st, Duration::from_secs(2))
        .unwrap()
        .seq;
    // the simulator resets its time to 0 and steps on
    for k in 0..=30u64 {
        s.step(&clock, k * 1_000_000, |st| st.timestamp = k as f64 * 1e-3);
        if k % 10 == 0 {
            let want = first + 1 + k / 10;
            wait_until("after reset", Duration::from_secs(2), || {
                client.packets() >= want
            });
        }
    }
    client.latest(&mut st).unwrap();
    assert!((st.timestamp - 0.03).abs() < 1e-9, "{}", st.timestamp);
}
