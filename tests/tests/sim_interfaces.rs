//! Cross-process tests of `s2s-hil-sim`: the binary is spawned and driven
//! over its real interfaces (RTDE with s2s-rtde's client and with SDU
//! ur-rtde 1.6.5, script port, dashboard, gripper socket).
//!
//! Build the binary first: `cargo build -p s2s-hil-sim` (or `./dev test`).

// Per-joint loops index several arrays at once.
#![allow(clippy::needless_range_loop)]

use s2s_rtde::client::{Client, ClientConfig};
use s2s_rtde::servo_contract as sc;
use s2s_rtde::{InputState, RobotState};
use s2s_tests::{ChildGuard, bin, free_port};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct SimProc {
    _child: ChildGuard,
    host: String,
    rtde: u16,
    script: SocketAddr,
    dashboard: SocketAddr,
    gripper: SocketAddr,
    _dir: std::path::PathBuf,
}

fn spawn_sim(extra: &[&str], host: &str, rtde_port: u16) -> SimProc {
    let dir = std::env::temp_dir().join(format!(
        "s2s-sim-test-{}-{}",
        std::process::id(),
        free_port()
    ));
    let mut cmd = Command::new(bin("s2s-hil-sim"));
    cmd.args(["--host", host])
        .args(["--rtde-port", &rtde_port.to_string()])
        .args([
            "--script-port",
            "0",
            "--dashboard-port",
            "0",
            "--gripper-port",
            "0",
        ])
        .arg("--out-dir")
        .arg(&dir)
        .arg("--no-snapshots")
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    let mut child = ChildGuard::spawn("s2s-hil-sim", &mut cmd).expect("spawn s2s-hil-sim");
    let out = child.child.stdout.take().expect("stdout");
    let mut line = String::new();
    BufReader::new(out)
        .read_line(&mut line)
        .expect("ready line");
    assert!(line.starts_with("s2s-hil-sim ready"), "{line}");
    let field = |k: &str| -> SocketAddr {
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(&format!("{k}=")))
            .unwrap_or_else(|| panic!("no {k} in {line}"))
            .parse()
            .expect("address")
    };
    SimProc {
        host: host.to_string(),
        rtde: field("rtde").port(),
        script: field("script"),
        dashboard: field("dashboard"),
        gripper: field("gripper"),
        _child: child,
        _dir: dir,
    }
}

struct Lines {
    w: TcpStream,
    r: BufReader<TcpStream>,
}

impl Lines {
    fn connect(addr: SocketAddr) -> Self {
        let w = TcpStream::connect(addr).expect("connect");
        w.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let r = BufReader::new(w.try_clone().unwrap());
        Self { w, r }
    }
    fn read(&mut self) -> String {
        let mut s = String::new();
        self.r.read_line(&mut s).expect("reply");
        s.trim_end().to_string()
    }
    fn ask(&mut self, line: &str) -> String {
        self.w.write_all(format!("{line}\n").as_bytes()).unwrap();
        self.read()
    }
}

fn dashboard(sim: &SimProc) -> Lines {
    let mut d = Lines::connect(sim.dashboard);
    assert_eq!(d.read(), "Connected: Universal Robots Dashboard Server");
    d
}

fn upload(sim: &SimProc, text: &str) -> String {
    let mut s = TcpStream::connect(sim.script).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(text.as_bytes()).unwrap();
    let mut r = BufReader::new(s);
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    line
}

const OUTPUTS: &[&str] = &[
    "timestamp",
    "actual_q",
    "actual_TCP_pose",
    "target_TCP_pose",
    "actual_TCP_force",
    "robot_mode",
    "safety_mode",
    "safety_status",
    "runtime_state",
    "robot_status_bits",
    "actual_digital_input_bits",
    "output_int_register_24",
    "output_int_register_25",
    "output_int_register_26",
    "output_double_register_24",
    "tcp_offset",
];

/// A PC stand-in: RTDE client with the servo contract's inputs and a
/// heartbeat thread.
struct Pc {
    client: Arc<Client>,
    inputs: Arc<Mutex<InputState>>,
    beating: Arc<AtomicBool>,
}

impl Pc {
    fn connect(sim: &SimProc) -> Self {
        let mut cfg = ClientConfig::new(sim.host.clone());
        cfg.port = sim.rtde;
        cfg.frequency = Some(500.0);
        cfg.outputs = OUTPUTS.iter().map(|s| s.to_string()).collect();
        cfg.inputs = vec![sc::COMMAND_INPUTS.iter().map(|s| s.to_string()).collect()];
        cfg.reconnect = None;
        let client = Arc::new(Client::connect(cfg).expect("RTDE connect"));
        let inputs = Arc::new(Mutex::new(InputState::default()));
        let beating = Arc::new(AtomicBool::new(true));
        {
            let (c, i, b) = (client.clone(), inputs.clone(), beating.clone());
            std::thread::spawn(move || {
                let h = c.input_recipe(0).unwrap();
                let mut n = 0;
                loop {
                    if b.load(Ordering::Relaxed) {
                        n += 1;
                        let mut g = i.lock().unwrap();
                        sc::PC_HEARTBEAT.set(&mut g, n);
                        if c.send(h, &g).is_err() {
                            return;
                        }
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            });
        }
        Self {
            client,
            inputs,
            beating,
        }
    }

    fn state(&self) -> RobotState {
        let mut s = RobotState::default();
        let n = self.client.packets();
        self.client
            .wait_newer(n, &mut s, Duration::from_secs(5))
            .expect("a fresh RTDE sample");
        s
    }

    fn with(&self, f: impl FnOnce(&mut InputState)) {
        f(&mut self.inputs.lock().unwrap());
    }

    fn set_mode(&self, mode: sc::Mode) {
        self.with(|i| {
            sc::MODE.set(i, mode as i32);
            let s = sc::COMMAND_SEQ.get(i) + 1;
            sc::COMMAND_SEQ.set(i, s);
        });
    }

    fn wait_for(&self, what: &str, secs: f64, f: impl Fn(&RobotState) -> bool) -> RobotState {
        let t0 = Instant::now();
        loop {
            let s = self.state();
            if f(&s) {
                return s;
            }
            assert!(
                t0.elapsed().as_secs_f64() < secs,
                "timed out waiting for {what}; last state: pose {:?} safety {} runtime {} prog {}",
                s.actual_TCP_pose,
                s.safety_mode,
                s.runtime_state,
                sc::PROGRAM_STATE.get(&s)
            );
        }
    }
}

fn start_servo(sim: &SimProc) -> Pc {
    let pc = Pc::connect(sim);
    let s = pc.state();
    pc.with(|i| {
        for k in 0..6 {
            sc::TARGET_POSE[k].set(i, s.actual_TCP_pose[k]);
            sc::HOME_Q[k].set(i, s.actual_q[k]);
        }
        sc::TRACK_MAX.set(i, 0.02);
        sc::GRIPPER_TARGET.set(i, 0.0);
    });
    std::thread::sleep(Duration::from_millis(50));
    // A 2 Hz watchdog (500 ms) instead of 10 Hz: this machine's load can
    // delay the heartbeat thread by more than 100 ms.
    let script = sc::SCRIPT.replace("global S2S_WATCHDOG_HZ = 10", "global S2S_WATCHDOG_HZ = 2");
    assert_ne!(script, sc::SCRIPT);
    let reply = upload(sim, &script);
    assert!(reply.contains("started"), "{reply}");
    pc.wait_for("program playing", 5.0, |s| s.runtime_state == 2);
    pc
}

fn dist3(a: &[f64], b: &[f64]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn sim_servo_button_stop_and_watchdog_over_the_real_interfaces() {
    let sim = spawn_sim(&["--task", "button-press", "--seed", "5"], "127.0.0.1", 0);
    let mut d = dashboard(&sim);
    assert_eq!(d.ask("robotmode"), "Robotmode: RUNNING");
    assert_eq!(d.ask("safetystatus"), "Safetystatus: NORMAL");
    assert!(d.ask("programState").starts_with("STOPPED"));
    assert!(d.ask("no such command").starts_with("Could not understand"));

    // Anything but the servo program is refused clearly.
    let r = upload(&sim, "movej([0,0,0,0,0,0])\n");
    assert!(r.contains("refused"), "{r}");

    let pc = start_servo(&sim);
    assert!(d.ask("programState").starts_with("PLAYING"));
    let s = pc.state();
    assert_eq!(s.tcp_offset[2], 0.15);
    assert_eq!(s.robot_mode, 7);

    // The 500 Hz stream: consecutive samples' sim time, in 2 ms periods.
    let mut st = RobotState::default();
    let mut last = pc.state().timestamp;
    let mut n = pc.client.packets();
    let mut steps = Vec::new();
    for _ in 0..200 {
        let smp = pc
            .client
            .wait_newer(n, &mut st, Duration::from_secs(2))
            .expect("sample");
        n = smp.seq;
        steps.push(((st.timestamp - last) / 0.002).round() as i64);
        last = st.timestamp;
    }
    // Structure, not timing (the period jitter is measured by `sim_bench
    // jitter`, hil-sim/BENCHMARKS.md): the sim time never runs backwards,
    // and most samples carry a new physics state. On a loaded machine the
    // physics can fall behind the wall-clock streamer for a moment: it then
    // sends the last state again (spacing 0) and the next sample shows the
    // steps it caught up (spacing > 1).
    assert!(
        steps.iter().all(|&k| k >= 0),
        "sim time ran backwards: {steps:?}"
    );
    let new_state = steps.iter().filter(|&&k| k >= 1).count();
    assert!(
        new_state >= steps.len() / 2,
        "most samples repeat the previous state: {steps:?}"
    );

    // Track a target in free space.
    let goal = [-0.25, -0.05, 0.20];
    pc.with(|i| {
        for k in 0..3 {
            sc::TARGET_POSE[k].set(i, goal[k]);
        }
    });
    pc.set_mode(sc::Mode::Servo);
    let s = pc.wait_for("tracking", 10.0, |s| {
        dist3(&s.actual_TCP_pose, &goal) < 0.003
    });
    assert_eq!(sc::PROGRAM_STATE.get(&s), sc::ProgramState::Servoing as i32);
    assert_eq!(sc::ACCEPTED_SEQ.get(&s), 1);

    // Added latency: a command's echo takes two latencies (in and out).
    assert!(d.ask("sim latency 100").starts_with("RTDE latency 100 ms"));
    std::thread::sleep(Duration::from_millis(300));
    pc.set_mode(sc::Mode::Servo);
    let t0 = Instant::now();
    pc.wait_for("echo of seq 2", 5.0, |s| sc::ACCEPTED_SEQ.get(s) == 2);
    let echo = t0.elapsed();
    // Structure, not timing: the echo is delayed both ways, so it takes
    // clearly more than one latency (a state packet already in flight when
    // the command was written shortens the second leg by up to a period,
    // and a loaded machine can shift the first: 185 ms was seen).
    assert!(
        echo >= Duration::from_millis(150),
        "echo after {echo:?} with 2 × 100 ms latency: not delayed both ways"
    );
    assert!(d.ask("sim latency 0").starts_with("RTDE latency 0 ms"));

    // Press the button (placed by seed 5): DI 0 latches.
    let reply = d.ask("sim reset 5");
    let (bx, by) = {
        let inside = reply.split('(').nth(1).unwrap().split(')').next().unwrap();
        let v: Vec<f64> = inside
            .split(',')
            .map(|x| x.trim().parse().unwrap())
            .collect();
        (v[0], v[1])
    };
    pc.with(|i| {
        sc::TARGET_POSE[0].set(i, bx);
        sc::TARGET_POSE[1].set(i, by);
        sc::TARGET_POSE[2].set(i, 0.10);
    });
    pc.wait_for("above the button", 10.0, |s| {
        dist3(&s.actual_TCP_pose, &[bx, by, 0.10]) < 0.003
    });
    assert_eq!(pc.state().actual_digital_input_bits & 1, 0);
    pc.with(|i| sc::TARGET_POSE[2].set(i, 0.025));
    pc.wait_for("DI 0", 10.0, |s| s.actual_digital_input_bits & 1 == 1);
    pc.with(|i| sc::TARGET_POSE[2].set(i, 0.10));
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(pc.state().actual_digital_input_bits & 1, 1, "latched");
    assert_eq!(d.ask("sim success"), "true");
    d.ask("sim reset");
    pc.wait_for("DI 0 cleared", 2.0, |s| {
        s.actual_digital_input_bits & 1 == 0
    });

    // An injected protective stop halts motion and shows in safety_mode.
    pc.with(|i| sc::TARGET_POSE[2].set(i, 0.25));
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(d.ask("sim protective_stop"), "Protective stop injected");
    let s0 = pc.wait_for("safety_mode 3", 2.0, |s| s.safety_mode == 3);
    assert_eq!(s0.runtime_state, 1);
    assert_eq!(d.ask("safetystatus"), "Safetystatus: PROTECTIVE_STOP");
    std::thread::sleep(Duration::from_millis(300));
    let a = pc.state().actual_TCP_pose;
    std::thread::sleep(Duration::from_millis(500));
    let b = pc.state().actual_TCP_pose;
    assert!(
        dist3(&a, &b) < 1e-3,
        "moved during protective stop: {a:?} → {b:?}"
    );
    assert!(d.ask("unlock protective stop").starts_with("Cannot unlock"));

    // Resume after 5 s, then the PC goes silent: the watchdog stops the program.
    std::thread::sleep(Duration::from_millis(4600));
    assert_eq!(d.ask("unlock protective stop"), "Protective stop releasing");
    assert_eq!(d.ask("play"), "Starting program");
    pc.wait_for("playing again", 2.0, |s| s.runtime_state == 2);
    pc.beating.store(false, Ordering::Relaxed);
    let s = pc.wait_for("watchdog stop", 2.0, |s| s.runtime_state == 1);
    assert_eq!(sc::PROGRAM_STATE.get(&s), sc::ProgramState::Fault as i32);
}

#[test]
fn sim_gripper_socket_and_malformed_traffic() {
    let sim = spawn_sim(&["--task", "empty"], "127.0.0.1", 0);
    let mut g = Lines::connect(sim.gripper);
    assert_eq!(g.ask("SET ACT 1"), "ack");
    assert_eq!(g.ask("SET GTO 1"), "ack");
    assert_eq!(g.ask("GET STA"), "STA 3");
    assert_eq!(g.ask("GET POS"), "POS 0");
    assert_eq!(g.ask("SET POS 255 SPE 255 FOR 100"), "ack");
    assert_eq!(g.ask("GET PRE"), "PRE 255");
    let t0 = Instant::now();
    loop {
        let r = g.ask("GET POS");
        let p: u32 = r.strip_prefix("POS ").unwrap().parse().unwrap();
        if p >= 250 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "gripper did not close: {r}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Finite speed: 50 mm at ≤ 150 mm/s takes ≥ 0.33 s.
    assert!(t0.elapsed() >= Duration::from_millis(300));
    // Malformed gripper traffic closes only that connection.
    let mut bad = Lines::connect(sim.gripper);
    bad.w.write_all(b"FLY TO THE MOON\n").unwrap();
    let mut rest = String::new();
    let _ = bad.r.read_to_string(&mut rest);
    assert!(rest.contains("expected SET or GET"), "{rest}");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        g.ask("GET OBJ"),
        "OBJ 3",
        "at the requested position, no object"
    );
    // Malformed RTDE closes that connection; the dashboard still answers.
    let mut raw = TcpStream::connect((sim.host.as_str(), sim.rtde)).unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    raw.write_all(&[0x00, 0x02, 0x56, 0xff, 0xff]).unwrap();
    let mut buf = [0u8; 64];
    let mut closed = false;
    for _ in 0..10 {
        match raw.read(&mut buf) {
            Ok(0) | Err(_) => {
                closed = true;
                break;
            }
            Ok(_) => {}
        }
    }
    assert!(closed, "malformed RTDE connection stays open");
    let mut d = dashboard(&sim);
    assert_eq!(d.ask("robotmode"), "Robotmode: RUNNING");
    // Malformed dashboard and script traffic closes only that connection.
    let mut bad = dashboard(&sim);
    bad.w.write_all(b"robot\xffmode\n").unwrap();
    let mut rest = String::new();
    let _ = bad.r.read_to_string(&mut rest);
    assert!(rest.is_empty(), "{rest}");
    let mut sc_bad = TcpStream::connect(sim.script).unwrap();
    sc_bad
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    sc_bad.write_all(b"# s2s-servo v2\n\xff\xfe").unwrap();
    let mut buf = Vec::new();
    let _ = sc_bad.read_to_end(&mut buf);
    assert!(buf.is_empty(), "{}", String::from_utf8_lossy(&buf));
    assert_eq!(d.ask("programState"), "STOPPED <unnamed>");
    // Sim-only: stall RTDE, drop connections.
    let pc = Pc::connect(&sim);
    let _ = pc.state();
    assert!(
        d.ask("sim stall_rtde 300")
            .starts_with("RTDE outputs stalled")
    );
    let n = pc.client.packets();
    std::thread::sleep(Duration::from_millis(150));
    assert!(pc.client.packets() <= n + 2, "packets during a stall");
    std::thread::sleep(Duration::from_millis(400));
    assert!(pc.client.packets() > n + 10, "stream resumed");
    assert!(d.ask("sim drop_connections").starts_with("Dropped 1 RTDE"));
    let mut rest = String::new();
    let _ = g.r.read_to_string(&mut rest);
    // The dashboard that asked is dropped too; a new one works.
    let mut d2 = dashboard(&sim);
    assert_eq!(d2.ask("sim success"), "false");
}

/// Drives a lockstep run: `ticks` control periods with a fixed command
/// sequence; returns actual_q after each tick.
fn lockstep_run(ticks: i32) -> Vec<[f64; 6]> {
    let sim = spawn_sim(
        &[
            "--task",
            "button-press",
            "--seed",
            "11",
            "--lockstep",
            "--lockstep-rate",
            "25",
        ],
        "127.0.0.1",
        0,
    );
    let mut cfg = ClientConfig::new(sim.host.clone());
    cfg.port = sim.rtde;
    cfg.frequency = Some(500.0);
    cfg.outputs = OUTPUTS.iter().map(|s| s.to_string()).collect();
    cfg.inputs = vec![sc::COMMAND_INPUTS.iter().map(|s| s.to_string()).collect()];
    cfg.reconnect = None;
    cfg.data_timeout = Some(Duration::from_secs(30));
    let client = Client::connect(cfg).unwrap();
    let h = client.input_recipe(0).unwrap();
    let mut st = RobotState::default();
    let wait_until = |st: &mut RobotState, t: f64| {
        let t0 = Instant::now();
        loop {
            let n = client.packets();
            client.wait_newer(n.saturating_sub(1), st, Duration::from_secs(5));
            if st.timestamp >= t - 1e-9 {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "lockstep stuck at {}",
                st.timestamp
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    // Period 1 runs before any tick: 0.04 s at 25 Hz.
    wait_until(&mut st, 0.04);
    let mut i = InputState::default();
    for k in 0..6 {
        sc::TARGET_POSE[k].set(&mut i, st.actual_TCP_pose[k]);
        sc::HOME_Q[k].set(&mut i, st.actual_q[k]);
    }
    sc::TRACK_MAX.set(&mut i, 0.02);
    client.send(h, &i).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let reply = upload(&sim, sc::SCRIPT);
    assert!(reply.contains("started"), "{reply}");
    let mut out = Vec::new();
    for k in 1..=ticks {
        sc::PC_HEARTBEAT.set(&mut i, k);
        if k == 2 {
            sc::MODE.set(&mut i, sc::Mode::Servo as i32);
            sc::COMMAND_SEQ.set(&mut i, 1);
        }
        let z = 0.25 - 0.005 * k as f64;
        sc::TARGET_POSE[0].set(&mut i, -0.30 + 0.004 * k as f64);
        sc::TARGET_POSE[2].set(&mut i, z);
        sc::CONTROLLER_TICK.set(&mut i, k);
        client.send(h, &i).unwrap();
        wait_until(&mut st, 0.04 * (k + 1) as f64);
        out.push(st.actual_q);
    }
    out
}

#[test]
fn sim_time_scale_runs_faster_than_wall_time() {
    let sim = spawn_sim(&["--task", "empty", "--time-scale", "10"], "127.0.0.1", 0);
    let pc = Pc::connect(&sim);
    let a = pc.state().timestamp;
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let b = pc.state().timestamp;
    let k = (b - a) / t0.elapsed().as_secs_f64();
    // Loose bounds: this checks the mode, not the machine's speed.
    assert!(k > 2.0 && k < 11.0, "simulated/wall = {k}");
}

#[test]
fn sim_lockstep_runs_are_reproducible() {
    let a = lockstep_run(30);
    let b = lockstep_run(30);
    assert_eq!(a, b);
    // And it moved.
    assert!((a[0][1] - a[29][1]).abs() > 1e-3 || (a[0][2] - a[29][2]).abs() > 1e-3);
}

#[test]
fn sim_ur_rtde_reads_the_same_state_as_our_client() {
    let tools = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.native/pytools");
    assert!(
        tools.exists(),
        "ur-rtde 1.6.5 is not installed in {}: run scripts/setup-pytools.sh",
        tools.display()
    );
    // ur-rtde always uses port 30004: give the sim a loopback address of its own.
    let pid = std::process::id();
    let host = format!(
        "127.{}.{}.{}",
        20 + pid % 200,
        (pid >> 8) % 250,
        2 + (pid >> 16) % 250
    );
    let sim = spawn_sim(&["--task", "empty"], &host, 30004);
    let pc = Pc::connect(&sim);
    let ours = pc.state();
    const PY: &str = r#"
import sys, time, json
import rtde_receive
r = rtde_receive.RTDEReceiveInterface(sys.argv[1], 500.0)
t0 = time.time(); ts = []
while time.time() - t0 < 1.0:
    ts.append(r.getTimestamp()); time.sleep(0.0005)
print("RESULT " + json.dumps({"n": len(set(ts)), "span": ts[-1] - ts[0], "mode": r.getRobotMode(),
      "safety": r.getSafetyMode(), "tcp": r.getActualTCPPose(), "q": r.getActualQ(),
      "runtime": r.getRuntimeState()}))
r.disconnect()
"#;
    let out = Command::new("python3")
        .arg("-c")
        .arg(PY)
        .arg(&host)
        .env("PYTHONPATH", &tools)
        .output()
        .expect("python3");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("RESULT "))
        .expect("RESULT");
    let v: serde_json::Value = serde_json::from_str(line).unwrap();
    assert_eq!(v["mode"], 7);
    assert_eq!(v["safety"], 1);
    assert_eq!(v["runtime"], 1);
    // Fresh samples all along (~500 distinct timestamps a second on an idle
    // machine; the python loop polls at ~2 kHz).
    let n = v["n"].as_u64().unwrap();
    assert!(n > 100, "{line}");
    assert!(v["span"].as_f64().unwrap() > 0.5, "{line}");
    // The arm holds still: both clients see the same pose.
    let tcp: Vec<f64> = v["tcp"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        dist3(&tcp, &ours.actual_TCP_pose) < 1e-4,
        "{tcp:?} vs {:?}",
        ours.actual_TCP_pose
    );
    let q: Vec<f64> = v["q"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for k in 0..6 {
        assert!((q[k] - ours.actual_q[k]).abs() < 1e-4);
    }
}

#[test]
fn sim_without_egl_runs_and_says_snapshots_are_off() {
    let dir = std::env::temp_dir().join(format!("s2s-sim-noegl-{}", std::process::id()));
    let mut cmd = Command::new(bin("s2s-hil-sim"));
    cmd.args([
        "--rtde-port",
        "0",
        "--script-port",
        "0",
        "--dashboard-port",
        "0",
    ])
    .args([
        "--gripper-port",
        "0",
        "--duration",
        "0.5",
        "--time-scale",
        "5",
    ])
    .arg("--out-dir")
    .arg(&dir)
    // glvnd's libEGL without a vendor library: no EGL display.
    .env(
        "__EGL_VENDOR_LIBRARY_FILENAMES",
        "/nonexistent/egl_vendor.json",
    )
    .env("RUST_LOG", "warn");
    let out = cmd.output().expect("run s2s-hil-sim");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.starts_with("s2s-hil-sim ready"), "{stdout}");
    assert!(stderr.contains("snapshots are OFF"), "{stderr}");
    assert!(dir.join("calibration.json").is_file());
    assert!(!dir.join("view0.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
