//! Malformed input: never a panic, always a typed error; the server closes
//! only the offending connection.

#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use s2s_rtde::client::{
    Client, ClientConfig, ClientConnectError, ConnectOptions, Connection, LinkError,
};
use s2s_rtde::codec::{FrameBuffer, FrameError, ProtocolError, Reply, Request};
use s2s_rtde::server::{Server, ServerConfig, WallClock};
use s2s_rtde::{InputRecipe, InputState, InputVar, OutputRecipe, OutputVar, RobotState};

fn server() -> Server {
    let cfg = ServerConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..Default::default()
    };
    Server::bind(cfg, Arc::new(WallClock::default())).unwrap()
}

fn raw(s: &Server) -> TcpStream {
    let t = TcpStream::connect(s.local_addr()).unwrap();
    t.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    t
}

/// Reads until EOF; true if the server closed the connection.
fn closed_by_server(t: &mut TcpStream) -> bool {
    let mut b = [0u8; 4096];
    let end = Instant::now() + Duration::from_secs(3);
    while Instant::now() < end {
        match t.read(&mut b) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => return true,
            Err(_) => return false,
        }
    }
    false
}

fn hex(s: &str) -> Vec<u8> {
    let s: String = s.chars().filter(|c| !c.is_whitespace()).collect();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn server_closes_only_the_offending_connection() {
    let s = server();
    // a well-behaved client keeps streaming throughout
    let mut cfg = ClientConfig::new("127.0.0.1");
    cfg.port = s.local_addr().port();
    cfg.reconnect = None;
    let good = Client::connect(cfg).unwrap();

    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("garbage", b"GET / HTTP/1.1\r\n\r\n".to_vec()),
        ("size smaller than header", hex("00 01 56")),
        ("unknown type", hex("00 04 58 00")),
        ("V with a 3-byte payload", hex("00 06 56 00 02 00")),
        ("data for an unknown recipe", hex("00 05 55 07 00")),
        ("names not text", hex("00 05 49 ff fe")),
        ("start with payload", hex("00 04 53 01")),
        // an input recipe, then a package of the wrong length for it
        ("oversized data package", {
            let mut v = Vec::new();
            let mut b = [0u8; 128];
            let n = Request::SetupInputs {
                names: s2s_rtde::codec::NameList("input_int_register_40"),
            }
            .encode(&mut b)
            .unwrap();
            v.extend_from_slice(&b[..n]);
            v.extend_from_slice(&hex("00 0a 55 01 00000001 000000"));
            v
        }),
        ("bad BOOL", {
            let mut v = Vec::new();
            let mut b = [0u8; 128];
            let n = Request::SetupInputs {
                names: s2s_rtde::codec::NameList("input_bit_register_64"),
            }
            .encode(&mut b)
            .unwrap();
            v.extend_from_slice(&b[..n]);
            v.extend_from_slice(&hex("00 05 55 01 05"));
            v
        }),
    ];
    for (what, bytes) in &cases {
        let mut t = raw(&s);
        t.write_all(bytes).unwrap();
        assert!(closed_by_server(&mut t), "{what}: connection not closed");
    }
    // an absurd frequency is refused with recipe id 0, the connection lives
    let mut c = Connection::connect(s.local_addr(), &ConnectOptions::default()).unwrap();
    c.negotiate_protocol_version().unwrap();
    for f in [1e9, -1.0, 0.0, f64::INFINITY, f64::NAN] {
        assert!(c.setup_outputs(f, &["timestamp"]).is_err());
    }
    assert!(c.setup_outputs(10.0, &["timestamp"]).is_ok());
    // a wrong protocol version is refused, the connection lives
    let mut t = raw(&s);
    t.write_all(&hex("00 05 56 00 01")).unwrap();
    let mut b = [0u8; 4];
    t.read_exact(&mut b).unwrap();
    assert_eq!(b, [0, 4, b'V', 0]);
    // truncated request then silence: not a protocol error, just waiting
    t.write_all(&hex("00 05 56")).unwrap();
    std::thread::sleep(Duration::from_millis(150));
    t.write_all(&hex("00 02")).unwrap();
    t.read_exact(&mut b).unwrap();
    assert_eq!(b, [0, 4, b'V', 1]);

    assert_eq!(s.stats().protocol_errors, cases.len() as u64);
    let n = good.packets();
    let mut st = RobotState::default();
    assert!(
        good.wait_newer(n, &mut st, Duration::from_secs(2))
            .is_some(),
        "good client starved"
    );
    assert_eq!(good.stats().link_losses, 0);
}

/// A fake server that answers the first request with `reply` bytes.
fn fake_server(reply: Vec<u8>, then_close: bool) -> (u16, std::thread::JoinHandle<()>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    let h = std::thread::spawn(move || {
        let (mut t, _) = l.accept().unwrap();
        let mut b = [0u8; 64];
        let _ = t.read(&mut b);
        let _ = t.write_all(&reply);
        if !then_close {
            std::thread::sleep(Duration::from_millis(600));
        }
    });
    (port, h)
}

/// A fake controller that negotiates and answers every recipe setup with
/// recipe id 1 and `types`.
fn scripted_server(types: &'static str) -> (u16, std::thread::JoinHandle<()>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    let h = std::thread::spawn(move || {
        let (mut t, _) = l.accept().unwrap();
        let mut fb = FrameBuffer::new();
        let mut out = [0u8; 256];
        while fb.fill_from(&mut t).unwrap_or(0) > 0 {
            while let Ok(f) = fb.next_frame() {
                let reply = match Request::from_frame(f).unwrap() {
                    Request::ProtocolVersion(_) => Reply::ProtocolVersion { accepted: true },
                    Request::ControllerVersion => Reply::ControllerVersion(Default::default()),
                    Request::SetupInputs { .. } => Reply::SetupInputs {
                        recipe_id: 1,
                        types: s2s_rtde::codec::TypeList(types),
                    },
                    _ => Reply::SetupOutputs {
                        recipe_id: 1,
                        types: s2s_rtde::codec::TypeList(types),
                    },
                };
                let n = reply.encode(&mut out).unwrap();
                t.write_all(&out[..n]).unwrap();
            }
        }
    });
    (port, h)
}

fn client_cfg(port: u16) -> ClientConfig {
    let mut c = ClientConfig::new("127.0.0.1");
    c.port = port;
    c.reconnect = None;
    c.options.reply_timeout = Duration::from_millis(300);
    c
}

#[test]
fn client_gets_typed_errors_from_bad_servers() {
    let (p, h) = fake_server(hex("00 04 56 00"), false);
    let e = Client::connect(client_cfg(p)).unwrap_err();
    assert!(
        matches!(e, ClientConnectError::VersionRefused { version: 2 }),
        "{e}"
    );
    h.join().unwrap();

    let (p, h) = fake_server(b"garbage!".to_vec(), false);
    let e = Client::connect(client_cfg(p)).unwrap_err();
    assert!(
        matches!(e, ClientConnectError::Link(LinkError::Protocol(_))),
        "{e}"
    );
    h.join().unwrap();

    let (p, h) = fake_server(Vec::new(), true);
    let e = Client::connect(client_cfg(p)).unwrap_err();
    assert!(
        matches!(e, ClientConnectError::Link(LinkError::Closed)),
        "{e}"
    );
    h.join().unwrap();

    let (p, h) = fake_server(Vec::new(), false);
    let e = Client::connect(client_cfg(p)).unwrap_err();
    assert!(
        matches!(e, ClientConnectError::Link(LinkError::Timeout(_))),
        "{e}"
    );
    h.join().unwrap();

    // a reply whose types contradict the variable table
    let (p, h) = scripted_server("INT32,VECTOR6D");
    let e = Client::connect(client_cfg(p)).unwrap_err();
    assert!(
        matches!(
            &e,
            ClientConnectError::Setup(s2s_rtde::client::ClientSetupError::TypeMismatch { name, .. }) if name == "timestamp"
        ),
        "{e}"
    );
    h.join().unwrap();

    // a name the server knows but this crate does not
    let (p, h) = scripted_server("DOUBLE,DOUBLE");
    let mut cfg = client_cfg(p);
    cfg.outputs = vec!["timestamp".into(), "brand_new_output".into()];
    let e = Client::connect(cfg).unwrap_err();
    assert!(
        matches!(
            &e,
            ClientConnectError::Setup(s2s_rtde::client::ClientSetupError::UnknownNames { names }) if names == &["brand_new_output"]
        ),
        "{e}"
    );
    h.join().unwrap();

    // fewer types than names
    let (p, h) = scripted_server("DOUBLE");
    let e = Client::connect(client_cfg(p)).unwrap_err();
    assert!(
        matches!(
            &e,
            ClientConnectError::Setup(s2s_rtde::client::ClientSetupError::TypeMismatch { .. })
                | ClientConnectError::Setup(s2s_rtde::client::ClientSetupError::TypeCount { .. })
        ),
        "{e}"
    );
    h.join().unwrap();

    // nothing listening
    let p = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let e = Client::connect(client_cfg(p)).unwrap_err();
    assert!(matches!(e, ClientConnectError::Connect { .. }), "{e}");
}

#[test]
fn client_drops_a_data_package_for_an_unknown_recipe() {
    // a server that negotiates properly and then streams a bad recipe id
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    let h = std::thread::spawn(move || {
        let (mut t, _) = l.accept().unwrap();
        let mut fb = FrameBuffer::new();
        let mut out = [0u8; 256];
        loop {
            if fb.fill_from(&mut t).unwrap_or(0) == 0 {
                return;
            }
            while let Ok(f) = fb.next_frame() {
                let reply = match Request::from_frame(f).unwrap() {
                    Request::ProtocolVersion(_) => Reply::ProtocolVersion { accepted: true },
                    Request::ControllerVersion => Reply::ControllerVersion(Default::default()),
                    Request::SetupOutputs { .. } => Reply::SetupOutputs {
                        recipe_id: 1,
                        types: s2s_rtde::codec::TypeList("DOUBLE"),
                    },
                    Request::Start => {
                        let n = Reply::Start { accepted: true }.encode(&mut out).unwrap();
                        t.write_all(&out[..n]).unwrap();
                        Reply::Data {
                            recipe_id: 9,
                            payload: &[0; 8],
                        }
                    }
                    _ => continue,
                };
                let n = reply.encode(&mut out).unwrap();
                t.write_all(&out[..n]).unwrap();
            }
        }
    });
    let mut cfg = client_cfg(port);
    cfg.outputs = vec!["timestamp".into()];
    let c = Client::connect(cfg).unwrap();
    let end = Instant::now() + Duration::from_secs(3);
    while c.last_error().is_none() && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        c.last_error(),
        Some(LinkError::Protocol(ProtocolError::UnknownRecipe(9)))
    );
    assert_eq!(c.packets(), 0);
    drop(c);
    h.join().unwrap();
}

fn all_output_vars() -> Vec<OutputVar> {
    let mut v: Vec<OutputVar> = s2s_rtde::vars::STD_OUTPUTS
        .iter()
        .map(|e| OutputVar::Std(e.2))
        .collect();
    v.push(OutputVar::from_name("output_int_register_24").unwrap());
    v.push(OutputVar::from_name("output_bit_register_100").unwrap());
    v.push(OutputVar::from_name("input_double_register_30").unwrap());
    v
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Any byte stream, in any chunking: frames come out or a typed error;
    /// never a panic; Incomplete only when the stream really ended mid-frame.
    #[test]
    fn decoder_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..600), cut in 0usize..600) {
        let mut fb = FrameBuffer::new();
        let cut = cut.min(bytes.len());
        let recipe = OutputRecipe::new(1, 500.0, all_output_vars());
        let inrecipe = InputRecipe::new(1, vec![
            InputVar::from_name("input_bit_register_64").unwrap(),
            InputVar::from_name("speed_slider_fraction").unwrap(),
        ]);
        let mut state = RobotState::default();
        let mut inputs = InputState::default();
        'outer: for chunk in [&bytes[..cut], &bytes[cut..]] {
            fb.extend_from_slice(chunk);
            loop {
                match fb.next_frame() {
                    Ok(f) => {
                        let _ = Request::from_frame(f);
                        if let Ok(Reply::Data { payload, .. }) = Reply::from_frame(f) {
                            let _ = recipe.decode_into(payload, &mut state);
                            let _ = inrecipe.apply(payload, &mut inputs);
                        }
                    }
                    Err(FrameError::Incomplete { .. }) => break,
                    Err(FrameError::Protocol(_)) => break 'outer,
                }
            }
        }
    }

    /// Output packages round-trip for any state values.
    #[test]
    fn output_packages_round_trip(ts in any::<f64>(), q in proptest::array::uniform6(any::<f64>()), mode in any::<i32>(), bits in any::<u64>(), b in any::<bool>()) {
        let recipe = OutputRecipe::new(1, 500.0, all_output_vars());
        let mut s = RobotState::default();
        s.timestamp = ts;
        s.actual_q = q;
        s.robot_mode = mode;
        s.actual_digital_output_bits = bits;
        s.output_bit_registers = (b as u128) << 100;
        let mut inputs = InputState::default();
        inputs.input_double_registers[30] = ts;
        let mut buf = vec![0u8; 4096];
        let n = recipe.encode(&s, &inputs, &mut buf).unwrap();
        let (f, m) = s2s_rtde::codec::parse_frame(&buf[..n]).unwrap();
        prop_assert_eq!(m, n);
        let Ok(Reply::Data { payload, .. }) = Reply::from_frame(f) else { panic!() };
        let mut got = RobotState::default();
        recipe.decode_into(payload, &mut got).unwrap();
        prop_assert_eq!(got.timestamp.to_bits(), ts.to_bits());
        prop_assert_eq!(got.actual_q.map(f64::to_bits), q.map(f64::to_bits));
        prop_assert_eq!(got.robot_mode, mode);
        prop_assert_eq!(got.actual_digital_output_bits, bits);
        prop_assert_eq!(got.output_bit_registers, (b as u128) << 100);
        prop_assert_eq!(got.input_double_registers[30].to_bits(), ts.to_bits());
    }
}

#[test]
fn client_and_server_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<Client>();
    check::<Server>();
    check::<s2s_rtde::client::ClientSendError>();
}

#[test]
fn reconnect_follows_a_new_output_recipe_id() {
    // a minimal fake controller that gives connection k recipe id k and
    // drops the first connection after a few packages
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    let h = std::thread::spawn(move || {
        for k in 1..=2u8 {
            let (mut t, _) = l.accept().unwrap();
            let mut fb = FrameBuffer::new();
            let mut out = [0u8; 256];
            let mut sent = 0;
            'conn: loop {
                if fb.fill_from(&mut t).unwrap_or(0) == 0 {
                    break;
                }
                while let Ok(f) = fb.next_frame() {
                    let reply = match Request::from_frame(f).unwrap() {
                        Request::ProtocolVersion(_) => Reply::ProtocolVersion { accepted: true },
                        Request::ControllerVersion => Reply::ControllerVersion(Default::default()),
                        Request::SetupOutputs { .. } => Reply::SetupOutputs {
                            recipe_id: k,
                            types: s2s_rtde::codec::TypeList("DOUBLE"),
                        },
                        Request::Start => Reply::Start { accepted: true },
                        _ => continue,
                    };
                    let n = reply.encode(&mut out).unwrap();
                    t.write_all(&out[..n]).unwrap();
                    if matches!(reply, Reply::Start { .. }) {
                        while sent < 5 || k == 2 {
                            let ts = (sent as f64).to_be_bytes();
                            let n = Reply::Data {
                                recipe_id: k,
                                payload: &ts,
                            }
                            .encode(&mut out)
                            .unwrap();
                            if t.write_all(&out[..n]).is_err() {
                                break 'conn;
                            }
                            sent += 1;
                            std::thread::sleep(Duration::from_millis(8));
                        }
                        break 'conn;
                    }
                }
            }
        }
    });
    let mut cfg = client_cfg(port);
    cfg.outputs = vec!["timestamp".into()];
    cfg.frequency = Some(125.0);
    cfg.reconnect = Some(s2s_rtde::client::Backoff {
        initial: Duration::from_millis(10),
        max: Duration::from_millis(50),
        max_attempts: Some(20),
    });
    let c = Client::connect(cfg).unwrap();
    let end = Instant::now() + Duration::from_secs(5);
    while (c.stats().reconnects < 1 || c.packets() < 10) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(c.stats().reconnects, 1);
    assert!(c.packets() >= 10, "{} packets", c.packets());
    drop(c);
    h.join().unwrap();
}
