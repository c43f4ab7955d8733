//! `s2s-tests`: cross-process and hardware-in-the-loop tests.
//!
//! The tests in `tests/tests/` spawn the real binaries (`s2s-hil-sim`,
//! `s2s-controller`, `s2s-learner`) as separate processes, talking RTDE over
//! loopback TCP and iceoryx2 shared memory, exactly as on the robot PC. This
//! library holds what they share: finding the binaries, picking free ports,
//! a guard that kills a child process when a test ends or panics, the
//! simulator and controller start-up, the test config, and [`Watch`] (the
//! controller's services seen from a test). The counting allocator of the
//! in-process allocation tests is `s2s-test-support`'s.
//!
//! `./dev test` builds the binaries before it runs the tests; a plain
//! `cargo test` after `cargo build --workspace --bins` works too.
#![warn(missing_docs)]

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command};

/// Path of a workspace binary built in the same profile as the running test.
///
/// Panics with the command to run when the binary has not been built: cargo
/// builds only the binaries of the package under test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test-binary> → target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("test binary lives in target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is not built: run `cargo build --workspace --bins` (./dev test does) first",
        path.display()
    );
    path
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("bind an ephemeral port")
}

/// A namespace unique to this test run, for iceoryx2 service names.
pub fn unique_namespace(test: &str) -> String {
    format!(
        "s2s-test-{test}-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0)
    )
}

/// Kills (SIGKILL) and reaps the child when dropped, so a failing test never
/// leaves a simulator or controller running.
pub struct ChildGuard {
    /// The child process.
    pub child: Child,
    /// A name for messages.
    pub name: String,
}

impl ChildGuard {
    /// Spawns `cmd` and guards it.
    pub fn spawn(name: &str, cmd: &mut Command) -> std::io::Result<Self> {
        Ok(Self {
            child: cmd.spawn()?,
            name: name.to_string(),
        })
    }

    /// True while the child has not exited.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A running `s2s-hil-sim` on ports the OS picked, with the addresses it
/// announced on its ready line. Its stdout is drained on a thread, so the
/// simulator never blocks (or dies) on a full or closed pipe.
pub struct Sim {
    /// The simulator process.
    pub guard: ChildGuard,
    /// RTDE (30004 on a robot).
    pub rtde: std::net::SocketAddr,
    /// Script interface (30002 on a robot).
    pub script: std::net::SocketAddr,
    /// Dashboard (29999 on a robot).
    pub dashboard: std::net::SocketAddr,
}

impl Sim {
    /// Starts the simulator with snapshots off, writing into `out_dir`, plus
    /// `extra` flags (e.g. `--lockstep`, `--task`), and waits for its ready line.
    pub fn spawn(out_dir: &std::path::Path, extra: &[&str]) -> Self {
        use std::io::{BufRead, BufReader};
        let mut cmd = Command::new(bin("s2s-hil-sim"));
        cmd.args([
            "--host",
            "127.0.0.1",
            "--rtde-port",
            "0",
            "--script-port",
            "0",
        ])
        .args([
            "--dashboard-port",
            "0",
            "--gripper-port",
            "0",
            "--no-snapshots",
        ])
        .arg("--out-dir")
        .arg(out_dir)
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null());
        let mut guard = ChildGuard::spawn("s2s-hil-sim", &mut cmd).expect("spawn s2s-hil-sim");
        let mut out = BufReader::new(guard.child.stdout.take().expect("piped stdout"));
        let mut line = String::new();
        out.read_line(&mut line).expect("ready line");
        assert!(line.starts_with("s2s-hil-sim ready"), "{line}");
        std::thread::spawn(move || {
            let mut l = String::new();
            while out.read_line(&mut l).map(|n| n > 0).unwrap_or(false) {
                l.clear();
            }
        });
        let addr = |k: &str| -> std::net::SocketAddr {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(&format!("{k}=")))
                .unwrap_or_else(|| panic!("no {k}= in {line}"))
                .parse()
                .expect("address")
        };
        Self {
            rtde: addr("rtde"),
            script: addr("script"),
            dashboard: addr("dashboard"),
            guard,
        }
    }

    /// Starts `s2s-controller run` against this simulator with the config
    /// text `config` (written to `dir/controller.toml`) under namespace `ns`;
    /// its log goes to `dir/controller.log`.
    pub fn spawn_controller(&self, dir: &std::path::Path, config: &str, ns: &str) -> ChildGuard {
        let cfg_path = dir.join("controller.toml");
        std::fs::write(&cfg_path, config).expect("write controller.toml");
        let log = std::fs::File::create(dir.join("controller.log")).expect("controller.log");
        let mut cmd = Command::new(bin("s2s-controller"));
        cmd.arg("run")
            .arg("--config")
            .arg(&cfg_path)
            .args(["--namespace", ns, "--ports"])
            .args([self.rtde, self.script, self.dashboard].map(|a| a.port().to_string()))
            .stdout(std::process::Stdio::null())
            .stderr(log);
        ChildGuard::spawn("s2s-controller", &mut cmd).expect("spawn s2s-controller")
    }
}

/// A scratch folder for one test, unique per process and call:
/// `<tmp>/s2s-<test>-<pid>-<n>` (created).
pub fn test_dir(test: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("s2s-{test}-{}-{}", std::process::id(), free_port()));
    std::fs::create_dir_all(&dir).expect("create the test folder");
    dir
}

/// The controller's published services as a test watches them, from a
/// node of the test's own: status, step records, observations, command
/// results (each subscriber with its service's full buffer).
pub struct Watch {
    /// The test's node.
    pub node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    /// `<ns>/status`.
    pub status: Subscriber<s2s_shm::ControllerStatus>,
    /// `<ns>/step`.
    pub steps: Subscriber<s2s_shm::StepRecord>,
    /// `<ns>/observation`.
    pub observations: Subscriber<s2s_shm::Observation>,
    /// `<ns>/command_result`.
    pub results: Subscriber<s2s_shm::CommandResult>,
}

/// What a test has seen of a controller: the newest status and step
/// record, and every step record by `obs_seq` ([`Watch::poll`]).
#[derive(Debug, Default)]
pub struct Seen {
    /// The newest `<ns>/status`.
    pub status: Option<s2s_shm::ControllerStatus>,
    /// The newest `<ns>/step`.
    pub step: Option<s2s_shm::StepRecord>,
    /// Every step record received, by `obs_seq`.
    pub records: std::collections::BTreeMap<u64, s2s_shm::StepRecord>,
}

/// A subscriber of one of the controller's services.
pub type Subscriber<T> =
    iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, T, ()>;

impl Watch {
    /// Opens the services of namespace `ns` (default iceoryx2 config).
    pub fn open(ns: &str) -> Self {
        use iceoryx2::prelude::*;
        use s2s_shm::services;
        let cfg = services::config(None);
        let node = NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .expect("iceoryx2 node");
        let status = services::status(&node, ns)
            .expect("status service")
            .subscriber_builder()
            .create()
            .expect("status subscriber");
        let steps = services::step(&node, ns)
            .expect("step service")
            .subscriber_builder()
            .buffer_size(services::STEP_MAX_BUFFER)
            .create()
            .expect("step subscriber");
        let observations = services::observation(&node, ns)
            .expect("observation service")
            .subscriber_builder()
            .buffer_size(services::OBSERVATION_MAX_BUFFER)
            .create()
            .expect("observation subscriber");
        let results = services::command_result(&node, ns)
            .expect("command result service")
            .subscriber_builder()
            .buffer_size(services::COMMAND_RESULT_HISTORY)
            .create()
            .expect("command result subscriber");
        Watch {
            node,
            status,
            steps,
            observations,
            results,
        }
    }

    /// Takes every status and step record that has arrived into `seen`.
    pub fn poll(&self, seen: &mut Seen) {
        while let Ok(Some(s)) = self.status.receive() {
            seen.status = Some(*s);
        }
        while let Ok(Some(r)) = self.steps.receive() {
            seen.records.insert(r.obs_seq, *r);
            seen.step = Some(*r);
        }
    }

    /// Polls until `f` holds for the newest status and step record. Fails
    /// when `controller` exits or after `secs` (a watchdog against hangs,
    /// not a timing assertion), with the controller's log (`log`).
    pub fn wait_until(
        &self,
        seen: &mut Seen,
        controller: &mut ChildGuard,
        log: &std::path::Path,
        what: &str,
        secs: f64,
        mut f: impl FnMut(&s2s_shm::ControllerStatus, &s2s_shm::StepRecord) -> bool,
    ) -> (s2s_shm::ControllerStatus, s2s_shm::StepRecord) {
        let until = std::time::Instant::now() + std::time::Duration::from_secs_f64(secs);
        let log = || std::fs::read_to_string(log).unwrap_or_default();
        loop {
            self.poll(seen);
            if let (Some(st), Some(r)) = (seen.status, seen.step)
                && f(&st, &r)
            {
                return (st, r);
            }
            assert!(
                controller.is_running(),
                "controller exited while waiting for {what}:\n{}",
                log()
            );
            assert!(
                std::time::Instant::now() < until,
                "timed out waiting for {what}; last status {:?}, last step {:?}\ncontroller log:\n{}",
                seen.status,
                seen.step,
                log()
            );
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }
}

/// A controller config for the cross-process tests: the simulator on
/// loopback in lockstep at 7.5 Hz, lenient stale/clock thresholds, a ±1 cm
/// step limit and the task area's box (`controller/config/sim.toml`'s). `episode` is the body of the `[episode]`
/// table (e.g. `max_steps = 0`).
pub fn lockstep_config(
    allow_learner_clear: bool,
    lockstep_action_timeout: f64,
    episode: &str,
) -> String {
    format!(
        r#"
allow_learner_clear = {allow_learner_clear}
[robot]
host = "127.0.0.1"
startup_timeout = 20.0
[timing]
rate_hz = 7.5
action_deadline = 0.08
clock = "lockstep"
lockstep_action_timeout = {lockstep_action_timeout:?}
stale_after = 2.0
robot_clock_timeout = 3.0
[limits]
step_max_axis = [0.01, 0.01, 0.01]
step_max_norm = 0.015
box_min = [-0.45, -0.30, 0.0]
box_max = [-0.15, 0.15, 0.30]
z_min = 0.02
[episode]
{episode}
"#
    )
}

/// Runs `cmd` to its end with stdout and stderr captured, under a hang
/// watchdog of `watchdog` (a bound on hangs, not a timing assertion):
/// (exited successfully, stdout, stderr).
pub fn run_to_end(
    mut cmd: Command,
    what: &str,
    watchdog: std::time::Duration,
) -> (bool, String, String) {
    use std::io::Read;
    cmd.stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let mut g = ChildGuard::spawn(what, &mut cmd).unwrap_or_else(|e| panic!("spawn {what}: {e}"));
    // Drain both pipes on threads so a chatty child never blocks on them.
    let mut so = g.child.stdout.take().expect("piped stdout");
    let mut se = g.child.stderr.take().expect("piped stderr");
    let to = std::thread::spawn(move || {
        let mut s = String::new();
        so.read_to_string(&mut s).ok();
        s
    });
    let te = std::thread::spawn(move || {
        let mut s = String::new();
        se.read_to_string(&mut s).ok();
        s
    });
    let until = std::time::Instant::now() + watchdog;
    let ok = loop {
        if let Ok(Some(st)) = g.child.try_wait() {
            break st.success();
        }
        assert!(std::time::Instant::now() < until, "{what} hangs");
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    (
        ok,
        to.join().unwrap_or_default(),
        te.join().unwrap_or_default(),
    )
}

/// Records straight-line demos with `s2s-learner collect run` under
/// namespace `ns`: one trajectory of `n` points from `home` by each of
/// `deltas` (collect plans from the measured start TCP, so `home` need not
/// be exact), written to `dir/lines.json`, the demos into `dir/demos`.
/// Returns the demos folder and the run's (exited successfully, stdout,
/// stderr).
pub fn collect_line_demos(
    dir: &std::path::Path,
    ns: &str,
    home: [f64; 3],
    deltas: &[[f64; 3]],
    n: usize,
) -> (PathBuf, bool, String, String) {
    let line = |d: &[f64; 3]| -> Vec<[f64; 3]> {
        (0..n)
            .map(|i| {
                let t = i as f64 / (n - 1) as f64;
                [home[0] + d[0] * t, home[1] + d[1] * t, home[2] + d[2] * t]
            })
            .collect()
    };
    let traj = dir.join("lines.json");
    let f = serde_json::json!({
        "frame": "base", "units": "m", "n_points": n, "m": deltas.len(), "noise": 0.0,
        "gradient": false, "trajectories": deltas.iter().map(line).collect::<Vec<_>>(),
    });
    std::fs::write(&traj, f.to_string()).expect("write lines.json");
    let demos = dir.join("demos");
    let mut c = Command::new(bin("s2s-learner"));
    c.args(["--threads", "1", "collect", "run", "--namespace", ns])
        .args(["--timeout", "30", "--settle-ticks", "3"])
        .arg("--trajectories")
        .arg(&traj)
        .arg("--out")
        .arg(&demos);
    let (ok, so, se) = run_to_end(c, "collect run", std::time::Duration::from_secs(300));
    (demos, ok, so, se)
}

/// A scripted learner in the test's own process: the observation
/// subscriber and its event, the action publisher and notifier, the
/// learner's command publisher, and every step record since the last
/// [`ScriptedLearner::records`] clear.
pub struct ScriptedLearner {
    /// `<ns>/observation` (buffer 1: the newest).
    pub obs: Subscriber<s2s_shm::Observation>,
    obs_event: iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
    act: iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, s2s_shm::Action, ()>,
    act_event: iceoryx2::port::notifier::Notifier<iceoryx2::prelude::ipc::Service>,
    cmd:
        iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, s2s_shm::Command, ()>,
    steps: Subscriber<s2s_shm::StepRecord>,
    seq: u64,
    /// Step records received so far (clear it between phases).
    pub records: Vec<s2s_shm::StepRecord>,
    _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
}

impl ScriptedLearner {
    /// Opens the learner's ports on namespace `ns`.
    pub fn open(ns: &str) -> Self {
        use iceoryx2::prelude::*;
        use s2s_shm::services;
        let cfg = services::config(None);
        let node = NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .expect("iceoryx2 node");
        ScriptedLearner {
            obs: services::observation(&node, ns)
                .expect("observation service")
                .subscriber_builder()
                .buffer_size(1)
                .create()
                .expect("observation subscriber"),
            obs_event: services::observation_event(&node, ns)
                .expect("observation event")
                .listener_builder()
                .create()
                .expect("listener"),
            act: services::action(&node, ns)
                .expect("action service")
                .publisher_builder()
                .create()
                .expect("action publisher"),
            act_event: services::action_event(&node, ns)
                .expect("action event")
                .notifier_builder()
                .create()
                .expect("notifier"),
            cmd: services::command(&node, ns)
                .expect("command service")
                .publisher_builder()
                .create()
                .expect("command publisher"),
            steps: services::step(&node, ns)
                .expect("step service")
                .subscriber_builder()
                .buffer_size(services::STEP_MAX_BUFFER)
                .create()
                .expect("step subscriber"),
            seq: 0,
            records: Vec::new(),
            _node: node,
        }
    }

    /// The next observation (a hang watchdog of 60 s, not a timing
    /// assertion); step records that arrived meanwhile go to `records`.
    pub fn next_obs(&mut self) -> s2s_shm::Observation {
        let until = std::time::Instant::now() + std::time::Duration::from_secs(60);
        loop {
            let _ = self
                .obs_event
                .timed_wait(|_| {}, std::time::Duration::from_millis(200));
            let mut latest = None;
            while let Ok(Some(o)) = self.obs.receive() {
                latest = Some(*o);
            }
            while let Ok(Some(r)) = self.steps.receive() {
                self.records.push(*r);
            }
            if let Some(o) = latest {
                return o;
            }
            assert!(std::time::Instant::now() < until, "no observation for 60 s");
        }
    }

    /// Answers `o` with the step `d` (m) and gripper 0.02 m.
    pub fn act(&mut self, o: &s2s_shm::Observation, d: [f64; 3]) {
        let a = s2s_shm::Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: d,
            gripper: 0.02,
        };
        if self.act.send_copy(a).is_ok() {
            let _ = self.act_event.notify();
        }
    }

    /// Sends a learner command of `kind`.
    pub fn command(&mut self, kind: s2s_shm::CommandKind) {
        self.seq += 1;
        let _ = self.cmd.send_copy(s2s_shm::Command::new(
            self.seq,
            kind,
            s2s_shm::CommandSource::Learner,
        ));
    }

    /// Resets the episode and returns the new episode's first observation
    /// (asks again while the controller is not ready for it, e.g. still
    /// starting; clears faults as a learner may). `None` when no new
    /// episode began within `max_ticks` ticks of the request.
    pub fn reset(&mut self, max_ticks: u64) -> Option<s2s_shm::Observation> {
        use s2s_shm::{CommandKind, ControllerState, StatusFlags};
        let running = |s: u8| s == ControllerState::Hold as u8 || s == ControllerState::Servo as u8;
        let mut o = self.next_obs();
        let first = o.tick;
        while !running(o.state) {
            if o.status().contains(StatusFlags::FAULT) && o.tick.is_multiple_of(15) {
                self.command(CommandKind::ClearFault);
            }
            if o.tick > first + max_ticks {
                return None;
            }
            o = self.next_obs();
        }
        let ep = o.episode_id;
        self.command(CommandKind::ResetEpisode);
        let (mut asked, since) = (o.tick, o.tick);
        loop {
            let o = self.next_obs();
            if o.episode_id != ep && o.state == ControllerState::Hold as u8 {
                return Some(o);
            }
            if running(o.state) && o.episode_id == ep && o.tick > asked + 5 {
                self.command(CommandKind::ResetEpisode);
                asked = o.tick;
            }
            if o.status().contains(StatusFlags::FAULT) {
                return None;
            }
            if o.tick > since + max_ticks {
                return None;
            }
        }
    }

    /// Steps toward `goal` (at most `step` m per axis a tick) until the
    /// measured TCP is within 1 mm or `max_ticks` passed; the last
    /// observation.
    pub fn go_to(
        &mut self,
        mut o: s2s_shm::Observation,
        goal: [f64; 3],
        step: f64,
        max_ticks: u32,
    ) -> s2s_shm::Observation {
        for k in 0..max_ticks {
            let d: [f64; 3] = std::array::from_fn(|i| (goal[i] - o.tcp_pose[i]).clamp(-step, step));
            self.act(&o, d);
            o = self.next_obs();
            if k > 2 && (0..3).all(|i| (goal[i] - o.tcp_pose[i]).abs() < 1e-3) {
                break;
            }
        }
        o
    }
}
