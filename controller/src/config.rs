//! The controller's TOML config: typed serde structs with
//! `deny_unknown_fields` and defaults, then [`Config::validate`] that names
//! the offending field and value. Limits live only here; nothing a learner
//! sends can change them.
//!
//! See `controller/config/sim.toml` for a complete example.

use serde::Deserialize;
use std::f64::consts::FRAC_PI_2;
use std::path::Path;

use crate::filter::Limits;
use crate::region::Region;

/// A config that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigLoadError {
    /// The file could not be read.
    #[error("read {path}: {source}")]
    Read {
        /// The path.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not valid TOML for this schema (unknown field, wrong type, …).
    #[error("parse {path}: {message}")]
    Parse {
        /// The path.
        path: String,
        /// toml's message (names the field and line).
        message: String,
    },
    /// A value out of range.
    #[error("invalid config: {0}")]
    Invalid(#[from] ConfigValidateError),
}

/// One field with a bad value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: {reason}")]
pub struct ConfigValidateError {
    /// Dotted field name, e.g. `limits.step_max_norm`.
    pub field: &'static str,
    /// The value, as text (and the numbers behind the verdict, if any).
    pub value: String,
    /// What is wrong.
    pub reason: &'static str,
}

impl ConfigValidateError {
    fn with_detail(mut self, detail: String) -> Self {
        self.value = format!("{} ({detail})", self.value);
        self
    }
}

/// A box of which less than this fraction is reachable is refused (a box
/// partly out of reach only warns, with the numbers: [`Config::warnings`]).
pub const MIN_REACHABLE_FRACTION: f64 = 0.3;
/// `home_q`'s TCP must be this far inside box ∩ reach, m; the joint move
/// home is checked against the region shrunk by it.
pub const HOME_MARGIN: f64 = 0.002;

/// Which clock the ticks follow (robot-contract.md "Time").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Wall clock (CLOCK_MONOTONIC) absolute deadlines: real robot, real-time sim.
    #[default]
    Wall,
    /// Robot `timestamp` (accelerated simulation, `--time-scale K`).
    Robot,
    /// Lockstep simulation: robot time, and the simulator waits for the tick counter.
    Lockstep,
}

/// How the scene is reset after homing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SceneReset {
    /// Send `episode.scene_reset_command` to the dashboard (simulation).
    #[default]
    Dashboard,
    /// Wait for DI 1 (operator "scene reset done", real rig).
    Di1,
}

/// The whole config file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// iceoryx2 service namespace (`<namespace>/observation`, …).
    pub namespace: String,
    /// Let the learner clear faults (unattended training in simulation only).
    pub allow_learner_clear: bool,
    /// Let the learner clear pose-limit faults too (simulation only: in a
    /// cluttered scene, contacts push the compliant arm out of the region
    /// during exploration; on a real cell a pose-limit fault always needs the
    /// operator). Needs `allow_learner_clear`.
    pub allow_learner_clear_pose_limit: bool,
    /// Robot connection and program.
    pub robot: RobotConfig,
    /// Tick rate, deadlines, clock, health thresholds.
    pub timing: TimingConfig,
    /// Safety limits (`[limits]`): the filter's own type, nothing copied.
    pub limits: Limits,
    /// Episode handling.
    pub episode: EpisodeConfig,
    /// Real-time scheduling.
    pub realtime: RealtimeConfig,
    /// The operator socket.
    pub operator: OperatorConfig,
}

/// `[operator]`: the Unix socket through which `s2s-controller ctl` sends
/// commands with operator authority. A peer is an operator when its uid
/// (`SO_PEERCRED`) is in `uids`, or its gid or one of its supplementary
/// groups is in `gids`; the socket file is made `0660` and, when `group` is
/// set, given that group, so the file system keeps others out as well.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Socket path; empty: `/tmp/s2s-controller-<namespace>.sock`.
    pub socket: String,
    /// Operator user ids (default: root only).
    pub uids: Vec<u32>,
    /// Operator group ids.
    pub gids: Vec<u32>,
    /// Group to give the socket file (gid), if any.
    pub group: Option<u32>,
    /// The user the controller runs as is an operator too (a developer's
    /// machine, `sim.toml`; on a rig run learners as another user and leave
    /// this off, or a learner of the same user could act as the operator).
    pub own_uid: bool,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        OperatorConfig {
            socket: String::new(),
            uids: vec![0],
            gids: Vec::new(),
            group: None,
            own_uid: false,
        }
    }
}

/// The operator socket path of namespace `ns` when none is configured.
pub fn default_operator_socket(ns: &str) -> String {
    format!("/tmp/s2s-controller-{}.sock", ns.replace('/', "_"))
}

/// `[robot]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Robot or simulator host.
    pub host: String,
    /// RTDE port.
    pub rtde_port: u16,
    /// Secondary interface (script upload) port.
    pub script_port: u16,
    /// Dashboard server port.
    pub dashboard_port: u16,
    /// RTDE output frequency, Hz (0: the controller's maximum).
    pub rtde_frequency_hz: f64,
    /// TCP = flange + z · tcp_length, m.
    pub tcp_length: f64,
    /// Home joint configuration, rad.
    pub home_q: [f64; 6],
    /// Bound on |target − measured| applied by the robot program, m.
    pub track_max: f64,
    /// servoj lookahead, s.
    pub lookahead: f64,
    /// servoj gain.
    pub gain: f64,
    /// Joint speed of the home move, rad/s.
    pub home_speed: f64,
    /// Step of the planned home path, m per tick, per axis and on the norm
    /// (0: the learner's `limits.step_max_axis`/`step_max_norm`); at most
    /// `track_max`, so the arm keeps up with the path's corners.
    pub home_path_step: f64,
    /// The program's force limit: how far the target may lie into a
    /// contact per newton below `limits.force_limit`, m/N.
    pub force_compliance: f64,
    /// The force limit acts above this fraction of the limit (the force
    /// sensor's noise floor).
    pub force_deadband: f64,
    /// +1 when the robot's `get_tcp_force()` reads the force the
    /// environment exerts on the tool (pressing the tool down reads +z; the
    /// simulator's convention); −1 for the opposite. Check at commissioning.
    pub force_sign: f64,
    /// Fixed tool orientation (rotation vector); absent: the measured
    /// orientation at each re-seed.
    pub orientation: Option<[f64; 3]>,
    /// Upload the servo program at start-up (false: it is already running).
    pub upload_program: bool,
    /// PC heartbeat send rate, Hz (≥ 50).
    pub heartbeat_hz: f64,
    /// How long start-up waits for the program heartbeat, s.
    pub startup_timeout: f64,
}

/// `[timing]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingConfig {
    /// Tick rate, Hz.
    pub rate_hz: f64,
    /// Deadline for the action after the observation is published, s
    /// (controller clock; must leave room in the period).
    pub action_deadline: f64,
    /// Clock source.
    pub clock: ClockMode,
    /// Robot time per wall time of the simulator (clock = robot): wall
    /// timeouts are robot timeouts / time_scale. Unset (the default):
    /// measured at start from the rate of the robot's `timestamp`; set: that
    /// rate must agree within [`TIME_SCALE_TOLERANCE`] or the controller
    /// refuses to start ([`resolve_time_scale`]).
    pub time_scale: Option<f64>,
    /// Lockstep: wall-clock wait for the action, s (robot time stands still).
    pub lockstep_action_timeout: f64,
    /// Robot state older than this (wall, s) is stale → fault.
    pub stale_after: f64,
    /// Program heartbeat unchanged for this long (controller clock, s) → fault.
    pub heartbeat_timeout: f64,
    /// Busy-spin this long before each deadline (wall clock only), s.
    pub spin: f64,
    /// Robot-clock modes: how long to wait for robot time to reach the next
    /// deadline before counting the state stale, s (wall).
    pub robot_clock_timeout: f64,
}

/// `[episode]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Steps per episode before `truncated` (0: no limit).
    pub max_steps: u32,
    /// How the scene is reset.
    pub scene_reset: SceneReset,
    /// Dashboard line that resets the simulated scene.
    pub scene_reset_command: String,
    /// Homing must finish within this, s (controller clock).
    pub home_timeout: f64,
    /// Scene reset must finish within this, s (controller clock).
    pub scene_reset_timeout: f64,
}

/// `[realtime]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the loop thread (0: leave the scheduler alone).
    pub fifo_priority: i32,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub mlockall: bool,
    /// Pin the loop thread to this CPU.
    pub cpu: Option<usize>,
    /// Timer slack of the loop thread, ns (PR_SET_TIMERSLACK; 0: default).
    pub timer_slack_ns: u64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            namespace: s2s_shm::services::DEFAULT_NAMESPACE.into(),
            allow_learner_clear: false,
            allow_learner_clear_pose_limit: false,
            robot: RobotConfig::default(),
            timing: TimingConfig::default(),
            limits: Limits::default(),
            episode: EpisodeConfig::default(),
            realtime: RealtimeConfig::default(),
            operator: OperatorConfig::default(),
        }
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            host: "127.0.0.1".into(),
            rtde_port: 30004,
            script_port: 30002,
            dashboard_port: 29999,
            rtde_frequency_hz: 0.0,
            tcp_length: 0.15,
            home_q: [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0],
            track_max: 0.02,
            lookahead: 0.1,
            gain: 300.0,
            home_speed: 0.5,
            home_path_step: 0.0,
            force_compliance: 1e-4,
            force_deadband: 0.1,
            force_sign: 1.0,
            orientation: None,
            upload_program: true,
            heartbeat_hz: 100.0,
            startup_timeout: 10.0,
        }
    }
}

impl Default for TimingConfig {
    fn default() -> Self {
        TimingConfig {
            rate_hz: 7.5,
            action_deadline: 0.08,
            clock: ClockMode::Wall,
            time_scale: None,
            lockstep_action_timeout: 2.0,
            stale_after: 0.05,
            heartbeat_timeout: 0.1,
            spin: 0.0002,
            robot_clock_timeout: 1.0,
        }
    }
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            max_steps: 200,
            scene_reset: SceneReset::Dashboard,
            scene_reset_command: "sim reset".into(),
            home_timeout: 30.0,
            scene_reset_timeout: 30.0,
        }
    }
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            fifo_priority: 0,
            mlockall: false,
            cpu: None,
            timer_slack_ns: 1,
        }
    }
}

/// A lockstep simulator whose fixed control rate is not the controller's.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "timing.rate_hz = {controller} Hz but the lockstep simulator runs {simulator} Hz control periods (its --lockstep-rate, output_double_register_25): make them equal, or start the simulator without --lockstep-rate to take the controller's"
)]
pub struct LockstepRateMismatch {
    /// `timing.rate_hz`.
    pub controller: f64,
    /// The simulator's published rate.
    pub simulator: f64,
}

/// Checks a lockstep simulator's published rate (`sim_hz`, 0: it takes
/// ours) against `timing.rate_hz` (relative tolerance 1e-9).
pub fn check_lockstep_rate(rate_hz: f64, sim_hz: f64) -> Result<(), LockstepRateMismatch> {
    if sim_hz == 0.0 || (sim_hz - rate_hz).abs() <= 1e-9 * rate_hz.abs() {
        Ok(())
    } else {
        Err(LockstepRateMismatch {
            controller: rate_hz,
            simulator: sim_hz,
        })
    }
}

/// Largest relative difference between the time scale the config implies
/// (`timing.time_scale`, or 1 for `clock = "wall"`) and the rate at which the
/// robot's `timestamp` is observed to advance against the wall clock.
pub const TIME_SCALE_TOLERANCE: f64 = 0.2;

/// The configured clock does not match the robot's observed time base.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimeScaleError {
    /// No robot timestamps, or they did not advance.
    #[error(
        "timing: the robot's timestamp did not advance while measuring its rate (is the simulator paused, or in lockstep? then use clock = \"lockstep\")"
    )]
    NoProgress,
    /// `clock = "wall"` but the robot runs accelerated (or slowed).
    #[error(
        "timing.clock = \"wall\" but the robot's timestamp advances {observed:.2}× as fast as the wall clock: an accelerated simulator needs clock = \"robot\" (time_scale then follows the measured rate)"
    )]
    WallButScaled {
        /// Measured robot s per wall s.
        observed: f64,
    },
    /// `timing.time_scale` disagrees with the measured rate.
    #[error(
        "timing.time_scale = {configured} but the robot's timestamp advances {observed:.2}× as fast as the wall clock: set time_scale to the simulator's --time-scale, or leave it out to use the measured rate"
    )]
    Mismatch {
        /// From the config.
        configured: f64,
        /// Measured robot s per wall s.
        observed: f64,
    },
}

/// The time scale to run with, given the rate at which the robot's
/// `timestamp` was observed to advance (robot s per wall s; `None`: it did
/// not advance). Lockstep: robot time moves only with our ticks, nothing to
/// check (`time_scale` or 1). Wall: the rate must be 1. Robot: the
/// configured `time_scale` if it agrees with the rate, else the rate.
pub fn resolve_time_scale(t: &TimingConfig, observed: Option<f64>) -> Result<f64, TimeScaleError> {
    let near = |a: f64, b: f64| (a / b - 1.0).abs() <= TIME_SCALE_TOLERANCE;
    match t.clock {
        ClockMode::Lockstep => Ok(t.time_scale.unwrap_or(1.0)),
        ClockMode::Wall => {
            let o = observed.ok_or(TimeScaleError::NoProgress)?;
            if near(o, 1.0) {
                Ok(1.0)
            } else {
                Err(TimeScaleError::WallButScaled { observed: o })
            }
        }
        ClockMode::Robot => {
            let o = observed.ok_or(TimeScaleError::NoProgress)?;
            match t.time_scale {
                Some(k) if near(o, k) => Ok(k),
                Some(k) => Err(TimeScaleError::Mismatch {
                    configured: k,
                    observed: o,
                }),
                None => Ok(o),
            }
        }
    }
}

fn bad(
    field: &'static str,
    value: impl std::fmt::Debug,
    reason: &'static str,
) -> ConfigValidateError {
    ConfigValidateError {
        field,
        value: format!("{value:?}"),
        reason,
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), ConfigValidateError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(field, v, "must be a finite number > 0"))
    }
}

fn finite3(field: &'static str, v: [f64; 3]) -> Result<(), ConfigValidateError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(bad(field, v, "must be finite"))
    }
}

impl Config {
    /// Reads, parses and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigLoadError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigLoadError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| match e {
            ConfigLoadError::Parse { message, .. } => ConfigLoadError::Parse {
                path: path.display().to_string(),
                message,
            },
            e => e,
        })
    }

    /// Parses and validates TOML text.
    pub fn from_toml(text: &str) -> Result<Config, ConfigLoadError> {
        let mut c: Config = toml::from_str(text).map_err(|e| ConfigLoadError::Parse {
            path: "<text>".into(),
            message: e.to_string(),
        })?;
        c.limits.tcp_length = c.robot.tcp_length;
        c.validate()?;
        Ok(c)
    }

    /// Checks every value, one table after the other; the error names the
    /// field.
    pub fn validate(&self) -> Result<(), ConfigValidateError> {
        s2s_shm::services::validate_namespace(&self.namespace).map_err(|_| {
            bad(
                "namespace",
                &self.namespace,
                "ASCII letters, digits, - _ . / only, not empty",
            )
        })?;
        validate_robot(&self.robot)?;
        validate_timing(&self.timing)?;
        validate_limits(&self.limits)?;
        self.validate_region()?;
        validate_episode(&self.episode)?;
        validate_operator(&self.operator)?;
        validate_realtime(&self.realtime)
    }

    /// The tables together: box ∩ reach mostly reachable, home inside it.
    fn validate_region(&self) -> Result<(), ConfigValidateError> {
        let (r, l) = (&self.robot, &self.limits);
        let region = self.filter_limits().region();
        let frac = region.reachable_fraction();
        if frac < MIN_REACHABLE_FRACTION {
            return Err(ConfigValidateError {
                field: "limits.box_min",
                value: format!("{:?} … {:?}", l.box_min, l.box_max),
                reason: "the box is mostly out of the arm's reach (limits.reach_min_radius / reach_max): shrink it toward the task area",
            }
            .with_detail(format!(
                "{:.0} % of the box is reachable, at least {:.0} % needed",
                frac * 100.0,
                MIN_REACHABLE_FRACTION * 100.0
            )));
        }
        let home = crate::kin::tcp_xyz(&r.home_q, r.tcp_length);
        if !region.contains(home, -HOME_MARGIN) {
            return Err(ConfigValidateError {
                field: "robot.home_q",
                value: format!("{:?}", r.home_q),
                reason: "its TCP must lie inside box ∩ reach (2 mm clear of the boundary): every homing ends there",
            }
            .with_detail(format!(
                "TCP at ({:.4}, {:.4}, {:.4}) m, {:.4} m outside (or within 2 mm of the boundary); box {:?} … {:?}, z_min {}, reach_min_radius {}, reach_max {}",
                home[0],
                home[1],
                home[2],
                region.excess(home),
                l.box_min,
                l.box_max,
                l.z_min,
                l.reach_min_radius,
                l.reach_max
            )));
        }
        Ok(())
    }

    /// The safety limits of the filter.
    pub fn filter_limits(&self) -> Limits {
        self.limits
    }

    /// The safe region (box ∩ floor ∩ reach).
    pub fn region(&self) -> Region {
        self.filter_limits().region()
    }

    /// Warnings about a valid config, with the numbers (printed at start and
    /// by `check-config`): a box partly out of reach.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        let frac = self.region().reachable_fraction();
        if frac < 0.999 {
            w.push(format!(
                "limits: {:.0} % of the box {:?} … {:?} is inside the arm's reach (reach_min_radius {} m, reach_max {} m); targets there are clamped to the reach (LimitFlags REACH)",
                frac * 100.0,
                self.limits.box_min,
                self.limits.box_max,
                self.limits.reach_min_radius,
                self.limits.reach_max
            ));
        }
        w
    }

    /// The operator uids in force (`operator.uids`, plus the controller's
    /// own uid with `operator.own_uid`).
    pub fn operator_uids(&self) -> Vec<u32> {
        let mut v = self.operator.uids.clone();
        if self.operator.own_uid {
            // SAFETY: geteuid has no preconditions and cannot fail.
            v.push(unsafe { libc::geteuid() });
        }
        v
    }

    /// The operator socket path.
    pub fn operator_socket(&self) -> String {
        if self.operator.socket.is_empty() {
            default_operator_socket(&self.namespace)
        } else {
            self.operator.socket.clone()
        }
    }

    /// The tick period, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.timing.rate_hz).round() as u64
    }
}

/// `[robot]`.
fn validate_robot(r: &RobotConfig) -> Result<(), ConfigValidateError> {
    if r.host.trim().is_empty() {
        return Err(bad("robot.host", &r.host, "must not be empty"));
    }
    for (f, p) in [
        ("robot.rtde_port", r.rtde_port),
        ("robot.script_port", r.script_port),
        ("robot.dashboard_port", r.dashboard_port),
    ] {
        if p == 0 {
            return Err(bad(f, p, "must be 1 … 65535"));
        }
    }
    if !(r.rtde_frequency_hz.is_finite() && (0.0..=500.0).contains(&r.rtde_frequency_hz)) {
        return Err(bad(
            "robot.rtde_frequency_hz",
            r.rtde_frequency_hz,
            "must be 0 (maximum) … 500",
        ));
    }
    if !(r.tcp_length.is_finite() && (0.0..=0.5).contains(&r.tcp_length)) {
        return Err(bad("robot.tcp_length", r.tcp_length, "must be 0 … 0.5 m"));
    }
    if !r
        .home_q
        .iter()
        .all(|q| q.is_finite() && q.abs() <= 2.0 * std::f64::consts::PI)
    {
        return Err(bad(
            "robot.home_q",
            r.home_q,
            "each joint must be finite, within ±2π",
        ));
    }
    positive("robot.track_max", r.track_max)?;
    if r.track_max > 0.1 {
        return Err(bad("robot.track_max", r.track_max, "must be ≤ 0.1 m"));
    }
    if !(0.03..=0.2).contains(&r.lookahead) {
        return Err(bad("robot.lookahead", r.lookahead, "must be 0.03 … 0.2 s"));
    }
    if !(100.0..=2000.0).contains(&r.gain) {
        return Err(bad("robot.gain", r.gain, "must be 100 … 2000"));
    }
    if !(0.01..=3.0).contains(&r.home_speed) {
        return Err(bad(
            "robot.home_speed",
            r.home_speed,
            "must be 0.01 … 3 rad/s",
        ));
    }
    if !(r.home_path_step == 0.0 || (r.home_path_step >= 1e-3 && r.home_path_step <= r.track_max)) {
        return Err(bad(
            "robot.home_path_step",
            r.home_path_step,
            "must be 0 (the learner's step limits) or 0.001 m … robot.track_max",
        ));
    }
    if !(1e-6..=1e-2).contains(&r.force_compliance) {
        return Err(bad(
            "robot.force_compliance",
            r.force_compliance,
            "must be 1e-6 … 1e-2 m/N",
        ));
    }
    if !(0.0..=0.9).contains(&r.force_deadband) {
        return Err(bad(
            "robot.force_deadband",
            r.force_deadband,
            "must be 0 … 0.9 (a fraction of limits.force_limit)",
        ));
    }
    if r.force_sign != 1.0 && r.force_sign != -1.0 {
        return Err(bad("robot.force_sign", r.force_sign, "must be 1 or -1"));
    }
    if let Some(o) = r.orientation {
        finite3("robot.orientation", o)?;
    }
    if !(r.heartbeat_hz.is_finite() && r.heartbeat_hz >= 50.0 && r.heartbeat_hz <= 1000.0) {
        return Err(bad(
            "robot.heartbeat_hz",
            r.heartbeat_hz,
            "must be 50 … 1000 Hz",
        ));
    }
    positive("robot.startup_timeout", r.startup_timeout)?;
    Ok(())
}

/// `[timing]`.
fn validate_timing(t: &TimingConfig) -> Result<(), ConfigValidateError> {
    positive("timing.rate_hz", t.rate_hz)?;
    if t.rate_hz > 1000.0 {
        return Err(bad("timing.rate_hz", t.rate_hz, "must be ≤ 1000 Hz"));
    }
    positive("timing.action_deadline", t.action_deadline)?;
    if t.action_deadline >= 0.9 / t.rate_hz {
        return Err(bad(
            "timing.action_deadline",
            t.action_deadline,
            "must be < 0.9 × the period (1/rate_hz)",
        ));
    }
    if let Some(k) = t.time_scale {
        positive("timing.time_scale", k)?;
    }
    positive("timing.lockstep_action_timeout", t.lockstep_action_timeout)?;
    positive("timing.stale_after", t.stale_after)?;
    positive("timing.heartbeat_timeout", t.heartbeat_timeout)?;
    positive("timing.robot_clock_timeout", t.robot_clock_timeout)?;
    if !(t.spin.is_finite() && t.spin >= 0.0 && t.spin < 0.5 / t.rate_hz) {
        return Err(bad(
            "timing.spin",
            t.spin,
            "must be ≥ 0 and < half the period",
        ));
    }
    Ok(())
}

/// `[limits]`, each value alone (the region: `Config::validate_region`).
fn validate_limits(l: &Limits) -> Result<(), ConfigValidateError> {
    for i in 0..3 {
        positive("limits.step_max_axis", l.step_max_axis[i])?;
    }
    positive("limits.step_max_norm", l.step_max_norm)?;
    if l.step_max_axis.iter().any(|&s| s > 0.05) || l.step_max_norm > 0.05 {
        return Err(bad(
            "limits.step_max_axis",
            l.step_max_axis,
            "step limits must be ≤ 0.05 m per tick",
        ));
    }
    finite3("limits.box_min", l.box_min)?;
    finite3("limits.box_max", l.box_max)?;
    if (0..3).any(|i| l.box_min[i] >= l.box_max[i]) {
        return Err(bad(
            "limits.box_max",
            l.box_max,
            "each axis must exceed limits.box_min",
        ));
    }
    if !(l.z_min.is_finite() && l.z_min < l.box_max[2]) {
        return Err(bad(
            "limits.z_min",
            l.z_min,
            "must be finite and below limits.box_max[2]",
        ));
    }
    let (gmin, gmax) = s2s_rtde::servo_contract::GRIPPER_RANGE;
    if !(l.gripper_min >= gmin && l.gripper_min < l.gripper_max) {
        return Err(bad(
            "limits.gripper_min",
            l.gripper_min,
            "must be ≥ 0 and < gripper_max",
        ));
    }
    if l.gripper_max > gmax || l.gripper_max.is_nan() {
        return Err(bad("limits.gripper_max", l.gripper_max, "must be ≤ 0.05 m"));
    }
    positive("limits.gripper_step_max", l.gripper_step_max)?;
    if !(l.reach_min_radius.is_finite() && (0.0..0.4).contains(&l.reach_min_radius)) {
        return Err(bad(
            "limits.reach_min_radius",
            l.reach_min_radius,
            "must be 0 … 0.4 m (UR3e: keep it above 0.131 m, the shoulder singularity)",
        ));
    }
    if !(l.reach_max.is_finite() && l.reach_max > 0.1 && l.reach_max <= crate::kin::ARM_STRETCHED) {
        return Err(bad(
            "limits.reach_max",
            l.reach_max,
            "must be 0.1 … 0.457 m (the stretched UR3e arm)",
        ));
    }
    if !(l.watch_margin.is_finite() && l.watch_margin > 0.0 && l.watch_margin <= 0.05) {
        return Err(bad(
            "limits.watch_margin",
            l.watch_margin,
            "must be > 0 and ≤ 0.05 m",
        ));
    }
    if !(l.force_limit == 0.0 || (10.0..150.0).contains(&l.force_limit)) {
        return Err(bad(
            "limits.force_limit",
            l.force_limit,
            "must be 0 (off) or 10 … < 150 N (below the robot's protective stop at 150 N)",
        ));
    }
    Ok(())
}

/// `[episode]`.
fn validate_episode(e: &EpisodeConfig) -> Result<(), ConfigValidateError> {
    if e.scene_reset == SceneReset::Dashboard && e.scene_reset_command.trim().is_empty() {
        return Err(bad(
            "episode.scene_reset_command",
            &e.scene_reset_command,
            "must not be empty with scene_reset = \"dashboard\"",
        ));
    }
    positive("episode.home_timeout", e.home_timeout)?;
    positive("episode.scene_reset_timeout", e.scene_reset_timeout)?;
    Ok(())
}

/// `[operator]`.
fn validate_operator(o: &OperatorConfig) -> Result<(), ConfigValidateError> {
    if o.uids.is_empty() && o.gids.is_empty() && !o.own_uid {
        return Err(bad(
            "operator.uids",
            &o.uids,
            "operator.uids and operator.gids are both empty and operator.own_uid is false: nobody could clear a fault",
        ));
    }
    Ok(())
}

/// `[realtime]`.
fn validate_realtime(rt: &RealtimeConfig) -> Result<(), ConfigValidateError> {
    if !(0..=99).contains(&rt.fifo_priority) {
        return Err(bad(
            "realtime.fifo_priority",
            rt.fifo_priority,
            "must be 0 (off) … 99",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_scale_is_derived_or_checked_against_the_robot_timestamp_rate() {
        let t = |clock, time_scale| TimingConfig {
            clock,
            time_scale,
            ..Default::default()
        };
        use ClockMode::*;
        // Derived when unset; the configured value when it agrees.
        assert_eq!(resolve_time_scale(&t(Robot, None), Some(3.97)), Ok(3.97));
        assert_eq!(resolve_time_scale(&t(Robot, Some(4.0)), Some(3.9)), Ok(4.0));
        // A wrong value is refused, naming the field and the measured rate.
        let e = resolve_time_scale(&t(Robot, Some(1.0)), Some(4.0)).unwrap_err();
        assert!(matches!(e, TimeScaleError::Mismatch { .. }));
        assert!(e.to_string().contains("timing.time_scale = 1"), "{e}");
        assert!(e.to_string().contains("4.00×"), "{e}");
        // Wall clock against an accelerated robot.
        assert_eq!(resolve_time_scale(&t(Wall, None), Some(1.01)), Ok(1.0));
        let e = resolve_time_scale(&t(Wall, None), Some(10.0)).unwrap_err();
        assert!(e.to_string().contains("clock = \"robot\""), "{e}");
        // No progress is an error outside lockstep; lockstep checks nothing.
        assert_eq!(
            resolve_time_scale(&t(Robot, None), None),
            Err(TimeScaleError::NoProgress)
        );
        assert_eq!(resolve_time_scale(&t(Lockstep, None), None), Ok(1.0));
    }

    #[test]
    fn a_lockstep_simulator_at_another_rate_is_refused_naming_both() {
        assert_eq!(check_lockstep_rate(7.5, 0.0), Ok(()));
        assert_eq!(check_lockstep_rate(7.5, 7.5), Ok(()));
        let e = check_lockstep_rate(7.5, 10.0).unwrap_err().to_string();
        assert!(e.contains("rate_hz = 7.5 Hz") && e.contains("10 Hz"), "{e}");
    }

    #[test]
    fn example_configs_validate() {
        for (name, text) in [
            ("sim.toml", include_str!("../config/sim.toml")),
            ("robot.toml", include_str!("../config/robot.toml")),
        ] {
            Config::from_toml(text).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn unknown_field_is_refused_by_name() {
        let e = Config::from_toml("[limits]\nstep_maxx = 1.0\n").unwrap_err();
        assert!(e.to_string().contains("step_maxx"), "{e}");
    }

    #[test]
    fn bad_value_names_the_field() {
        let e = Config::from_toml("[limits]\nstep_max_norm = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("limits.step_max_norm"), "{e}");
        let e =
            Config::from_toml("[limits]\nbox_min = [0.0, 0.0, 0.0]\nbox_max = [0.1, -0.1, 0.1]\n")
                .unwrap_err();
        assert!(e.to_string().contains("limits.box_max"), "{e}");
        let e = Config::from_toml("[timing]\nrate_hz = 10.0\naction_deadline = 0.2\n").unwrap_err();
        assert!(e.to_string().contains("timing.action_deadline"), "{e}");
        let e = Config::from_toml("namespace = \"a b\"\n").unwrap_err();
        assert!(e.to_string().contains("namespace"), "{e}");
        let e = Config::from_toml("[limits]\ngripper_max = 0.08\n").unwrap_err();
        assert!(e.to_string().contains("limits.gripper_max"), "{e}");
    }

    #[test]
    fn a_mostly_unreachable_box_is_refused_with_the_numbers() {
        let e = Config::from_toml(
            "[limits]\nbox_min = [0.35, 0.35, 0.3]\nbox_max = [0.6, 0.6, 0.6]\n[robot]\nhome_q = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]\n",
        )
        .unwrap_err();
        let t = e.to_string();
        assert!(
            t.contains("limits.box_min") && t.contains("% of the box is reachable"),
            "{t}"
        );
    }

    #[test]
    fn a_home_outside_the_box_is_refused_with_its_tcp() {
        let e = Config::from_toml(
            "[limits]\nbox_min = [-0.45, -0.30, 0.0]\nbox_max = [-0.15, 0.15, 0.12]\n",
        )
        .unwrap_err();
        let t = e.to_string();
        assert!(t.contains("robot.home_q") && t.contains("TCP at"), "{t}");
    }

    #[test]
    fn sim_box_is_the_task_area_and_mostly_reachable() {
        let c = Config::from_toml(include_str!("../config/sim.toml")).unwrap();
        assert_eq!(c.limits.box_min, [-0.43, -0.27, 0.0]);
        assert_eq!(c.limits.box_max, [-0.15, 0.12, 0.30]);
        let f = c.region().reachable_fraction();
        assert!(f > 0.75, "{f}");
    }

    #[test]
    fn defaults_are_valid() {
        Config::default().validate().unwrap();
        assert_eq!(Config::default().period_ns(), 133_333_333);
    }
}
