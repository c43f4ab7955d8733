//! The controller's state machine and per-tick logic, free of I/O: the
//! runner ([`crate::runner`]) feeds it the robot snapshot, commands and the
//! action wait result, and writes out what it returns. Deterministic for a
//! given input sequence and clock (tests drive it with fakes).
//!
//! States (`s2s_shm::ControllerState`):
//! - `Starting` → `Hold` once the robot is healthy and the program heartbeat moves.
//! - `Hold` ⇄ `Servo`: a fresh action (answering the current observation)
//!   servos; none by the deadline, or a stale one, holds (mode 0) and the
//!   target is re-seeded from the measured pose before the next servo step.
//! - `Homing` → `SceneReset` → `Hold` (new episode) on a reset command.
//!   Homing never leaves box ∩ reach: the robot program's joint move home
//!   (mode 2) is used only when forward kinematics along its whole path
//!   stays inside; otherwise the controller first servos a planned path
//!   inside the region — straight up to a safe height (the higher of the
//!   current and the home height), across above home, down to home — every
//!   target through the safety filter, then checks the joint move again from
//!   there (refused as fault `HOME_UNSAFE` if it still leaves).
//! - any → `Fault` on a robot fault; latched: only an allowed clear-fault
//!   command moves it to `Recovering` (unlock / replay), and from there to
//!   `Hold` once healthy again. Never auto-resumes.
//! - any → `Stopped` on a stop command (mode 3); cleared like a fault.
//! - any → `Fault` (`POSE_LIMIT`) when the measured TCP leaves box ∩ reach
//!   by more than `watch_margin` (here at the tick, and on every RTDE
//!   packet in [`crate::rtde_io`]).
//!
//! Commands carry their channel: `Operator` only from the operator socket
//! ([`crate::operator`]). A pose-limit fault or an operator's Stop needs the
//! operator; a learner's clear is refused whatever `allow_learner_clear`
//! says (a pose-limit fault: unless `allow_learner_clear_pose_limit`, for
//! unattended training in a cluttered simulated scene). Every command gets a [`CommandResult`].

use s2s_shm::{
    Command, CommandKind, CommandRefusal, CommandResult, CommandSource, ControllerState,
    ControllerStatus, FaultFlags, LimitFlags, Observation, StatusFlags, StepRecord,
};

use crate::config::{ClockMode, Config, HOME_MARGIN, SceneReset};
use crate::filter::{Limits, filter, step_scale};
use crate::io::{ActionWait, RobotCommand, RobotSnapshot};
use crate::region::{PoseWatch, Region};

/// The robot's digital inputs the simulator sets (robot-contract.md).
pub mod codes {
    /// DI 0: task success.
    pub const DI_SUCCESS: u64 = 1 << 0;
    /// DI 1: scene reset done.
    pub const DI_SCENE_RESET_DONE: u64 = 1 << 1;
}
use codes::*;
use s2s_rtde::servo_contract::{Mode, ProgramState};
use s2s_rtde::ur_codes::{RobotMode, RuntimeState, SafetyMode};

/// Parameters of the core, derived from the config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreParams {
    /// Safety limits.
    pub limits: Limits,
    /// Tick rate, Hz (status only).
    pub rate_hz: f64,
    /// Action deadline, s (status only).
    pub action_deadline_s: f64,
    /// Wall age past which the state is stale, ns.
    pub stale_ns: u64,
    /// Program heartbeat timeout on the controller clock, ns.
    pub heartbeat_timeout_ns: u64,
    /// Homing timeout, ns (controller clock).
    pub home_timeout_ns: u64,
    /// Scene reset timeout, ns.
    pub scene_reset_timeout_ns: u64,
    /// Start-up / recovery timeout, ns.
    pub startup_timeout_ns: u64,
    /// Steps per episode (0: unlimited).
    pub max_steps: u32,
    /// Scene reset method.
    pub scene_reset: SceneReset,
    /// The learner may clear faults.
    pub allow_learner_clear: bool,
    /// The learner may clear pose-limit faults too (with `allow_learner_clear`).
    pub allow_learner_clear_pose_limit: bool,
    /// Fixed orientation, or measured at re-seed.
    pub orientation: Option<[f64; 3]>,
    /// Home joints.
    pub home_q: [f64; 6],
    /// track_max register value.
    pub track_max: f64,
    /// Contact-force limit register value, N (0: off).
    pub force_limit: f64,
    /// Ticks follow robot time.
    pub robot_clock: bool,
    /// TCP position at `home_q`.
    pub home_xyz: [f64; 3],
    /// Step of the planned home path, m per tick (0: the learner's limits).
    pub home_path_step: f64,
}

impl CoreParams {
    /// From a validated config.
    pub fn from_config(c: &Config) -> Self {
        let ns = |s: f64| (s * 1e9).round() as u64;
        CoreParams {
            limits: c.filter_limits(),
            rate_hz: c.timing.rate_hz,
            action_deadline_s: c.timing.action_deadline,
            stale_ns: ns(c.timing.stale_after),
            heartbeat_timeout_ns: ns(c.timing.heartbeat_timeout),
            home_timeout_ns: ns(c.episode.home_timeout),
            scene_reset_timeout_ns: ns(c.episode.scene_reset_timeout),
            startup_timeout_ns: ns(c.robot.startup_timeout),
            max_steps: c.episode.max_steps,
            scene_reset: c.episode.scene_reset,
            allow_learner_clear: c.allow_learner_clear,
            allow_learner_clear_pose_limit: c.allow_learner_clear
                && c.allow_learner_clear_pose_limit,
            orientation: c.robot.orientation,
            home_q: c.robot.home_q,
            track_max: c.robot.track_max,
            force_limit: c.limits.force_limit,
            robot_clock: c.timing.clock != ClockMode::Wall,
            home_xyz: crate::kin::tcp_xyz(&c.robot.home_q, c.robot.tcp_length),
            home_path_step: c.robot.home_path_step,
        }
    }

    /// The limits the planned home path steps under: the learner's, with
    /// the step limits replaced by `home_path_step` where it is set.
    pub fn home_limits(&self) -> crate::filter::Limits {
        let mut l = self.limits;
        if self.home_path_step > 0.0 {
            l.step_max_axis = [self.home_path_step; 3];
            l.step_max_norm = self.home_path_step;
        }
        l
    }

    /// The safe region.
    pub fn region(&self) -> Region {
        self.limits.region()
    }
}

/// Measured TCP within this of home ends the planned home path, m.
pub const HOME_ARRIVE: f64 = 0.01;
/// Homing from further than this below the home height lifts straight up
/// first (the planned path), whatever the joint move would do, m: a joint
/// move from a contact pose (a pressed button) drags the tool sideways
/// through the object: on the simulator, without the lift, every second to
/// third reset after a pressed button is a protective stop (external force
/// > 150 N) on the first homing tick.
pub const HOME_LIFT_BELOW: f64 = 0.05;
/// The planned path hands over to the joint move once the measured arm is
/// this much above `HOME_LIFT_BELOW` below home (and the move checks
/// inside), m.
pub const HOME_LIFT_CLEAR: f64 = 0.01;
/// The arm counts as still (homing done, `AtHome`) below this TCP speed,
/// m/s: the program reports `AtHome` once its *target* joints are home,
/// while the arm still follows them (by ≈ the servo's lookahead).
pub const HOME_STILL_SPEED: f64 = 0.005;
/// …and below this speed of every joint, rad/s.
pub const HOME_STILL_QD: f64 = 0.02;
/// A planned-path step shorter than this counts as no progress (the region
/// holds the target back): go on to the next waypoint, m.
const HOME_STALL: f64 = 1e-4;

/// How the controller is taking the arm home.
#[derive(Debug, Clone, Copy, PartialEq)]
enum HomePhase {
    /// The robot program's joint move (mode 2), checked safe.
    Joint,
    /// Servoing the planned in-region path (mode 1): waypoint `idx` of `way`
    /// (up, across, down to home); `idx == 3`: arrived, waiting for the
    /// measured TCP.
    Path { way: [[f64; 3]; 3], idx: usize },
}

/// The robot program's heartbeat (output_int 24) as the core has seen it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Heartbeat {
    /// No robot state yet.
    Unseen,
    /// Seen at `last` since `since_ns` but not (yet, or since a recovery)
    /// moving: the first value proves nothing, a dead program leaves a
    /// frozen counter.
    Still {
        /// The counter.
        last: i32,
        /// When it took that value (controller clock).
        since_ns: u64,
    },
    /// Moving; it last changed at `since_ns`.
    Moving {
        /// The counter.
        last: i32,
        /// When it last changed.
        since_ns: u64,
    },
}

impl Heartbeat {
    /// After seeing the counter at `hb`, now.
    fn seen(self, hb: i32, now_ns: u64) -> Self {
        match self {
            Heartbeat::Unseen => Heartbeat::Still {
                last: hb,
                since_ns: now_ns,
            },
            Heartbeat::Still { last, .. } | Heartbeat::Moving { last, .. } if hb != last => {
                Heartbeat::Moving {
                    last: hb,
                    since_ns: now_ns,
                }
            }
            same => same,
        }
    }

    /// A program restart: only a change from here on counts.
    fn restarted(self) -> Self {
        match self {
            Heartbeat::Moving { last, since_ns } => Heartbeat::Still { last, since_ns },
            other => other,
        }
    }

    /// Moving, and changed within `timeout_ns` of now.
    fn alive(self, now_ns: u64, timeout_ns: u64) -> bool {
        matches!(self, Heartbeat::Moving { since_ns, .. } if now_ns.saturating_sub(since_ns) <= timeout_ns)
    }
}

/// A cold-path request for the runner to carry out after the tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IoRequest {
    /// Nothing.
    #[default]
    None,
    /// Clear a fault: unlock a protective stop and/or re-upload the program.
    Recover {
        /// Unlock the protective stop (dashboard).
        unlock: bool,
        /// Upload the servo program again.
        upload: bool,
    },
    /// Reset the simulated scene (dashboard).
    ResetScene,
}

/// The cold-path requests: at most one queued for the runner and the one
/// its worker is running (a recover can be queued while a scene reset still
/// runs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Requests {
    queued: IoRequest,
    running: Option<IoRequest>,
}

impl Requests {
    /// Something queued or running.
    fn pending(&self) -> bool {
        self.queued != IoRequest::None || self.running.is_some()
    }
}

/// What a homing is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HomeGoal {
    /// A `Home` command: hold at home in the same episode.
    Home,
    /// A `ResetEpisode`: then the scene reset and a new episode.
    NewEpisode,
}

/// Counters published in the status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Ticks.
    pub ticks: u64,
    /// Periods skipped.
    pub missed_periods: u64,
    /// Held ticks.
    pub holds: u64,
    /// Fault entries.
    pub faults: u64,
    /// Stale actions.
    pub stale_actions: u64,
    /// Commands accepted.
    pub commands_accepted: u64,
    /// Commands refused.
    pub commands_refused: u64,
}

/// The controller core.
#[derive(Debug, Clone)]
pub struct Core {
    p: CoreParams,
    state: ControllerState,
    state_since_ns: u64,
    fault: FaultFlags,
    target: [f64; 3],
    orientation: [f64; 3],
    gripper: f64,
    seeded: bool,
    mode: Mode,
    cmd_seq: i32,
    obs_seq: u64,
    tick: u64,
    episode_id: u64,
    episode_start_tick: u64,
    episode_step: u32,
    terminal: bool,
    truncated: bool,
    last_exec: [f64; 4],
    heartbeat: Heartbeat,
    home_goal: HomeGoal,
    requests: Requests,
    counters: Counters,
    flags: LimitFlags,
    home_phase: HomePhase,
    watch: PoseWatch,
    /// Pose violations of the robot's own watch already turned into faults.
    pose_seen: u64,
    /// Acknowledged to the robot side (by an operator clear).
    pose_ack: u64,
    /// The current fault needs the operator.
    operator_latch: bool,
    /// The measured TCP of the last pose-limit fault.
    pose_fault_xyz: [f64; 3],
    /// The program's force-limit counter (output_int 27) last seen.
    force_limited_seen: i32,
}

impl Core {
    /// A core in `Starting` at controller time `now_ns`.
    pub fn new(p: CoreParams, now_ns: u64) -> Self {
        Core {
            p,
            state: ControllerState::Starting,
            state_since_ns: now_ns,
            fault: FaultFlags::EMPTY,
            target: [0.0; 3],
            orientation: p.orientation.unwrap_or([0.0; 3]),
            gripper: 0.0,
            seeded: false,
            mode: Mode::Hold,
            cmd_seq: 1,
            obs_seq: 0,
            tick: 0,
            episode_id: 1,
            episode_start_tick: 1,
            episode_step: 0,
            terminal: false,
            truncated: false,
            last_exec: [0.0; 4],
            heartbeat: Heartbeat::Unseen,
            home_goal: HomeGoal::Home,
            requests: Requests::default(),
            counters: Counters::default(),
            flags: LimitFlags::EMPTY,
            home_phase: HomePhase::Joint,
            watch: PoseWatch::new(p.region(), p.limits.watch_margin),
            pose_seen: 0,
            pose_ack: 0,
            operator_latch: false,
            pose_fault_xyz: [0.0; 3],
            force_limited_seen: 0,
        }
    }

    /// True when the current fault needs the operator.
    pub fn operator_required(&self) -> bool {
        self.operator_latch
    }

    /// The measured TCP of the last pose-limit fault.
    pub fn pose_fault_xyz(&self) -> [f64; 3] {
        self.pose_fault_xyz
    }

    /// True while homing servos the planned in-region path.
    pub fn homing_on_path(&self) -> bool {
        self.state == ControllerState::Homing && matches!(self.home_phase, HomePhase::Path { .. })
    }

    /// The current state.
    pub fn state(&self) -> ControllerState {
        self.state
    }
    /// The current (or last) fault causes.
    pub fn fault(&self) -> FaultFlags {
        self.fault
    }
    /// The counters.
    pub fn counters(&self) -> Counters {
        self.counters
    }
    /// The commanded target position.
    pub fn target(&self) -> [f64; 3] {
        self.target
    }
    /// The parameters.
    pub fn params(&self) -> &CoreParams {
        &self.p
    }
    /// Episode id and step.
    pub fn episode(&self) -> (u64, u32) {
        (self.episode_id, self.episode_step)
    }
    /// The tick counter.
    pub fn tick_count(&self) -> u64 {
        self.tick
    }
    /// True when this tick waits for an action: the episode runs (Hold or
    /// Servo) and has not ended (terminal or truncated).
    pub fn wants_action(&self) -> bool {
        matches!(self.state, ControllerState::Hold | ControllerState::Servo)
            && !self.terminal
            && !self.truncated
    }

    fn enter(&mut self, s: ControllerState, now_ns: u64) {
        if self.state != s {
            self.state = s;
            self.state_since_ns = now_ns;
        }
        if matches!(
            s,
            ControllerState::Fault | ControllerState::Stopped | ControllerState::Starting
        ) {
            self.seeded = false;
        }
    }

    fn enter_fault(&mut self, why: FaultFlags, now_ns: u64) {
        if self.state != ControllerState::Fault {
            self.counters.faults += 1;
        }
        self.fault = why;
        self.enter(ControllerState::Fault, now_ns);
    }

    /// Health of the robot: the empty set when motion may be streamed.
    pub fn health(&self, now_ns: u64, r: &RobotSnapshot) -> FaultFlags {
        let mut f = FaultFlags::EMPTY;
        if !r.valid || r.age_ns > self.p.stale_ns {
            f.insert(FaultFlags::STATE_STALE);
            return f;
        }
        if RobotMode::from_code(r.robot_mode) != Some(RobotMode::Running) {
            f.insert(FaultFlags::ROBOT_MODE);
        }
        if !SafetyMode::from_code(r.safety_mode).is_some_and(SafetyMode::allows_motion) {
            f.insert(FaultFlags::SAFETY_MODE);
        }
        if RuntimeState::from_code(r.runtime_state) != Some(RuntimeState::Playing) {
            f.insert(FaultFlags::PROGRAM_NOT_RUNNING);
        }
        if !self.heartbeat.alive(now_ns, self.p.heartbeat_timeout_ns) {
            f.insert(FaultFlags::HEARTBEAT_LOST);
        }
        if r.program_state == ProgramState::Fault as i32 {
            f.insert(FaultFlags::PROGRAM_FAULT);
        }
        if !r.tcp_pose.iter().all(|x| x.is_finite()) {
            f.insert(FaultFlags::STATE_STALE);
        }
        f
    }

    /// Applies one command (call before [`Core::begin_tick`], once per
    /// pending command) that arrived on `channel` (`Operator`: the operator
    /// socket; `Learner`: the learner channel, whatever the command claims).
    /// Returns the answer to publish.
    pub fn command(
        &mut self,
        c: &Command,
        channel: CommandSource,
        r: &RobotSnapshot,
        now_ns: u64,
    ) -> CommandResult {
        let res = self.apply_command(c, channel, r, now_ns);
        if res.is_ok() {
            self.counters.commands_accepted += 1;
        } else {
            self.counters.commands_refused += 1;
        }
        CommandResult {
            seq: c.seq,
            tick: self.tick + 1,
            kind: c.kind,
            source: channel as u32,
            accepted: res.is_ok() as u32,
            reason: res.err().unwrap_or_default() as u32,
            state: self.state as u32,
            _pad: 0,
        }
    }

    /// A refusal without applying anything (a full queue), counted.
    pub fn refuse(
        &mut self,
        c: &Command,
        channel: CommandSource,
        why: CommandRefusal,
    ) -> CommandResult {
        self.counters.commands_refused += 1;
        CommandResult {
            seq: c.seq,
            tick: self.tick + 1,
            kind: c.kind,
            source: channel as u32,
            accepted: 0,
            reason: why as u32,
            state: self.state as u32,
            _pad: 0,
        }
    }

    fn apply_command(
        &mut self,
        c: &Command,
        channel: CommandSource,
        r: &RobotSnapshot,
        now_ns: u64,
    ) -> Result<(), CommandRefusal> {
        let kind = CommandKind::from_u32(c.kind).ok_or(CommandRefusal::UnknownKind)?;
        let claimed = CommandSource::from_u32(c.source).ok_or(CommandRefusal::UnknownSource)?;
        if channel == CommandSource::Learner && claimed == CommandSource::Operator {
            return Err(CommandRefusal::OperatorChannelOnly);
        }
        use ControllerState as S;
        match kind {
            CommandKind::Stop => {
                if channel == CommandSource::Operator {
                    self.operator_latch = true;
                }
                if self.state != S::Stopped {
                    self.fault = FaultFlags::STOP_COMMAND;
                }
                self.enter(S::Stopped, now_ns);
                Ok(())
            }
            CommandKind::ResetEpisode | CommandKind::Home => match self.state {
                S::Hold | S::Servo | S::Homing | S::SceneReset => {
                    self.home_goal = if kind == CommandKind::ResetEpisode {
                        HomeGoal::NewEpisode
                    } else {
                        HomeGoal::Home
                    };
                    self.enter(S::Homing, now_ns);
                    self.state_since_ns = now_ns;
                    self.seeded = false;
                    self.plan_home(r);
                    Ok(())
                }
                _ => Err(CommandRefusal::NotAllowedInState),
            },
            CommandKind::ClearFault => {
                if channel == CommandSource::Learner {
                    if self.operator_latch {
                        return Err(CommandRefusal::OperatorRequired);
                    }
                    if !self.p.allow_learner_clear {
                        return Err(CommandRefusal::LearnerClearNotAllowed);
                    }
                }
                if !matches!(self.state, S::Fault | S::Stopped) {
                    return Err(CommandRefusal::NotInFault);
                }
                // An emergency stop or a robot that is not powered and
                // running is not ours to clear: the fault is not gone.
                if r.valid
                    && (RobotMode::from_code(r.robot_mode) != Some(RobotMode::Running)
                        || !SafetyMode::from_code(r.safety_mode)
                            .is_some_and(SafetyMode::recoverable))
                {
                    return Err(CommandRefusal::RobotNotRecoverable);
                }
                if !r.valid || r.age_ns > self.p.stale_ns {
                    return Err(CommandRefusal::StateStale);
                }
                if channel == CommandSource::Operator {
                    self.operator_latch = false;
                }
                // An accepted clear (the operator's, or the learner's where
                // `allow_learner_clear_pose_limit` let it through the latch
                // check above) releases the robot side's pose-limit hold
                // too; it re-arms once the TCP is back inside. (Left on,
                // every later write stays held and the homing after the
                // clear times out.)
                self.pose_ack = self.pose_seen;
                let unlock = r.safety_mode == SafetyMode::ProtectiveStop.code();
                let upload = self.state == S::Stopped
                    || r.runtime_state != RuntimeState::Playing.code()
                    || self.fault.intersects(
                        FaultFlags::HEARTBEAT_LOST
                            | FaultFlags::PROGRAM_NOT_RUNNING
                            | FaultFlags::PROGRAM_FAULT
                            | FaultFlags::STARTUP,
                    );
                self.requests.queued = if unlock || upload {
                    IoRequest::Recover { unlock, upload }
                } else {
                    IoRequest::None
                };
                self.heartbeat = self.heartbeat.restarted();
                self.enter(S::Recovering, now_ns);
                Ok(())
            }
        }
    }

    /// Chooses how to go home from the robot state `r`: the joint move if it
    /// stays inside the region along its path, else the planned path.
    fn plan_home(&mut self, r: &RobotSnapshot) {
        let region = self.p.region();
        let p = if r.valid && r.tcp_pose[..3].iter().all(|x| x.is_finite()) {
            [r.tcp_pose[0], r.tcp_pose[1], r.tcp_pose[2]]
        } else {
            self.target
        };
        let h = self.p.home_xyz;
        let high = p[2] >= h[2] - HOME_LIFT_BELOW;
        let joint_ok = r.valid
            && high
            && region
                .check_home_move(&r.q, &self.p.home_q, HOME_MARGIN)
                .is_ok();
        if joint_ok {
            self.home_phase = HomePhase::Joint;
            return;
        }
        let zs = p[2].max(h[2]).clamp(region.lo[2], region.hi[2]);
        // The two via points moved into the region the filter commands
        // targets into: straight above a point near the wall's corner can be
        // out of the arm's reach, and a via point the filter cannot reach
        // would leave the path creeping along the reach bound until the
        // homing timeout.
        let inner = region.inset(crate::filter::TARGET_INSET);
        let up = inner.project([p[0], p[1], zs], h).0;
        let across = inner.project([h[0], h[1], zs], h).0;
        self.home_phase = HomePhase::Path {
            way: [up, across, h],
            idx: 0,
        };
    }

    fn pose_fault(&mut self, at: [f64; 3], now_ns: u64) {
        if !self.p.allow_learner_clear_pose_limit {
            self.operator_latch = true;
        }
        self.pose_fault_xyz = at;
        if matches!(
            self.state,
            ControllerState::Fault | ControllerState::Stopped
        ) {
            self.fault.insert(FaultFlags::POSE_LIMIT);
        } else {
            self.enter_fault(FaultFlags::POSE_LIMIT, now_ns);
        }
    }

    /// Phase 1 of a tick: health, state transitions, episode flags; returns
    /// the observation to publish. `now_ns` is on the controller clock.
    pub fn begin_tick(&mut self, now_ns: u64, r: &RobotSnapshot) -> Observation {
        use ControllerState as S;
        self.tick += 1;
        self.counters.ticks += 1;
        self.flags = LimitFlags::EMPTY;
        if r.valid {
            self.heartbeat = self.heartbeat.seen(r.program_heartbeat, now_ns);
            // The program's force limit acted since the last tick (its
            // counter restarts with the program: any change counts).
            if r.force_limited != self.force_limited_seen {
                self.force_limited_seen = r.force_limited;
                if r.force_limited != 0 {
                    self.flags.insert(LimitFlags::FORCE_LIMITED);
                }
            }
        }
        if r.valid {
            if r.pose_violations > self.pose_seen {
                self.pose_seen = r.pose_violations;
                self.pose_fault(r.pose_violation_xyz, now_ns);
            }
            let p = [r.tcp_pose[0], r.tcp_pose[1], r.tcp_pose[2]];
            if self.watch.observe(p) {
                self.pose_fault(p, now_ns);
            }
        }
        let health = self.health(now_ns, r);
        let in_state = now_ns.saturating_sub(self.state_since_ns);
        match self.state {
            S::Starting => {
                if health.is_empty() {
                    self.enter(S::Hold, now_ns);
                } else if in_state > self.p.startup_timeout_ns {
                    self.enter_fault(health | FaultFlags::STARTUP, now_ns);
                }
            }
            S::Recovering => {
                if !self.requests.pending() && health.is_empty() {
                    self.fault = FaultFlags::EMPTY;
                    self.enter(S::Hold, now_ns);
                } else if in_state > self.p.startup_timeout_ns {
                    self.requests.queued = IoRequest::None;
                    self.enter_fault(health, now_ns);
                }
            }
            S::Hold | S::Servo | S::Homing | S::SceneReset => {
                if !health.is_empty() {
                    self.enter_fault(health, now_ns);
                }
            }
            S::Fault | S::Stopped => {}
        }
        match self.state {
            S::Homing => {
                // Lifted clear: once the measured arm is high enough for the
                // joint move (`plan_home`'s own rule, with HOME_LIFT_CLEAR
                // to spare) and that move checks inside the region, the rest
                // of the path is the joint move; else the path goes on.
                if let HomePhase::Path { idx: 0 | 1, .. } = self.home_phase {
                    let h = self.p.home_xyz;
                    if r.valid
                        && r.tcp_pose[2] >= h[2] - HOME_LIFT_BELOW + HOME_LIFT_CLEAR
                        && self
                            .p
                            .region()
                            .check_home_move(&r.q, &self.p.home_q, HOME_MARGIN)
                            .is_ok()
                    {
                        self.home_phase = HomePhase::Joint;
                    }
                }
                if let HomePhase::Path { idx: 3, .. } = self.home_phase {
                    let h = self.p.home_xyz;
                    let d = (0..3)
                        .map(|i| (r.tcp_pose[i] - h[i]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    if r.valid && d < HOME_ARRIVE {
                        match self
                            .p
                            .region()
                            .check_home_move(&r.q, &self.p.home_q, HOME_MARGIN)
                        {
                            Ok(()) => self.home_phase = HomePhase::Joint,
                            Err(at) => {
                                self.pose_fault_xyz = at;
                                self.enter_fault(FaultFlags::HOME_UNSAFE, now_ns);
                            }
                        }
                    }
                }
                // AtHome from the program means its target joints are
                // home; the episode starts only once the measured arm is
                // there too and still, so the first servo step of the new
                // episode is taken from where the arm stays.
                let at_home = self.home_phase == HomePhase::Joint
                    && r.accepted_seq == self.cmd_seq
                    && self.mode == Mode::MoveHome
                    && r.program_state == ProgramState::AtHome as i32
                    && self.arm_at_home_and_still(r);
                if self.state != S::Homing {
                    // Refused the joint move above (HOME_UNSAFE).
                } else if at_home {
                    match self.home_goal {
                        HomeGoal::NewEpisode => {
                            self.enter(S::SceneReset, now_ns);
                            if self.p.scene_reset == SceneReset::Dashboard {
                                self.requests.queued = IoRequest::ResetScene;
                            }
                        }
                        HomeGoal::Home => self.enter(S::Hold, now_ns),
                    }
                } else if in_state > self.p.home_timeout_ns {
                    self.enter_fault(FaultFlags::RESET_TIMEOUT, now_ns);
                }
            }
            S::SceneReset => {
                let done = match self.p.scene_reset {
                    SceneReset::Dashboard => !self.requests.pending(),
                    SceneReset::Di1 => r.digital_inputs & DI_SCENE_RESET_DONE != 0,
                };
                // The first snapshot after the reset reply may still be from
                // before it, with the previous episode's latched success on
                // DI 0: a new episode starts only once DI 0 reads clear, or it
                // would begin already terminal.
                if done && r.digital_inputs & DI_SUCCESS == 0 {
                    self.new_episode();
                    self.enter(S::Hold, now_ns);
                } else if in_state > self.p.scene_reset_timeout_ns {
                    self.enter_fault(FaultFlags::RESET_TIMEOUT, now_ns);
                }
            }
            _ => {}
        }

        let active = matches!(self.state, S::Hold | S::Servo);
        if active {
            if r.digital_inputs & DI_SUCCESS != 0 {
                self.terminal = true;
            }
            self.episode_step = (self.tick - self.episode_start_tick) as u32;
            if self.p.max_steps > 0 && self.episode_step >= self.p.max_steps {
                self.truncated = true;
            }
        }

        self.obs_seq += 1;
        let mut status = StatusFlags::EMPTY;
        match self.state {
            S::Servo => status.insert(StatusFlags::SERVOING),
            S::Hold => status.insert(StatusFlags::HOLDING),
            S::Fault | S::Recovering | S::Starting => status.insert(StatusFlags::FAULT),
            S::Stopped => status.insert(StatusFlags::STOPPED | StatusFlags::FAULT),
            S::Homing | S::SceneReset => status.insert(StatusFlags::RESETTING),
        }
        if health.contains(FaultFlags::STATE_STALE) {
            status.insert(StatusFlags::STATE_STALE);
        }
        if self.p.allow_learner_clear {
            status.insert(StatusFlags::LEARNER_MAY_CLEAR);
        }
        if self.p.robot_clock {
            status.insert(StatusFlags::ROBOT_CLOCK);
        }
        if self.operator_latch {
            status.insert(StatusFlags::OPERATOR_REQUIRED);
        }
        Observation {
            seq: self.obs_seq,
            tick: self.tick,
            robot_time_s: r.timestamp,
            mono_ns: 0,
            episode_id: self.episode_id,
            episode_step: self.episode_step,
            status_flags: status.0,
            tcp_pose: r.tcp_pose,
            tcp_speed: r.tcp_speed,
            tcp_force: r.tcp_force,
            q: r.q,
            qd: r.qd,
            target_xyz: self.target,
            gripper_opening: r.gripper_opening,
            reward: if self.terminal { 1.0 } else { 0.0 },
            last_action: self.last_exec,
            terminal: self.terminal as u8,
            truncated: self.truncated as u8,
            state: self.state as u8,
            _pad: [0; 5],
        }
    }

    /// The measured TCP within [`HOME_ARRIVE`] of home, the TCP slower
    /// than [`HOME_STILL_SPEED`] and every joint slower than
    /// [`HOME_STILL_QD`].
    fn arm_at_home_and_still(&self, r: &RobotSnapshot) -> bool {
        let h = self.p.home_xyz;
        let d = (0..3)
            .map(|i| (r.tcp_pose[i] - h[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let v = (0..3).map(|i| r.tcp_speed[i].powi(2)).sum::<f64>().sqrt();
        r.valid
            && d < HOME_ARRIVE
            && v < HOME_STILL_SPEED
            && r.qd.iter().all(|w| w.abs() < HOME_STILL_QD)
    }

    /// One tick of homing: the joint move (mode 2), or the next target
    /// along the planned path (mode 1) through the safety filter.
    fn home_step(&mut self, r: &RobotSnapshot) -> Mode {
        let HomePhase::Path { way, mut idx } = self.home_phase else {
            return Mode::MoveHome;
        };
        if !self.seeded {
            self.reseed(r);
        }
        self.flags.insert(LimitFlags::HOME_PATH);
        let l = &self.p.home_limits();
        let wp = way[idx.min(2)];
        let mut d = [
            wp[0] - self.target[0],
            wp[1] - self.target[1],
            wp[2] - self.target[2],
        ];
        let k = step_scale(d, l.step_max_axis, l.step_max_norm) * (1.0 - 1e-12);
        d = [d[0] * k, d[1] * k, d[2] * k];
        let f = filter(
            l,
            self.target,
            self.gripper,
            [d[0], d[1], d[2], self.gripper],
        );
        self.flags.insert(f.flags);
        self.target = f.target;
        self.last_exec = [f.delta[0], f.delta[1], f.delta[2], f.gripper];
        let moved = (f.delta[0].powi(2) + f.delta[1].powi(2) + f.delta[2].powi(2)).sqrt();
        let left = ((wp[0] - f.target[0]).powi(2)
            + (wp[1] - f.target[1]).powi(2)
            + (wp[2] - f.target[2]).powi(2))
        .sqrt();
        if idx < 3 && (left < 1e-6 || moved < HOME_STALL) {
            idx += 1;
        }
        self.home_phase = HomePhase::Path { way, idx };
        Mode::Servo
    }

    fn new_episode(&mut self) {
        self.episode_id += 1;
        self.episode_start_tick = self.tick;
        self.episode_step = 0;
        self.terminal = false;
        self.truncated = false;
        self.last_exec = [0.0, 0.0, 0.0, self.gripper];
    }

    fn reseed(&mut self, r: &RobotSnapshot) {
        self.target = [r.tcp_pose[0], r.tcp_pose[1], r.tcp_pose[2]];
        if self.p.orientation.is_none() {
            self.orientation = [r.tcp_pose[3], r.tcp_pose[4], r.tcp_pose[5]];
        }
        self.gripper = r
            .gripper_opening
            .clamp(self.p.limits.gripper_min, self.p.limits.gripper_max);
        self.seeded = true;
        self.flags.insert(LimitFlags::RESEEDED);
    }

    /// Phase 2 of a tick: applies the action (or holds), returns the robot
    /// command and the step record (timing fields left for the runner).
    pub fn finish_tick(
        &mut self,
        r: &RobotSnapshot,
        wait: &ActionWait,
    ) -> (RobotCommand, StepRecord) {
        use ControllerState as S;
        let mut proposed = [0.0; 4];
        let (mut action_seq, mut policy) = (0, 0);
        if let Some(a) = wait.fresh.or(wait.stale) {
            proposed = [a.delta_xyz[0], a.delta_xyz[1], a.delta_xyz[2], a.gripper];
            action_seq = a.obs_seq;
            policy = a.policy_version;
        }
        if wait.fresh.is_none() && wait.stale.is_some() {
            self.flags.insert(LimitFlags::STALE_ACTION);
            self.counters.stale_actions += 1;
        }
        let mode = match self.state {
            S::Hold | S::Servo => {
                if self.wants_action() && wait.fresh.is_some() {
                    if !self.seeded {
                        self.reseed(r);
                    }
                    let f = filter(&self.p.limits, self.target, self.gripper, proposed);
                    self.flags.insert(f.flags);
                    self.target = f.target;
                    self.gripper = f.gripper;
                    self.last_exec = [f.delta[0], f.delta[1], f.delta[2], f.gripper];
                    self.state = S::Servo;
                    Mode::Servo
                } else {
                    self.flags.insert(LimitFlags::HOLD);
                    if !self.wants_action() {
                        self.flags.insert(LimitFlags::EPISODE_ENDED);
                    }
                    self.counters.holds += 1;
                    self.seeded = false;
                    self.state = S::Hold;
                    self.last_exec = [0.0, 0.0, 0.0, self.gripper];
                    Mode::Hold
                }
            }
            S::Homing => {
                self.flags.insert(LimitFlags::RESETTING);
                self.home_step(r)
            }
            S::SceneReset => {
                self.flags.insert(LimitFlags::RESETTING);
                Mode::Hold
            }
            S::Stopped => {
                self.flags.insert(LimitFlags::FAULT);
                Mode::StopProgram
            }
            S::Fault | S::Recovering | S::Starting => {
                self.flags.insert(LimitFlags::FAULT);
                self.seeded = false;
                Mode::Hold
            }
        };
        if mode != self.mode {
            self.mode = mode;
            self.cmd_seq = self.cmd_seq.wrapping_add(1);
        }
        // While not servoing, the target registers carry the measured pose
        // (and the internal target follows it) so nothing stale is ever
        // left to jump to; and the filter is left unseeded, so the first
        // servo tick after any non-servo tick (hold, fault, the joint move
        // home, the scene reset) steps from the pose measured at that tick
        // and says RESEEDED.
        if mode != Mode::Servo {
            self.seeded = false;
        }
        let pose = if mode == Mode::Servo {
            [
                self.target[0],
                self.target[1],
                self.target[2],
                self.orientation[0],
                self.orientation[1],
                self.orientation[2],
            ]
        } else {
            if r.valid && r.tcp_pose.iter().all(|x| x.is_finite()) {
                self.target = [r.tcp_pose[0], r.tcp_pose[1], r.tcp_pose[2]];
            }
            if r.valid && r.tcp_pose.iter().all(|x| x.is_finite()) {
                r.tcp_pose
            } else {
                [
                    self.target[0],
                    self.target[1],
                    self.target[2],
                    self.orientation[0],
                    self.orientation[1],
                    self.orientation[2],
                ]
            }
        };
        let cmd = RobotCommand {
            mode,
            cmd_seq: self.cmd_seq,
            target_pose: pose,
            gripper: self.gripper,
            home_q: self.p.home_q,
            track_max: self.p.track_max,
            force_limit: self.p.force_limit,
            tick: self.tick as i32,
            pose_ack: self.pose_ack,
        };
        let rec = StepRecord {
            tick: self.tick,
            obs_seq: self.obs_seq,
            action_obs_seq: action_seq,
            policy_version: policy,
            episode_id: self.episode_id,
            episode_step: self.episode_step,
            limit_flags: self.flags.0,
            proposed,
            executed: if mode == Mode::Servo {
                self.last_exec
            } else {
                [0.0, 0.0, 0.0, self.gripper]
            },
            target_xyz: self.target,
            measured_xyz: [r.tcp_pose[0], r.tcp_pose[1], r.tcp_pose[2]],
            state: self.state as u8,
            ..Default::default()
        };
        (cmd, rec)
    }

    /// The finite check of everything the tick writes. A command with a
    /// NaN/inf field is not written: the last written (checked) one's
    /// values stand in for the bad fields, in hold (a new mode, so a new
    /// sequence number); the record is flagged `NON_FINITE | FAULT` and the
    /// loop faults (`NON_FINITE_COMMAND`). The safe state first, then the
    /// report.
    pub fn check_command(
        &mut self,
        cmd: RobotCommand,
        last: &RobotCommand,
        rec: &mut StepRecord,
        now_ns: u64,
    ) -> RobotCommand {
        if cmd.is_finite() {
            return cmd;
        }
        let keep = |v: f64, old: f64| if v.is_finite() { v } else { old };
        let mut safe = cmd;
        for k in 0..6 {
            safe.target_pose[k] = keep(cmd.target_pose[k], last.target_pose[k]);
            safe.home_q[k] = keep(cmd.home_q[k], last.home_q[k]);
        }
        safe.gripper = keep(cmd.gripper, last.gripper);
        safe.track_max = keep(cmd.track_max, last.track_max);
        safe.force_limit = keep(cmd.force_limit, last.force_limit);
        self.enter_fault(FaultFlags::NON_FINITE_COMMAND, now_ns);
        self.seeded = false;
        if self.mode != Mode::Hold {
            self.mode = Mode::Hold;
            self.cmd_seq = self.cmd_seq.wrapping_add(1);
        }
        safe.mode = Mode::Hold;
        safe.cmd_seq = self.cmd_seq;
        rec.limit_flags |= (LimitFlags::NON_FINITE | LimitFlags::FAULT).0;
        rec.state = self.state as u8;
        safe
    }

    /// Hold at the measured pose (the last command's where the measured
    /// one is not finite), everything else as last written: what the loop
    /// writes when it stops.
    pub fn hold_command(&mut self, r: &RobotSnapshot, last: &RobotCommand) -> RobotCommand {
        if self.mode != Mode::Hold {
            self.mode = Mode::Hold;
            self.cmd_seq = self.cmd_seq.wrapping_add(1);
        }
        let measured = r.valid && r.tcp_pose.iter().all(|v| v.is_finite());
        RobotCommand {
            mode: Mode::Hold,
            cmd_seq: self.cmd_seq,
            target_pose: if measured {
                r.tcp_pose
            } else {
                last.target_pose
            },
            ..*last
        }
    }

    /// The runner could not write the command: fault.
    pub fn write_failed(&mut self, now_ns: u64) {
        if !matches!(
            self.state,
            ControllerState::Fault | ControllerState::Stopped
        ) {
            self.enter_fault(FaultFlags::RTDE_WRITE, now_ns);
        }
    }

    /// Takes the pending cold-path request (the runner executes it and
    /// reports with [`Core::request_done`]).
    pub fn take_request(&mut self) -> IoRequest {
        let r = core::mem::take(&mut self.requests.queued);
        if r != IoRequest::None {
            self.requests.running = Some(r);
        }
        r
    }

    /// The runner could not finish the request yet: it stays pending and is
    /// retried after the next tick (the state's timeout still runs).
    pub fn request_retry(&mut self, req: IoRequest) {
        self.requests.running = None;
        if self.expects(req) {
            self.requests.queued = req;
        }
    }

    /// Whether the state still waits for `req` (it may have timed out into
    /// a fault while the request ran on the worker thread).
    fn expects(&self, req: IoRequest) -> bool {
        match req {
            IoRequest::Recover { .. } => self.state == ControllerState::Recovering,
            IoRequest::ResetScene => self.state == ControllerState::SceneReset,
            IoRequest::None => true,
        }
    }

    /// The runner finished a request. A result that comes back after the
    /// state has moved on (its timeout fired while the request ran on the
    /// worker thread) changes nothing but the in-flight mark.
    pub fn request_done(&mut self, req: IoRequest, ok: bool, now_ns: u64) {
        self.requests.running = None;
        if !self.expects(req) {
            return;
        }
        if ok {
            if matches!(req, IoRequest::Recover { .. }) {
                // Wait for health from now on.
                self.state_since_ns = now_ns;
                self.heartbeat = self.heartbeat.restarted();
            }
            return;
        }
        match req {
            IoRequest::Recover { .. } => self.enter_fault(self.fault, now_ns),
            IoRequest::ResetScene => self.enter_fault(FaultFlags::RESET_TIMEOUT, now_ns),
            IoRequest::None => {}
        }
    }

    /// Counts skipped periods.
    pub fn add_missed(&mut self, n: u64) {
        self.counters.missed_periods += n;
    }

    /// The status message (timing fields from the runner).
    pub fn status(&self, mono_ns: u64, late_p99_ns: u64, late_max_ns: u64) -> ControllerStatus {
        let mut st = ControllerStatus {
            mono_ns,
            ticks: self.counters.ticks,
            missed_periods: self.counters.missed_periods,
            holds: self.counters.holds,
            faults: self.counters.faults,
            stale_actions: self.counters.stale_actions,
            episode_id: self.episode_id,
            episode_step: self.episode_step,
            max_episode_steps: self.p.max_steps,
            state: self.state as u32,
            fault_flags: self.fault.0,
            allow_learner_clear: self.p.allow_learner_clear as u32,
            rate_hz: self.p.rate_hz,
            action_deadline_s: self.p.action_deadline_s,
            home_q: self.p.home_q,
            late_p99_ns,
            late_max_ns,
            commands_accepted: self.counters.commands_accepted,
            commands_refused: self.counters.commands_refused,
            // The runner fills status_flags and pending_request (it knows
            // the worker thread).
            home_xyz: self.p.home_xyz,
            ..Default::default()
        };
        self.p.limits.publish(&mut st);
        st
    }
}
