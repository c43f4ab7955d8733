//! Cross-process tests of `s2s-controller`: the real simulator
//! (`s2s-hil-sim --lockstep`, real RTDE / script / dashboard sockets), the
//! real controller binary, and a scripted learner process
//! (`s2s-test-learner`) over real iceoryx2 shared memory. The test watches
//! the controller's `<ns>/step` and `<ns>/status` services itself.
//!
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

use s2s_shm::{ControllerState, ControllerStatus, StepRecord, services};
use s2s_tests::{ChildGuard, Seen, Sim, Watch, bin, test_dir, unique_namespace};
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

struct Stack {
    ns: String,
    dashboard: SocketAddr,
    _sim: Sim,
    controller: ChildGuard,
    _dir: std::path::PathBuf,
    watch: Watch,
    seen: Seen,
}

/// The stack's config: no learner clear, no step limit per episode.
fn config() -> String {
    s2s_tests::lockstep_config(false, 0.3, "max_steps = 0")
}

/// The simulator in lockstep at the controller's rate, which the
/// controller tells it (`--lockstep` without a rate of its own).
fn spawn_stack(test: &str) -> Stack {
    spawn_stack_with(test, &["--lockstep"], &config())
}

fn spawn_stack_with(test: &str, sim_args: &[&str], config: &str) -> Stack {
    let ns = unique_namespace(test);
    let dir = test_dir(&format!("ctl-test-{test}"));
    let sim = Sim::spawn(&dir, sim_args);
    let dashboard = sim.dashboard;
    let controller = sim.spawn_controller(&dir, config, &ns);
    let w = Watch::open(&ns);
    Stack {
        ns,
        dashboard,
        _sim: sim,
        controller,
        _dir: dir,
        watch: w,
        seen: Seen::default(),
    }
}

impl Stack {
    fn poll(&mut self) {
        self.watch.poll(&mut self.seen);
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self._dir.join("controller.log")).unwrap_or_default()
    }

    /// Polls until `f` holds ([`Watch::wait_until`]).
    fn wait_until(
        &mut self,
        what: &str,
        secs: f64,
        f: impl FnMut(&ControllerStatus, &StepRecord) -> bool,
    ) -> (ControllerStatus, StepRecord) {
        let log = self._dir.join("controller.log");
        self.watch
            .wait_until(&mut self.seen, &mut self.controller, &log, what, secs, f)
    }

    fn ticks_later(&mut self, n: u64, secs: f64) -> (ControllerStatus, StepRecord) {
        self.poll();
        let t0 = self.seen.status.map(|s| s.ticks).unwrap_or(0);
        self.wait_until("ticks", secs, |s, _| s.ticks >= t0 + n)
    }

    fn learner(&self, args: &[&str]) -> ChildGuard {
        let mut cmd = Command::new(bin("s2s-test-learner"));
        cmd.args(["--namespace", &self.ns])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null());
        let mut g = ChildGuard::spawn("s2s-test-learner", &mut cmd).expect("spawn learner");
        let mut line = String::new();
        let out = g.child.stdout.take().unwrap();
        let mut r = BufReader::new(out);
        r.read_line(&mut line).expect("learner ready");
        assert!(line.starts_with("learner ready"), "{line}");
        // Keep draining its stdout so it never blocks on a full pipe.
        std::thread::spawn(move || {
            let mut l = String::new();
            while r.read_line(&mut l).map(|n| n > 0).unwrap_or(false) {
                l.clear();
            }
        });
        g
    }

    fn dashboard(&self, line: &str) -> String {
        let s = TcpStream::connect(self.dashboard).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        let mut g = String::new();
        r.read_line(&mut g).unwrap();
        (&s).write_all(format!("{line}\n").as_bytes()).unwrap();
        let mut reply = String::new();
        r.read_line(&mut reply).unwrap();
        reply
    }

    fn ctl(&self, what: &str) -> std::process::Output {
        Command::new(bin("s2s-controller"))
            .args(["ctl", "--namespace", &self.ns, "--timeout", "5", what])
            .output()
            .expect("run ctl")
    }
}

fn state(s: &ControllerStatus) -> ControllerState {
    ControllerState::from_u8(s.state as u8).unwrap()
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn controller_reaches_commanded_point_and_holds_when_learner_is_killed() {
    let mut st = spawn_stack("reach");
    let (_, first) = st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    let start = first.measured_xyz;
    // Reach a point 4 cm away in x/y and 3 cm down.
    let off = [0.04, -0.03, -0.03];
    let goal = [start[0] + off[0], start[1] + off[1], start[2] + off[2]];
    let mut learner = st.learner(&["--goal", &format!("{},{},{}", goal[0], goal[1], goal[2])]);
    let (_, rec) = st.wait_until("arm at the commanded point", 120.0, |_, r| {
        dist(r.measured_xyz, goal) < 0.003
    });
    assert!(rec.limits().is_empty() || !rec.limits().contains(s2s_shm::LimitFlags::FAULT));

    // Head for a far point, then kill -9 the learner mid-motion.
    let far = [goal[0] - 0.08, goal[1], goal[2]];
    drop(learner);
    learner = st.learner(&["--goal", &format!("{},{},{}", far[0], far[1], far[2])]);
    st.wait_until("moving again", 60.0, |s, r| {
        state(s) == ControllerState::Servo && dist(r.measured_xyz, goal) > 0.02
    });
    let pid = learner.child.id() as i32;
    libc_kill(pid);
    let _ = learner.child.wait();
    let (s0, r0) = st.wait_until("hold after the learner died", 60.0, |s, r| {
        state(s) == ControllerState::Hold && r.limits().contains(s2s_shm::LimitFlags::HOLD)
    });
    let held = r0.measured_xyz;
    let (s1, r1) = st.ticks_later(10, 60.0);
    assert!(
        s1.ticks >= s0.ticks + 10,
        "ticks continue while the learner is dead"
    );
    assert!(s1.holds >= s0.holds + 10);
    assert_eq!(state(&s1), ControllerState::Hold);
    assert!(
        dist(r1.measured_xyz, held) < 0.005,
        "held within a few mm: {:?} vs {:?}",
        r1.measured_xyz,
        held
    );

    // A restarted learner takes over.
    let _learner = st.learner(&["--goal", &format!("{},{},{}", far[0], far[1], far[2])]);
    st.wait_until("restarted learner reaches the far point", 120.0, |_, r| {
        dist(r.measured_xyz, far) < 0.003
    });
}

#[test]
fn controller_protective_stop_stops_until_ctl_clear_fault_and_reset_goes_home() {
    let mut st = spawn_stack("pstop");
    st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    let _learner = st.learner(&["--offset", "0.0,0.0,-0.2", "--step", "0.005"]);
    st.wait_until("servoing", 60.0, |s, _| state(s) == ControllerState::Servo);
    let reply = st.dashboard("sim protective_stop");
    assert!(reply.contains("Protective stop"), "{reply}");
    let (s0, r0) = st.wait_until("fault", 60.0, |s, _| state(s) == ControllerState::Fault);
    assert!(
        s0.faults().contains(s2s_shm::FaultFlags::SAFETY_MODE),
        "{:?}",
        s0.faults()
    );
    // Motion stays stopped (no auto-resume) although the learner keeps sending.
    let (s1, r1) = st.ticks_later(60, 120.0);
    assert_eq!(state(&s1), ControllerState::Fault);
    assert!(
        dist(r1.measured_xyz, r0.measured_xyz) < 0.005,
        "{:?} vs {:?}",
        r1.measured_xyz,
        r0.measured_xyz
    );
    // The learner may not clear (allow_learner_clear = false); the operator can.
    let out = st.ctl("clear-fault");
    assert!(
        out.status.success(),
        "ctl clear-fault: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    st.wait_until("servoing after clear-fault", 120.0, |s, _| {
        state(s) == ControllerState::Servo
    });

    // Reset: home, scene reset, new episode.
    let ep = st.seen.status.unwrap().episode_id;
    let out = st.ctl("reset");
    assert!(
        out.status.success(),
        "ctl reset: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    st.wait_until("new episode", 180.0, |s, _| s.episode_id == ep + 1);
    let status = st.ctl("status");
    assert!(status.status.success());
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(
        text.contains(&format!("episode:          {}", ep + 1)),
        "{text}"
    );
    let _ = &st.watch.node;
}

fn libc_kill(pid: i32) {
    // No libc dependency in the tests crate: use the kill binary.
    let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
}

#[test]
fn controller_follows_robot_time_in_accelerated_simulation() {
    // --time-scale 4: ticks on the robot's timestamp, timeouts scaled; the
    // config gives no time_scale, the controller measures it from the
    // rate of the robot's timestamp.
    let config = config()
        .replace("clock = \"lockstep\"", "clock = \"robot\"")
        .replace("stale_after = 2.0", "stale_after = 0.5");
    let mut st = spawn_stack_with("scaled", &["--time-scale", "4"], &config);
    let (_, first) = st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    let log = strip_ansi(&st.log());
    let line = log
        .lines()
        .find(|l| l.contains("time base"))
        .unwrap_or_else(|| panic!("no time base line in the log:\n{log}"));
    let k: f64 = line
        .split("time_scale=")
        .nth(1)
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no time_scale in {line:?}"));
    assert!(
        (k / 4.0 - 1.0).abs() <= 0.2,
        "derived time scale {k}, simulator runs at 4"
    );
    let p = first.measured_xyz;
    let goal = [p[0] + 0.03, p[1], p[2] - 0.03];
    let _learner = st.learner(&["--goal", &format!("{},{},{}", goal[0], goal[1], goal[2])]);
    let (s, r) = st.wait_until("arm at the commanded point", 120.0, |_, r| {
        dist(r.measured_xyz, goal) < 0.003
    });
    assert_eq!(s.faults, 0, "no false faults from wall-clock timing");
    // Deadlines are on the robot-time grid of the period.
    let period = (1e9 / 7.5) as u64;
    let (_, r2) = st.ticks_later(5, 60.0);
    let k = (r2.deadline_ns - r.deadline_ns) as f64 / period as f64;
    assert!(
        (k - k.round()).abs() < 1e-3,
        "deadlines off the robot-time grid: {k}"
    );
}

/// Waits (a hang watchdog, not a timing assertion) for the controller to
/// exit; returns its log.
fn exited_log(st: &mut Stack) -> String {
    let until = Instant::now() + Duration::from_secs(60);
    while st.controller.is_running() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    let log = strip_ansi(&st.log());
    assert!(
        !st.controller.is_running(),
        "controller still running:\n{log}"
    );
    log
}

#[test]
fn a_lockstep_simulator_whose_period_contradicts_the_controllers_rate_is_refused_naming_both() {
    // The simulator fixes 10 Hz periods; the controller runs 7.5 Hz.
    let mut st = spawn_stack_with(
        "rate-mismatch",
        &["--lockstep", "--lockstep-rate", "10"],
        &config(),
    );
    let log = exited_log(&mut st);
    assert!(
        log.contains("timing.rate_hz = 7.5 Hz") && log.contains("10 Hz control periods"),
        "the refusal names both rates:\n{log}"
    );
}

#[test]
fn skipped_periods_reach_the_learner_in_the_step_record_after_an_overrun() {
    // Wall clock against the real-time simulator; the controller process is
    // stopped (SIGSTOP) for about 8 periods, then continued: the tick it
    // was in overran, and its StepRecord — read here from shared memory —
    // says by how many whole periods, as the status counter does.
    let config = config().replace("clock = \"lockstep\"", "clock = \"wall\"");
    let mut st = spawn_stack_with("overrun", &[], &config);
    st.wait_until("controller ticking", 60.0, |s, _| s.ticks > 3);
    let pid = st.controller.child.id().to_string();
    let signal = |sig: &str| {
        let ok = Command::new("kill").args([sig, &pid]).status().unwrap();
        assert!(ok.success(), "kill {sig}");
    };
    // Drain what was published so far.
    st.poll();
    let missed_before = st.seen.status.map(|s| s.missed_periods).unwrap_or(0);
    signal("-STOP");
    std::thread::sleep(Duration::from_secs_f64(8.0 / 7.5));
    signal("-CONT");
    let until = Instant::now() + Duration::from_secs(30);
    let rec = loop {
        if let Ok(Some(r)) = st.watch.steps.receive()
            && r.skipped_periods > 0
        {
            break *r;
        }
        assert!(
            Instant::now() < until,
            "no StepRecord with skipped_periods > 0:\n{}",
            st.log()
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    assert!(rec.skipped_periods >= 4, "{rec:?}");
    let (s, _) = st.wait_until("the status counts them", 30.0, |s, _| {
        s.missed_periods >= missed_before + rec.skipped_periods as u64
    });
    assert!(s.missed_periods >= rec.skipped_periods as u64);
}

#[test]
fn a_time_scale_that_contradicts_the_simulator_is_refused_with_a_clear_error() {
    // The simulator runs 4× but the config claims 1×: the controller must
    // not start (its wall timeouts would be 4× too long), and say why.
    let config = config().replace(
        "clock = \"lockstep\"",
        "clock = \"robot\"\ntime_scale = 1.0",
    );
    let mut st = spawn_stack_with("scale-mismatch", &["--time-scale", "4"], &config);
    let until = Instant::now() + Duration::from_secs(60);
    while st.controller.is_running() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    let log = st.log();
    assert!(
        !st.controller.is_running(),
        "controller still running:\n{log}"
    );
    assert!(
        log.contains("timing.time_scale = 1") && log.contains("--time-scale"),
        "no clear error in the log:\n{log}"
    );
}

/// The log without terminal colour escapes (`ESC [ … m`).
fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars();
    while let Some(c) = it.next() {
        if c == '\u{1b}' {
            for d in it.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[test]
fn only_a_configured_operator_may_clear_a_fault_through_the_socket() {
    // The controller's operator is uid 4242, which this test is not: its
    // `ctl clear-fault` is refused by the socket (SO_PEERCRED) and a learner
    // claiming Operator on the learner channel is refused too; `ctl reset`
    // (a learner may ask for that) falls back to the learner channel and is
    // answered there.
    let config = format!("{}\n[operator]\nuids = [4242]\n", config());
    let mut st = spawn_stack_with(
        "operator",
        &["--lockstep", "--lockstep-rate", "7.5"],
        &config,
    );
    st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    let reply = st.dashboard("sim protective_stop");
    assert!(reply.contains("Protective stop"), "{reply}");
    st.wait_until("fault", 60.0, |s, _| state(s) == ControllerState::Fault);

    let out = st.ctl("clear-fault");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        !out.status.success(),
        "clear-fault by a non-operator succeeded"
    );
    assert!(
        err.contains("refused") && err.contains("not a configured operator"),
        "{err}"
    );

    // A learner that claims to be the operator on the learner channel.
    let results = services::command_result(&st.watch.node, &st.ns)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let publisher = services::command(&st.watch.node, &st.ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    publisher
        .send_copy(s2s_shm::Command::new(
            4711,
            s2s_shm::CommandKind::ClearFault,
            s2s_shm::CommandSource::Operator,
        ))
        .unwrap();
    let until = Instant::now() + Duration::from_secs(60);
    let res = loop {
        if let Ok(Some(r)) = results.receive()
            && r.seq == 4711
        {
            break *r;
        }
        assert!(Instant::now() < until, "no answer to the claim");
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(res.accepted, 0);
    assert_eq!(
        res.reason,
        s2s_shm::CommandRefusal::OperatorChannelOnly as u32
    );
    let (s, _) = st.ticks_later(10, 60.0);
    assert_eq!(state(&s), ControllerState::Fault, "nobody cleared it");

    // Reset is refused in Fault, with its reason, on the learner channel.
    let out = st.ctl("reset");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success());
    assert!(
        err.contains("learner channel")
            && err.contains("not allowed in the controller's current state"),
        "{err}"
    );
    drop(publisher);
}

#[test]
fn a_measured_pose_outside_the_box_stops_motion_until_the_operator_clears() {
    // The box tops out at 0.22 m, below the simulator's start pose (0.25 m):
    // the watch arms once the learner has brought the arm into the box; the
    // simulator's `reset_robot` then puts it back at 0.25 m, 3 cm outside.
    let config = config()
        .replace(
            "box_max = [-0.15, 0.15, 0.30]",
            "box_max = [-0.15, 0.15, 0.22]",
        )
        .replace("allow_learner_clear = false", "allow_learner_clear = true");
    let mut st = spawn_stack_with(
        "posewatch",
        &["--lockstep", "--lockstep-rate", "7.5"],
        &config,
    );
    st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    // The learner heads for a point inside and clears faults when allowed.
    let _learner = st.learner(&["--goal", "-0.30,-0.10,0.15", "--clear-faults"]);
    st.wait_until("inside the box", 120.0, |_, r| r.measured_xyz[2] < 0.20);
    let reply = st.dashboard("sim reset_robot");
    assert!(!reply.is_empty());
    let (s0, r0) = st.wait_until("pose-limit fault", 60.0, |s, _| {
        s.faults().contains(s2s_shm::FaultFlags::POSE_LIMIT)
    });
    assert_eq!(state(&s0), ControllerState::Fault);
    assert!(
        s0.status()
            .contains(s2s_shm::StatusFlags::OPERATOR_REQUIRED)
    );
    // The learner's clears are refused (it may clear other faults, not
    // this one): still in fault, the arm held. (In lockstep the simulator
    // takes the hold at its next period boundary, so the program's servo
    // had a period to pull the arm back toward its target first, and the
    // hold decelerates it: it settles within millimetres, while the
    // learner, were it obeyed, would take it 5 cm down.)
    let (_, r0b) = st.ticks_later(2, 60.0);
    let (s1, r1) = st.ticks_later(30, 120.0);
    assert_eq!(state(&s1), ControllerState::Fault, "{:?}", s1.faults());
    assert!(
        s1.commands_refused > s0.commands_refused,
        "the learner tried"
    );
    assert!(
        dist(r1.measured_xyz, r0b.measured_xyz) < 0.008,
        "{:?} vs {:?} (fault at {:?})",
        r1.measured_xyz,
        r0b.measured_xyz,
        r0.measured_xyz
    );
    // The operator clears; the filter brings the arm back in.
    let out = st.ctl("clear-fault");
    assert!(
        out.status.success(),
        "ctl clear-fault: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let (s2, _) = st.wait_until("back in the box, servoing", 180.0, |s, r| {
        state(s) == ControllerState::Servo && r.measured_xyz[2] < 0.21
    });
    assert_eq!(s2.faults, s1.faults, "no new fault on the way back");
    let log = st.log();
    assert!(
        log.contains("measured TCP outside box"),
        "the RTDE watch logged it:\n{log}"
    );
}
