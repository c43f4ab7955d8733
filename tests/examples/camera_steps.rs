//! Lockstep env steps per second with the wrist camera on against off, in
//! the same run (issue 24's target: on ≥ 0.8 × off): the real simulator
//! (`--lockstep`, ± `--cameras wrist`), the real controller and a scripted
//! learner in this process that answers each observation, and — with the
//! camera on — waits for the observation's frame (paired by robot time)
//! before it answers, as an image policy must. Alternates off/on rounds.
//!
//! ```text
//! cargo build --workspace --bins
//! cargo run -p s2s-tests --example camera_steps [-- --steps 300 --rounds 3]
//! ```
use iceoryx2::prelude::*;
use s2s_shm::services;
use s2s_tests::{ScriptedLearner, Sim, test_dir, unique_namespace};
use std::time::{Duration, Instant};

fn arg(name: &str, default: usize) -> usize {
    let a: Vec<String> = std::env::args().collect();
    a.iter()
        .position(|x| x == name)
        .and_then(|i| a.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// Env steps per second over `steps` steps, and the frame wait p50/p99 (ms).
fn round(camera: bool, steps: usize) -> (f64, f64, f64) {
    let dir = test_dir("camera-steps");
    let ns = unique_namespace("camera-steps");
    let mut extra = vec!["--lockstep", "--lockstep-rate", "7.5"];
    if camera {
        extra.extend(["--cameras", "wrist", "--namespace", &ns]);
    }
    let sim = Sim::spawn(&dir, &extra);
    let config = s2s_tests::lockstep_config(true, 2.0, "max_steps = 0");
    let _controller = sim.spawn_controller(&dir, &config, &ns);
    let node = NodeBuilder::new()
        .config(&services::config(None))
        .create::<ipc::Service>()
        .unwrap();
    let frames = camera.then(|| {
        services::camera(&node, &ns, "wrist")
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap()
    });
    let mut l = ScriptedLearner::open(&ns);
    let mut o = l.reset(600).expect("the first episode");
    let mut waits = Vec::new();
    let t0 = Instant::now();
    for k in 0..steps {
        if let Some(f) = &frames {
            let w0 = Instant::now();
            'wait: loop {
                while let Ok(Some(s)) = f.receive() {
                    if s.user_header().robot_time == o.robot_time_s {
                        break 'wait;
                    }
                }
                assert!(
                    w0.elapsed() < Duration::from_secs(5),
                    "no frame for the observation"
                );
                std::thread::sleep(Duration::from_micros(200));
            }
            waits.push(w0.elapsed().as_secs_f64() * 1e3);
        }
        // Small circles: the arm moves, the view changes.
        let a = k as f64 * 0.3;
        l.act(&o, [0.004 * a.cos(), 0.004 * a.sin(), 0.0]);
        o = l.next_obs();
    }
    let rate = steps as f64 / t0.elapsed().as_secs_f64();
    waits.sort_by(f64::total_cmp);
    let q = |p: f64| {
        if waits.is_empty() {
            0.0
        } else {
            waits[((waits.len() - 1) as f64 * p).round() as usize]
        }
    };
    (rate, q(0.5), q(0.99))
}

fn main() {
    set_log_level_from_env_or(LogLevel::Warn);
    let steps = arg("--steps", 300);
    let rounds = arg("--rounds", 3);
    println!("| round | camera | env steps/s | frame wait p50 | p99 |");
    println!("|---|---|---|---|---|");
    let (mut off, mut on) = (Vec::new(), Vec::new());
    for r in 0..rounds {
        for camera in [false, true] {
            let (rate, p50, p99) = round(camera, steps);
            println!("| {r} | {camera} | {rate:.1} | {p50:.2} ms | {p99:.2} ms |");
            if camera {
                on.push(rate)
            } else {
                off.push(rate)
            }
        }
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (a, b) = (med(&mut off), med(&mut on));
    println!(
        "median: off {a:.1}, on {b:.1} env steps/s: on/off = {:.2}",
        b / a
    );
}
