//! The unit files in `systemd/` pass `systemd-analyze verify` (the
//! binaries they start pointed at this build's), and the learner's unit
//! says what the robot PC relies on: restarted on failure, resuming its
//! run, ordered after the controller, as the controller's user and group.
//!
//! Needs `systemd-analyze` (Debian package `systemd`, which `./dev setup`
//! installs); where it is missing the test prints why and passes.

use std::path::{Path, PathBuf};
use std::process::Command;

fn units() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../systemd")
}

fn read(name: &str) -> String {
    let p = units().join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The value of `key=` in a unit (the first one).
fn value<'a>(unit: &'a str, key: &str) -> Option<&'a str> {
    unit.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix('='))
        .map(str::trim)
}

/// Copies the units into `dir` with `/usr/local/bin/<binary>` replaced by
/// this build's binary (verify checks that every command is executable).
fn stage(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for name in [
        "s2s-controller.service",
        "s2s-learner.service",
        "s2s-hil-sim.service",
        "s2s-camera@.service",
    ] {
        let mut text = read(name);
        for b in ["s2s-controller", "s2s-hil-sim", "s2s-learner", "s2s-camera"] {
            let built = s2s_tests::bin(b);
            text = text.replace(&format!("/usr/local/bin/{b}"), &built.display().to_string());
        }
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        out.push(p);
    }
    out
}

fn verify(files: &[PathBuf]) -> std::io::Result<std::process::Output> {
    Command::new("systemd-analyze")
        .arg("verify")
        .args(files)
        .output()
}

#[test]
fn systemd_units_verify_and_the_learner_resumes_after_the_controller() {
    let learner = read("s2s-learner.service");
    let controller = read("s2s-controller.service");
    assert_eq!(value(&learner, "Restart"), Some("on-failure"));
    assert!(
        value(&learner, "After").is_some_and(|v| v.contains("s2s-controller.service")),
        "{learner}"
    );
    let exec = value(&learner, "ExecStart").expect("ExecStart");
    assert!(
        exec.contains("--resume") && exec.contains("latest.json"),
        "{exec}"
    );
    assert!(exec.contains("--pace realtime"), "{exec}");
    for k in ["User", "Group"] {
        assert_eq!(value(&learner, k), value(&controller, k), "{k}");
    }
    assert_eq!(value(&learner, "PrivateTmp"), Some("no"));
    let sim = read("s2s-hil-sim.service");
    assert!(
        value(&sim, "Before").is_some_and(|v| v.contains("s2s-controller.service")),
        "{sim}"
    );

    // A camera never holds the arm up: nothing orders the controller after it.
    let camera = read("s2s-camera@.service");
    assert_eq!(value(&camera, "Restart"), Some("always"));
    assert!(
        value(&camera, "ExecStart").is_some_and(|v| v.contains("--name %i")),
        "{camera}"
    );
    assert!(
        !controller.contains("s2s-camera"),
        "the controller must not depend on a camera"
    );

    let dir = std::env::temp_dir().join(format!("s2s-units-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let files = stage(&dir);
    let out = match verify(&files) {
        Ok(o) => o,
        Err(e) => {
            println!(
                "SKIPPED the systemd-analyze check: cannot run systemd-analyze ({e}); \
                 `./dev setup` installs the Debian package systemd"
            );
            return;
        }
    };
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "systemd-analyze verify failed:\n{err}"
    );
    assert!(
        !err.contains("s2s-"),
        "systemd-analyze verify complains about our units:\n{err}"
    );
    // The check can fail: a unit whose command does not exist is refused.
    let bad = dir.join("s2s-broken.service");
    std::fs::write(
        &bad,
        read("s2s-hil-sim.service")
            .replace("/usr/local/bin/s2s-hil-sim", "/nonexistent/s2s-hil-sim"),
    )
    .unwrap();
    let out = verify(&[bad]).unwrap();
    assert!(
        !out.status.success(),
        "verify accepted a unit with a missing binary"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
