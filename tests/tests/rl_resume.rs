//! Cross-process test of behaviour cloning and IBRL: the real simulator
//! (`s2s-hil-sim --lockstep`), the real controller and `s2s-learner` over
//! iceoryx2. Two demos are recorded with `collect run`, `bc train` clones
//! them, `rl run` learns online until it has written a checkpoint and more
//! transitions after it, is killed with SIGKILL, its replay file gets a
//! torn half record appended (as a crash mid-write leaves it), and
//! `rl run --resume` continues: the step counter goes on from the replay,
//! nothing recorded before the kill is lost, the torn record is reported.
//!
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

use s2s_tests::{ChildGuard, Sim, bin, free_port, unique_namespace};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Replay file layout (learner/FORMATS.md): 16-byte header, fixed records.
const REPLAY_HEADER: u64 = 16;
const REPLAY_RECORD: u64 = 122;

fn learner(args: &[&str]) -> Command {
    let mut c = Command::new(bin("s2s-learner"));
    c.args(["--threads", "1"]).args(args);
    c
}

/// Runs to completion under a hang watchdog; (ok, stdout, stderr).
fn run(c: Command, what: &str) -> (bool, String, String) {
    s2s_tests::run_to_end(c, what, Duration::from_secs(300))
}

fn replay_records(p: &Path) -> u64 {
    let len = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    len.saturating_sub(REPLAY_HEADER) / REPLAY_RECORD
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

fn episodes(p: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[test]
fn rl_run_killed_with_sigkill_resumes_from_checkpoint_and_replay() {
    let ns = unique_namespace("rl");
    let dir: PathBuf = std::env::temp_dir().join(format!(
        "s2s-rl-test-{}-{}",
        std::process::id(),
        free_port()
    ));
    std::fs::create_dir_all(&dir).unwrap();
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
    let config = s2s_tests::lockstep_config(
        true,
        2.0,
        "max_steps = 200\nscene_reset = \"dashboard\"\nscene_reset_command = \"sim reset 3\"",
    );
    let mut controller = sim.spawn_controller(&dir, &config, &ns);
    let controller_log = || std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();

    // Two demos: straight lines from (near) home down and sideways; collect
    // plans from the measured start TCP, so the guess need not be exact.
    let (demos, ok, so, se) = s2s_tests::collect_line_demos(
        &dir,
        &ns,
        [-0.30, -0.13, 0.153],
        &[[0.03, -0.02, -0.05], [0.04, -0.01, -0.05]],
        20,
    );
    assert!(ok, "collect failed:\n{so}\n{se}\n{}", controller_log());
    assert!(so.contains("collected 2 demos"), "{so}");

    // BC on them.
    let bc = dir.join("bc");
    let mut c = learner(&["bc", "train", "--steps", "200", "--batch", "64"]);
    c.arg("--demos").arg(&demos).arg("--out").arg(&bc);
    let (ok, so, se) = run(c, "bc train");
    assert!(ok, "bc train failed:\n{so}\n{se}");
    let rep = json(&bc.join("bc.json"));
    assert!(
        rep["train_loss"].as_f64().unwrap() < rep["train_loss_start"].as_f64().unwrap(),
        "{rep}"
    );
    assert!(bc.join("policy.safetensors").is_file());

    // IBRL, killed with SIGKILL once a checkpoint exists and transitions
    // after it are on disk.
    // `rl run` into `out`; a new run (no `--resume` in `extra`) gets the
    // demos and the BC policy, and its output is not captured.
    let rl_run = |out: &Path, extra: &[&str]| {
        let mut c = learner(&[
            "rl",
            "run",
            "--namespace",
            &ns,
            "--max-steps",
            "15",
            "--warmup-episodes",
            "1",
            "--batch",
            "32",
            "--timeout",
            "30",
        ]);
        c.arg("--out").arg(out).args(extra);
        if !extra.contains(&"--resume") {
            c.arg("--demos").arg(&demos).arg("--bc").arg(&bc);
            c.stdout(Stdio::null()).stderr(Stdio::null());
        }
        c
    };
    let rl = dir.join("rl");
    let rl_args = |extra: &[&str]| {
        let mut e = vec!["--ckpt-every", "20"];
        e.extend_from_slice(extra);
        rl_run(&rl, &e)
    };
    let mut c = rl_args(&["--env-steps", "1000"]);
    let mut g = ChildGuard::spawn("rl run", &mut c).expect("spawn rl run");
    let replay = rl.join("replay.bin");
    let until = Instant::now() + Duration::from_secs(240);
    let ckpt_steps = loop {
        assert!(g.is_running(), "rl run exited early:\n{}", controller_log());
        assert!(
            Instant::now() < until,
            "no checkpoint + later data from rl run"
        );
        if let Ok(t) = std::fs::read_to_string(rl.join("latest.json"))
            && let Ok(l) = serde_json::from_str::<serde_json::Value>(&t)
        {
            let at = l["env_steps"].as_u64().unwrap();
            if at >= 20 && replay_records(&replay) >= at + 3 {
                break at;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    g.child.kill().unwrap(); // SIGKILL
    g.child.wait().unwrap();
    drop(g);
    let before = replay_records(&replay);
    let len_before = std::fs::metadata(&replay).unwrap().len();
    assert!(before > ckpt_steps, "{before} vs checkpoint {ckpt_steps}");
    let eps_before = episodes(&rl.join("episodes.jsonl"));
    // A record torn by the crash: half of one, garbage; and a torn line at
    // the end of the episode log.
    {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(rl.join("episodes.jsonl"))
            .unwrap();
        f.write_all(b"{\"episode\":99,\"env_st").unwrap();
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&replay)
            .unwrap();
        f.write_all(&[0xAB; (REPLAY_RECORD / 2) as usize]).unwrap();
    }

    // Resume: 30 more env steps than were on disk.
    let target = before + 30;
    let (ok, so, se) = run(
        rl_args(&["--resume", "--env-steps", &target.to_string()]),
        "rl run --resume",
    );
    assert!(ok, "resume failed:\n{so}\n{se}\n{}", controller_log());
    assert!(
        so.contains(&format!("dropped a torn tail at byte offset {len_before}")),
        "{so}"
    );
    assert!(
        so.contains(&format!("{ckpt_steps} env steps")) && so.contains("resumed from ckpt-"),
        "{so}"
    );
    let sum = json(&rl.join("summary.json"));
    assert_eq!(sum["resumed_from"].as_u64(), Some(ckpt_steps), "{sum}");
    let steps = sum["env_steps"].as_u64().unwrap();
    assert!(steps >= target, "{steps} < {target}");
    // Nothing before the kill was lost; the torn bytes are gone.
    assert_eq!(replay_records(&replay), steps);
    assert_eq!(
        (std::fs::metadata(&replay).unwrap().len() - REPLAY_HEADER) % REPLAY_RECORD,
        0
    );
    // The episode log continues: the torn line cut, old lines kept, every
    // line whole, indices and step counts increase.
    let log = std::fs::read_to_string(rl.join("episodes.jsonl")).unwrap();
    for l in log.lines() {
        assert!(
            serde_json::from_str::<serde_json::Value>(l).is_ok(),
            "bad line in episodes.jsonl: {l}"
        );
    }
    let eps = episodes(&rl.join("episodes.jsonl"));
    assert!(
        eps.len() > eps_before.len(),
        "{} vs {}",
        eps.len(),
        eps_before.len()
    );
    assert_eq!(&eps[..eps_before.len()], &eps_before[..]);
    for w in eps.windows(2) {
        assert!(w[1]["episode"].as_u64() > w[0]["episode"].as_u64(), "{w:?}");
        assert!(
            w[1]["env_steps"].as_u64() > w[0]["env_steps"].as_u64(),
            "{w:?}"
        );
    }
    assert!(sum["updates"].as_u64().unwrap() > 0, "{sum}");
    for f in [
        "curve.csv",
        "curve.json",
        "curve.svg",
        "actor/policy.safetensors",
    ] {
        assert!(rl.join(f).is_file(), "{f}");
    }
    assert!(controller.is_running(), "{}", controller_log());

    // Killed before its first periodic checkpoint: the run still resumes
    // (checkpoint 0 is written at the start) and keeps what it recorded.
    let rl0 = dir.join("rl0");
    // Checkpoints only at the start and the end; no evaluation episodes.
    const QUIET: [&str; 6] = [
        "--ckpt-every",
        "500",
        "--bc-eval-episodes",
        "0",
        "--eval-episodes",
        "0",
    ];
    let rl0_args = |extra: &[&str]| {
        let mut e = QUIET.to_vec();
        e.extend_from_slice(extra);
        rl_run(&rl0, &e)
    };
    let mut c = rl0_args(&["--env-steps", "1000"]);
    let mut g = ChildGuard::spawn("rl run (rl0)", &mut c).expect("spawn rl run");
    let replay0 = rl0.join("replay.bin");
    let until = Instant::now() + Duration::from_secs(120);
    while replay_records(&replay0) < 5 {
        assert!(
            g.is_running(),
            "rl run (rl0) exited early:\n{}",
            controller_log()
        );
        assert!(Instant::now() < until, "rl run (rl0) records nothing");
        std::thread::sleep(Duration::from_millis(20));
    }
    g.child.kill().unwrap();
    g.child.wait().unwrap();
    drop(g);
    let before0 = replay_records(&replay0);
    assert!(before0 < 500, "{before0}");
    let target0 = before0 + 10;
    let (ok, so, se) = run(
        rl0_args(&["--resume", "--env-steps", &target0.to_string()]),
        "rl run --resume (rl0)",
    );
    assert!(
        ok,
        "resume before the first periodic checkpoint failed:\n{so}\n{se}"
    );
    let sum0 = json(&rl0.join("summary.json"));
    assert_eq!(sum0["resumed_from"].as_u64(), Some(0), "{sum0}");
    assert!(sum0["env_steps"].as_u64().unwrap() >= target0, "{sum0}");
    assert!(replay_records(&replay0) >= target0);

    // The other agents of the same loop: TD3 alone never takes π_IL's
    // action after the warm-up; BC alone never updates and always acts with
    // π_IL. (That lockstep is reproducible is a unit test of the session,
    // `lockstep_sessions_are_reproducible_whatever_the_thread_timing`: here
    // each run starts from wherever the last one left the arm.)
    let fresh = |name: &str, extra: &[&str]| -> PathBuf {
        let out = dir.join(name);
        let mut e = vec!["--env-steps", "40"];
        e.extend_from_slice(&QUIET);
        e.extend_from_slice(extra);
        let (ok, so, se) = run(rl_run(&out, &e), name);
        assert!(ok, "{name} failed:\n{so}\n{se}\n{}", controller_log());
        out
    };
    let td3 = fresh("td3", &["--agent", "td3"]);
    let eps = episodes(&td3.join("episodes.jsonl"));
    assert!(eps.iter().any(|e| e["warmup"] == false), "{eps:?}");
    for e in &eps {
        let il = e["il_frac"].as_f64().unwrap();
        if e["warmup"] == true {
            assert_eq!(il, 1.0, "{e}");
        } else {
            assert_eq!(il, 0.0, "TD3 took π_IL's action: {e}");
        }
    }
    assert!(json(&td3.join("summary.json"))["updates"].as_u64().unwrap() > 0);

    let bc_only = fresh("bc-only", &["--agent", "bc"]);
    let sum_bc = json(&bc_only.join("summary.json"));
    assert_eq!(sum_bc["updates"].as_u64(), Some(0), "{sum_bc}");
    assert!(sum_bc["env_steps"].as_u64().unwrap() >= 40, "{sum_bc}");
    for e in episodes(&bc_only.join("episodes.jsonl")) {
        assert_eq!(e["il_frac"].as_f64(), Some(1.0), "{e}");
    }

    // Bad input: resuming a folder without a run names the missing file.
    let (ok, _, se) = run(
        {
            let mut c = learner(&["rl", "run", "--namespace", &ns, "--resume"]);
            c.arg("--out").arg(dir.join("empty"));
            c
        },
        "rl run --resume (empty)",
    );
    assert!(!ok);
    assert!(
        se.contains("latest.json") && se.contains("nothing to resume"),
        "{se}"
    );

    // A dead controller: bc eval fails with a clear error, it does not hang.
    drop(controller);
    let mut c = learner(&[
        "bc",
        "eval",
        "--namespace",
        &ns,
        "--timeout",
        "2",
        "--episodes",
        "1",
    ]);
    c.arg("--policy").arg(&bc);
    let (ok, _, se) = run(c, "bc eval (dead controller)");
    assert!(!ok);
    assert!(
        se.contains("no controller status") || se.contains("timed out"),
        "{se}"
    );
    drop(sim);
    let _ = std::fs::remove_dir_all(&dir);
}
