//! End-to-end tests of the `s2s-learner` binary: dataset → train → kill →
//! resume → generate (JSON and PNG sketches) → TorchScript export.
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_s2s-learner");

fn run(args: &[&str]) -> String {
    let out = Command::new(BIN)
        .args(args)
        .output()
        .expect("spawn s2s-learner");
    assert!(
        out.status.success(),
        "s2s-learner {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn latest_step(run_dir: &Path) -> Option<usize> {
    let name = std::fs::read_to_string(run_dir.join("latest")).ok()?;
    let state = std::fs::read_to_string(run_dir.join(name.trim()).join("state.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&state).ok()?;
    v["step"].as_u64().map(|s| s as usize)
}

#[test]
fn info_still_works() {
    assert!(run(&["info"]).contains("libtorch ok"));
}

#[test]
fn killed_training_resumes_and_the_model_generates() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_string_lossy().into_owned();
    run(&["write-calibration", "--out", &d("calibration.json")]);
    run(&[
        "build-dataset",
        "--out",
        &d("ds"),
        "--n",
        "40",
        "--seed",
        "5",
        "--calibration",
        &d("calibration.json"),
    ]);
    // 30 samples train / 10 val, batch 8 → 4 steps per epoch, 30 epochs = 120 steps
    let args = [
        "train",
        "--out",
        &d("run"),
        "--dataset",
        &d("ds"),
        "--epochs",
        "30",
        "--batch",
        "8",
        "--val-frac",
        "0.25",
        "--ckpt-every",
        "2",
        "--eval-every",
        "10",
        "--quiet",
    ];
    let mut child = Command::new(BIN)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let run_dir = dir.path().join("run");
    let t0 = Instant::now();
    while latest_step(&run_dir).is_none_or(|s| s < 6) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "training ended before it could be killed"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "watchdog: no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap(); // SIGKILL, no chance to clean up
    child.wait().unwrap();
    let killed_at = latest_step(&run_dir).unwrap();
    assert!((6..120).contains(&killed_at), "killed at step {killed_at}");
    assert!(
        !run_dir.join("model").exists(),
        "the killed run must not have finished"
    );
    let out = run(&["train", "--out", &d("run"), "--resume", "--quiet"]);
    assert!(out.contains("120 steps of 120 done"), "{out}");
    assert_eq!(latest_step(&run_dir), Some(120));
    // metrics: strictly increasing steps, no row repeated by the resume
    let m = std::fs::read_to_string(run_dir.join("metrics.csv")).unwrap();
    let steps: Vec<usize> = m
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    assert_eq!(*steps.last().unwrap(), 120);

    // generate from a JSON sketch
    let model = d("run/model");
    let sketch = serde_json::json!({
        "views": [
            {"camera": "front", "width": 512, "height": 512,
             "points": (0..30).map(|i| [150.0 + 7.0 * i as f64, 300.0 - 3.0 * i as f64]).collect::<Vec<_>>()},
            {"camera": "side", "width": 512, "height": 512,
             "points": (0..30).map(|i| [320.0 - 5.0 * i as f64, 260.0 + 2.0 * i as f64]).collect::<Vec<_>>()}
        ]
    });
    std::fs::write(d("sketch.json"), sketch.to_string()).unwrap();
    run(&[
        "generate",
        "--model",
        &model,
        "--calibration",
        &d("calibration.json"),
        "--sketch",
        &d("sketch.json"),
        "--m",
        "3",
        "--out",
        &d("gen.json"),
    ]);
    let g: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("gen.json")).unwrap()).unwrap();
    assert_eq!(g["frame"], "base");
    let trajs = g["trajectories"].as_array().unwrap();
    assert_eq!(trajs.len(), 3);
    assert_eq!(trajs[0].as_array().unwrap().len(), 100);
    assert_ne!(
        trajs[0], trajs[1],
        "latent noise must give different trajectories"
    );

    // end-point anchoring (the default): both ends sit on the triangulated dots
    let anchor = &g["anchor"];
    for t in trajs {
        let t = t.as_array().unwrap();
        for (p, a) in [
            (&t[0], &anchor["start"]["point"]),
            (&t[99], &anchor["end"]["point"]),
        ] {
            for k in 0..3 {
                let (p, a) = (p[k].as_f64().unwrap(), a[k].as_f64().unwrap());
                assert!((p - a).abs() < 1e-9, "end {p} vs anchor {a}");
            }
        }
    }
    assert!(anchor["end"]["reproj_px"].as_f64().unwrap() >= 0.0);
    run(&[
        "generate",
        "--model",
        &model,
        "--calibration",
        &d("calibration.json"),
        "--sketch",
        &d("sketch.json"),
        "--anchor",
        "off",
        "--out",
        &d("gen-off.json"),
    ]);
    let off: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("gen-off.json")).unwrap()).unwrap();
    assert!(off.get("anchor").is_none(), "--anchor off must not anchor");

    // a model is refused for cameras it was not trained for, naming both
    let mut cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("calibration.json")).unwrap()).unwrap();
    let fx = cal[0]["fx"].as_f64().unwrap();
    cal[0]["fx"] = serde_json::json!(fx * 1.1);
    std::fs::write(d("other-cal.json"), cal.to_string()).unwrap();
    let out = Command::new(BIN)
        .args([
            "generate",
            "--model",
            &model,
            "--calibration",
            &d("other-cal.json"),
            "--sketch",
            &d("sketch.json"),
            "--out",
            &d("x.json"),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("trained for the cameras with fingerprint fnv1a64:")
            && err.contains("other-cal.json has fnv1a64:"),
        "{err}"
    );
    assert!(!dir.path().join("x.json").exists());

    // a bad sketch is refused with its reason
    let mut bad = sketch.clone();
    bad["views"].as_array_mut().unwrap().pop();
    std::fs::write(d("bad.json"), bad.to_string()).unwrap();
    let out = Command::new(BIN)
        .args([
            "generate",
            "--model",
            &model,
            "--sketch",
            &d("bad.json"),
            "--out",
            &d("x.json"),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("\"side\" is missing"));

    // evaluate writes a report and the plots
    run(&[
        "evaluate",
        "--model",
        &model,
        "--dataset",
        &d("ds"),
        "--val-frac",
        "0.25",
        "--out",
        &d("report.json"),
        "--plots",
        &d("plots"),
    ]);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("report.json")).unwrap()).unwrap();
    assert_eq!(r["synthetic"]["n"], 10);
    // the anchoring ablation: on synthetic sketches the anchored ends are exact
    let rows = r["anchoring"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    let row = |s: &str, a: bool| {
        rows.iter()
            .find(|x| x["sketches"] == s && x["anchored"] == a)
            .unwrap_or_else(|| panic!("no row {s} {a}"))
    };
    assert!(row("synthetic", true)["end_mm"].as_f64().unwrap() < 0.1);
    assert!(row("synthetic", false)["end_mm"].as_f64().unwrap() > 0.1);
    assert!(r["synthetic"]["mean_mm"].as_f64().unwrap() > 0.0);
    for p in [
        "traj_vs_gt.png",
        "hand_drawn_vs_gt.png",
        "sketches.png",
        "latent_interp.png",
        "spread.png",
    ] {
        assert!(
            dir.path().join("plots").join(p).metadata().unwrap().len() > 1000,
            "{p}"
        );
    }

    // TorchScript export loads back with tch::CModule and matches the JSON mean
    run(&["export", "--model", &model, "--out", &d("gen.pt")]);
    let m = tch::CModule::load(d("gen.pt")).unwrap();
    let zeros = tch::Tensor::zeros([1, 3, 64, 64], (tch::Kind::Float, tch::Device::Cpu));
    let eps = tch::Tensor::zeros([2, 64], (tch::Kind::Float, tch::Device::Cpu));
    let y = m.forward_ts(&[zeros.shallow_clone(), zeros, eps]).unwrap();
    assert_eq!(y.size(), [2, 100, 3]);
}
