//! The simulator's camera path, in one process: the physics side's
//! `FrameThread::capture` (a copy of the scene state into a recycled
//! buffer), the render thread (EGL offscreen render, the pixels written
//! into the loaned iceoryx2 sample, sent) and a subscriber receiving the
//! frame. Prints, per frame size: capture → received latency p50/p99 and
//! heap allocations per frame (every thread of the process, counting
//! allocator) after a warm-up.
//!
//! ```text
//! cargo run -p s2s-hil-sim --example frames_bench [-- --frames 300]
//! ```
use iceoryx2::prelude::*;
use s2s_hil_sim::frames::{FrameConfig, FrameThread};
use s2s_hil_sim::sim::{Sim, SimConfig};
use s2s_shm::services;
use s2s_test_support::alloc::{self, CountingAlloc};
use std::time::{Duration, Instant};

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let mut sim = Sim::new(SimConfig::default()).expect("sim");
    println!(
        "| frame | shadows | frames | capture → received p50 | p99 | max | allocations per frame (warm; the physics steps' own not counted) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (size, shadows) in [(64u32, false), (96, false), (128, false), (96, true)] {
        let ns = format!("frames-bench-{}-{size}-{shadows}", std::process::id());
        let cfg = FrameConfig {
            namespace: ns.clone(),
            cameras: vec!["wrist".into()],
            size,
            rate_hz: 7.5,
            shadows,
        };
        let mut ft = match FrameThread::start(sim.model().clone(), &cfg) {
            Ok(f) => f,
            Err(e) => {
                println!("no frames: {e}");
                return;
            }
        };
        let node = NodeBuilder::new()
            .config(&services::config(None))
            .create::<ipc::Service>()
            .unwrap();
        let sub = services::camera(&node, &ns, "wrist")
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap();
        let mut lat = Vec::with_capacity(frames);
        let mut step_allocs = 0u64;
        let mut one = |sim: &mut Sim, lat: &mut Vec<f64>, step_allocs: &mut u64| {
            // Move the arm a little each frame (a different image); the
            // physics' own allocations are counted apart.
            let a0 = alloc::total();
            for _ in 0..5 {
                sim.step();
            }
            *step_allocs += alloc::total() - a0;
            let t0 = Instant::now();
            ft.capture(sim, true);
            loop {
                if let Ok(Some(s)) = sub.receive() {
                    let n = s.payload().len();
                    assert_eq!(n, (size * size * 3) as usize);
                    break;
                }
                assert!(t0.elapsed() < Duration::from_secs(5), "no frame");
                std::hint::spin_loop();
            }
            lat.push(t0.elapsed().as_secs_f64() * 1e3);
        };
        for _ in 0..20 {
            one(&mut sim, &mut lat, &mut step_allocs);
        }
        lat.clear();
        step_allocs = 0;
        alloc::set_role(1);
        let main_before = alloc::role_count(1);
        let before = alloc::total();
        for _ in 0..frames {
            one(&mut sim, &mut lat, &mut step_allocs);
        }
        let all = alloc::total() - before - step_allocs;
        let main = (alloc::role_count(1) - main_before).saturating_sub(step_allocs);
        alloc::set_role(alloc::NO_ROLE);
        let per = all as f64 / frames as f64;
        let per_main = main as f64 / frames as f64;
        lat.sort_by(f64::total_cmp);
        let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
        println!(
            "| {size}×{size} RGB | {shadows} | {frames} | {:.2} ms | {:.2} ms | {:.2} ms | {per:.2} ({per_main:.2} on the capturing and receiving thread) |",
            q(0.5),
            q(0.99),
            lat[lat.len() - 1]
        );
    }
}
