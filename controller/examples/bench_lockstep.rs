//! Simulated seconds per wall second of the lockstep stack: `s2s-hil-sim
//! --lockstep`, `s2s-controller run` (controller/config/sim.toml) and the
//! scripted learner `s2s-test-learner`, as three processes over real RTDE
//! and iceoryx2. Counts the controller's ticks (from `<ns>/status`) over a
//! wall-clock window.
//!
//! ```text
//! cargo build --workspace --bins && cargo run -p s2s-controller --example bench_lockstep -- [--seconds 20]
//! ```
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use s2s_shm::services;

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let p = exe.parent().unwrap().parent().unwrap().join(name);
    assert!(
        p.is_file(),
        "{} missing: cargo build --workspace --bins",
        p.display()
    );
    p
}

fn field(line: &str, k: &str) -> SocketAddr {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{k}=")))
        .unwrap()
        .parse()
        .unwrap()
}

fn main() {
    let mut secs = 20.0;
    let mut a = std::env::args().skip(1);
    while let Some(x) = a.next() {
        match x.as_str() {
            "--seconds" => secs = a.next().unwrap().parse().unwrap(),
            _ => panic!("unknown {x}"),
        }
    }
    set_log_level_from_env_or(LogLevel::Warn);
    let dir = std::env::temp_dir().join(format!("s2s-bench-lockstep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut sim = Command::new(bin("s2s-hil-sim"))
        .args([
            "--lockstep",
            "--lockstep-rate",
            "7.5",
            "--no-snapshots",
            "--rtde-port",
            "0",
            "--script-port",
            "0",
            "--dashboard-port",
            "0",
            "--gripper-port",
            "0",
        ])
        .arg("--out-dir")
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    let mut sim_out = BufReader::new(sim.stdout.take().unwrap());
    sim_out.read_line(&mut line).unwrap();
    // Keep reading: a closed pipe would kill the simulator at its next line.
    std::thread::spawn(move || {
        let mut l = String::new();
        while sim_out.read_line(&mut l).map(|n| n > 0).unwrap_or(false) {
            l.clear();
        }
    });
    let _sim = Kill(sim);
    let ns = format!("s2s-bench-lockstep-{}", std::process::id());
    let cfg_path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml");
    let ctl = Command::new(bin("s2s-controller"))
        .arg("run")
        .arg("--config")
        .arg(&cfg_path)
        .args(["--namespace", &ns, "--ports"])
        .args([
            field(&line, "rtde").port().to_string(),
            field(&line, "script").port().to_string(),
            field(&line, "dashboard").port().to_string(),
        ])
        .stderr(std::fs::File::create(dir.join("controller.log")).unwrap())
        .spawn()
        .unwrap();
    let _ctl = Kill(ctl);
    let learner = Command::new(bin("s2s-test-learner"))
        .args([
            "--namespace",
            &ns,
            "--offset",
            "0.05,0.0,-0.05",
            "--step",
            "0.005",
            "--reset-on-end",
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let _learner = Kill(learner);

    let cfg = services::config(None);
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let status = services::status(&node, &ns)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let latest = || {
        let mut l = None;
        while let Ok(Some(s)) = status.receive() {
            l = Some(*s);
        }
        l
    };
    // Wait until the controller servos (learner connected).
    let until = Instant::now() + Duration::from_secs(60);
    let first = loop {
        if let Some(s) = latest()
            && s.state == 2
        {
            break s;
        }
        assert!(Instant::now() < until, "stack did not start");
        std::thread::sleep(Duration::from_millis(10));
    };
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(secs));
    let mut last = first;
    while let Some(s) = latest() {
        last = s;
    }
    let wall = t0.elapsed().as_secs_f64();
    if last.faults > first.faults {
        println!(
            "FAULT during the run: {:?} (state {}); see {}",
            last.faults(),
            last.state,
            dir.join("controller.log").display()
        );
    }
    let ticks = last.ticks - first.ticks;
    let sim_s = ticks as f64 / first.rate_hz;
    println!(
        "lockstep stack: {ticks} ticks in {wall:.1} s wall = {sim_s:.1} s simulated → {:.1}× real time ({:.0} ticks/s; holds {}, faults {}, episodes {})",
        sim_s / wall,
        ticks as f64 / wall,
        last.holds - first.holds,
        last.faults - first.faults,
        last.episode_id - first.episode_id
    );
}
