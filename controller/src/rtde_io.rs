//! The real robot: [`RobotIo`] over `s2s-rtde` (RTDE on 30004), the script
//! port (30002) for the servo program and the dashboard (29999).
//!
//! A heartbeat thread re-sends the last input package with a fresh PC
//! heartbeat (input_int 24) at `robot.heartbeat_hz` × `time_scale`,
//! independent of the tick, so the robot program's watchdog only fires when
//! the controller is really gone. Tick writes also bump the heartbeat.
//!
//! A watch thread looks at the measured TCP of every RTDE packet (500 Hz),
//! like a UR safety plane: when it leaves box ∩ reach by more than
//! `limits.watch_margin` ([`crate::region::PoseWatch`]), the thread writes
//! hold (mode 0, a sequence number of its own) at once, and every later
//! write is held too until the loop acknowledges the violation
//! ([`RobotCommand::pose_ack`], after an accepted clear: the operator's, or the
//! learner's where `allow_learner_clear_pose_limit`); the loop sees it in
//! [`RobotSnapshot::pose_violations`] and faults (`POSE_LIMIT`).

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use s2s_rtde::client::{Client, ClientConfig, InputHandle};
use s2s_rtde::servo_contract as sc;
use s2s_rtde::{InputState, RobotState};

use crate::config::Config;
use crate::io::{ColdIo, RobotCommand, RobotIo, RobotRequestError, RobotSnapshot, RobotWriteError};
use crate::region::PoseWatch;

/// Connecting failed.
#[derive(Debug, thiserror::Error)]
pub enum RtdeRobotConnectError {
    /// The RTDE client could not connect or set up its recipes.
    #[error("RTDE connect to {addr}: {reason}")]
    Rtde {
        /// host:port.
        addr: String,
        /// Why.
        reason: String,
    },
    /// The heartbeat thread could not start.
    #[error("spawn heartbeat thread: {0}")]
    Spawn(std::io::Error),
    /// The servo program could not be rendered.
    #[error("servo program: {0}")]
    Script(String),
}

/// The output variables the controller reads.
pub fn output_names() -> Vec<String> {
    let mut v: Vec<String> = [
        "timestamp",
        "actual_TCP_pose",
        "actual_TCP_speed",
        "actual_TCP_force",
        "actual_q",
        "actual_qd",
        "robot_mode",
        "safety_mode",
        "runtime_state",
        "actual_digital_input_bits",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(sc::STATUS_OUTPUTS.iter().map(|s| s.to_string()));
    v
}

struct Shared {
    inputs: Mutex<InputState>,
    stop: AtomicBool,
    /// Heartbeat period, wall ns (1 / (heartbeat_hz × time_scale)).
    hb_period_ns: AtomicU64,
    /// Pose-watch violations seen on the RTDE stream.
    violations: AtomicU64,
    /// The measured TCP of the last one.
    violation_xyz: Mutex<[f64; 3]>,
    /// The command sequence number the watch's hold was written with.
    override_seq: AtomicI32,
}

/// Bit flipped in the command sequence number of the watch's own hold, so
/// the program takes it as a new command (the loop's numbers never reach it).
const OVERRIDE_SEQ_BIT: i32 = 1 << 30;

fn heartbeat_period_ns(heartbeat_hz: f64, time_scale: f64) -> u64 {
    (1e9 / (heartbeat_hz * time_scale.max(1.0))) as u64
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The robot over RTDE.
pub struct RtdeRobot {
    client: Arc<Client>,
    input: InputHandle,
    shared: Arc<Shared>,
    hb_thread: Option<JoinHandle<()>>,
    watch_thread: Option<JoinHandle<()>>,
    raw: RobotState,
    heartbeat_hz: f64,
    cold: RtdeColdIo,
}

/// The cold-path requests of the real robot (dashboard, script port): plain
/// addresses and strings, so a clone can run them on the runner's worker
/// thread ([`RobotIo::cold_io`]).
#[derive(Debug, Clone)]
pub struct RtdeColdIo {
    script: String,
    script_addr: SocketAddr,
    dashboard_addr: SocketAddr,
    scene_reset_command: String,
    io_timeout: Duration,
}

fn addr(host: &str, port: u16) -> Result<SocketAddr, String> {
    use std::net::ToSocketAddrs;
    (host, port)
        .to_socket_addrs()
        .map_err(|e| e.to_string())?
        .next()
        .ok_or_else(|| format!("{host}:{port} does not resolve"))
}

impl RtdeRobot {
    /// Connects RTDE (outputs + one input recipe with every command
    /// register) and starts the heartbeat thread. Does not upload the program.
    pub fn connect(c: &Config) -> Result<Self, RtdeRobotConnectError> {
        let r = &c.robot;
        let rtde_err = |reason: String| RtdeRobotConnectError::Rtde {
            addr: format!("{}:{}", r.host, r.rtde_port),
            reason,
        };
        let mut cc = ClientConfig::new(r.host.clone());
        cc.port = r.rtde_port;
        cc.frequency = (r.rtde_frequency_hz > 0.0).then_some(r.rtde_frequency_hz);
        cc.outputs = output_names();
        cc.inputs = vec![sc::COMMAND_INPUTS.iter().map(|s| s.to_string()).collect()];
        if c.timing.clock == crate::config::ClockMode::Lockstep {
            // The simulator sends nothing while it waits for our tick (which
            // may wait for a slow learner): not a lost link.
            cc.data_timeout = Some(Duration::from_secs_f64(
                1.0 + c.timing.lockstep_action_timeout + c.timing.robot_clock_timeout,
            ));
        }
        let client = Client::connect(cc).map_err(|e| rtde_err(e.to_string()))?;
        let input = client
            .input_recipe(0)
            .ok_or_else(|| rtde_err("no input recipe".into()))?;
        let script = sc::ScriptParams {
            tcp_length: r.tcp_length,
            lookahead: r.lookahead,
            gain: r.gain,
            home_speed: r.home_speed,
            force_compliance: r.force_compliance,
            force_deadband: r.force_deadband,
            force_sign: r.force_sign,
            ..Default::default()
        }
        .render()
        .map_err(|e| RtdeRobotConnectError::Script(e.to_string()))?;
        let mut inputs = InputState::default();
        sc::MODE.set(&mut inputs, sc::Mode::Hold as i32);
        sc::TRACK_MAX.set(&mut inputs, r.track_max);
        sc::FORCE_LIMIT.set(&mut inputs, c.limits.force_limit);
        // Our period, for a lockstep simulator (in every package we send).
        sc::CONTROL_RATE.set(&mut inputs, c.timing.rate_hz);
        for (i, reg) in sc::HOME_Q.iter().enumerate() {
            reg.set(&mut inputs, r.home_q[i]);
        }
        let shared = Arc::new(Shared {
            inputs: Mutex::new(inputs),
            stop: AtomicBool::new(false),
            hb_period_ns: AtomicU64::new(heartbeat_period_ns(
                r.heartbeat_hz,
                c.timing.time_scale.unwrap_or(1.0),
            )),
            violations: AtomicU64::new(0),
            violation_xyz: Mutex::new([0.0; 3]),
            override_seq: AtomicI32::new(0),
        });
        let client = Arc::new(client);
        let (cl, sh) = (client.clone(), shared.clone());
        let hb_thread = std::thread::Builder::new()
            .name("rtde-heartbeat".into())
            .spawn(move || {
                let mut next = Instant::now();
                while !sh.stop.load(Ordering::Relaxed) {
                    {
                        let mut i = lock(&sh.inputs);
                        let hb = sc::PC_HEARTBEAT.get(&i).wrapping_add(1);
                        sc::PC_HEARTBEAT.set(&mut i, hb);
                        let _ = cl.send(input, &i);
                    }
                    next += Duration::from_nanos(sh.hb_period_ns.load(Ordering::Relaxed));
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else {
                        next = now;
                    }
                }
            })
            .map_err(RtdeRobotConnectError::Spawn)?;
        let (cl, sh) = (client.clone(), shared.clone());
        let mut watch = PoseWatch::new(c.region(), c.limits.watch_margin);
        let watch_thread = std::thread::Builder::new()
            .name("rtde-pose-watch".into())
            .spawn(move || {
                let mut raw = RobotState::default();
                let mut after = 0;
                while !sh.stop.load(Ordering::Relaxed) {
                    let Some(s) = cl.wait_newer(after, &mut raw, Duration::from_millis(100)) else {
                        continue;
                    };
                    after = s.seq;
                    let t = raw.actual_TCP_pose;
                    let p = [t[0], t[1], t[2]];
                    if watch.observe(p) {
                        // Hold first, then tell the loop.
                        {
                            let mut i = lock(&sh.inputs);
                            let seq = sc::COMMAND_SEQ.get(&i) ^ OVERRIDE_SEQ_BIT;
                            sh.override_seq.store(seq, Ordering::SeqCst);
                            *lock(&sh.violation_xyz) = p;
                            sh.violations.store(watch.violations, Ordering::SeqCst);
                            sc::MODE.set(&mut i, sc::Mode::Hold as i32);
                            sc::COMMAND_SEQ.set(&mut i, seq);
                            let _ = cl.send(input, &i);
                        }
                        tracing::error!(
                            x = p[0],
                            y = p[1],
                            z = p[2],
                            "measured TCP outside box ∩ reach by more than limits.watch_margin: holding (POSE_LIMIT)"
                        );
                    }
                }
            })
            .map_err(RtdeRobotConnectError::Spawn)?;
        Ok(RtdeRobot {
            client,
            input,
            shared,
            hb_thread: Some(hb_thread),
            watch_thread: Some(watch_thread),
            raw: RobotState::default(),
            heartbeat_hz: r.heartbeat_hz,
            cold: RtdeColdIo {
                script,
                script_addr: addr(&r.host, r.script_port).map_err(rtde_err)?,
                dashboard_addr: addr(&r.host, r.dashboard_port).map_err(rtde_err)?,
                scene_reset_command: c.episode.scene_reset_command.clone(),
                io_timeout: Duration::from_secs(3),
            },
        })
    }

    /// Rate at which the robot's `timestamp` advances against the wall
    /// clock (robot s per wall s), from the receive times of the packets
    /// over `window` (the first one awaited up to `first_timeout`). `None`:
    /// no packets, or the timestamp did not advance (a paused or lockstep
    /// simulator). Cold: blocks for `window`.
    pub fn measure_time_scale(&mut self, window: Duration, first_timeout: Duration) -> Option<f64> {
        let first = self.client.wait_newer(0, &mut self.raw, first_timeout)?;
        let (ts0, rx0) = (self.raw.timestamp, first.received);
        std::thread::sleep(window);
        let last = self.client.latest(&mut self.raw)?;
        let (ts1, rx1) = (self.raw.timestamp, last.received);
        let wall = rx1.duration_since(rx0).as_secs_f64();
        let robot = ts1 - ts0;
        (wall > 0.0 && robot.is_finite() && robot > 0.0).then(|| robot / wall)
    }

    /// Data packages received so far.
    pub fn packets(&self) -> u64 {
        self.client.packets()
    }

    /// Sets the time scale the heartbeat thread refreshes at
    /// (`heartbeat_hz` × `time_scale` in wall time).
    pub fn set_time_scale(&self, time_scale: f64) {
        self.shared.hb_period_ns.store(
            heartbeat_period_ns(self.heartbeat_hz, time_scale),
            Ordering::Relaxed,
        );
    }

    /// The rendered servo program.
    pub fn script(&self) -> &str {
        &self.cold.script
    }

    /// Sends one line to the dashboard and returns the reply line (cold).
    pub fn dashboard(&self, line: &str) -> Result<String, RobotRequestError> {
        self.cold.dashboard(line)
    }
}

impl RtdeColdIo {
    /// Sends one line to the dashboard and returns the reply line (cold).
    pub fn dashboard(&self, line: &str) -> Result<String, RobotRequestError> {
        dashboard_request(self.dashboard_addr, line, self.io_timeout)
    }
}

/// One dashboard request: connect, read the greeting, send `line`, read the reply.
pub fn dashboard_request(
    addr: SocketAddr,
    line: &str,
    timeout: Duration,
) -> Result<String, RobotRequestError> {
    let err = |reason: String| RobotRequestError {
        what: "dashboard",
        reason: format!("{line:?}: {reason}"),
    };
    let s = TcpStream::connect_timeout(&addr, timeout).map_err(|e| err(e.to_string()))?;
    s.set_read_timeout(Some(timeout))
        .map_err(|e| err(e.to_string()))?;
    let mut r = BufReader::new(s.try_clone().map_err(|e| err(e.to_string()))?);
    let mut greeting = String::new();
    r.read_line(&mut greeting)
        .map_err(|e| err(format!("greeting: {e}")))?;
    (&s).write_all(format!("{line}\n").as_bytes())
        .map_err(|e| err(e.to_string()))?;
    let mut reply = String::new();
    r.read_line(&mut reply)
        .map_err(|e| err(format!("reply: {e}")))?;
    Ok(reply.trim_end().to_string())
}

/// Uploads a program to the script port (cold).
pub fn upload_script(
    addr: SocketAddr,
    script: &str,
    timeout: Duration,
) -> Result<(), RobotRequestError> {
    let err = |reason: String| RobotRequestError {
        what: "script upload",
        reason: format!("{addr}: {reason}"),
    };
    let mut s = TcpStream::connect_timeout(&addr, timeout).map_err(|e| err(e.to_string()))?;
    s.set_write_timeout(Some(timeout))
        .map_err(|e| err(e.to_string()))?;
    s.write_all(script.as_bytes())
        .map_err(|e| err(e.to_string()))?;
    if !script.ends_with('\n') {
        s.write_all(b"\n").map_err(|e| err(e.to_string()))?;
    }
    s.flush().map_err(|e| err(e.to_string()))?;
    let _ = s.shutdown(std::net::Shutdown::Write);
    Ok(())
}

fn snapshot(raw: &RobotState, out: &mut RobotSnapshot, seq: u64, age_ns: u64) {
    out.valid = true;
    out.packet_seq = seq;
    out.age_ns = age_ns;
    out.timestamp = raw.timestamp;
    out.tcp_pose = raw.actual_TCP_pose;
    out.tcp_speed = raw.actual_TCP_speed;
    out.tcp_force = raw.actual_TCP_force;
    out.q = raw.actual_q;
    out.qd = raw.actual_qd;
    out.robot_mode = raw.robot_mode;
    out.safety_mode = raw.safety_mode;
    out.runtime_state = raw.runtime_state;
    out.digital_inputs = raw.actual_digital_input_bits;
    out.program_heartbeat = sc::PROGRAM_HEARTBEAT.get(raw);
    out.program_state = sc::PROGRAM_STATE.get(raw);
    out.accepted_seq = sc::ACCEPTED_SEQ.get(raw);
    out.force_limited = sc::FORCE_LIMITED.get(raw);
    out.gripper_opening = sc::GRIPPER_MEASURED.get(raw);
    out.lockstep_rate_hz = sc::LOCKSTEP_RATE.get(raw);
}

impl RobotIo for RtdeRobot {
    fn read(&mut self, out: &mut RobotSnapshot) {
        match self.client.latest(&mut self.raw) {
            Some(s) => {
                let age = s.received.elapsed().as_nanos() as u64;
                snapshot(&self.raw, out, s.seq, age);
                out.pose_violations = self.shared.violations.load(Ordering::SeqCst);
                out.pose_violation_xyz = *lock(&self.shared.violation_xyz);
            }
            None => out.valid = false,
        }
    }

    fn write(&mut self, cmd: &RobotCommand) -> Result<(), RobotWriteError> {
        let mut i = lock(&self.shared.inputs);
        for k in 0..6 {
            sc::TARGET_POSE[k].set(&mut i, cmd.target_pose[k]);
            sc::HOME_Q[k].set(&mut i, cmd.home_q[k]);
        }
        sc::GRIPPER_TARGET.set(&mut i, cmd.gripper);
        sc::TRACK_MAX.set(&mut i, cmd.track_max);
        sc::FORCE_LIMIT.set(&mut i, cmd.force_limit);
        if self.shared.violations.load(Ordering::SeqCst) > cmd.pose_ack {
            // The pose watch holds until an accepted clear acknowledges it.
            sc::MODE.set(&mut i, sc::Mode::Hold as i32);
            sc::COMMAND_SEQ.set(&mut i, self.shared.override_seq.load(Ordering::SeqCst));
        } else {
            sc::MODE.set(&mut i, cmd.mode as i32);
            sc::COMMAND_SEQ.set(&mut i, cmd.cmd_seq);
        }
        sc::CONTROLLER_TICK.set(&mut i, cmd.tick);
        let hb = sc::PC_HEARTBEAT.get(&i).wrapping_add(1);
        sc::PC_HEARTBEAT.set(&mut i, hb);
        self.client
            .send(self.input, &i)
            .map_err(|_| RobotWriteError::Link)
    }

    fn wait_robot_time(&mut self, t_s: f64, wall_timeout_ns: u64) -> bool {
        let deadline = Instant::now() + Duration::from_nanos(wall_timeout_ns);
        // The newest package first: the one that reaches `t_s` may have
        // arrived since the caller's read. Waiting only for packages newer
        // than the count taken now would then wait for one that never comes
        // (a lockstep simulator sends nothing more until the next tick) and
        // stall the whole `robot_clock_timeout` (2.0 s, about once per
        // 2 000 lockstep env steps in `python/bench`).
        let mut after = match self.client.latest(&mut self.raw) {
            Some(_) if self.raw.timestamp >= t_s => return true,
            Some(s) => s.seq,
            None => 0,
        };
        loop {
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            match self.client.wait_newer(after, &mut self.raw, deadline - now) {
                Some(s) => {
                    if self.raw.timestamp >= t_s {
                        return true;
                    }
                    after = s.seq;
                }
                None => return false,
            }
        }
    }

    fn cold_io(&self) -> Option<Box<dyn ColdIo + Send>> {
        Some(Box::new(self.cold.clone()))
    }
}

impl ColdIo for RtdeRobot {
    fn unlock_protective_stop(&mut self) -> Result<bool, RobotRequestError> {
        self.cold.unlock_protective_stop()
    }

    fn upload_program(&mut self) -> Result<(), RobotRequestError> {
        self.cold.upload_program()
    }

    fn reset_scene(&mut self) -> Result<(), RobotRequestError> {
        self.cold.reset_scene()
    }
}

impl ColdIo for RtdeColdIo {
    fn unlock_protective_stop(&mut self) -> Result<bool, RobotRequestError> {
        let reply = self.dashboard("unlock protective stop")?;
        let l = reply.to_ascii_lowercase();
        if l.contains("releasing") {
            let _ = self.dashboard("close safety popup");
            return Ok(true);
        }
        if l.contains("not in protective stop") {
            return Ok(true);
        }
        if l.contains("cannot unlock") {
            return Ok(false);
        }
        Err(RobotRequestError {
            what: "unlock protective stop",
            reason: reply,
        })
    }

    fn upload_program(&mut self) -> Result<(), RobotRequestError> {
        upload_script(self.script_addr, &self.script, self.io_timeout)
    }

    fn reset_scene(&mut self) -> Result<(), RobotRequestError> {
        let reply = self.dashboard(&self.scene_reset_command)?;
        let l = reply.to_ascii_lowercase();
        if l.contains("fail")
            || l.contains("error")
            || l.contains("unknown")
            || l.contains("not understood")
        {
            return Err(RobotRequestError {
                what: "scene reset",
                reason: reply,
            });
        }
        Ok(())
    }
}

impl Drop for RtdeRobot {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.hb_thread.take() {
            let _ = t.join();
        }
        if let Some(t) = self.watch_thread.take() {
            let _ = t.join();
        }
    }
}
