//! Cross-process test of demo collection: the real simulator
//! (`s2s-hil-sim --lockstep`), the real controller, and `s2s-learner collect
//! run` executing a hand-written generated-trajectory file (a short straight
//! line) over iceoryx2. The test reads the demo files back and checks that
//! the arm moved along the line.
//!
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

use s2s_tests::{ChildGuard, Sim, bin, unique_namespace};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Learner clear allowed, a generous lockstep answer timeout, episodes of
/// 200 steps with the scene reset by the simulator's dashboard.
fn config() -> String {
    s2s_tests::lockstep_config(
        true,
        1.0,
        "max_steps = 200\nscene_reset = \"dashboard\"\nscene_reset_command = \"sim reset 3\"",
    )
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn dist_to_segment(p: &[f64], a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let l2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    let t =
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1] + (p[2] - a[2]) * d[2]) / l2).clamp(0.0, 1.0);
    dist(p, &[a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2]])
}

fn v3(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .take(3)
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn collect_executes_a_straight_trajectory_and_records_every_step() {
    let ns = unique_namespace("collect");
    let dir = s2s_tests::test_dir("collect-test");

    let sim = Sim::spawn(
        &dir,
        &[
            "--task",
            "button-press",
            "--seed",
            "3",
            "--lockstep",
            "--lockstep-rate",
            "7.5",
        ],
    );
    let mut controller = sim.spawn_controller(&dir, &config(), &ns);
    let controller_log = || std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();

    // A straight line 6 cm in x, -4 cm in y, -5 cm in z from the home TCP.
    // The home TCP comes from the controller's home_q (default config);
    // read it from the sim after the first collect's reset instead of
    // hard-coding it: run one short warm-up trajectory of 2 points at home.
    let home_probe = dir.join("probe.json");
    let straight = |a: [f64; 3], b: [f64; 3]| -> Vec<[f64; 3]> {
        (0..20)
            .map(|i| {
                let t = i as f64 / 19.0;
                [
                    a[0] + (b[0] - a[0]) * t,
                    a[1] + (b[1] - a[1]) * t,
                    a[2] + (b[2] - a[2]) * t,
                ]
            })
            .collect()
    };
    let write_traj = |path: &std::path::Path, t: Vec<[f64; 3]>| {
        let f = serde_json::json!({
            "frame": "base", "units": "m", "n_points": t.len(), "m": 1,
            "noise": 0.0, "gradient": false, "trajectories": [t],
        });
        std::fs::write(path, f.to_string()).unwrap();
    };
    let collect = |traj: &std::path::Path, out: &std::path::Path| {
        let until = Instant::now() + Duration::from_secs(300);
        let mut c = Command::new(bin("s2s-learner"));
        c.args(["collect", "run", "--namespace", &ns])
            .arg("--trajectories")
            .arg(traj)
            .arg("--out")
            .arg(out)
            .args(["--timeout", "30", "--settle-ticks", "8"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut g = ChildGuard::spawn("s2s-learner collect", &mut c).expect("spawn collect");
        // Watchdog against hangs (not a timing assertion).
        loop {
            if let Ok(Some(_)) = g.child.try_wait() {
                break;
            }
            assert!(Instant::now() < until, "collect hangs");
            std::thread::sleep(Duration::from_millis(50));
        }
        let status = g.child.wait().unwrap();
        let mut so = String::new();
        let mut se = String::new();
        use std::io::Read;
        g.child.stdout.take().unwrap().read_to_string(&mut so).ok();
        g.child.stderr.take().unwrap().read_to_string(&mut se).ok();
        (status.success(), so, se)
    };

    // The controller starts (startup up to 20 s); collect waits 30 s for it.
    // Probe: a zero-length path at an arbitrary point would be refused, so
    // probe with a tiny vertical hop and read the start TCP from its header.
    let home_guess = [-0.30, -0.13, 0.153];
    write_traj(
        &home_probe,
        straight(
            home_guess,
            [home_guess[0], home_guess[1], home_guess[2] + 0.001],
        ),
    );
    let probe_out = dir.join("probe");
    let (ok, so, se) = collect(&home_probe, &probe_out);
    assert!(
        ok,
        "collect (probe) failed:\n{so}\n{se}\ncontroller log:\n{}",
        controller_log()
    );
    let read_lines = |p: std::path::PathBuf| -> Vec<serde_json::Value> {
        std::fs::read_to_string(&p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let probe = read_lines(probe_out.join("demo-000.jsonl"));
    let home = v3(&probe[0]["start_tcp"]);
    let a = [home[0], home[1], home[2]];
    let b = [home[0] + 0.06, home[1] - 0.04, home[2] - 0.05];
    let traj_path = dir.join("straight.json");
    write_traj(&traj_path, straight(a, b));
    let demo_out = dir.join("demos");
    let (ok, so, se) = collect(&traj_path, &demo_out);
    assert!(
        ok,
        "collect failed:\n{so}\n{se}\ncontroller log:\n{}",
        controller_log()
    );
    assert!(controller.is_running(), "{}", controller_log());
    assert!(so.contains("collected 1 demos"), "{so}");

    let lines = read_lines(demo_out.join("demo-000.jsonl"));
    assert_eq!(lines[0]["type"], "header");
    assert_eq!(lines.last().unwrap()["type"], "end");
    let end = lines.last().unwrap();
    assert_eq!(end["outcome"], "completed", "{end}");
    let steps: Vec<&serde_json::Value> = lines.iter().filter(|l| l["type"] == "step").collect();
    assert_eq!(end["steps"].as_u64().unwrap() as usize, steps.len());
    let waypoints = lines[0]["waypoints"].as_array().unwrap().len();
    // One step per waypoint, the settle ticks, and the final observation.
    assert_eq!(steps.len(), waypoints + 8 + 1, "{waypoints} waypoints");
    // Sequence numbers strictly increase; every step but the last carries an
    // action and the controller's record of that tick.
    for w in steps.windows(2) {
        assert!(w[1]["obs"]["seq"].as_u64() > w[0]["obs"]["seq"].as_u64());
    }
    // On a loaded machine an answer can miss the tick's deadline; the
    // controller then holds (action_obs_seq 0) — the designed behaviour. A
    // tick that executed an action executed the one answering its own
    // observation, and nearly all ticks did.
    let mut held = 0;
    for s in &steps[..steps.len() - 1] {
        assert!(s["action"].is_object(), "{s}");
        assert!(s["record"].is_object(), "{s}");
        if s["record"]["action_obs_seq"] == 0 {
            held += 1;
            continue;
        }
        assert_eq!(
            s["record"]["action_obs_seq"], s["obs"]["seq"],
            "the controller executed the action answering this observation"
        );
        // Planned within step_max: the safety filter did not clamp (bit 1).
        let flags = s["record"]["limit_flags"].as_u64().unwrap();
        assert_eq!(flags & 0b10, 0, "STEP_CLAMPED in {s}");
    }
    assert!(held <= 2, "{held} of {} ticks held", steps.len() - 1);
    // The arm moved along the line: every measured TCP close to it, and the
    // final one at its end.
    for s in &steps {
        let p = v3(&s["obs"]["tcp_pose"]);
        let d = dist_to_segment(&p, a, b);
        assert!(d < 0.01, "TCP {p:?} is {d} m off the line");
    }
    let fin = v3(&end["final_tcp"]);
    assert!(dist(&fin, &b) < 0.005, "final TCP {fin:?} vs {b:?}");
    // It passed through the middle too (not just the end points).
    let mid = [
        (a[0] + b[0]) / 2.0,
        (a[1] + b[1]) / 2.0,
        (a[2] + b[2]) / 2.0,
    ];
    let closest = steps
        .iter()
        .map(|s| dist(&v3(&s["obs"]["tcp_pose"]), &mid))
        .fold(f64::INFINITY, f64::min);
    assert!(closest < 0.01, "never near the midpoint: {closest}");
    // collect.json lists the demo.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(demo_out.join("collect.json")).unwrap())
            .unwrap();
    assert_eq!(summary["demos"][0]["outcome"], "completed");

    // A dead controller: collect fails with a clear error, it does not hang.
    drop(controller);
    let (ok, _so, se) = {
        let until = Instant::now() + Duration::from_secs(120);
        let mut c = Command::new(bin("s2s-learner"));
        c.args(["collect", "run", "--namespace", &ns])
            .arg("--trajectories")
            .arg(&traj_path)
            .arg("--out")
            .arg(dir.join("dead"))
            .args(["--timeout", "2"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let out = c.output().unwrap();
        assert!(Instant::now() < until);
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    assert!(!ok);
    assert!(
        se.contains("no controller status") || se.contains("timed out"),
        "{se}"
    );
    drop(sim);
}
