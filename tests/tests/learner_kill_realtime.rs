//! Kill the learner, and nothing is lost (issue 13): the real simulator in
//! real time (no lockstep), the real controller on its wall clock at
//! 7.5 Hz, and `s2s-learner rl run --pace realtime` killed with SIGKILL ten
//! times during an online IBRL run, restarted with `--resume` each time.
//! Asserted, from outside the learner:
//! - the controller kept ticking through every kill: its tick counter moved
//!   while no learner was alive, and its overrun counter (`missed_periods`)
//!   did not move over the whole run;
//! - every transition written before a kill is in the replay after the
//!   resume, byte for byte (a torn last record excepted);
//! - the arm made no jump on resume: while the learner was dead every tick
//!   was a hold and the TCP stayed within 2 mm of where it had stopped, and
//!   the first step the new learner had executed moved it no more than the
//!   step limit;
//! - training continued from the last checkpoint: the resumed run names the
//!   checkpoint `latest.json` pointed to at the kill, with its update count.
//!
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

use s2s_shm::{ControllerState, LimitFlags};
use s2s_tests::{ChildGuard, Sim, Watch, bin, test_dir, unique_namespace};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Replay file layout (learner/FORMATS.md): 16-byte header, fixed records.
const REPLAY_HEADER: usize = 16;
const REPLAY_RECORD: usize = 122;
/// Step limit of the config below (m).
const STEP_MAX_NORM: f64 = 0.015;
const KILLS: usize = 10;
/// How far a held arm may drift (m).
const HELD: f64 = 0.002;

fn learner(args: &[&str]) -> Command {
    let mut c = Command::new(bin("s2s-learner"));
    c.args(["--threads", "1"]).args(args);
    c
}

fn whole_records(bytes: &[u8]) -> usize {
    bytes.len().saturating_sub(REPLAY_HEADER) / REPLAY_RECORD
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The newest status and step record seen, kept across drains.
#[derive(Default)]
struct Seen {
    status: Option<s2s_shm::ControllerStatus>,
    step: Option<s2s_shm::StepRecord>,
}

/// Drains the status and step records: (the newest status seen, the step
/// records since the last call).
fn drain(
    w: &Watch,
    seen: &mut Seen,
) -> (Option<s2s_shm::ControllerStatus>, Vec<s2s_shm::StepRecord>) {
    while let Ok(Some(s)) = w.status.receive() {
        seen.status = Some(*s);
    }
    let mut steps = Vec::new();
    while let Ok(Some(s)) = w.steps.receive() {
        steps.push(*s);
    }
    if let Some(s) = steps.last() {
        seen.step = Some(*s);
    }
    (seen.status, steps)
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn learner_killed_ten_times_in_real_time_loses_nothing_and_the_arm_holds() {
    let ns = unique_namespace("kill-rt");
    let dir: PathBuf = test_dir("kill-rt");
    // The simulator in real time: no --lockstep.
    let sim = Sim::spawn(&dir, &["--task", "button-press", "--seed", "3"]);
    let config = s2s_tests::lockstep_config(
        true,
        2.0,
        "max_steps = 40\nscene_reset = \"dashboard\"\nscene_reset_command = \"sim reset 3\"",
    )
    .replace("clock = \"lockstep\"", "clock = \"wall\"");
    let mut controller = sim.spawn_controller(&dir, &config, &ns);
    let log = || std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();
    let watch = Watch::open(&ns);

    // Two short demos and a BC policy, as the demo pipeline makes them.
    let (demos, ok, so, se) = s2s_tests::collect_line_demos(
        &dir,
        &ns,
        [-0.30, -0.13, 0.153],
        &[[0.03, -0.02, -0.04], [0.04, -0.01, -0.04]],
        15,
    );
    assert!(ok, "collect failed:\n{so}\n{se}\n{}", log());
    let bc = dir.join("bc");
    let mut c = learner(&["bc", "train", "--steps", "100", "--batch", "64"]);
    c.arg("--demos").arg(&demos).arg("--out").arg(&bc);
    let (ok, so, se) = s2s_tests::run_to_end(c, "bc train", Duration::from_secs(300));
    assert!(ok, "bc train failed:\n{so}\n{se}");

    let rl = dir.join("rl");
    let replay = rl.join("replay.bin");
    let spawn = |i: usize| -> ChildGuard {
        let mut c = learner(&[
            "rl",
            "run",
            "--namespace",
            &ns,
            "--pace",
            "realtime",
            "--max-steps",
            "40",
            "--warmup-episodes",
            "1",
            "--batch",
            "32",
            "--ckpt-every",
            "8",
            "--env-steps",
            "100000",
            "--bc-eval-episodes",
            "0",
            "--eval-episodes",
            "0",
            "--timeout",
            "30",
        ]);
        c.arg("--out").arg(&rl);
        if i == 0 {
            c.arg("--demos").arg(&demos).arg("--bc").arg(&bc);
        } else {
            c.arg("--resume");
        }
        let out = std::fs::File::create(dir.join(format!("rl-{i}.stdout"))).unwrap();
        let err = std::fs::File::create(dir.join(format!("rl-{i}.stderr"))).unwrap();
        c.stdout(Stdio::from(out)).stderr(Stdio::from(err));
        ChildGuard::spawn("rl run", &mut c).expect("spawn rl run")
    };
    let run_out = |i: usize| {
        format!(
            "{}\n{}",
            std::fs::read_to_string(dir.join(format!("rl-{i}.stdout"))).unwrap_or_default(),
            std::fs::read_to_string(dir.join(format!("rl-{i}.stderr"))).unwrap_or_default()
        )
    };

    let mut seen = Seen::default();
    let (st0, _) = drain(&watch, &mut seen);
    let missed0 = st0.expect("controller status").missed_periods;
    let mut kept: Vec<u8> = Vec::new(); // the replay as it was after the last kill
    let mut ckpt_at_kill: Option<(String, u64)> = None;
    let mut stopped_at: Option<[f64; 3]> = None;
    let mut ticks_at_kill = 0u64;
    for i in 0..=KILLS {
        let mut g = spawn(i);
        // Resumed: it names the checkpoint latest.json pointed to, and the
        // controller ticked while no learner was alive.
        // Step records since the kill, until the new learner's first action.
        let mut since_kill: Vec<s2s_shm::StepRecord> = Vec::new();
        if let Some((d, updates)) = &ckpt_at_kill {
            let (_, steps) = drain(&watch, &mut seen);
            since_kill.extend(steps);
            let until = Instant::now() + Duration::from_secs(120);
            while !run_out(i).contains("resumed from") {
                assert!(g.is_running(), "resume {i} exited:\n{}", run_out(i));
                assert!(
                    Instant::now() < until,
                    "resume {i} says nothing:\n{}",
                    run_out(i)
                );
                std::thread::sleep(Duration::from_millis(20));
            }
            let out = run_out(i);
            assert!(
                out.contains(&format!("resumed from {d} ("))
                    && out.contains(&format!("{updates} updates")),
                "resume {i} did not continue from {d} ({updates} updates):\n{out}"
            );
        }
        // Wait for new transitions, and, after a resume, for the first
        // action of the new learner the controller executed.
        let have = whole_records(&kept);
        let until = Instant::now() + Duration::from_secs(180);
        loop {
            assert!(
                g.is_running(),
                "rl run {i} exited early:\n{}\n{}",
                run_out(i),
                log()
            );
            assert!(
                Instant::now() < until,
                "rl run {i} records nothing new:\n{}",
                run_out(i)
            );
            let (_, steps) = drain(&watch, &mut seen);
            if i > 0 && !since_kill.iter().any(|s| s.action_obs_seq != 0) {
                since_kill.extend(steps);
            }
            let first_new = since_kill.iter().any(|s| s.action_obs_seq != 0);
            let n = std::fs::read(&replay)
                .map(|b| whole_records(&b))
                .unwrap_or(0);
            let ckpt = std::fs::read_to_string(rl.join("latest.json")).is_ok();
            if n >= have + 4 && ckpt && (i == 0 || first_new) {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        // No jump: the arm held while the learner was dead (until the new
        // learner's episode reset took it home), and the new learner's first
        // executed step is within the step limit.
        if let Some(at) = stopped_at {
            let hold = ControllerState::Hold as u8;
            for s in since_kill
                .iter()
                .take_while(|s| s.state == hold && s.action_obs_seq == 0)
            {
                assert!(
                    s.limits().contains(LimitFlags::HOLD),
                    "kill {i}: tick {} not a hold",
                    s.tick
                );
                let d = dist(s.measured_xyz, at);
                assert!(
                    d < HELD,
                    "kill {i}: the arm moved {:.1} mm from where it stopped while the learner was dead",
                    d * 1e3
                );
            }
            let s = since_kill
                .iter()
                .find(|s| s.action_obs_seq != 0)
                .expect("the new learner's first action");
            let e = s.executed;
            let n = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            assert!(
                n <= STEP_MAX_NORM + 1e-9,
                "kill {i}: first resumed step {n} m > {STEP_MAX_NORM}"
            );
            let held = since_kill
                .iter()
                .take_while(|s| s.action_obs_seq == 0)
                .count();
            // The controller kept ticking: one record a tick, no gap, from
            // the kill until the new learner's first action.
            assert!(
                since_kill
                    .first()
                    .is_some_and(|s| s.tick == ticks_at_kill + 1),
                "kill {i}: the step records after the kill do not start at tick {}",
                ticks_at_kill + 1
            );
            for w in since_kill.windows(2) {
                assert_eq!(
                    w[1].tick,
                    w[0].tick + 1,
                    "kill {i}: the controller skipped ticks while the learner was dead"
                );
            }
            eprintln!(
                "kill {i}: {} records kept, resumed from {:?}, {held} ticks without a learner, first step {:.1} mm (policy version {})",
                whole_records(&kept),
                ckpt_at_kill,
                n * 1e3,
                s.policy_version
            );
        }
        // Nothing written before the last kill was lost.
        let now = std::fs::read(&replay).unwrap();
        let k = whole_records(&kept);
        let upto = REPLAY_HEADER + k * REPLAY_RECORD;
        if k > 0 {
            assert_eq!(
                &now[..upto],
                &kept[..upto],
                "replay records before kill {i} changed or vanished"
            );
        }
        if i == KILLS {
            g.child.kill().ok();
            g.child.wait().ok();
            break;
        }
        // SIGKILL, mid-run.
        g.child.kill().unwrap();
        g.child.wait().unwrap();
        drop(g);
        kept = std::fs::read(&replay).unwrap();
        let l = json(&rl.join("latest.json"));
        let d = l["dir"].as_str().unwrap().to_string();
        let updates = json(&rl.join(&d).join("state.json"))["updates"]
            .as_u64()
            .unwrap();
        ckpt_at_kill = Some((d, updates));
        // An action the learner sent just before it died may still be
        // applied on the next tick; three ticks later the target is held.
        std::thread::sleep(Duration::from_millis(400));
        let (st, _) = drain(&watch, &mut seen);
        let _ = st;
        let last = seen.step.expect("step records from the controller");
        assert_eq!(
            last.action_obs_seq, 0,
            "kill {i}: still actions 3 ticks after the kill"
        );
        stopped_at = Some(last.measured_xyz);
        ticks_at_kill = last.tick;
    }
    let (st, _) = drain(&watch, &mut seen);
    let st = st.expect("controller status");
    assert_eq!(
        st.missed_periods,
        missed0,
        "the controller overran periods during the kills\n{}",
        log()
    );
    assert!(controller.is_running(), "{}", log());
    drop(controller);
    drop(sim);
    let _ = std::fs::remove_dir_all(&dir);
}
