//! The shipped generator (`learner/models/sim-reach-v1`) against the
//! calibration the real simulator writes: it is accepted (the fingerprint in
//! its model.json matches), it turns a scripted button sketch into paths that
//! end on the button, and a calibration of other cameras is refused. Fails
//! when someone moves the simulator's cameras without retraining the model.
use s2s_tests::{Sim, bin};
use std::process::Command;

fn model_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../learner/models/sim-reach-v1")
}

fn learner(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(bin("s2s-learner"))
        .args(args)
        .output()
        .expect("spawn s2s-learner")
}

fn read_json(p: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn the_shipped_generator_matches_the_simulators_cameras() {
    let dir = tempfile_dir();
    let _sim = Sim::spawn(
        &dir,
        &["--task", "button-press", "--seed", "7", "--lockstep"],
    );
    let cal = dir.join("calibration.json");
    assert!(cal.is_file(), "the simulator wrote no calibration.json");
    // the demo's scripted sketch: home TCP down onto a button at table height
    let (start, end) = ("-0.30,-0.10,0.25", "-0.25,-0.15,0.03");
    let o = |s: &str| std::ffi::OsString::from(s);
    let sketch = dir.join("sketch.json");
    let path = dir.join("path.json");
    let out = learner(&[
        &o("collect"),
        &o("sketch"),
        &o("--calibration"),
        cal.as_os_str(),
        &o(&format!("--start={start}")),
        &o(&format!("--end={end}")),
        &o("--out"),
        sketch.as_os_str(),
        &o("--path-out"),
        path.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want: Vec<f64> = end.split(',').map(|v| v.parse().unwrap()).collect();
    let end_err = |anchor: &str| -> f64 {
        let g = dir.join(format!("gen-{anchor}.json"));
        let out = learner(&[
            &o("generate"),
            &o("--model"),
            model_dir().as_os_str(),
            &o("--calibration"),
            cal.as_os_str(),
            &o("--sketch"),
            sketch.as_os_str(),
            &o("--m"),
            &o("3"),
            &o("--include-mean"),
            &o("--anchor"),
            &o(anchor),
            &o("--out"),
            g.as_os_str(),
        ]);
        assert!(
            out.status.success(),
            "the shipped model refused the simulator's calibration: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let t = &read_json(&g)["trajectories"][0];
        let last = t.as_array().unwrap().last().unwrap();
        (0..3)
            .map(|k| (last[k].as_f64().unwrap() - want[k]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    // the generator alone ends near the button (the model's own accuracy)...
    let off = end_err("off");
    assert!(
        off < 0.025,
        "unanchored end {:.1} mm from the button",
        off * 1e3
    );
    // ...and anchored on the sketch's dots (an exact projection) on it
    let on = end_err("ends");
    assert!(
        on < 0.002,
        "anchored end {:.1} mm from the button",
        on * 1e3
    );

    // other cameras: refused, naming both fingerprints
    let mut c = read_json(&cal);
    c[0]["fx"] = serde_json::json!(c[0]["fx"].as_f64().unwrap() * 0.9);
    let other = dir.join("other.json");
    std::fs::write(&other, c.to_string()).unwrap();
    let out = learner(&[
        &o("generate"),
        &o("--model"),
        model_dir().as_os_str(),
        &o("--calibration"),
        other.as_os_str(),
        &o("--sketch"),
        sketch.as_os_str(),
        &o("--out"),
        dir.join("x.json").as_os_str(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("fingerprint fnv1a64:"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!(
        "s2s-shipped-model-{}-{}",
        std::process::id(),
        s2s_tests::free_port()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}
