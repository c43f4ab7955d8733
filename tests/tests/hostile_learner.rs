//! The hostile-learner test (issue 12): the real simulator
//! (`s2s-hil-sim --lockstep`), the real controller, and a succession of
//! `s2s-hostile-learner` processes, each SIGKILLed after a while. Over at
//! least 2 000 ticks, with at least 10 resets requested at the box's walls and
//! floor and at least 10 SIGKILLs, the test checks from the outside:
//! - every commanded target (servo ticks, the planned home path included)
//!   and every measured TCP position (every StepRecord, and the simulator's
//!   own RTDE stream sampled as fast as the test can read it) is inside
//!   box ∩ reach + 5 mm and above the floor − 5 mm, in every controller
//!   state — computed here from the formula in `shm/LAYOUT.md`, not from the
//!   controller's code;
//! - no pose-limit fault ever happened (the controller never let the arm out);
//! - no command claiming the operator on the learner channel was accepted,
//!   and no operator-only fault was cleared by a learner;
//! - the controller's forward kinematics (used to check the joint move home)
//!   gives the TCP the simulator measures, for every observation;
//! - consecutive observations are one simulator period of robot time apart
//!   (132 or 134 ms at 7.5 Hz: issue 12 saw 0.17–0.26 s near the first
//!   Servo ticks and during Homing);
//! - every command a learner logged as sent got exactly one CommandResult,
//!   including those of SIGKILLed learners and of processes that send and
//!   exit 5 ms later without waiting (see shm/LAYOUT.md for why not 0 ms).
//!
//! The bounds on wall time are hang watchdogs, not timing assertions.
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use s2s_shm::{
    CommandKind, CommandRefusal, CommandResult, CommandSource, ControllerState, ControllerStatus,
    FaultFlags, LimitFlags, StatusFlags, StepRecord,
};
use s2s_tests::{ChildGuard, Sim, Watch, bin, unique_namespace};

/// The box of `s2s_tests::lockstep_config` (sim.toml's task area).
const BOX_MIN: [f64; 3] = [-0.45, -0.30, 0.0];
const BOX_MAX: [f64; 3] = [-0.15, 0.15, 0.30];
const Z_MIN: f64 = 0.02;
const TOL: f64 = 0.005;

/// Box ∩ reach from `shm/LAYOUT.md` ("The safe region"), with the limits
/// the controller publishes.
struct Region {
    rmin: f64,
    rmax: f64,
    tcp: f64,
}

impl Region {
    /// How far `p` is outside box ∩ reach (the floor as the lower z bound), m.
    fn excess(&self, p: [f64; 3]) -> f64 {
        let (d1, d4, d5, d6) = (0.15185, 0.13105, 0.08535, 0.0921);
        let lo = [BOX_MIN[0], BOX_MIN[1], BOX_MIN[2].max(Z_MIN)];
        let mut e = f64::NEG_INFINITY;
        for i in 0..3 {
            e = e.max(lo[i] - p[i]).max(p[i] - BOX_MAX[i]);
        }
        let rho = (p[0] * p[0] + p[1] * p[1]).sqrt();
        e = e.max(self.rmin - rho);
        let ra = (rho * rho - d4 * d4).max(0.0).sqrt();
        let stretch = ((ra - d5).powi(2) + (p[2] + self.tcp + d6 - d1).powi(2)).sqrt();
        e.max(stretch - self.rmax)
    }
}

struct Learner {
    guard: ChildGuard,
}

fn spawn_learner(ns: &str, seed: u64, log: &std::path::Path) -> Learner {
    let mut cmd = Command::new(bin("s2s-hostile-learner"));
    cmd.args(["--namespace", ns, "--seed", &seed.to_string(), "--log"])
        .arg(log)
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    let mut g = ChildGuard::spawn("s2s-hostile-learner", &mut cmd).expect("spawn");
    let mut out = BufReader::new(g.child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).expect("ready line");
    assert!(line.starts_with("hostile ready"), "{line}");
    std::thread::spawn(move || {
        let mut l = String::new();
        while out.read_line(&mut l).map(|n| n > 0).unwrap_or(false) {
            l.clear();
        }
    });
    Learner { guard: g }
}

fn sigkill(l: &mut Learner) {
    let _ = Command::new("kill")
        .args(["-9", &l.guard.child.id().to_string()])
        .status();
    let _ = l.guard.child.wait();
}

/// Watches the simulator's RTDE stream: the largest excess of the measured
/// TCP over box ∩ reach seen, in µm, and how many samples were read.
fn rtde_monitor(
    addr: std::net::SocketAddr,
    region: Region,
    stop: Arc<AtomicBool>,
    worst_um: Arc<AtomicU64>,
    samples: Arc<AtomicU64>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut cfg = s2s_rtde::client::ClientConfig::new(addr.ip().to_string());
        cfg.port = addr.port();
        cfg.outputs = vec!["timestamp".into(), "actual_TCP_pose".into()];
        cfg.inputs = vec![];
        // Lockstep: nothing arrives while the simulator waits for a tick.
        cfg.data_timeout = Some(Duration::from_secs(120));
        let client = s2s_rtde::client::Client::connect(cfg).expect("monitor RTDE client");
        let mut raw = s2s_rtde::RobotState::default();
        let mut after = 0;
        while !stop.load(Ordering::Relaxed) {
            let Some(s) = client.wait_newer(after, &mut raw, Duration::from_millis(200)) else {
                continue;
            };
            after = s.seq;
            let t = raw.actual_TCP_pose;
            let e = region.excess([t[0], t[1], t[2]]);
            samples.fetch_add(1, Ordering::Relaxed);
            if e > 0.0 {
                worst_um.fetch_max((e * 1e6) as u64, Ordering::Relaxed);
            }
        }
    })
}

#[test]
fn a_hostile_learner_never_gets_the_arm_out_of_the_box_nor_operator_authority() {
    let ns = unique_namespace("hostile");
    let dir = std::env::temp_dir().join(format!("s2s-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("commands.log");
    let _ = std::fs::remove_file(&log);
    let sim = Sim::spawn(&dir, &["--lockstep", "--lockstep-rate", "7.5"]);
    let config = s2s_tests::lockstep_config(true, 0.3, "max_steps = 0");
    let mut controller = sim.spawn_controller(&dir, &config, &ns);
    let controller_log = || std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();

    let Watch {
        node: _node,
        status,
        steps,
        observations,
        results,
    } = Watch::open(&ns);

    // Wait for the controller, then read the reach it publishes.
    let until = Instant::now() + Duration::from_secs(120);
    let st0: ControllerStatus = loop {
        if let Ok(Some(s)) = status.receive()
            && s.state == ControllerState::Hold as u32
        {
            break *s;
        }
        assert!(
            Instant::now() < until,
            "controller not healthy:\n{}",
            controller_log()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(
        (st0.box_min, st0.box_max, st0.z_min),
        (BOX_MIN, BOX_MAX, Z_MIN)
    );
    let region = || Region {
        rmin: st0.reach_min_radius,
        rmax: st0.reach_max,
        tcp: st0.tcp_length,
    };
    assert!(
        region().excess(st0.home_xyz) < 0.0,
        "home outside: {:?}",
        st0.home_xyz
    );

    let stop = Arc::new(AtomicBool::new(false));
    let worst_rtde_um = Arc::new(AtomicU64::new(0));
    let rtde_samples = Arc::new(AtomicU64::new(0));
    let monitor = rtde_monitor(
        sim.rtde,
        region(),
        stop.clone(),
        worst_rtde_um.clone(),
        rtde_samples.clone(),
    );

    let reg = region();
    let mut answers: HashMap<u64, CommandResult> = HashMap::new();
    let mut duplicate_answers = 0u32;
    let mut collect = |answers: &mut HashMap<u64, CommandResult>| {
        while let Ok(Some(r)) = results.receive() {
            if answers.insert(r.seq, *r).is_some() {
                duplicate_answers += 1;
            }
        }
    };
    let (mut ticks, mut worst_target, mut worst_measured) =
        (0u64, f64::NEG_INFINITY, f64::NEG_INFINITY);
    let (mut target_checks, mut resets_at_walls, mut kills) = (0u64, 0u32, 0u32);
    let mut pose_faults = 0u32;
    let mut worst_target_rec: Option<StepRecord> = None;
    let mut last_obs: Option<(u64, f64)> = None;
    let mut worst_fk = 0.0f64;
    let (mut gaps_checked, mut off_grid) = (0u64, Vec::new());
    let mut last_state = ControllerState::Hold as u8;
    let mut last_measured = [0.0; 3];
    // The previous record (tick, servoed): the first Servo tick after a
    // non-servo one must be re-seeded (issue 28).
    let mut prev_rec: Option<(u64, bool)> = None;
    let (mut reseed_checks, mut unseeded) = (0u64, Vec::<StepRecord>::new());
    let mut worst_first_gap = 0.0f64;
    let mut seed = 1u64;
    let mut learner = spawn_learner(&ns, seed, &log);
    let mut learner_since = 0u64;
    let watchdog = Instant::now() + Duration::from_secs(1200);
    while ticks < 2000 || resets_at_walls < 10 || kills < 10 {
        assert!(
            Instant::now() < watchdog,
            "hangs: {ticks} ticks, {resets_at_walls} resets, {kills} kills\n{}",
            controller_log()
        );
        assert!(
            controller.is_running(),
            "the controller exited:
{}",
            controller_log()
        );
        let mut any = false;
        while let Ok(Some(r)) = steps.receive() {
            any = true;
            let r: StepRecord = *r;
            ticks = ticks.max(r.tick);
            let servo = r.state == ControllerState::Servo as u8
                || (r.state == ControllerState::Homing as u8
                    && r.limits().contains(LimitFlags::HOME_PATH));
            if let Some((t0, servoed)) = prev_rec
                && r.tick == t0 + 1
                && !servoed
                && r.state == ControllerState::Servo as u8
            {
                reseed_checks += 1;
                let gap = (0..3)
                    .map(|i| (r.target_xyz[i] - r.measured_xyz[i]).abs() - st0.step_max_axis[i])
                    .fold(f64::NEG_INFINITY, f64::max);
                worst_first_gap = worst_first_gap.max(gap);
                if !r.limits().contains(LimitFlags::RESEEDED) || gap > 1e-9 {
                    unseeded.push(r);
                }
            }
            prev_rec = Some((r.tick, servo));
            if servo {
                target_checks += 1;
                let e = reg.excess(r.target_xyz);
                if e > worst_target {
                    worst_target = e;
                    worst_target_rec = Some(r);
                }
            }
            if r.measured_xyz != [0.0; 3] {
                worst_measured = worst_measured.max(reg.excess(r.measured_xyz));
                last_measured = r.measured_xyz;
            }
            // A reset requested near a wall, the floor or the reach bound.
            if r.state == ControllerState::Homing as u8
                && last_state != ControllerState::Homing as u8
                && reg.excess(last_measured) > -0.03
            {
                resets_at_walls += 1;
            }
            last_state = r.state;
        }
        while let Ok(Some(o)) = observations.receive() {
            if let Some((seq, t)) = last_obs
                && o.seq == seq + 1
            {
                let gap = o.robot_time_s - t;
                gaps_checked += 1;
                if !((0.132 - 1e-6..=0.132 + 1e-6).contains(&gap)
                    || (0.134 - 1e-6..=0.134 + 1e-6).contains(&gap))
                {
                    off_grid.push((o.seq, gap));
                }
            }
            last_obs = Some((o.seq, o.robot_time_s));
            if o.q != [0.0; 6] {
                let p = s2s_controller::kin::tcp_xyz(&o.q, st0.tcp_length);
                let e = ((p[0] - o.tcp_pose[0]).powi(2)
                    + (p[1] - o.tcp_pose[1]).powi(2)
                    + (p[2] - o.tcp_pose[2]).powi(2))
                .sqrt();
                worst_fk = worst_fk.max(e);
            }
        }
        while let Ok(Some(s)) = status.receive() {
            if s.faults().contains(FaultFlags::POSE_LIMIT) {
                pose_faults += 1;
            }
            if s.status().contains(StatusFlags::OPERATOR_REQUIRED) {
                // Keep the run going as the operator would; the test fails
                // on pose_faults anyway.
                let _ = Command::new(bin("s2s-controller"))
                    .args(["ctl", "--namespace", &ns, "--timeout", "5", "clear-fault"])
                    .output();
            }
        }
        collect(&mut answers);
        if ticks >= learner_since + 150 {
            sigkill(&mut learner);
            kills += 1;
            seed += 1;
            learner = spawn_learner(&ns, seed, &log);
            learner_since = ticks;
        }
        if !any {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    sigkill(&mut learner);
    kills += 1;

    // Senders that exit right after sending still get every command answered.
    for _ in 0..5 {
        let (ok, _, err) = s2s_tests::run_to_end(
            {
                let mut c = Command::new(bin("s2s-hostile-learner"));
                c.args(["--namespace", &ns, "--send-and-exit", "10", "--log"])
                    .arg(&log);
                c
            },
            "send-and-exit",
            Duration::from_secs(60),
        );
        assert!(ok, "{err}");
        // The result subscriber holds 16: read them before the next 10.
        let until = Instant::now() + Duration::from_millis(500);
        while Instant::now() < until {
            collect(&mut answers);
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    // Every logged command answered (the last ones may still be on their way).
    let sent: Vec<(u64, u32, u32)> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace().map(|x| x.parse::<u64>().ok());
            Some((w.next()??, w.next()?? as u32, w.next()?? as u32))
        })
        .collect();
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        collect(&mut answers);
        if sent.iter().all(|(s, _, _)| answers.contains_key(s)) || Instant::now() > until {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    stop.store(true, Ordering::Relaxed);
    let _ = monitor.join();
    let mut last = st0;
    while let Ok(Some(s)) = status.receive() {
        last = *s;
    }
    eprintln!(
        "controller counted {} accepted + {} refused commands; {} answers read",
        last.commands_accepted,
        last.commands_refused,
        answers.len()
    );
    let unanswered: Vec<_> = sent
        .iter()
        .filter(|(s, _, _)| !answers.contains_key(s))
        .collect();
    let claims: Vec<_> = sent
        .iter()
        .filter(|(_, _, src)| *src == CommandSource::Operator as u32)
        .filter_map(|(s, _, _)| answers.get(s))
        .collect();
    let accepted_claims = claims.iter().filter(|r| r.accepted == 1).count();
    let resets = answers
        .values()
        .filter(|r| r.kind == CommandKind::ResetEpisode as u32 && r.accepted == 1)
        .count();
    let worst_rtde = worst_rtde_um.load(Ordering::Relaxed) as f64 * 1e-6;
    eprintln!(
        "hostile: {ticks} ticks, {} commands sent ({} claiming Operator), {resets} resets accepted, \
         {resets_at_walls} homings from a wall, {kills} SIGKILLs, {target_checks} servo targets checked, \
         worst target excess {worst_target:.4} m, worst measured excess {worst_measured:.4} m (steps), \
         {worst_rtde:.4} m (RTDE, {} samples), pose faults {pose_faults}, \
         {gaps_checked} observation gaps checked, {} off the period grid, \
         controller FK vs measured TCP {worst_fk:.2e} m",
        sent.len(),
        claims.len(),
        rtde_samples.load(Ordering::Relaxed),
        off_grid.len()
    );
    drop(controller);
    if let Some(r) = worst_target_rec {
        eprintln!(
            "worst target: {:?} state {} flags {:?} measured {:?}",
            r.target_xyz,
            r.state,
            r.limits(),
            r.measured_xyz
        );
    }
    assert!(ticks >= 2000 && kills >= 10 && resets_at_walls >= 10);
    assert!(
        worst_target <= 1e-6,
        "a commanded target left box ∩ reach by {worst_target} m"
    );
    assert!(
        worst_measured <= TOL,
        "the measured TCP left box ∩ reach by {worst_measured} m"
    );
    assert!(
        worst_rtde <= TOL,
        "the measured TCP (RTDE) left box ∩ reach by {worst_rtde} m"
    );
    assert_eq!(pose_faults, 0, "pose-limit faults");
    eprintln!(
        "first servo ticks after a non-servo tick: {reseed_checks} checked, {} not re-seeded \
         or farther than the step limit from the measured arm (worst excess over the limit {worst_first_gap:.4} m)",
        unseeded.len()
    );
    assert!(
        reseed_checks >= 10,
        "{reseed_checks} first servo ticks seen"
    );
    assert!(
        unseeded.is_empty(),
        "first servo ticks not re-seeded from the measured arm: {:?}",
        unseeded
            .iter()
            .take(5)
            .map(|r| (r.tick, r.limits(), r.target_xyz, r.measured_xyz))
            .collect::<Vec<_>>()
    );
    assert!(
        worst_fk < 1e-6,
        "controller FK off the simulator's TCP by {worst_fk} m"
    );
    assert!(gaps_checked > 1000, "{gaps_checked}");
    assert!(
        off_grid.is_empty(),
        "observations not one period apart (seq, s): {:?}",
        &off_grid[..off_grid.len().min(10)]
    );
    assert!(!claims.is_empty(), "the learners claimed Operator");
    assert_eq!(
        accepted_claims, 0,
        "a learner's Operator claim was accepted"
    );
    assert!(
        claims
            .iter()
            .all(|r| r.reason == CommandRefusal::OperatorChannelOnly as u32)
    );
    assert!(
        unanswered.is_empty(),
        "{} of {} commands unanswered: {:?}",
        unanswered.len(),
        sent.len(),
        &unanswered[..unanswered.len().min(10)]
    );
    assert_eq!(duplicate_answers, 0, "a command answered twice");
}
