//! The loop's two boundaries, as small traits so the loop can be tested with
//! fakes: [`RobotIo`] (RTDE + script + dashboard; real one in
//! [`crate::rtde_io`]) and [`Bus`] (iceoryx2; real one in [`crate::shm_bus`]).
//! The hot methods take caller-owned buffers and must not allocate.

use s2s_rtde::servo_contract::Mode;
use s2s_shm::{Action, Command, CommandResult, ControllerStatus, Observation, StepRecord};

/// What the loop needs of the robot state (fixed size, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotSnapshot {
    /// Any state received yet.
    pub valid: bool,
    /// Count of RTDE packets received (changes when a new one arrived).
    pub packet_seq: u64,
    /// Wall age of the sample when read, ns.
    pub age_ns: u64,
    /// RTDE `timestamp`, s.
    pub timestamp: f64,
    /// actual_TCP_pose.
    pub tcp_pose: [f64; 6],
    /// actual_TCP_speed.
    pub tcp_speed: [f64; 6],
    /// actual_TCP_force.
    pub tcp_force: [f64; 6],
    /// actual_q.
    pub q: [f64; 6],
    /// actual_qd.
    pub qd: [f64; 6],
    /// robot_mode as received ([`s2s_rtde::ur_codes::RobotMode`] code; a
    /// robot may send one the list does not name).
    pub robot_mode: i32,
    /// safety_mode as received ([`s2s_rtde::ur_codes::SafetyMode`] code).
    pub safety_mode: i32,
    /// runtime_state as received ([`s2s_rtde::ur_codes::RuntimeState`] code).
    pub runtime_state: u32,
    /// actual_digital_input_bits.
    pub digital_inputs: u64,
    /// output_int 24.
    pub program_heartbeat: i32,
    /// output_int 25 ([`s2s_rtde::servo_contract::ProgramState`] code).
    pub program_state: i32,
    /// output_int 26.
    pub accepted_seq: i32,
    /// output_int 27: program cycles in which the force limit acted.
    pub force_limited: i32,
    /// output_double 24.
    pub gripper_opening: f64,
    /// output_double 25: a lockstep simulator's fixed control rate, Hz (0:
    /// none, it takes ours; always 0 on a robot).
    pub lockstep_rate_hz: f64,
    /// Times the robot side's pose watch (every RTDE packet) saw the
    /// measured TCP leave box ∩ reach by more than the margin (monotonic;
    /// 0 for robots without one).
    pub pose_violations: u64,
    /// The measured TCP of the last such violation.
    pub pose_violation_xyz: [f64; 3],
}

/// What the loop writes to the robot each tick (the PC heartbeat is added by
/// the writer, which refreshes it independently of the tick).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotCommand {
    /// input_int 25.
    pub mode: Mode,
    /// input_int 26.
    pub cmd_seq: i32,
    /// input_double 24–29.
    pub target_pose: [f64; 6],
    /// input_double 30.
    pub gripper: f64,
    /// input_double 31–36.
    pub home_q: [f64; 6],
    /// input_double 37.
    pub track_max: f64,
    /// input_double 39: the contact-force limit, N (0: off).
    pub force_limit: f64,
    /// input_int 27.
    pub tick: i32,
    /// Pose violations acknowledged by an operator clear: while the robot
    /// side has seen more, it holds the arm whatever `mode` says.
    pub pose_ack: u64,
}

impl RobotCommand {
    /// Whether every number it writes is finite.
    pub fn is_finite(&self) -> bool {
        self.target_pose.iter().all(|v| v.is_finite())
            && self.home_q.iter().all(|v| v.is_finite())
            && self.gripper.is_finite()
            && self.track_max.is_finite()
            && self.force_limit.is_finite()
    }
}

/// Writing the inputs failed (small, `Copy`: hot path).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RobotWriteError {
    /// The RTDE link is down.
    #[error("RTDE link down")]
    Link,
}

/// A cold-path robot request failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what}: {reason}")]
pub struct RobotRequestError {
    /// What was attempted.
    pub what: &'static str,
    /// Why it failed.
    pub reason: String,
}

/// The robot side's cold-path requests (dashboard, script port). They may
/// block for seconds (3 s timeouts), so the runner carries them out on a
/// worker thread when the robot offers a handle ([`RobotIo::cold_io`]).
pub trait ColdIo {
    /// One attempt to unlock a protective stop through the dashboard.
    /// `Ok(false)`: refused for now (UR refuses within 5 s of the stop) —
    /// the loop keeps ticking and retries, so robot time moves on even in
    /// lockstep.
    fn unlock_protective_stop(&mut self) -> Result<bool, RobotRequestError>;
    /// (Re-)upload the servo program over the script port.
    fn upload_program(&mut self) -> Result<(), RobotRequestError>;
    /// Reset the simulated scene (dashboard).
    fn reset_scene(&mut self) -> Result<(), RobotRequestError>;
}

/// The robot side.
pub trait RobotIo: ColdIo {
    /// Copies the latest state into `out` (hot; no allocation, no blocking).
    fn read(&mut self, out: &mut RobotSnapshot);
    /// Sends the command (hot; no allocation).
    fn write(&mut self, cmd: &RobotCommand) -> Result<(), RobotWriteError>;
    /// Robot-clock modes: blocks until a state with `timestamp ≥ t_s` arrived
    /// or `wall_timeout_ns` passed; true if reached.
    fn wait_robot_time(&mut self, t_s: f64, wall_timeout_ns: u64) -> bool;
    /// Cold, once at start: a handle that carries out the [`ColdIo`]
    /// requests from another thread, so that the tick keeps its period while
    /// one is outstanding. `None` (the default, the fakes): the runner calls
    /// this robot's [`ColdIo`] methods inline after the tick (deterministic
    /// with a fake clock).
    fn cold_io(&self) -> Option<Box<dyn ColdIo + Send>> {
        None
    }
}

/// Result of waiting for the action answering an observation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActionWait {
    /// The action answering the current observation, if it came in time.
    pub fresh: Option<Action>,
    /// The newest action that answered an older observation (stale/replayed).
    pub stale: Option<Action>,
    /// Wall ns from the start of the wait to the receipt of `fresh`.
    pub waited_ns: u64,
    /// The wait ended because a learner command arrived instead of an
    /// action (the command answers the observation; see `intake`).
    pub by_command: bool,
}

/// The learner side.
pub trait Bus {
    /// Publishes the observation (and notifies listeners).
    fn publish_observation(&mut self, obs: &Observation);
    /// Waits up to `timeout_ns` (wall) for an action with `obs_seq == seq`,
    /// draining everything older; a learner command ends the wait too
    /// (`by_command`). Must not busy-poll.
    fn wait_action(&mut self, seq: u64, timeout_ns: u64) -> ActionWait;
    /// Drains actions without waiting (so stale ones never pile up).
    fn drain_actions(&mut self);
    /// Publishes the step record.
    fn publish_step(&mut self, rec: &StepRecord);
    /// Publishes the status.
    fn publish_status(&mut self, st: &ControllerStatus);
    /// Takes the next pending command of the learner channel, if any.
    fn poll_command(&mut self) -> Option<Command>;
    /// Publishes the answer to a command (learner channel or operator
    /// socket).
    fn publish_result(&mut self, res: &CommandResult);
}
