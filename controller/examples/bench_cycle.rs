//! Cycle compute time of the tick (fake robot, fake in-process learner, fake
//! clock: the loop's own work only) and the safety filter's cost per call.
//!
//! ```text
//! cargo run -p s2s-controller --example bench_cycle -- [--ticks 100000] [--calls 10000000]
//! ```
use std::hint::black_box;
use std::time::Instant;

use s2s_controller::clock::FakeClock;
use s2s_controller::config::Config;
use s2s_controller::core::CoreParams;
use s2s_controller::fake::{FakeBus, FakeRobot};
use s2s_controller::filter::{Limits, filter};
use s2s_controller::runner::{Runner, RunnerParams};
use s2s_shm::Action;

fn main() {
    let mut ticks = 100_000usize;
    let mut calls = 10_000_000usize;
    let mut a = std::env::args().skip(1);
    while let Some(x) = a.next() {
        let v = a.next().expect("value");
        match x.as_str() {
            "--ticks" => ticks = v.parse().unwrap(),
            "--calls" => calls = v.parse().unwrap(),
            _ => panic!("unknown {x}"),
        }
    }
    let mut c = Config::default();
    c.episode.max_steps = 0;
    let clock = FakeClock::new(1_000_000_000);
    let mut robot = FakeRobot::new([0.0, -0.25, 0.2, 0.0, std::f64::consts::PI, 0.0]);
    robot.clock = Some(clock.clone());
    let mut k = 0u64;
    let bus = FakeBus::with_policy(move |o| {
        k += 1;
        let s = if (k / 50).is_multiple_of(2) {
            0.004
        } else {
            -0.004
        };
        Some(Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: [s, -s, 0.0],
            gripper: 0.02,
        })
    });
    let mut r = Runner::new(
        CoreParams::from_config(&c),
        RunnerParams::from_config(&c),
        robot,
        bus,
        clock,
    );
    // The fake clock makes sleeps free; cycle_ns is measured on it too, so
    // time the ticks with a real clock around each one.
    let mut h = s2s_controller::hist::Histogram::new();
    for _ in 0..100 {
        r.tick();
    }
    for _ in 0..ticks {
        let t = Instant::now();
        black_box(r.tick());
        h.record(t.elapsed().as_nanos() as u64);
    }
    println!(
        "tick (fake robot + fake learner, no I/O): n {} p50 {:.2} µs p99 {:.2} µs p99.9 {:.2} µs max {:.1} µs (target p99 ≤ 50 µs)",
        h.count(),
        h.percentile(50.0) as f64 / 1e3,
        h.percentile(99.0) as f64 / 1e3,
        h.percentile(99.9) as f64 / 1e3,
        h.max() as f64 / 1e3
    );

    let lim = Limits::default();
    let mut t = [0.0, -0.2, 0.2];
    let mut g = 0.02;
    let acts: Vec<[f64; 4]> = (0..1024)
        .map(|i| {
            let f = i as f64;
            [
                ((f * 0.37).sin()) * 0.03,
                ((f * 0.11).cos()) * 0.03,
                ((f * 0.05).sin()) * 0.02,
                0.025 + 0.02 * (f * 0.2).sin(),
            ]
        })
        .collect();
    let t0 = Instant::now();
    for i in 0..calls {
        let out = filter(
            black_box(&lim),
            black_box(t),
            black_box(g),
            black_box(acts[i & 1023]),
        );
        t = out.target;
        g = out.gripper;
    }
    let per = t0.elapsed().as_nanos() as f64 / calls as f64;
    black_box((t, g));
    println!("safety filter: {calls} calls, {per:.1} ns per call (target ≤ 100 ns)");
}
