//! The message types. Every struct is `#[repr(C)]` with explicit padding so
//! that there is no implicit padding anywhere (the layout test checks that the
//! size equals the sum of the field sizes); all numbers are native-endian
//! (little-endian on x86_64/aarch64). Enums travel as `u32`/`u8` with the
//! values documented here and in `shm/LAYOUT.md`.

use iceoryx2::prelude::ZeroCopySend;

use crate::flags::{FaultFlags, LimitFlags, StatusFlags};

/// One observation per controller tick, published before the controller waits
/// for the answering [`Action`].
///
/// With the `serde` feature it is also the record of an observation in the
/// learner's demo files (`learner/FORMATS.md`): every field but `mono_ns`
/// and the padding, `terminal`/`truncated` as booleans.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[type_name("s2s::Observation/v1")]
#[repr(C)]
pub struct Observation {
    /// Observation sequence number, strictly increasing over the controller's
    /// life (never reused across episodes). An [`Action`] answers one `seq`.
    pub seq: u64,
    /// Controller tick number that produced this observation.
    pub tick: u64,
    /// Robot controller time (RTDE `timestamp`), s.
    pub robot_time_s: f64,
    /// Controller CLOCK_MONOTONIC when published, ns.
    #[cfg_attr(feature = "serde", serde(skip))]
    pub mono_ns: u64,
    /// Episode id (starts at 1, +1 on every reset).
    pub episode_id: u64,
    /// Step within the episode (0 on the first observation after a reset).
    pub episode_step: u32,
    /// [`StatusFlags`] bits.
    pub status_flags: u32,
    /// Measured TCP pose in the base frame: x, y, z (m), rx, ry, rz (rotation vector).
    pub tcp_pose: [f64; 6],
    /// Measured TCP velocity (m/s, rad/s).
    pub tcp_speed: [f64; 6],
    /// Measured TCP force/torque (N, Nm).
    pub tcp_force: [f64; 6],
    /// Joint positions (rad).
    pub q: [f64; 6],
    /// Joint velocities (rad/s).
    pub qd: [f64; 6],
    /// The target the controller last commanded (x, y, z, m).
    pub target_xyz: [f64; 3],
    /// Measured gripper opening (m).
    pub gripper_opening: f64,
    /// Reward of the transition into this observation (1.0 on success).
    pub reward: f64,
    /// The action executed on the previous tick after the safety filter:
    /// Δx, Δy, Δz (m), gripper opening target (m). Zeros on hold.
    pub last_action: [f64; 4],
    /// 1 when the task succeeded (DI 0): the episode is over.
    #[cfg_attr(feature = "serde", serde(with = "flag"))]
    pub terminal: u8,
    /// 1 when the step limit was reached: the episode is over.
    #[cfg_attr(feature = "serde", serde(with = "flag"))]
    pub truncated: u8,
    /// [`ControllerState`] as u8.
    pub state: u8,
    /// Padding, always zero.
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: [u8; 5],
}

/// A 0/1 byte as a JSON boolean (serde).
#[cfg(feature = "serde")]
mod flag {
    pub fn serialize<S: serde::Serializer>(v: &u8, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bool(*v != 0)
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u8, D::Error> {
        <bool as serde::Deserialize>::deserialize(d).map(u8::from)
    }
}

impl Observation {
    /// The status bits.
    pub fn status(&self) -> StatusFlags {
        StatusFlags(self.status_flags)
    }
}

/// The learner's answer to one [`Observation`].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("s2s::Action/v1")]
#[repr(C)]
pub struct Action {
    /// The [`Observation::seq`] this action answers. Only an action answering
    /// the current observation is executed; anything else counts as stale.
    pub obs_seq: u64,
    /// Policy version that produced it (opaque to the controller, recorded).
    pub policy_version: u64,
    /// Step of the TCP target, m, base frame.
    pub delta_xyz: [f64; 3],
    /// Absolute gripper opening target, m (0 … 0.05).
    pub gripper: f64,
}

/// One record per tick: what was proposed, what was executed and why.
///
/// With the `serde` feature it is also the record of a tick in the
/// learner's demo files (every field but the padding; a field missing from
/// an older file reads as 0).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
#[type_name("s2s::StepRecord/v1")]
#[repr(C)]
pub struct StepRecord {
    /// Controller tick number.
    pub tick: u64,
    /// The observation published this tick.
    pub obs_seq: u64,
    /// `obs_seq` of the action received this tick (0: none).
    pub action_obs_seq: u64,
    /// `policy_version` of that action (0: none).
    pub policy_version: u64,
    /// Episode id.
    pub episode_id: u64,
    /// Step within the episode of the observation.
    pub episode_step: u32,
    /// [`LimitFlags`] bits: every limit that fired this tick.
    pub limit_flags: u32,
    /// Proposed action Δx, Δy, Δz, gripper (as received; zeros if none).
    pub proposed: [f64; 4],
    /// Executed action after the safety filter (Δ actually applied, gripper target).
    pub executed: [f64; 4],
    /// Commanded target after this tick (x, y, z, m).
    pub target_xyz: [f64; 3],
    /// Measured TCP position at the start of the tick.
    pub measured_xyz: [f64; 3],
    /// Tick deadline on the controller clock (ns; robot time in ns in robot-clock modes).
    pub deadline_ns: u64,
    /// Wake-up lateness after the deadline, ns (wall clock).
    pub wake_late_ns: u64,
    /// Observation publish → action receipt, ns (0 if none arrived).
    pub action_wait_ns: u64,
    /// Compute time of the tick excluding the wait for the action, ns.
    pub cycle_ns: u64,
    /// Whole periods skipped before this tick (overrun).
    pub skipped_periods: u32,
    /// [`ControllerState`] after the tick, as u8.
    pub state: u8,
    /// Padding, always zero.
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: [u8; 3],
}

impl StepRecord {
    /// The limit bits.
    pub fn limits(&self) -> LimitFlags {
        LimitFlags(self.limit_flags)
    }
}

/// Published every tick (history 1, so late subscribers get the latest):
/// state, the limits and rate in force, counters.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("s2s::ControllerStatus/v4")]
#[repr(C)]
pub struct ControllerStatus {
    /// CLOCK_MONOTONIC at publish, ns.
    pub mono_ns: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Whole periods skipped on overruns.
    pub missed_periods: u64,
    /// Ticks held for lack of a fresh action.
    pub holds: u64,
    /// Fault entries.
    pub faults: u64,
    /// Stale actions seen (answering an old observation).
    pub stale_actions: u64,
    /// Episode id.
    pub episode_id: u64,
    /// Step within the episode.
    pub episode_step: u32,
    /// Step limit per episode (0: none).
    pub max_episode_steps: u32,
    /// [`ControllerState`] as u32.
    pub state: u32,
    /// [`FaultFlags`] bits: why it is (or last was) in fault.
    pub fault_flags: u32,
    /// [`StepMode`] as u32.
    pub step_mode: u32,
    /// 1 when the learner may clear faults.
    pub allow_learner_clear: u32,
    /// Tick rate, Hz.
    pub rate_hz: f64,
    /// Deadline for the action after the observation, s (robot time in robot-clock modes).
    pub action_deadline_s: f64,
    /// Step limit per axis x, y, z, m per tick.
    pub step_max_axis: [f64; 3],
    /// Step limit on the Euclidean norm, m per tick.
    pub step_max_norm: f64,
    /// Workspace box minimum corner (x, y, z), m, base frame.
    pub box_min: [f64; 3],
    /// Workspace box maximum corner (x, y, z), m.
    pub box_max: [f64; 3],
    /// Floor for the target z, m.
    pub z_min: f64,
    /// Gripper range, m.
    pub gripper_min: f64,
    /// Gripper range, m.
    pub gripper_max: f64,
    /// Gripper target change limit, m per tick.
    pub gripper_step_max: f64,
    /// TCP offset along flange z, m.
    pub tcp_length: f64,
    /// Home joint configuration, rad.
    pub home_q: [f64; 6],
    /// Wake-up lateness p99 so far, ns.
    pub late_p99_ns: u64,
    /// Wake-up lateness max so far, ns.
    pub late_max_ns: u64,
    /// Commands accepted.
    pub commands_accepted: u64,
    /// Commands refused (e.g. a learner clear without `allow_learner_clear`).
    pub commands_refused: u64,
    /// [`StatusFlags`] bits of the tick (as in that tick's [`Observation`]).
    pub status_flags: u32,
    /// [`PendingRequest`]: the cold-path robot request running on the
    /// controller's worker thread right now (0 none).
    pub pending_request: u32,
    /// Reach limit: least TCP distance from the base (shoulder-pan) axis, m
    /// (the shoulder singularity is at 0.131 m on a UR3e).
    pub reach_min_radius: f64,
    /// Reach limit: most distance of the wrist-1 centre from the shoulder
    /// for the tool pointing down, m (0.457 m is the stretched arm); see
    /// LAYOUT.md for the formula.
    pub reach_max: f64,
    /// Measured TCP outside box ∩ reach (or below the floor) by more than
    /// this, m: fault `POSE_LIMIT` (operator only).
    pub watch_margin: f64,
    /// TCP position at `home_q` (forward kinematics), m.
    pub home_xyz: [f64; 3],
    /// Contact-force limit the robot program holds the servo under, N (0:
    /// off); a tick where it acted is flagged `FORCE_LIMITED`.
    pub force_limit: f64,
}

impl ControllerStatus {
    /// The fault bits.
    pub fn faults(&self) -> FaultFlags {
        FaultFlags(self.fault_flags)
    }
    /// The status bits.
    pub fn status(&self) -> StatusFlags {
        StatusFlags(self.status_flags)
    }
    /// The pending cold-path request (`None`: an unknown value).
    pub fn pending(&self) -> Option<PendingRequest> {
        PendingRequest::from_u32(self.pending_request)
    }
}

/// A command to the controller, from the operator (`s2s-controller ctl`) or a learner.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("s2s::Command/v1")]
#[repr(C)]
pub struct Command {
    /// Sender's sequence number (for its own matching in the status).
    pub seq: u64,
    /// [`CommandKind`] as u32.
    pub kind: u32,
    /// [`CommandSource`] as u32.
    pub source: u32,
}

impl Command {
    /// A command of `kind` from `source`.
    pub fn new(seq: u64, kind: CommandKind, source: CommandSource) -> Self {
        Self {
            seq,
            kind: kind as u32,
            source: source as u32,
        }
    }
}

/// The controller's answer to one [`Command`], published on
/// `<ns>/command_result` (history 16) for every command it took off the
/// learner channel or the operator socket, in the order it applied them.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("s2s::CommandResult/v1")]
#[repr(C)]
pub struct CommandResult {
    /// The [`Command::seq`] answered (pick it unique per sender, e.g.
    /// pid << 32 | counter).
    pub seq: u64,
    /// Controller tick on which it was applied.
    pub tick: u64,
    /// [`CommandKind`] as u32 (the raw value received).
    pub kind: u32,
    /// The [`CommandSource`] the controller established (channel, not
    /// claim): 1 the operator socket, 2 the learner channel.
    pub source: u32,
    /// 1 accepted, 0 refused.
    pub accepted: u32,
    /// [`CommandRefusal`] as u32 (0 when accepted).
    pub reason: u32,
    /// [`ControllerState`] right after it was applied, as u32.
    pub state: u32,
    /// Padding, always zero.
    pub _pad: u32,
}

impl CommandResult {
    /// The refusal reason (`None`: an unknown value).
    pub fn refusal(&self) -> Option<CommandRefusal> {
        CommandRefusal::from_u32(self.reason)
    }
}

/// Why a [`Command`] was refused ([`CommandResult::reason`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u32)]
pub enum CommandRefusal {
    /// Not refused.
    #[default]
    None = 0,
    /// `kind` is not a [`CommandKind`].
    UnknownKind = 1,
    /// `source` is not a [`CommandSource`].
    UnknownSource = 2,
    /// The command claims `Operator` on the learner channel: operator
    /// commands come only through the operator socket.
    OperatorChannelOnly = 3,
    /// A learner clear-fault without `allow_learner_clear`.
    LearnerClearNotAllowed = 4,
    /// This fault (a pose-limit fault, an operator's Stop) needs the operator.
    OperatorRequired = 5,
    /// Clear-fault while not in Fault or Stopped.
    NotInFault = 6,
    /// Reset or home in a state that does not allow it (fault, stopped,
    /// starting, recovering).
    NotAllowedInState = 7,
    /// The robot is not ours to recover (emergency stop, not powered).
    RobotNotRecoverable = 8,
    /// The robot state is stale.
    StateStale = 9,
    /// The controller's command queue was full.
    QueueFull = 10,
    /// The operator socket's peer is not a configured operator uid/gid
    /// (seen only by the socket's client).
    NotOperator = 11,
}

impl CommandRefusal {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::None,
            1 => Self::UnknownKind,
            2 => Self::UnknownSource,
            3 => Self::OperatorChannelOnly,
            4 => Self::LearnerClearNotAllowed,
            5 => Self::OperatorRequired,
            6 => Self::NotInFault,
            7 => Self::NotAllowedInState,
            8 => Self::RobotNotRecoverable,
            9 => Self::StateStale,
            10 => Self::QueueFull,
            11 => Self::NotOperator,
            _ => return None,
        })
    }

    /// A short, stable, human-readable reason.
    pub fn describe(self) -> &'static str {
        match self {
            Self::None => "accepted",
            Self::UnknownKind => "unknown command kind",
            Self::UnknownSource => "unknown command source",
            Self::OperatorChannelOnly => {
                "operator commands come only through the operator socket, not the learner channel"
            }
            Self::LearnerClearNotAllowed => {
                "the learner may not clear faults (allow_learner_clear = false)"
            }
            Self::OperatorRequired => {
                "this fault needs the operator (s2s-controller ctl clear-fault)"
            }
            Self::NotInFault => "not in Fault or Stopped: nothing to clear",
            Self::NotAllowedInState => "not allowed in the controller's current state",
            Self::RobotNotRecoverable => {
                "the robot is not ours to recover (emergency stop or not powered and running)"
            }
            Self::StateStale => "the robot state is stale",
            Self::QueueFull => "the controller's command queue is full",
            Self::NotOperator => {
                "the socket peer is not a configured operator (operator.uids / operator.gids)"
            }
        }
    }
}

/// What a [`Command`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandKind {
    /// Move home, reset the scene, start a new episode.
    ResetEpisode = 1,
    /// Clear a fault (operator always; learner only with `allow_learner_clear`).
    ClearFault = 2,
    /// Stop motion and the robot program; latched until clear-fault.
    Stop = 3,
    /// Move home (mode 2) without starting a new episode.
    Home = 4,
}

impl CommandKind {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::ResetEpisode,
            2 => Self::ClearFault,
            3 => Self::Stop,
            4 => Self::Home,
            _ => return None,
        })
    }
}

/// Who sent a [`Command`]. On the learner channel (`<ns>/command`) only
/// `Learner` is accepted: the field is a claim, so `Operator` there is
/// refused ([`CommandRefusal::OperatorChannelOnly`]). Operator authority
/// comes from the channel: the controller's operator socket, checked with
/// `SO_PEERCRED`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandSource {
    /// `s2s-controller ctl` (a person).
    Operator = 1,
    /// A learner process.
    Learner = 2,
}

impl CommandSource {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::Operator,
            2 => Self::Learner,
            _ => return None,
        })
    }
}

/// The controller's state machine state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum ControllerState {
    /// Connecting, uploading the program, waiting for its heartbeat.
    #[default]
    Starting = 0,
    /// Healthy, holding (no fresh action).
    Hold = 1,
    /// Streaming targets (mode servo).
    Servo = 2,
    /// Episode reset: moving home (mode 2).
    Homing = 3,
    /// Episode reset: waiting for the scene reset.
    SceneReset = 4,
    /// Robot fault: no motion until an explicit clear.
    Fault = 5,
    /// Stopped by a Stop command: no motion until an explicit clear.
    Stopped = 6,
    /// Clearing a fault (unlock / replay, waiting for health).
    Recovering = 7,
}

impl ControllerState {
    /// Decodes the wire value.
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Self::Starting,
            1 => Self::Hold,
            2 => Self::Servo,
            3 => Self::Homing,
            4 => Self::SceneReset,
            5 => Self::Fault,
            6 => Self::Stopped,
            7 => Self::Recovering,
            _ => return None,
        })
    }
}

/// A cold-path robot request (dashboard or script port, up to 3 s each)
/// that the controller runs on a worker thread while its loop keeps ticking
/// ([`ControllerStatus::pending_request`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u32)]
pub enum PendingRequest {
    /// Nothing outstanding.
    #[default]
    None = 0,
    /// Dashboard `unlock protective stop` (clear-fault).
    UnlockProtectiveStop = 1,
    /// Servo program upload over the script port (clear-fault).
    UploadProgram = 2,
    /// Dashboard scene reset (episode reset in simulation).
    SceneReset = 3,
}

impl PendingRequest {
    /// Decodes the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::None,
            1 => Self::UnlockProtectiveStop,
            2 => Self::UploadProgram,
            3 => Self::SceneReset,
            _ => return None,
        })
    }
}

/// How an over-limit step is handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u32)]
pub enum StepMode {
    /// Scale the step down to the limit (keeps direction). Default.
    #[default]
    Clamp = 0,
    /// Do not move the arm on an over-limit step.
    Reject = 1,
}
