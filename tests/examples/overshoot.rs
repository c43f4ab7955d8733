//! The servo's overshoot past the filter's bounds (issue 28): the real
//! simulator (`--lockstep`) and the real controller with
//! `controller/config/sim.toml`'s limits (the pose watch widened to 5 cm so
//! the probe measures instead of faulting), and a scripted learner in this
//! process that, for each probe, resets, moves to a start point, then pushes
//! at full step speed (±`step_max_axis`, within `step_max_norm`) into one
//! bound — a box wall, the floor, the reach bound (the arm stretched) —
//! keeps pushing while the filter holds the target, then stands still.
//!
//! It prints, per probe, how far the measured TCP went past the region
//! box ∩ floor ∩ reach (every step record and the simulator's RTDE stream at
//! up to 500 Hz), how far past the filter's own target, and which bound
//! held the target. `inset + watch_margin` must exceed the worst of these
//! with room to spare, or allowed motion trips the pose watch.
//!
//! ```text
//! cargo build --workspace --bins
//! cargo run -p s2s-tests --example overshoot [-- --out FILE.json] [--repeats N]
//! ```
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use s2s_controller::config::Config;
use s2s_controller::filter::TARGET_INSET;
use s2s_shm::LimitFlags;
use s2s_tests::{ScriptedLearner, Sim, test_dir, unique_namespace};

/// One probe: a start point and a direction to push in.
struct Probe {
    name: &'static str,
    /// Start point (`None`: push from the first tick after the reset, the
    /// arm wherever the homing left it).
    start: Option<[f64; 3]>,
    dir: [f64; 3],
    /// Every other tick, add this to `dir` (exploration-like zig-zag).
    wobble: [f64; 3],
}

const PROBES: &[Probe] = &[
    Probe {
        name: "+x wall",
        start: Some([-0.24, -0.10, 0.15]),
        dir: [1.0, 0.0, 0.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "-x wall",
        start: Some([-0.32, -0.10, 0.15]),
        dir: [-1.0, 0.0, 0.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "+y wall",
        start: Some([-0.30, 0.00, 0.15]),
        dir: [0.0, 1.0, 0.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "-y wall",
        start: Some([-0.30, -0.16, 0.15]),
        dir: [0.0, -1.0, 0.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "top (box)",
        start: Some([-0.24, -0.05, 0.20]),
        dir: [0.0, 0.0, 1.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "floor (onto the button)",
        start: Some([-0.30, -0.10, 0.10]),
        dir: [0.0, 0.0, -1.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "floor, diagonal",
        start: Some([-0.26, -0.06, 0.10]),
        dir: [-1.0, -1.0, -1.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "stretch: up above home",
        start: Some([-0.30, -0.10, 0.25]),
        dir: [0.0, 0.0, 1.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "stretch: out and up",
        start: Some([-0.34, -0.10, 0.20]),
        dir: [-1.0, 0.0, 1.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "stretch: out, -x -y",
        start: Some([-0.34, -0.16, 0.22]),
        dir: [-1.0, -1.0, 0.5],
        wobble: [0.0; 3],
    },
    Probe {
        name: "stretch: out, -x +y",
        start: Some([-0.36, 0.02, 0.22]),
        dir: [-1.0, 1.0, 0.5],
        wobble: [0.0; 3],
    },
    Probe {
        name: "up at once after the reset",
        start: None,
        dir: [0.0, 0.0, 1.0],
        wobble: [0.0; 3],
    },
    Probe {
        name: "stretch: zig-zag up",
        start: Some([-0.30, -0.10, 0.22]),
        dir: [0.0, 0.0, 1.0],
        wobble: [-1.5, 1.0, 0.0],
    },
    Probe {
        name: "floor: zig-zag down",
        start: Some([-0.22, 0.05, 0.10]),
        dir: [0.0, 0.0, -1.0],
        wobble: [1.0, 1.5, 0.0],
    },
];

fn xyz(p: &[f64]) -> [f64; 3] {
    [p[0], p[1], p[2]]
}

/// The full-speed step along `dir`: every axis within `axis`, the norm
/// within `norm` (the largest such multiple of `dir`).
fn full_step(dir: [f64; 3], axis: [f64; 3], norm: f64) -> [f64; 3] {
    let mut s = f64::INFINITY;
    let n = (dir[0].powi(2) + dir[1].powi(2) + dir[2].powi(2)).sqrt();
    for i in 0..3 {
        if dir[i] != 0.0 {
            s = s.min(axis[i] / dir[i].abs());
        }
    }
    s = s.min(norm / n) * (1.0 - 1e-9);
    [dir[0] * s, dir[1] * s, dir[2] * s]
}

#[derive(Debug, Default, Clone, serde::Serialize)]
struct Result {
    probe: String,
    /// Worst measured excess over box ∩ floor ∩ reach, m (records).
    record_excess: f64,
    /// Worst over the RTDE stream during the probe, m.
    rtde_excess: f64,
    /// Worst measured excess over the filter's own target region (inset), m.
    over_target_region: f64,
    /// What held the target.
    bound: String,
    /// Ticks pushed.
    ticks: u32,
}

fn main() {
    set_log_level_from_env_or(LogLevel::Warn);
    let mut out = None;
    let mut repeats = 1;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = Some(args.next().expect("--out FILE")),
            "--repeats" => repeats = args.next().expect("--repeats N").parse().expect("N"),
            other => panic!("unknown argument {other} (--out FILE, --repeats N)"),
        }
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let sim_toml =
        std::fs::read_to_string(root.join("controller/config/sim.toml")).expect("sim.toml");
    // The probe measures past the watch: widen it (and nothing else).
    let config = sim_toml.replace("watch_margin = 0.005", "watch_margin = 0.05");
    assert_ne!(config, sim_toml, "sim.toml's watch_margin line moved");
    let cfg = Config::from_toml(&sim_toml).expect("sim.toml");
    let region = cfg.region();
    let inner = region.inset(TARGET_INSET);
    let lim = cfg.filter_limits();

    let dir = test_dir("overshoot");
    let ns = unique_namespace("overshoot");
    let sim = Sim::spawn(&dir, &["--lockstep"]);
    let mut controller = sim.spawn_controller(&dir, &config, &ns);

    // The RTDE stream: worst excess since the last take.
    let worst = Arc::new(Mutex::new(f64::NEG_INFINITY));
    let stop = Arc::new(AtomicBool::new(false));
    let monitor = {
        let (worst, stop, addr) = (worst.clone(), stop.clone(), sim.rtde);
        std::thread::spawn(move || {
            let mut c = s2s_rtde::client::ClientConfig::new(addr.ip().to_string());
            c.port = addr.port();
            c.outputs = vec!["timestamp".into(), "actual_TCP_pose".into()];
            c.inputs = vec![];
            c.data_timeout = Some(Duration::from_secs(120));
            let client = s2s_rtde::client::Client::connect(c).expect("RTDE monitor");
            let mut raw = s2s_rtde::RobotState::default();
            let mut after = 0;
            while !stop.load(Ordering::Relaxed) {
                if let Some(s) = client.wait_newer(after, &mut raw, Duration::from_millis(200)) {
                    after = s.seq;
                    let e = region.excess(xyz(&raw.actual_TCP_pose));
                    let mut w = worst.lock().unwrap();
                    *w = w.max(e);
                }
            }
        })
    };

    let mut l = ScriptedLearner::open(&ns);
    let t0 = Instant::now();
    let mut results = Vec::new();
    for _ in 0..repeats {
        for p in PROBES {
            assert!(controller.is_running(), "the controller exited");
            let mut o = l.reset(400).expect("the reset before the probe");
            if let Some(start) = p.start {
                o = l.go_to(o, start, 0.01, 200);
                for _ in 0..10 {
                    l.act(&o, [0.0; 3]);
                    o = l.next_obs();
                }
            }
            l.records.clear();
            *worst.lock().unwrap() = f64::NEG_INFINITY;
            let (mut held, mut ticks, mut bound) = (0, 0u32, LimitFlags::EMPTY);
            while held < 12 && ticks < 80 {
                let d: [f64; 3] = if ticks % 2 == 1 {
                    std::array::from_fn(|i| p.dir[i] + p.wobble[i])
                } else {
                    p.dir
                };
                let step = full_step(d, lim.step_max_axis, lim.step_max_norm);
                l.act(&o, step);
                o = l.next_obs();
                ticks += 1;
                if let Some(r) = l.records.last() {
                    let f = LimitFlags(
                        r.limit_flags & (LimitFlags::BOX | LimitFlags::FLOOR | LimitFlags::REACH).0,
                    );
                    if !f.is_empty() {
                        bound = f;
                        held += 1;
                    }
                }
            }
            for _ in 0..15 {
                l.act(&o, [0.0; 3]);
                o = l.next_obs();
            }
            let mut r = Result {
                probe: p.name.into(),
                ticks,
                bound: format!("{bound:?}"),
                record_excess: f64::NEG_INFINITY,
                over_target_region: f64::NEG_INFINITY,
                rtde_excess: *worst.lock().unwrap(),
            };
            for rec in &l.records {
                if rec.measured_xyz != [0.0; 3] {
                    r.record_excess = r.record_excess.max(region.excess(rec.measured_xyz));
                    r.over_target_region = r.over_target_region.max(inner.excess(rec.measured_xyz));
                }
            }
            println!(
                "{:<26} held by {:<22} measured past the region: {:>6.2} mm (records) {:>6.2} mm (RTDE); past the target region {:>6.2} mm",
                r.probe,
                r.bound,
                r.record_excess * 1e3,
                r.rtde_excess * 1e3,
                r.over_target_region * 1e3
            );
            results.push(r);
        }
    }
    stop.store(true, Ordering::Relaxed);
    let _ = monitor.join();
    let worst_all = results
        .iter()
        .map(|r| r.record_excess.max(r.rtde_excess))
        .fold(f64::NEG_INFINITY, f64::max);
    println!(
        "worst overshoot past box ∩ floor ∩ reach: {:.2} mm; inset {:.1} mm + watch_margin {:.1} mm = {:.1} mm; {} probes in {:.0} s",
        worst_all * 1e3,
        TARGET_INSET * 1e3,
        lim.watch_margin * 1e3,
        (TARGET_INSET + lim.watch_margin) * 1e3,
        results.len(),
        t0.elapsed().as_secs_f64()
    );
    if let Some(path) = out {
        std::fs::write(&path, serde_json::to_string_pretty(&results).unwrap())
            .expect("write --out");
        println!("wrote {path}");
    }
    drop(controller);
}
