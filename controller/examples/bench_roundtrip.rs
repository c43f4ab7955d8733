//! Observation → action round trip over iceoryx2 in the wait mode the
//! controller uses in production (publish + notify; `ppoll` on the action
//! event listener's fd, no busy polling; the learner side blocks in
//! `Listener::timed_wait`), beside a loopback-TCP request/response of the
//! same bytes (368-byte Observation → 48-byte Action, TCP_NODELAY). Both
//! peers are separate processes (this example re-executed).
//!
//! ```text
//! cargo run -p s2s-controller --example bench_roundtrip -- [--n 10000] [--gap-us 500]
//! ```
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Command, Stdio};
use std::time::Duration;

use iceoryx2::prelude::*;
use s2s_controller::clock::monotonic_ns;
use s2s_controller::hist::Histogram;
use s2s_controller::io::Bus;
use s2s_controller::shm_bus::ShmBus;
use s2s_shm::{Action, Observation, services};

fn child_learner(ns: &str) {
    let cfg = services::config(None);
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let sub = services::observation(&node, ns)
        .unwrap()
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .unwrap();
    let lis = services::observation_event(&node, ns)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let publ = services::action(&node, ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let noti = services::action_event(&node, ns)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    println!("ready");
    let poll = std::env::var_os("LEARNER_PPOLL").is_some();
    loop {
        if poll {
            // SAFETY: the listener's fd, polled only.
            let fd = unsafe { lis.file_descriptor().native_handle() };
            let mut p = libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            };
            let ts = libc::timespec {
                tv_sec: 5,
                tv_nsec: 0,
            };
            // SAFETY: one valid pollfd and timespec.
            unsafe { libc::ppoll(&mut p, 1, &ts, std::ptr::null()) };
            let _ = lis.try_wait(|_| {});
        } else if lis.timed_wait(|_| {}, Duration::from_secs(5)).is_err() {
            return;
        }
        let mut last = None;
        while let Ok(Some(s)) = sub.receive() {
            last = Some(s.seq);
        }
        if let Some(seq) = last {
            if seq == u64::MAX {
                return;
            }
            let _ = publ.send_copy(Action {
                obs_seq: seq,
                policy_version: 1,
                delta_xyz: [0.0; 3],
                gripper: 0.0,
            });
            let _ = noti.notify();
        }
    }
}

fn child_tcp(port: u16) {
    let l = TcpListener::bind(("127.0.0.1", port)).unwrap();
    println!("ready");
    let (mut s, _) = l.accept().unwrap();
    s.set_nodelay(true).unwrap();
    let mut req = [0u8; 368];
    let resp = [7u8; 48];
    while s.read_exact(&mut req).is_ok() {
        if s.write_all(&resp).is_err() {
            return;
        }
    }
}

fn spawn_child(args: &[&str]) -> std::process::Child {
    let mut c = Command::new(std::env::current_exe().unwrap())
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 6];
    c.stdout.as_mut().unwrap().read_exact(&mut buf).unwrap();
    assert_eq!(&buf, b"ready\n");
    c
}

fn report(name: &str, h: &Histogram) -> u64 {
    println!(
        "{name:<34} n {:>6}  p50 {:>7.1} µs  p99 {:>7.1} µs  p99.9 {:>7.1} µs  max {:>8.1} µs",
        h.count(),
        h.percentile(50.0) as f64 / 1e3,
        h.percentile(99.0) as f64 / 1e3,
        h.percentile(99.9) as f64 / 1e3,
        h.max() as f64 / 1e3
    );
    h.percentile(99.0)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--child-learner") {
        return child_learner(&args[2]);
    }
    if args.get(1).map(String::as_str) == Some("--child-tcp") {
        return child_tcp(args[2].parse().unwrap());
    }
    let mut n = 10_000usize;
    let mut gap_us = 500u64;
    let mut a = args.iter().skip(1);
    while let Some(x) = a.next() {
        let v = a.next().expect("value");
        match x.as_str() {
            "--n" => n = v.parse().unwrap(),
            "--gap-us" => gap_us = v.parse().unwrap(),
            _ => panic!("unknown {x}"),
        }
    }
    set_log_level_from_env_or(LogLevel::Warn);
    let warm = 200;

    // iceoryx2, production wait mode.
    let ns = format!("s2s-bench-rt-{}", std::process::id());
    let cfg = services::config(None);
    let mut bus = ShmBus::open(&cfg, &ns).unwrap();
    let mut child = spawn_child(&["--child-learner", &ns]);
    std::thread::sleep(Duration::from_millis(100));
    let mut h = Histogram::new();
    let mut missed = 0;
    for i in 0..(n + warm) {
        let obs = Observation {
            seq: i as u64 + 1,
            ..Default::default()
        };
        let t0 = monotonic_ns();
        bus.publish_observation(&obs);
        let w = bus.wait_action(obs.seq, 100_000_000);
        let t1 = monotonic_ns();
        if w.fresh.is_none() {
            missed += 1;
        } else if i >= warm {
            h.record(t1 - t0);
        }
        std::thread::sleep(Duration::from_micros(gap_us));
    }
    bus.publish_observation(&Observation {
        seq: u64::MAX,
        ..Default::default()
    });
    let _ = child.wait();
    let p_ice = report("iceoryx2 obs→action (event, ppoll)", &h);
    if missed > 0 {
        println!("  ({missed} round trips had no answer within 100 ms)");
    }

    // Loopback TCP, same bytes.
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = spawn_child(&["--child-tcp", &port.to_string()]);
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_nodelay(true).unwrap();
    let req = [1u8; 368];
    let mut resp = [0u8; 48];
    let mut h = Histogram::new();
    for i in 0..(n + warm) {
        let t0 = monotonic_ns();
        s.write_all(&req).unwrap();
        s.read_exact(&mut resp).unwrap();
        let t1 = monotonic_ns();
        if i >= warm {
            h.record(t1 - t0);
        }
        std::thread::sleep(Duration::from_micros(gap_us));
    }
    drop(s);
    let _ = child.wait();
    let p_tcp = report("loopback TCP request/response", &h);
    println!(
        "p99 ratio iceoryx2/TCP = {:.3} (target ≤ 0.2, and p99 ≤ 50 µs)",
        p_ice as f64 / p_tcp.max(1) as f64
    );
}
