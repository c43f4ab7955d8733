//! Demo collection (`s2s-learner collect …`): generated trajectories executed
//! open-loop on the robot through the running `s2s-controller`, every step
//! recorded to disk.
//!
//! * `collect run` opens the controller's iceoryx2 services (namespace
//!   `--namespace`, explicit config), reads [`ControllerStatus`] for the
//!   limits and the rate, then for each trajectory of a generated-trajectory
//!   file: sends `ResetEpisode`, waits for the new episode, and answers every
//!   observation with an [`Action`] that moves the controller's target along
//!   the trajectory (resampled to one waypoint per tick, spacing within
//!   `step_max` so the controller's clamp never distorts the path), the
//!   gripper held at `--gripper`. A demo ends on `terminal` (DI 0, success),
//!   `truncated`, a fault, or `--settle-ticks` after the last waypoint. Each
//!   demo is one append-only JSON-lines file (format in `learner/FORMATS.md`).
//!   The learner only proposes: when it stops (end, error, Ctrl-C, kill) the
//!   controller holds the arm after its action deadline.
//! * `collect sketch` is the scripted "person who draws" of the simulator
//!   demo: a smooth 3D path from the TCP to a press point, projected with
//!   `calibration.json` into both sketch views (user-sketch JSON) and drawn
//!   over the camera snapshots.
//! * `collect report` summarises demo files (outcome, steps, final TCP error
//!   against a reference path) and plots generated vs executed paths.
use crate::camera::Calibration;
use crate::error::LearnerError;
use crate::eval::GeneratedFile;
use crate::raster;
use crate::sketch::{SketchFile, SketchView};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use plotters::prelude::*;
use s2s_shm::{
    Action, Command, CommandKind, CommandSource, ControllerState, ControllerStatus, Observation,
    StepRecord, services,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Version of the demo file format.
pub const DEMO_FORMAT_VERSION: u32 = 1;

/// Errors of demo collection.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// A learner file error (I/O, JSON, PNG, calibration, plot).
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// iceoryx2 refused a node, service or port.
    #[error("iceoryx2: {0}")]
    Shm(String),
    /// No controller answered on the namespace.
    #[error(
        "no controller status on namespace {namespace:?} within {secs} s (is s2s-controller running with this namespace?)"
    )]
    NoController {
        /// The namespace.
        namespace: String,
        /// The timeout, s.
        secs: f64,
    },
    /// The controller went silent or did not do what was asked in time.
    #[error("timed out after {secs} s waiting for {what}")]
    Timeout {
        /// What was awaited.
        what: String,
        /// The timeout, s.
        secs: f64,
    },
    /// The controller refused a command or is in a state collection cannot use.
    #[error("controller: {0}")]
    Controller(String),
    /// The controller refused the episode reset (its state, as it said).
    #[error("controller: refused the episode reset in state {0}")]
    ResetRefused(String),
    /// The arm faulted while the controller homed it or reset the scene
    /// (e.g. a protective stop on contact); the next reset clears it where
    /// the controller allows the learner to.
    #[error("controller: faulted during the episode reset: {0}")]
    ResetFaulted(String),
    /// Bad input (trajectory file, limits, arguments).
    #[error("{0}")]
    Invalid(String),
    /// SIGINT/SIGTERM: stopped proposing.
    #[error("interrupted (SIGINT/SIGTERM); the controller holds the arm")]
    Interrupted,
}

/// Result of collection functions.
pub type Result<T> = std::result::Result<T, CollectError>;

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CollectError + '_ {
    move |source| {
        CollectError::Learner(LearnerError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

fn json_err(path: &Path) -> impl FnOnce(serde_json::Error) -> CollectError + '_ {
    move |source| {
        CollectError::Learner(LearnerError::Json {
            path: path.to_path_buf(),
            source,
        })
    }
}

fn shm<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> CollectError {
    move |e| CollectError::Shm(format!("{what}: {e:?}"))
}

// ---------------------------------------------------------------- CLI

/// `s2s-learner collect …`.
#[derive(Debug, clap::Args)]
pub struct CollectArgs {
    /// What to do.
    #[command(subcommand)]
    pub cmd: CollectCmd,
}

/// The collect subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum CollectCmd {
    /// Execute generated trajectories through a running controller and record demos.
    Run(RunArgs),
    /// Scripted sketch pair for an unattended demo (nobody draws).
    Sketch(SketchArgs),
    /// Summarise demo files and plot generated vs executed paths.
    Report(ReportArgs),
}

/// `collect run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Controller namespace (iceoryx2 services `<ns>/…`).
    #[arg(long)]
    pub namespace: String,
    /// Generated-trajectory JSON (`generate --out`).
    #[arg(long)]
    pub trajectories: PathBuf,
    /// Output folder: `demo-NNN.jsonl` per trajectory, `collect.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Gripper opening held during the demo, m (button/toast press: 0, closed);
    /// with `--gripper-rule pick-place`, the opening while the gripper is open.
    #[arg(long, default_value_t = 0.0)]
    pub gripper: f64,
    /// When the gripper moves during a demo (FORMATS.md, "gripper rule"):
    /// `hold` keeps `--gripper`; `pick-place` opens it, closes it at the
    /// path's first low point (held there `--grip-ticks` ticks while the
    /// fingers close) and opens it again at the end.
    #[arg(long, value_enum, default_value = "hold")]
    pub gripper_rule: GripperRule,
    /// Ticks the pick-place rule waits at the grasp point.
    #[arg(long, default_value_t = 8)]
    pub grip_ticks: usize,
    /// Waypoint spacing, m per tick (default and maximum: 0.9 × the
    /// controller's step_max).
    #[arg(long)]
    pub max_step: Option<f64>,
    /// Ticks to hold the last waypoint before the demo counts as complete.
    #[arg(long, default_value_t = 15)]
    pub settle_ticks: u32,
    /// Wall seconds to wait for the controller's status or next observation.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Wall seconds an episode reset (home + scene reset) may take.
    #[arg(long, default_value_t = 120.0)]
    pub reset_timeout: f64,
    /// Collect at most this many demos (default: one per trajectory).
    #[arg(long)]
    pub limit: Option<usize>,
}

/// How the gripper moves during a demo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GripperRule {
    /// The opening `--gripper` throughout.
    Hold,
    /// Open; closed from the path's first low point; open at the end.
    PickPlace,
}

/// The first low point of a path: the index of the lowest point before the
/// path first rises 1 cm above its lowest height so far (where a grasp
/// closes). `None` when it never rises again.
pub fn first_low_point(path: &[[f64; 3]]) -> Option<usize> {
    let mut low = 0usize;
    for (i, p) in path.iter().enumerate() {
        if p[2] < path[low][2] {
            low = i;
        } else if p[2] > path[low][2] + 0.01 && low > 0 {
            return Some(low);
        }
    }
    None
}

/// One tick of a demo's plan: the target and the gripper opening.
pub type PlanTick = ([f64; 3], f64);

/// The per-tick plan of a demo: (target, gripper opening) for each tick
/// before the settle ticks, and the opening while settling.
pub fn gripper_plan(
    waypoints: &[[f64; 3]],
    rule: GripperRule,
    open: f64,
    closed: f64,
    grip_ticks: usize,
) -> Result<(Vec<PlanTick>, f64)> {
    match rule {
        GripperRule::Hold => Ok((waypoints.iter().map(|w| (*w, open)).collect(), open)),
        GripperRule::PickPlace => {
            let g = first_low_point(waypoints).ok_or_else(|| {
                CollectError::Invalid(
                    "gripper rule pick-place: the path has no low point it rises from (no grasp)"
                        .into(),
                )
            })?;
            let mut plan: Vec<PlanTick> = waypoints[..=g].iter().map(|w| (*w, open)).collect();
            plan.extend(std::iter::repeat_n((waypoints[g], closed), grip_ticks));
            plan.extend(waypoints[g + 1..].iter().map(|w| (*w, closed)));
            Ok((plan, open))
        }
    }
}

/// `collect sketch`.
#[derive(Debug, Clone, clap::Args)]
pub struct SketchArgs {
    /// calibration.json of the cameras.
    #[arg(long)]
    pub calibration: PathBuf,
    /// Start of the path (the TCP at home), `x,y,z` m.
    #[arg(long, allow_hyphen_values = true)]
    pub start: String,
    /// Press point (end of the path), `x,y,z` m.
    #[arg(long, allow_hyphen_values = true)]
    pub end: String,
    /// Height above the press point the path comes down from, m.
    #[arg(long, default_value_t = 0.08)]
    pub approach: f64,
    /// Points the path visits on the way, `x,y,z` m, each reached from above
    /// and left upwards (e.g. a grasp before the place); repeatable.
    #[arg(long = "via", allow_hyphen_values = true)]
    pub via: Vec<String>,
    /// Draw like a person: pass each view's projected stroke through the
    /// hand-drawn-like family (uneven speed, tremor, a small rotation and
    /// shift; `augment::hand_drawn`) with this seed. Without it the sketch
    /// is the exact projection.
    #[arg(long)]
    pub hand_drawn_seed: Option<u64>,
    /// Output sketch JSON (user-sketch format).
    #[arg(long)]
    pub out: PathBuf,
    /// Output 3D path (generated-trajectory format, one trajectory).
    #[arg(long)]
    pub path_out: PathBuf,
    /// Folder with `<camera>.png` snapshots to draw the sketch over.
    #[arg(long)]
    pub snapshots: Option<PathBuf>,
    /// Where the overlays go (`<camera>-sketch.png`); default: --snapshots.
    #[arg(long)]
    pub overlay_dir: Option<PathBuf>,
}

/// `collect report`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// Folder of demo files (`collect run --out`).
    #[arg(long)]
    pub dir: PathBuf,
    /// Reference 3D path (e.g. `collect sketch --path-out`).
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Write a PNG plot here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Write the summary JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A `bc eval --out` file to summarise in the report.
    #[arg(long)]
    pub bc_eval: Option<PathBuf>,
    /// An `rl run --out` folder (episodes.jsonl, eval.json) to summarise.
    #[arg(long)]
    pub rl_dir: Option<PathBuf>,
    /// The sketch the demos were generated from (with `--calibration`): its
    /// end dots are triangulated, so the end error splits into the
    /// sketch's own offset from `--reference` and the demos' offset from
    /// the sketch.
    #[arg(long, requires = "calibration")]
    pub sketch: Option<PathBuf>,
    /// calibration.json of the cameras the sketch was drawn on.
    #[arg(long, requires = "sketch")]
    pub calibration: Option<PathBuf>,
}

/// Runs a `collect` subcommand.
pub fn main(args: CollectArgs) -> Result<()> {
    match args.cmd {
        CollectCmd::Run(a) => {
            let s = run(&a)?;
            for d in &s.demos {
                println!(
                    "demo {}: {} after {} steps (episode {}, reward {})",
                    d.demo, d.outcome, d.steps, d.episode_id, d.reward
                );
            }
            println!(
                "collected {} demos ({} successful) into {}",
                s.demos.len(),
                s.demos
                    .iter()
                    .filter(|d| d.outcome == Outcome::Success)
                    .count(),
                a.out.display()
            );
            Ok(())
        }
        CollectCmd::Sketch(a) => sketch(&a),
        CollectCmd::Report(a) => {
            let r = report(&a)?;
            print!("{}", r.text());
            Ok(())
        }
    }
}

// ---------------------------------------------------------------- planning

/// The per-tick step limits the controller publishes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepLimits {
    /// Per axis, m per tick (≤ 0: none).
    pub axis: [f64; 3],
    /// Euclidean norm, m per tick (≤ 0: none).
    pub norm: f64,
}

impl StepLimits {
    /// From the controller status.
    pub fn of(s: &ControllerStatus) -> Self {
        Self {
            axis: s.step_max_axis,
            norm: s.step_max_norm,
        }
    }

    /// The largest step length that every limit allows in any direction.
    pub fn isotropic(&self) -> Option<f64> {
        self.axis
            .iter()
            .copied()
            .chain(std::iter::once(self.norm))
            .filter(|v| v.is_finite() && *v > 0.0)
            .reduce(f64::min)
    }

    /// Whether `d` passes the limits unclamped (with a relative slack `eps`).
    pub fn admits(&self, d: [f64; 3], eps: f64) -> bool {
        let axis_ok =
            (0..3).all(|i| self.axis[i] <= 0.0 || d[i].abs() <= self.axis[i] * (1.0 + eps));
        axis_ok && (self.norm <= 0.0 || norm(d) <= self.norm * (1.0 + eps))
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    norm(sub(a, b))
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Resamples the polyline `start → path[0] → … → path[n-1]` by arc length
/// into waypoints `step` apart (the last one exactly the path's end, closer).
/// The start itself is not a waypoint: waypoint k is the target after k+1
/// ticks, so consecutive targets are never more than `step` apart.
pub fn plan_waypoints(start: [f64; 3], path: &[[f64; 3]], step: f64) -> Vec<[f64; 3]> {
    let mut pts = Vec::with_capacity(path.len() + 1);
    pts.push(start);
    pts.extend_from_slice(path);
    let mut out = Vec::new();
    if step.is_nan() || step <= 0.0 {
        return out;
    }
    let mut next = step; // arc length of the next waypoint
    let mut s0 = 0.0; // arc length at pts[i]
    for w in pts.windows(2) {
        let len = dist(w[0], w[1]);
        while len > 0.0 && next <= s0 + len {
            out.push(lerp(w[0], w[1], (next - s0) / len));
            next += step;
        }
        s0 += len;
    }
    let end = *pts.last().unwrap_or(&start);
    if out.last().is_none_or(|l| dist(*l, end) > 1e-9) && s0 > 0.0 {
        out.push(end);
    }
    out
}

/// Relative margin kept below the controller's step limits when a Δ has to
/// be scaled down: scaling exactly to the limit can land one ulp above it
/// (`d · (a/|d|)` rounds either way, and the controller computes the norm
/// its own overflow-safe way), which the controller's filter then flags as
/// STEP_CLAMPED. Seen after a held tick, when the base is re-seeded from the
/// measured pose and the next waypoint is further than one step away.
const CLAMP_MARGIN: f64 = 1e-9;

/// Scales `d` down so that it passes `lim` strictly (keeps the direction).
pub fn clamp_step(d: [f64; 3], lim: &StepLimits) -> [f64; 3] {
    let mut k: f64 = 1.0;
    for (di, ai) in d.iter().zip(lim.axis) {
        if ai > 0.0 && di.abs() > ai {
            k = k.min(ai / di.abs());
        }
    }
    let n = norm(d);
    if lim.norm > 0.0 && n > lim.norm {
        k = k.min(lim.norm / n);
    }
    if k < 1.0 {
        k *= 1.0 - CLAMP_MARGIN;
    }
    [d[0] * k, d[1] * k, d[2] * k]
}

/// The action's Δ from the controller's current target (`base`) towards
/// `waypoint`, within the limits.
pub fn delta_towards(base: [f64; 3], waypoint: [f64; 3], lim: &StepLimits) -> [f64; 3] {
    clamp_step(sub(waypoint, base), lim)
}

/// The Δ sequence that walks a target from `start` through `waypoints`,
/// integrating like the controller (`target += Δ`).
pub fn action_sequence(start: [f64; 3], waypoints: &[[f64; 3]], lim: &StepLimits) -> Vec<[f64; 3]> {
    let mut t = start;
    waypoints
        .iter()
        .map(|w| {
            let d = delta_towards(t, *w, lim);
            t = [t[0] + d[0], t[1] + d[1], t[2] + d[2]];
            d
        })
        .collect()
}

// ---------------------------------------------------------------- demo file

/// Controller limits and rate, as recorded in a demo header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerInfo {
    /// Tick rate, Hz.
    pub rate_hz: f64,
    /// Step limits.
    pub step_max: StepLimits,
    /// 0 clamp, 1 reject.
    pub step_mode: u32,
    /// Workspace box.
    pub box_min: [f64; 3],
    /// Workspace box.
    pub box_max: [f64; 3],
    /// Target floor.
    pub z_min: f64,
    /// Gripper range.
    pub gripper_min: f64,
    /// Gripper range.
    pub gripper_max: f64,
    /// Step limit per episode (0: none).
    pub max_episode_steps: u32,
    /// Action deadline after the observation, s.
    pub action_deadline_s: f64,
}

impl ControllerInfo {
    fn of(s: &ControllerStatus) -> Self {
        Self {
            rate_hz: s.rate_hz,
            step_max: StepLimits::of(s),
            step_mode: s.step_mode,
            box_min: s.box_min,
            box_max: s.box_max,
            z_min: s.z_min,
            gripper_min: s.gripper_min,
            gripper_max: s.gripper_max,
            max_episode_steps: s.max_episode_steps,
            action_deadline_s: s.action_deadline_s,
        }
    }
}

/// First line of a demo file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoHeader {
    /// [`DEMO_FORMAT_VERSION`].
    pub version: u32,
    /// Demo index in the collection run (= trajectory index).
    pub demo: usize,
    /// Controller namespace.
    pub namespace: String,
    /// The generated-trajectory file.
    pub trajectory_file: String,
    /// The trajectory as generated (base frame, m).
    pub trajectory: Vec<[f64; 3]>,
    /// The per-tick targets planned from the start TCP through the trajectory.
    pub waypoints: Vec<[f64; 3]>,
    /// Measured TCP position at the first observation of the episode.
    pub start_tcp: [f64; 3],
    /// Gripper opening held, m (the open opening under a gripper rule).
    pub gripper: f64,
    /// The gripper rule (absent: `hold`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper_rule: Option<GripperRule>,
    /// Waypoint spacing, m per tick.
    pub step: f64,
    /// Controller episode id.
    pub episode_id: u64,
    /// The controller's limits and rate.
    pub controller: ControllerInfo,
}

/// The observation fields recorded per step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsRec {
    /// Observation sequence number.
    pub seq: u64,
    /// Controller tick.
    pub tick: u64,
    /// Robot time, s.
    pub robot_time_s: f64,
    /// Episode id.
    pub episode_id: u64,
    /// Step in the episode.
    pub episode_step: u32,
    /// StatusFlags bits.
    pub status_flags: u32,
    /// ControllerState.
    pub state: u8,
    /// Measured TCP pose x y z rx ry rz.
    pub tcp_pose: [f64; 6],
    /// Measured TCP velocity.
    pub tcp_speed: [f64; 6],
    /// Measured TCP wrench.
    pub tcp_force: [f64; 6],
    /// Joint positions.
    pub q: [f64; 6],
    /// Joint velocities.
    pub qd: [f64; 6],
    /// Last commanded target.
    pub target_xyz: [f64; 3],
    /// Measured gripper opening, m.
    pub gripper_opening: f64,
    /// Reward.
    pub reward: f64,
    /// Executed Δxyz + gripper of the previous tick.
    pub last_action: [f64; 4],
    /// Success.
    pub terminal: bool,
    /// Step limit reached.
    pub truncated: bool,
}

impl From<&Observation> for ObsRec {
    fn from(o: &Observation) -> Self {
        Self {
            seq: o.seq,
            tick: o.tick,
            robot_time_s: o.robot_time_s,
            episode_id: o.episode_id,
            episode_step: o.episode_step,
            status_flags: o.status_flags,
            state: o.state,
            tcp_pose: o.tcp_pose,
            tcp_speed: o.tcp_speed,
            tcp_force: o.tcp_force,
            q: o.q,
            qd: o.qd,
            target_xyz: o.target_xyz,
            gripper_opening: o.gripper_opening,
            reward: o.reward,
            last_action: o.last_action,
            terminal: o.terminal == 1,
            truncated: o.truncated == 1,
        }
    }
}

/// The action sent for a step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionRec {
    /// Step of the target, m.
    pub delta_xyz: [f64; 3],
    /// Gripper opening target, m.
    pub gripper: f64,
    /// The waypoint this step aimed at.
    pub waypoint: [f64; 3],
    /// policy_version sent (demo index + 1).
    pub policy_version: u64,
}

/// The controller's record of the tick (from `<ns>/step`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRec {
    /// Controller tick.
    pub tick: u64,
    /// obs_seq of the action received (0 none).
    pub action_obs_seq: u64,
    /// LimitFlags bits.
    pub limit_flags: u32,
    /// Δxyz + gripper as received.
    pub proposed: [f64; 4],
    /// Δxyz + gripper after the safety filter.
    pub executed: [f64; 4],
    /// Target after the tick.
    pub target_xyz: [f64; 3],
    /// Measured TCP at tick start.
    pub measured_xyz: [f64; 3],
    /// ControllerState after the tick.
    pub state: u8,
}

impl From<&StepRecord> for StepRec {
    fn from(r: &StepRecord) -> Self {
        Self {
            tick: r.tick,
            action_obs_seq: r.action_obs_seq,
            limit_flags: r.limit_flags,
            proposed: r.proposed,
            executed: r.executed,
            target_xyz: r.target_xyz,
            measured_xyz: r.measured_xyz,
            state: r.state,
        }
    }
}

/// One step: the observation, the action sent for it (none on the last
/// observation of a demo), and the controller's step record of that tick
/// (none if it did not arrive in time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoStep {
    /// The observation.
    pub obs: ObsRec,
    /// The action, if one was sent.
    pub action: Option<ActionRec>,
    /// The controller's record of the tick.
    pub record: Option<StepRec>,
}

/// How a demo ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// DI 0: the task succeeded (reward 1).
    Success,
    /// The controller's step limit.
    Truncated,
    /// The trajectory ended (and settled) without success.
    Completed,
    /// The controller faulted or stopped.
    Fault,
    /// Something else reset or stopped the episode, or SIGINT/SIGTERM.
    Aborted,
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Outcome::Success => "success",
            Outcome::Truncated => "truncated",
            Outcome::Completed => "completed",
            Outcome::Fault => "fault",
            Outcome::Aborted => "aborted",
        })
    }
}

/// Last line of a complete demo file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoEnd {
    /// How it ended.
    pub outcome: Outcome,
    /// Steps recorded.
    pub steps: usize,
    /// Reward of the last observation.
    pub reward: f64,
    /// Measured TCP at the last observation.
    pub final_tcp: [f64; 3],
}

/// One line of a demo file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
// One line is built, written and dropped at a time: variant sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum DemoLine {
    /// First line.
    Header(DemoHeader),
    /// One per step.
    Step(DemoStep),
    /// Last line (missing if collection died mid-demo).
    End(DemoEnd),
}

/// Appends demo lines to a file, flushing each one (a crash loses at most
/// the line being written; [`read_demo`] skips a torn last line).
pub struct DemoWriter {
    file: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

impl DemoWriter {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path) -> Result<Self> {
        let f = std::fs::File::create(path).map_err(io(path))?;
        Ok(Self {
            file: std::io::BufWriter::new(f),
            path: path.to_path_buf(),
        })
    }

    /// Appends one line and flushes it to the OS.
    pub fn push(&mut self, line: &DemoLine) -> Result<()> {
        let mut s = serde_json::to_string(line).map_err(json_err(&self.path))?;
        s.push('\n');
        self.file.write_all(s.as_bytes()).map_err(io(&self.path))?;
        self.file.flush().map_err(io(&self.path))
    }

    /// Flushes and fsyncs.
    pub fn sync(&mut self) -> Result<()> {
        self.file.flush().map_err(io(&self.path))?;
        self.file.get_ref().sync_all().map_err(io(&self.path))
    }
}

/// A demo file read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    /// The header.
    pub header: DemoHeader,
    /// The steps.
    pub steps: Vec<DemoStep>,
    /// The end line (None: collection stopped mid-demo).
    pub end: Option<DemoEnd>,
}

/// Reads a demo file. A torn (unparseable) last line is ignored; a bad line
/// elsewhere is an error.
pub fn read_demo(path: &Path) -> Result<Demo> {
    let f = std::fs::File::open(path).map_err(io(path))?;
    let lines: Vec<String> = std::io::BufReader::new(f)
        .lines()
        .collect::<std::result::Result<_, _>>()
        .map_err(io(path))?;
    let mut header = None;
    let mut steps = Vec::new();
    let mut end = None;
    let n = lines.len();
    for (i, l) in lines.iter().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let line: DemoLine = match serde_json::from_str(l) {
            Ok(x) => x,
            Err(_) if i + 1 == n => break, // torn last line
            Err(e) => return Err(json_err(path)(e)),
        };
        match line {
            DemoLine::Header(h) => header = Some(h),
            DemoLine::Step(s) => steps.push(s),
            DemoLine::End(e) => end = Some(e),
        }
    }
    let header = header
        .ok_or_else(|| CollectError::Invalid(format!("{}: no header line", path.display())))?;
    Ok(Demo { header, steps, end })
}

/// The demo files of a folder, in order.
pub fn demo_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("demo-") && n.ends_with(".jsonl"))
        })
        .collect();
    v.sort();
    Ok(v)
}

pub(crate) fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("json.part");
    std::fs::write(&tmp, text).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

// ---------------------------------------------------------------- run

/// Summary of one collected demo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoSummary {
    /// Demo index.
    pub demo: usize,
    /// Demo file.
    pub file: String,
    /// Controller episode id.
    pub episode_id: u64,
    /// How it ended.
    pub outcome: Outcome,
    /// Steps recorded.
    pub steps: usize,
    /// Reward of the last observation.
    pub reward: f64,
}

/// `collect.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectSummary {
    /// The namespace.
    pub namespace: String,
    /// The trajectory file.
    pub trajectories: String,
    /// One per demo.
    pub demos: Vec<DemoSummary>,
}

/// The learner's iceoryx2 ports to one controller (observations, actions,
/// step records, status, commands); shared with the RL loop (`crate::rl`).
pub(crate) struct Ports {
    node: Node<ipc::Service>,
    obs: Subscriber<ipc::Service, Observation, ()>,
    obs_listener: Listener<ipc::Service>,
    act: Publisher<ipc::Service, Action, ()>,
    act_notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    steps: Subscriber<ipc::Service, StepRecord, ()>,
    status: Subscriber<ipc::Service, ControllerStatus, ()>,
    cmd: Publisher<ipc::Service, Command, ()>,
    cmd_seq: u64,
    last_status: Option<ControllerStatus>,
}

impl Ports {
    pub(crate) fn open(ns: &str) -> Result<Self> {
        services::validate_namespace(ns)
            .map_err(|e| CollectError::Invalid(format!("--namespace {ns:?}: {e}")))?;
        let cfg = services::config(None);
        let node = NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .map_err(shm("node"))?;
        let e = |x: services::ServiceOpenError| CollectError::Shm(x.to_string());
        let obs = services::observation(&node, ns)
            .map_err(e)?
            .subscriber_builder()
            .buffer_size(services::OBSERVATION_MAX_BUFFER)
            .create()
            .map_err(shm("observation subscriber"))?;
        let obs_listener = services::observation_event(&node, ns)
            .map_err(e)?
            .listener_builder()
            .create()
            .map_err(shm("observation listener"))?;
        let act = services::action(&node, ns)
            .map_err(e)?
            .publisher_builder()
            .create()
            .map_err(shm("action publisher"))?;
        let act_notifier = services::action_event(&node, ns)
            .map_err(e)?
            .notifier_builder()
            .create()
            .map_err(shm("action notifier"))?;
        let steps = services::step(&node, ns)
            .map_err(e)?
            .subscriber_builder()
            .buffer_size(services::STEP_MAX_BUFFER)
            .create()
            .map_err(shm("step subscriber"))?;
        let status = services::status(&node, ns)
            .map_err(e)?
            .subscriber_builder()
            .create()
            .map_err(shm("status subscriber"))?;
        let cmd = services::command(&node, ns)
            .map_err(e)?
            .publisher_builder()
            .create()
            .map_err(shm("command publisher"))?;
        Ok(Self {
            node,
            obs,
            obs_listener,
            act,
            act_notifier,
            steps,
            status,
            cmd,
            cmd_seq: 0,
            last_status: None,
        })
    }

    pub(crate) fn check_signal(&self) -> Result<()> {
        match self.node.wait(Duration::ZERO) {
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => {
                Err(CollectError::Interrupted)
            }
            _ => Ok(()),
        }
    }

    pub(crate) fn poll_status(&mut self) -> Option<ControllerStatus> {
        while let Ok(Some(s)) = self.status.receive() {
            self.last_status = Some(*s);
        }
        self.last_status
    }

    pub(crate) fn wait_status(&mut self, ns: &str, timeout: f64) -> Result<ControllerStatus> {
        let until = Instant::now() + Duration::from_secs_f64(timeout);
        loop {
            self.check_signal()?;
            if let Some(s) = self.poll_status() {
                return Ok(s);
            }
            if Instant::now() > until {
                return Err(CollectError::NoController {
                    namespace: ns.into(),
                    secs: timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub(crate) fn command(&mut self, kind: CommandKind) -> Result<()> {
        self.cmd_seq += 1;
        self.cmd
            .send_copy(Command::new(self.cmd_seq, kind, CommandSource::Learner))
            .map(|_| ())
            .map_err(shm("send command"))
    }

    /// Latest observation, waiting at most `timeout` (wall) for one newer than `after_seq`.
    pub(crate) fn next_obs(&mut self, after_seq: u64, timeout: f64) -> Result<Observation> {
        let until = Instant::now() + Duration::from_secs_f64(timeout);
        loop {
            self.check_signal()?;
            let mut latest = None;
            while let Ok(Some(o)) = self.obs.receive() {
                if o.seq > after_seq {
                    latest = Some(*o);
                }
            }
            if let Some(o) = latest {
                return Ok(o);
            }
            if Instant::now() > until {
                let st = self.poll_status();
                return Err(CollectError::Timeout {
                    what: format!(
                        "the controller's next observation (is it running? last status state {:?})",
                        st.and_then(|s| ControllerState::from_u8(s.state as u8))
                    ),
                    secs: timeout,
                });
            }
            let _ = self
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(20));
        }
    }

    pub(crate) fn send(&mut self, a: Action) -> Result<()> {
        self.act.send_copy(a).map_err(shm("send action"))?;
        self.act_notifier.notify().map_err(shm("notify action"))?;
        Ok(())
    }
}

pub(crate) fn state_of(o: &Observation) -> Option<ControllerState> {
    ControllerState::from_u8(o.state)
}

fn load_trajectories(path: &Path) -> Result<Vec<Vec<[f64; 3]>>> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let f: GeneratedFile = serde_json::from_str(&text).map_err(json_err(path))?;
    if f.frame != "base" || f.units != "m" {
        return Err(CollectError::Invalid(format!(
            "{}: frame {:?} units {:?}; expected base / m",
            path.display(),
            f.frame,
            f.units
        )));
    }
    if f.trajectories.is_empty() {
        return Err(CollectError::Invalid(format!(
            "{}: no trajectories",
            path.display()
        )));
    }
    for (i, t) in f.trajectories.iter().enumerate() {
        if t.len() < 2 || t.iter().flatten().any(|v| !v.is_finite()) {
            return Err(CollectError::Invalid(format!(
                "{}: trajectory {i} has < 2 points or non-finite values",
                path.display()
            )));
        }
    }
    Ok(f.trajectories)
}

/// Wall-clock bounds of talking to the controller.
#[derive(Debug, Clone)]
pub(crate) struct Waits {
    /// Controller namespace.
    pub namespace: String,
    /// Wall seconds to wait for the controller's status or next observation.
    pub timeout: f64,
    /// Wall seconds an episode reset (home + scene reset) may take.
    pub reset_timeout: f64,
}

/// Resets the episode and waits until a new one is running (Hold/Servo).
fn reset_episode(p: &mut Ports, a: &Waits) -> Result<u64> {
    let mut st = p.wait_status(&a.namespace, a.timeout)?;
    let state = ControllerState::from_u8(st.state as u8);
    if matches!(
        state,
        Some(ControllerState::Fault | ControllerState::Stopped)
    ) {
        // A fault only the operator may clear (the controller says so: a
        // pose-limit fault on a real cell, an operator's Stop).
        if st
            .status()
            .contains(s2s_shm::StatusFlags::OPERATOR_REQUIRED)
        {
            return Err(CollectError::Controller(format!(
                "in {state:?} with faults {:?}, which only the operator may clear: \
                 `s2s-controller ctl clear-fault`",
                st.faults()
            )));
        }
        if st.allow_learner_clear == 1 {
            tracing::warn!(faults = ?st.faults(), "controller in fault: sending clear-fault");
            p.command(CommandKind::ClearFault)?;
            let until = Instant::now() + Duration::from_secs_f64(a.reset_timeout);
            loop {
                p.check_signal()?;
                st = p.poll_status().unwrap_or(st);
                if matches!(
                    ControllerState::from_u8(st.state as u8),
                    Some(ControllerState::Hold | ControllerState::Servo)
                ) {
                    break;
                }
                if Instant::now() > until {
                    return Err(CollectError::Timeout {
                        what: "the fault to clear".into(),
                        secs: a.reset_timeout,
                    });
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        } else {
            return Err(CollectError::Controller(format!(
                "in {state:?} with faults {:?}; clear it with `s2s-controller ctl clear-fault`",
                st.faults()
            )));
        }
    }
    let before = st.episode_id;
    let refused = st.commands_refused;
    p.command(CommandKind::ResetEpisode)?;
    let until = Instant::now() + Duration::from_secs_f64(a.reset_timeout);
    let mut last_tick = (st.ticks, Instant::now());
    loop {
        p.check_signal()?;
        if let Some(s) = p.poll_status() {
            if s.commands_refused > refused && s.episode_id == before {
                return Err(CollectError::ResetRefused(format!(
                    "{:?}",
                    ControllerState::from_u8(s.state as u8)
                )));
            }
            if s.episode_id > before
                && matches!(
                    ControllerState::from_u8(s.state as u8),
                    Some(ControllerState::Hold | ControllerState::Servo)
                )
            {
                return Ok(s.episode_id);
            }
            if matches!(
                ControllerState::from_u8(s.state as u8),
                Some(ControllerState::Fault | ControllerState::Stopped)
            ) && s.episode_id == before
                && s.ticks > st.ticks + 2
            {
                return Err(CollectError::ResetFaulted(format!("{:?}", s.faults())));
            }
            if s.ticks != last_tick.0 {
                last_tick = (s.ticks, Instant::now());
            }
        }
        if last_tick.1.elapsed().as_secs_f64() > a.timeout {
            return Err(CollectError::Timeout {
                what: "the controller to tick during the episode reset (it went silent)".into(),
                secs: a.timeout,
            });
        }
        if Instant::now() > until {
            return Err(CollectError::Timeout {
                what: "the episode reset (home + scene reset)".into(),
                secs: a.reset_timeout,
            });
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// How the controller ended episode `episode`, read off one observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ControllerEnd {
    /// Reset or homed by someone else (another episode id, homing, scene reset).
    Aborted,
    /// Fault, stop, recovering or restarting.
    Fault,
    /// `terminal`: DI 0.
    Success,
    /// `truncated`: the controller's step limit.
    Truncated,
}

/// The one order the collector and the RL loop both check an observation
/// in: aborted, fault, success, truncated (a fault outranks a success seen
/// in the same tick).
pub(crate) fn controller_end(o: &Observation, episode: u64) -> Option<ControllerEnd> {
    let state = state_of(o);
    if o.episode_id != episode
        || matches!(
            state,
            Some(ControllerState::Homing | ControllerState::SceneReset)
        )
    {
        Some(ControllerEnd::Aborted)
    } else if matches!(
        state,
        Some(
            ControllerState::Fault
                | ControllerState::Stopped
                | ControllerState::Recovering
                | ControllerState::Starting
        )
    ) {
        Some(ControllerEnd::Fault)
    } else if o.terminal == 1 {
        Some(ControllerEnd::Success)
    } else if o.truncated == 1 {
        Some(ControllerEnd::Truncated)
    } else {
        None
    }
}

/// Resets the episode and returns its id and first observation (clearing a
/// fault first where the controller allows the learner to).
pub(crate) fn start_episode(p: &mut Ports, a: &Waits) -> Result<(u64, Observation)> {
    let mut tries = 0;
    let mut faulted = 0;
    loop {
        let episode = match reset_episode(p, a) {
            // A fault while homing: the next reset_episode clears it (where
            // the controller allows the learner to; otherwise it says how
            // the operator does) and homes again. Twice at most.
            Err(CollectError::ResetFaulted(f)) if faulted < 2 => {
                faulted += 1;
                tracing::warn!(faults = %f, "the arm faulted during the episode reset; resetting again");
                std::thread::sleep(Duration::from_millis(200));
                continue;
            }
            r => r?,
        };
        // First observation of the new episode.
        let mut seq = 0;
        let first = loop {
            let o = p.next_obs(seq, a.timeout)?;
            seq = o.seq;
            if o.episode_id >= episode {
                break o;
            }
        };
        // Workaround (controller bug, see the report of this change): the
        // controller may start the new episode on a robot snapshot from
        // before the scene reset, with the previous episode's latched DI 0,
        // so the episode is "terminal" before any action. Reset again.
        if first.episode_id == episode && first.terminal == 1 && first.episode_step == 0 {
            tries += 1;
            tracing::warn!(
                episode,
                "new episode starts terminal (stale DI 0 from before the scene reset); resetting again"
            );
            if tries < 3 {
                continue;
            }
            // Never hand out an episode that is "successful" before any
            // action: it would be recorded as a success nobody earned.
            return Err(CollectError::Controller(format!(
                "episode {episode} still starts terminal (DI 0 set at step 0) after {tries} resets: \
                 is the success input stuck on, or the scene reset not clearing it?"
            )));
        }
        return Ok((episode, first));
    }
}

fn drain_records(p: &mut Ports, into: &mut BTreeMap<u64, StepRecord>) {
    while let Ok(Some(r)) = p.steps.receive() {
        into.insert(r.obs_seq, *r);
    }
}

/// Executes one trajectory as one episode and records it.
fn run_demo(
    p: &mut Ports,
    a: &RunArgs,
    demo: usize,
    traj: &[[f64; 3]],
    status: &ControllerStatus,
    step: f64,
) -> Result<DemoSummary> {
    let lim = StepLimits::of(status);
    let (episode, first) = start_episode(
        p,
        &Waits {
            namespace: a.namespace.clone(),
            timeout: a.timeout,
            reset_timeout: a.reset_timeout,
        },
    )?;
    // Records of earlier ticks are of no interest.
    let mut records = BTreeMap::new();
    drain_records(p, &mut records);
    records.retain(|k, _| *k >= first.seq);
    let file = a.out.join(format!("demo-{demo:03}.jsonl"));
    let mut w = DemoWriter::create(&file)?;
    let gripper = a.gripper.clamp(status.gripper_min, status.gripper_max);
    let start = [first.tcp_pose[0], first.tcp_pose[1], first.tcp_pose[2]];
    let waypoints = plan_waypoints(start, traj, step);
    let (plan, settle_gripper) = gripper_plan(
        &waypoints,
        a.gripper_rule,
        gripper,
        status.gripper_min,
        a.grip_ticks,
    )?;
    w.push(&DemoLine::Header(DemoHeader {
        version: DEMO_FORMAT_VERSION,
        demo,
        namespace: a.namespace.clone(),
        trajectory_file: a.trajectories.display().to_string(),
        trajectory: traj.to_vec(),
        waypoints: waypoints.clone(),
        start_tcp: start,
        gripper,
        gripper_rule: (a.gripper_rule != GripperRule::Hold).then_some(a.gripper_rule),
        step,
        episode_id: episode,
        controller: ControllerInfo::of(status),
    }))?;

    let mut pending: Vec<(Observation, Option<ActionRec>)> = Vec::new();
    let mut written = 0usize;
    let mut k = 0usize;
    let mut settle = 0u32;
    let mut obs = first;
    let outcome;
    let flush = |w: &mut DemoWriter,
                 pending: &mut Vec<(Observation, Option<ActionRec>)>,
                 records: &mut BTreeMap<u64, StepRecord>,
                 all: bool,
                 written: &mut usize|
     -> Result<()> {
        // Write, in order, every step whose record arrived (or all of them).
        while let Some((o, _)) = pending.first() {
            let rec = records.remove(&o.seq);
            if rec.is_none() && !all {
                break;
            }
            let (o, act) = pending.remove(0);
            w.push(&DemoLine::Step(DemoStep {
                obs: ObsRec::from(&o),
                action: act,
                record: rec.as_ref().map(StepRec::from),
            }))?;
            *written += 1;
        }
        Ok(())
    };
    loop {
        let state = state_of(&obs);
        let ended = match controller_end(&obs, episode) {
            Some(ControllerEnd::Aborted) => Some(Outcome::Aborted),
            Some(ControllerEnd::Fault) => Some(Outcome::Fault),
            Some(ControllerEnd::Success) => Some(Outcome::Success),
            Some(ControllerEnd::Truncated) => Some(Outcome::Truncated),
            None if k >= plan.len() && settle >= a.settle_ticks => Some(Outcome::Completed),
            None => None,
        };
        if let Some(o) = ended {
            pending.push((obs, None));
            outcome = o;
            break;
        }
        let (wp, gripper) = if k < plan.len() {
            k += 1;
            plan[k - 1]
        } else {
            settle += 1;
            (*waypoints.last().unwrap_or(&start), settle_gripper)
        };
        let tcp = [obs.tcp_pose[0], obs.tcp_pose[1], obs.tcp_pose[2]];
        // Servoing: the controller integrates its own target; otherwise it
        // re-seeds the target from the measured pose on this action.
        let base = if state == Some(ControllerState::Servo) {
            obs.target_xyz
        } else {
            tcp
        };
        let d = delta_towards(base, wp, &lim);
        let act = Action {
            obs_seq: obs.seq,
            policy_version: demo as u64 + 1,
            delta_xyz: d,
            gripper,
        };
        if let Err(e) = p.send(act) {
            // Stop proposing; the controller holds.
            let _ = flush(&mut w, &mut pending, &mut records, true, &mut written);
            return Err(e);
        }
        pending.push((
            obs,
            Some(ActionRec {
                delta_xyz: d,
                gripper,
                waypoint: wp,
                policy_version: act.policy_version,
            }),
        ));
        drain_records(p, &mut records);
        flush(&mut w, &mut pending, &mut records, false, &mut written)?;
        match p.next_obs(obs.seq, a.timeout) {
            Ok(o) => obs = o,
            Err(e) => {
                let _ = flush(&mut w, &mut pending, &mut records, true, &mut written);
                let _ = w.sync();
                return Err(e);
            }
        }
    }
    // The record of the last observation's tick follows it; wait briefly.
    let until = Instant::now() + Duration::from_millis(500);
    let last_seq = obs.seq;
    while Instant::now() < until && !records.contains_key(&last_seq) {
        drain_records(p, &mut records);
        std::thread::sleep(Duration::from_millis(5));
    }
    flush(&mut w, &mut pending, &mut records, true, &mut written)?;
    w.push(&DemoLine::End(DemoEnd {
        outcome,
        steps: written,
        reward: obs.reward,
        final_tcp: [obs.tcp_pose[0], obs.tcp_pose[1], obs.tcp_pose[2]],
    }))?;
    w.sync()?;
    Ok(DemoSummary {
        demo,
        file: file.display().to_string(),
        episode_id: episode,
        outcome,
        steps: written,
        reward: obs.reward,
    })
}

/// `collect run`: one demo per trajectory; writes `collect.json` after each.
pub fn run(a: &RunArgs) -> Result<CollectSummary> {
    let trajs = load_trajectories(&a.trajectories)?;
    if a.timeout.is_nan() || a.timeout <= 0.0 || a.reset_timeout.is_nan() || a.reset_timeout <= 0.0
    {
        return Err(CollectError::Invalid("timeouts must be > 0".into()));
    }
    std::fs::create_dir_all(&a.out).map_err(io(&a.out))?;
    let mut p = Ports::open(&a.namespace)?;
    let status = p.wait_status(&a.namespace, a.timeout)?;
    let lim = StepLimits::of(&status);
    let iso = lim.isotropic().ok_or_else(|| {
        CollectError::Controller(format!("publishes no positive step_max ({lim:?})"))
    })?;
    let step = match a.max_step {
        Some(s) if s > 0.0 => s.min(iso),
        Some(s) => {
            return Err(CollectError::Invalid(format!(
                "--max-step {s}: must be > 0"
            )));
        }
        None => 0.9 * iso,
    };
    tracing::info!(
        rate_hz = status.rate_hz,
        ?lim,
        step,
        trajectories = trajs.len(),
        "controller found; collecting"
    );
    let mut summary = CollectSummary {
        namespace: a.namespace.clone(),
        trajectories: a.trajectories.display().to_string(),
        demos: Vec::new(),
    };
    let n = a.limit.unwrap_or(trajs.len()).min(trajs.len());
    let summary_path = a.out.join("collect.json");
    for (i, t) in trajs.iter().take(n).enumerate() {
        let status = p.wait_status(&a.namespace, a.timeout)?;
        let d = run_demo(&mut p, a, i, t, &status, step)?;
        tracing::info!(demo = i, outcome = %d.outcome, steps = d.steps, "demo recorded");
        summary.demos.push(d);
        let text = serde_json::to_string_pretty(&summary).map_err(json_err(&summary_path))?;
        write_atomic(&summary_path, &text)?;
    }
    Ok(summary)
}

// ---------------------------------------------------------------- sketch

/// The scripted path: a quadratic Bézier from `start` via the point
/// `approach` m above `end` to `end` (arrives vertically), `n` points.
pub fn scripted_path(start: [f64; 3], end: [f64; 3], approach: f64, n: usize) -> Vec<[f64; 3]> {
    let c = [end[0], end[1], end[2] + approach.max(start[2] - end[2])];
    (0..n)
        .map(|i| {
            let t = i as f64 / (n.max(2) - 1) as f64;
            let (a, b, cc) = ((1.0 - t) * (1.0 - t), 2.0 * (1.0 - t) * t, t * t);
            [
                a * start[0] + b * c[0] + cc * end[0],
                a * start[1] + b * c[1] + cc * end[1],
                a * start[2] + b * c[2] + cc * end[2],
            ]
        })
        .collect()
}

fn draw_disc(rgb: &mut [u8], w: usize, h: usize, c: [f64; 2], r: f64, col: [u8; 3]) {
    let ri = r.ceil() as i64;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            if ((dx * dx + dy * dy) as f64) > r * r {
                continue;
            }
            let (x, y) = (c[0].round() as i64 + dx, c[1].round() as i64 + dy);
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                let i = (y as usize * w + x as usize) * 3;
                rgb[i..i + 3].copy_from_slice(&col);
            }
        }
    }
}

/// Draws the polyline (yellow, green start, red end) over an RGB image.
pub fn overlay(rgb: &mut [u8], w: usize, h: usize, pts: &[[f64; 2]]) {
    for s in pts.windows(2) {
        let n = (dist([s[0][0], s[0][1], 0.0], [s[1][0], s[1][1], 0.0]).ceil() as usize).max(1);
        for j in 0..=n {
            let t = j as f64 / n as f64;
            let p = [
                s[0][0] + (s[1][0] - s[0][0]) * t,
                s[0][1] + (s[1][1] - s[0][1]) * t,
            ];
            draw_disc(rgb, w, h, p, 2.0, [255, 230, 0]);
        }
    }
    if let (Some(a), Some(b)) = (pts.first(), pts.last()) {
        draw_disc(rgb, w, h, *a, 6.0, [0, 200, 0]);
        draw_disc(rgb, w, h, *b, 6.0, [230, 0, 0]);
    }
}

fn vec3(v: &str, what: &str) -> Result<[f64; 3]> {
    let p: Vec<f64> = v
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| CollectError::Invalid(format!("{what} {v:?}: {e}")))?;
    match p[..] {
        [x, y, z] if p.iter().all(|x| x.is_finite()) => Ok([x, y, z]),
        _ => Err(CollectError::Invalid(format!("{what} {v:?}: need x,y,z"))),
    }
}

/// The scripted path through waypoints: from `start` down onto each of
/// `vias` in turn (reached from `approach` m above it and left upwards) and
/// then onto `end` (arrives vertically): a clamped cubic B-spline whose
/// control points are the start, a point above each target and each via
/// twice (so the spline passes within millimetres of it), resampled to `n`
/// points evenly in arc length. Without vias, [`scripted_path`].
pub fn scripted_path_via(
    start: [f64; 3],
    vias: &[[f64; 3]],
    end: [f64; 3],
    approach: f64,
    n: usize,
) -> Vec<[f64; 3]> {
    if vias.is_empty() {
        return scripted_path(start, end, approach, n);
    }
    let up = |p: [f64; 3]| [p[0], p[1], p[2] + approach];
    let mut cps = vec![start];
    for v in vias {
        cps.extend([up(*v), *v, *v, up(*v)]);
    }
    cps.extend([up(end), end]);
    let dense = crate::bspline::evaluate(&cps, 800, 3);
    crate::bspline::resample_uniform(&dense, n)
}

/// `collect sketch`.
pub fn sketch(a: &SketchArgs) -> Result<()> {
    let cal = Calibration::load(&a.calibration).map_err(LearnerError::from)?;
    let start = vec3(&a.start, "--start")?;
    let end = vec3(&a.end, "--end")?;
    let vias = a
        .via
        .iter()
        .map(|v| vec3(v, "--via"))
        .collect::<Result<Vec<_>>>()?;
    let path = scripted_path_via(start, &vias, end, a.approach, 100);
    let mut rng = a
        .hand_drawn_seed
        .map(<rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64);
    let mut views = Vec::new();
    for cam in cal.sketch_views() {
        let mut pts: Vec<[f64; 2]> = path
            .iter()
            .map(|p| {
                cam.project(*p).ok_or_else(|| {
                    CollectError::Invalid(format!("{p:?} is behind camera {}", cam.name))
                })
            })
            .collect::<Result<_>>()?;
        if let Some(rng) = rng.as_mut() {
            // The family works in sketch pixels (it is the one the
            // generator is evaluated on); back to image pixels after, kept
            // inside the image.
            let poly: Vec<[f32; 2]> = pts
                .iter()
                .map(|p| {
                    crate::camera::image_to_sketch(*p, cam.width, cam.height, raster::SKETCH_SIZE)
                })
                .collect();
            let (drawn, _style) = crate::augment::hand_drawn(&poly, false, rng);
            let (w, h) = (cam.width as f64 - 0.5, cam.height as f64 - 0.5);
            pts = drawn
                .iter()
                .map(|q| {
                    let p = crate::camera::sketch_to_image(
                        *q,
                        cam.width,
                        cam.height,
                        raster::SKETCH_SIZE,
                    );
                    [p[0].clamp(-0.5, w), p[1].clamp(-0.5, h)]
                })
                .collect();
        }
        views.push(SketchView {
            camera: cam.name.clone(),
            width: cam.width,
            height: cam.height,
            points: pts,
        });
    }
    let file = SketchFile {
        gradient: false,
        views,
    };
    // The learner's own validation: in both images, right sizes.
    file.validate(&cal)?;
    let text = serde_json::to_string_pretty(&file).map_err(json_err(&a.out))?;
    std::fs::write(&a.out, text).map_err(io(&a.out))?;
    let g = GeneratedFile {
        frame: "base".into(),
        units: "m".into(),
        n_points: path.len(),
        m: 1,
        noise: 0.0,
        gradient: false,
        trajectories: vec![path],
        anchor: None,
    };
    g.save(&a.path_out)?;
    println!("wrote {} and {}", a.out.display(), a.path_out.display());
    if let Some(dir) = &a.snapshots {
        let out_dir = a.overlay_dir.as_ref().unwrap_or(dir);
        std::fs::create_dir_all(out_dir).map_err(io(out_dir))?;
        for v in &file.views {
            let src = dir.join(format!("{}.png", v.camera));
            if !src.is_file() {
                println!("no snapshot {} (EGL off?): no overlay", src.display());
                continue;
            }
            let (w, h, mut rgb) = raster::read_png(&src)?;
            overlay(&mut rgb, w, h, &v.points);
            let dst = out_dir.join(format!("{}-sketch.png", v.camera));
            raster::write_png(&dst, &rgb, w, h, 1)?;
            println!("wrote {}", dst.display());
        }
    }
    Ok(())
}

// ---------------------------------------------------------------- report

/// Per-demo numbers of a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoReport {
    /// Demo index.
    pub demo: usize,
    /// Outcome (None: the file has no end line).
    pub outcome: Option<Outcome>,
    /// Steps recorded.
    pub steps: usize,
    /// Final measured TCP.
    pub final_tcp: [f64; 3],
    /// Final TCP to the end of the reference path, mm.
    pub final_error_mm: Option<f64>,
    /// Mean distance of the executed TCP path to the reference path, mm.
    pub path_error_mm: Option<f64>,
    /// Final TCP to the end of the generated trajectory, mm.
    pub final_vs_generated_mm: f64,
    /// Mean distance of the executed path to the generated trajectory, mm.
    pub tracking_error_mm: f64,
    /// Final TCP to the sketch's triangulated end dot (`--sketch`), mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_vs_sketch_end_mm: Option<f64>,
}

/// Demo-level numbers of the report (so that a reader needs no log).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoTotals {
    /// Demos recorded.
    pub demos: usize,
    /// Of which ended in the task's success.
    pub successes: usize,
    /// Mean of `final_error_mm` over the demos that have it.
    pub mean_final_error_mm: Option<f64>,
    /// The sketch's end dots, triangulated (`--sketch`): the 3D point the
    /// sketch itself marks, base frame, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sketch_end: Option<[f64; 3]>,
    /// That point's distance from the reference path's end, mm: how far the
    /// sketch (a person's hand) itself is off what was meant, before any
    /// generator or arm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sketch_end_offset_mm: Option<f64>,
    /// Mean of `final_vs_sketch_end_mm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_final_vs_sketch_end_mm: Option<f64>,
}

/// A BC evaluation, summarised (`bc eval --out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcSummary {
    /// The evaluation file.
    pub file: String,
    /// Evaluation episodes.
    pub episodes: usize,
    /// Successful episodes.
    pub successes: usize,
    /// successes / episodes.
    pub success_rate: f64,
}

/// An IBRL run, summarised (`rl run --out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RlSummary {
    /// The run folder.
    pub dir: String,
    /// Training episodes (episodes.jsonl lines).
    pub episodes: usize,
    /// Training episodes that ended in success.
    pub successes: usize,
    /// Success rate of the last 10 training episodes.
    pub last10_success_rate: Option<f64>,
    /// Greedy evaluation episodes (eval.json), if it ran.
    pub greedy_episodes: Option<usize>,
    /// Greedy evaluation success rate.
    pub greedy_success_rate: Option<f64>,
}

/// `collect report`'s result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// One per demo file.
    pub demos: Vec<DemoReport>,
    /// Totals over `demos`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub totals: Option<DemoTotals>,
    /// The BC evaluation (`--bc-eval`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc: Option<BcSummary>,
    /// The IBRL run (`--rl-dir`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rl: Option<RlSummary>,
}

fn read_value(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(json_err(path))
}

/// Episodes and successes of an evaluation file's `episodes` list.
fn eval_counts(v: &serde_json::Value, path: &Path) -> Result<(usize, usize)> {
    let eps = v["episodes"].as_array().ok_or_else(|| {
        CollectError::Invalid(format!("{}: no \"episodes\" list", path.display()))
    })?;
    let ok = eps.iter().filter(|e| e["end"] == "success").count();
    Ok((eps.len(), ok))
}

/// Summarises a `bc eval --out` file.
pub fn bc_summary(path: &Path) -> Result<BcSummary> {
    let v = read_value(path)?;
    let (n, ok) = eval_counts(&v, path)?;
    Ok(BcSummary {
        file: path.display().to_string(),
        episodes: n,
        successes: ok,
        success_rate: if n > 0 { ok as f64 / n as f64 } else { 0.0 },
    })
}

/// Summarises an `rl run --out` folder.
pub fn rl_summary(dir: &Path) -> Result<RlSummary> {
    let log = dir.join("episodes.jsonl");
    let text = std::fs::read_to_string(&log).map_err(io(&log))?;
    // a torn last line (a crash mid-write) is not an episode
    let ends: Vec<bool> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| v["end"] == "success")
        .collect();
    let tail = &ends[ends.len().saturating_sub(10)..];
    let eval = dir.join("eval.json");
    let greedy = if eval.is_file() {
        Some(eval_counts(&read_value(&eval)?, &eval)?)
    } else {
        None
    };
    Ok(RlSummary {
        dir: dir.display().to_string(),
        episodes: ends.len(),
        successes: ends.iter().filter(|s| **s).count(),
        last10_success_rate: (!tail.is_empty())
            .then(|| tail.iter().filter(|s| **s).count() as f64 / tail.len() as f64),
        greedy_episodes: greedy.map(|g| g.0),
        greedy_success_rate: greedy.map(|(n, ok)| if n > 0 { ok as f64 / n as f64 } else { 0.0 }),
    })
}

impl Report {
    /// Human-readable summary.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let ok = self
            .demos
            .iter()
            .filter(|d| d.outcome == Some(Outcome::Success))
            .count();
        s.push_str(&format!(
            "demos collected: {} ({} successful)\n",
            self.demos.len(),
            ok
        ));
        for d in &self.demos {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1} mm"));
            s.push_str(&format!(
                "  demo {}: {:<9} {:>3} steps; final TCP vs intended end {}, path vs intended path {}; tracking of the generated path {:.1} mm (end {:.1} mm)\n",
                d.demo,
                d.outcome.map_or("unfinished".into(), |o| o.to_string()),
                d.steps,
                f(d.final_error_mm),
                f(d.path_error_mm),
                d.tracking_error_mm,
                d.final_vs_generated_mm,
            ));
        }
        if let Some(e) = self.totals.as_ref().and_then(|t| t.mean_final_error_mm) {
            s.push_str(&format!(
                "  mean final TCP vs intended end (--reference): {e:.1} mm\n"
            ));
        }
        if let Some(t) = &self.totals
            && let (Some(o), Some(e)) = (t.sketch_end_offset_mm, t.mean_final_vs_sketch_end_mm)
        {
            s.push_str(&format!(
                "  of which the sketch's own end dots (triangulated) are {o:.1} mm off the intended end; the demos end {e:.1} mm from those dots\n"
            ));
        }
        if let Some(b) = &self.bc {
            s.push_str(&format!(
                "BC alone: {}/{} successful ({:.2})\n",
                b.successes, b.episodes, b.success_rate
            ));
        }
        if let Some(r) = &self.rl {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
            s.push_str(&format!(
                "IBRL: {} successes in {} training episodes (last 10: {}); greedy {} over {} episodes\n",
                r.successes,
                r.episodes,
                f(r.last10_success_rate),
                f(r.greedy_success_rate),
                r.greedy_episodes.unwrap_or(0)
            ));
        }
        s
    }
}

/// The 3D point a sketch's end dots mark: the last point of each view's
/// polyline, triangulated with the calibration (`anchor::triangulate`).
fn sketch_end_point(sketch: &Path, calibration: &Path) -> Result<[f64; 3]> {
    let cal = Calibration::load(calibration)
        .map_err(|e| CollectError::Invalid(format!("{}: {e}", calibration.display())))?;
    let pair = SketchFile::load(sketch)
        .and_then(|f| f.validate(&cal))
        .map_err(|e| CollectError::Invalid(format!("{}: {e}", sketch.display())))?;
    let [a, b] = &pair.image_px;
    let (Some(ea), Some(eb)) = (a.last(), b.last()) else {
        return Err(CollectError::Invalid(format!(
            "{}: a view has no points",
            sketch.display()
        )));
    };
    crate::anchor::triangulate(&cal, [*ea, *eb])
        .map(|t| t.point)
        .ok_or_else(|| {
            CollectError::Invalid(format!(
                "{}: the end dots of the two views do not triangulate",
                sketch.display()
            ))
        })
}

/// Distance from `p` to the polyline `path`.
pub fn dist_to_polyline(p: [f64; 3], path: &[[f64; 3]]) -> f64 {
    if path.len() == 1 {
        return dist(p, path[0]);
    }
    path.windows(2)
        .map(|s| {
            let d = sub(s[1], s[0]);
            let l2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let t = if l2 > 0.0 {
                let v = sub(p, s[0]);
                ((v[0] * d[0] + v[1] * d[1] + v[2] * d[2]) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            dist(p, lerp(s[0], s[1], t))
        })
        .fold(f64::INFINITY, f64::min)
}

fn executed(d: &Demo) -> Vec<[f64; 3]> {
    d.steps
        .iter()
        .map(|s| [s.obs.tcp_pose[0], s.obs.tcp_pose[1], s.obs.tcp_pose[2]])
        .collect()
}

fn mean_dist(path: &[[f64; 3]], to: &[[f64; 3]]) -> f64 {
    if path.is_empty() || to.is_empty() {
        return f64::NAN;
    }
    path.iter().map(|p| dist_to_polyline(*p, to)).sum::<f64>() / path.len() as f64
}

/// `collect report`.
pub fn report(a: &ReportArgs) -> Result<Report> {
    let files = demo_files(&a.dir)?;
    if files.is_empty() {
        return Err(CollectError::Invalid(format!(
            "no demo-*.jsonl in {}",
            a.dir.display()
        )));
    }
    let demos: Vec<Demo> = files.iter().map(|f| read_demo(f)).collect::<Result<_>>()?;
    let reference = match &a.reference {
        Some(p) => load_trajectories(p)?.into_iter().next(),
        None => None,
    };
    let sketch_end = match (&a.sketch, &a.calibration) {
        (Some(sk), Some(cal)) => Some(sketch_end_point(sk, cal)?),
        _ => None,
    };
    let mut out = Vec::new();
    for d in &demos {
        let ex = executed(d);
        let fin = d
            .end
            .as_ref()
            .map(|e| e.final_tcp)
            .or(ex.last().copied())
            .unwrap_or(d.header.start_tcp);
        let gen_path = &d.header.trajectory;
        out.push(DemoReport {
            demo: d.header.demo,
            outcome: d.end.as_ref().map(|e| e.outcome),
            steps: d.steps.len(),
            final_tcp: fin,
            final_error_mm: reference
                .as_ref()
                .and_then(|r| r.last())
                .map(|e| dist(fin, *e) * 1e3),
            path_error_mm: reference.as_ref().map(|r| mean_dist(&ex, r) * 1e3),
            final_vs_generated_mm: gen_path.last().map_or(f64::NAN, |e| dist(fin, *e) * 1e3),
            tracking_error_mm: mean_dist(&ex, &d.header.waypoints) * 1e3,
            final_vs_sketch_end_mm: sketch_end.map(|e| dist(fin, e) * 1e3),
        });
    }
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let with_err: Vec<f64> = out.iter().filter_map(|d| d.final_error_mm).collect();
    let totals = DemoTotals {
        demos: out.len(),
        successes: out
            .iter()
            .filter(|d| d.outcome == Some(Outcome::Success))
            .count(),
        mean_final_error_mm: mean(with_err),
        sketch_end,
        sketch_end_offset_mm: sketch_end
            .zip(reference.as_ref().and_then(|r| r.last().copied()))
            .map(|(s, r)| dist(s, r) * 1e3),
        mean_final_vs_sketch_end_mm: mean(
            out.iter()
                .filter_map(|d| d.final_vs_sketch_end_mm)
                .collect(),
        ),
    };
    let rep = Report {
        demos: out,
        totals: Some(totals),
        bc: a.bc_eval.as_deref().map(bc_summary).transpose()?,
        rl: a.rl_dir.as_deref().map(rl_summary).transpose()?,
    };
    if let Some(o) = &a.out {
        let text = serde_json::to_string_pretty(&rep).map_err(json_err(o))?;
        write_atomic(o, &text)?;
    }
    if let Some(p) = &a.plot {
        plot(p, &demos, reference.as_deref())?;
    }
    Ok(rep)
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(220, 0, 0),
    RGBColor(0, 90, 220),
    RGBColor(200, 0, 200),
    RGBColor(0, 170, 170),
    RGBColor(255, 140, 0),
    RGBColor(0, 150, 0),
];

/// Two panels (top view x–y, side view x–z): reference (black), generated
/// trajectories (thin), executed TCP paths (thick, same colour).
fn plot(path: &Path, demos: &[Demo], reference: Option<&[[f64; 3]]>) -> Result<()> {
    let e = |m: String| {
        CollectError::Learner(LearnerError::Plot {
            path: path.to_path_buf(),
            msg: m,
        })
    };
    let mut all: Vec<[f64; 3]> = Vec::new();
    for d in demos {
        all.extend(&d.header.trajectory);
        all.extend(executed(d));
    }
    if let Some(r) = reference {
        all.extend(r);
    }
    let range = |i: usize| {
        let lo = all.iter().map(|p| p[i]).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(|p| p[i]).fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.08).max(0.01);
        (lo - pad)..(hi + pad)
    };
    let size = (1200u32, 560u32);
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
        let areas = root.split_evenly((1, 2));
        for (area, (ax, name)) in areas
            .iter()
            .zip([(1usize, "top view: y"), (2, "side view: z")])
        {
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!(
                        "{name} vs x (m); black: sketch path, thin: generated, thick: executed"
                    ),
                    ("sans-serif", 14),
                )
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(50)
                .build_cartesian_2d(range(0), range(ax))
                .map_err(|x| e(x.to_string()))?;
            chart
                .configure_mesh()
                .light_line_style(BLACK.mix(0.06))
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(|x| e(x.to_string()))?;
            if let Some(r) = reference {
                chart
                    .draw_series(LineSeries::new(
                        r.iter().map(|p| (p[0], p[ax])),
                        BLACK.stroke_width(2),
                    ))
                    .map_err(|x| e(x.to_string()))?;
            }
            for (k, d) in demos.iter().enumerate() {
                let c = COLOURS[k % COLOURS.len()];
                chart
                    .draw_series(LineSeries::new(
                        d.header.trajectory.iter().map(|p| (p[0], p[ax])),
                        c.mix(0.6).stroke_width(1),
                    ))
                    .map_err(|x| e(x.to_string()))?
                    .label(format!(
                        "demo {}: {}",
                        d.header.demo,
                        d.end
                            .as_ref()
                            .map_or("unfinished".into(), |x| x.outcome.to_string())
                    ))
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 16, y)], c.stroke_width(3))
                    });
                let ex = executed(d);
                chart
                    .draw_series(LineSeries::new(
                        ex.iter().map(|p| (p[0], p[ax])),
                        c.stroke_width(3),
                    ))
                    .map_err(|x| e(x.to_string()))?;
                if let Some(s) = ex.first() {
                    chart
                        .draw_series(std::iter::once(Circle::new(
                            (s[0], s[ax]),
                            4,
                            GREEN.filled(),
                        )))
                        .map_err(|x| e(x.to_string()))?;
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK.mix(0.3))
                .label_font(("sans-serif", 11))
                .draw()
                .map_err(|x| e(x.to_string()))?;
        }
        root.present().map_err(|x| e(x.to_string()))?;
    }
    raster::write_png(path, &buf, size.0 as usize, size.1 as usize, 1)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: StepLimits = StepLimits {
        axis: [0.01, 0.01, 0.01],
        norm: 0.015,
    };

    #[test]
    fn collect_waypoints_respect_step_max_and_end_on_the_path_end() {
        let start = [-0.3, -0.2, 0.2];
        let path: Vec<[f64; 3]> = (0..100)
            .map(|i| {
                let t = i as f64 / 99.0;
                [
                    -0.25 + 0.1 * t,
                    -0.1 + 0.05 * (6.0 * t).sin(),
                    0.2 - 0.15 * t,
                ]
            })
            .collect();
        let step = 0.9 * LIM.isotropic().unwrap();
        assert!((step - 0.009).abs() < 1e-12);
        let wps = plan_waypoints(start, &path, step);
        assert!(dist(*wps.last().unwrap(), *path.last().unwrap()) < 1e-12);
        let mut prev = start;
        for w in &wps {
            assert!(dist(*w, prev) <= step + 1e-9, "{w:?} {prev:?}");
            prev = *w;
        }
        // Every waypoint lies on the polyline start → path.
        let mut full = vec![start];
        full.extend(&path);
        for w in &wps {
            assert!(dist_to_polyline(*w, &full) < 1e-9);
        }
        // The controller's clamp never fires: Δ integrates to the waypoints exactly.
        let acts = action_sequence(start, &wps, &LIM);
        let mut t = start;
        for (d, w) in acts.iter().zip(&wps) {
            assert!(LIM.admits(*d, 0.0), "{d:?}");
            t = [t[0] + d[0], t[1] + d[1], t[2] + d[2]];
            assert!(dist(t, *w) < 1e-12);
        }
    }

    #[test]
    fn collect_clamp_keeps_direction_within_every_limit() {
        let d = clamp_step([0.05, -0.002, 0.03], &LIM);
        assert!(LIM.admits(d, 1e-12));
        assert!((d[0] - 0.01).abs() < 1e-10);
        assert!((d[2] / d[0] - 0.6).abs() < 1e-12);
        let small = [0.001, 0.002, -0.003];
        assert_eq!(clamp_step(small, &LIM), small);
        // A scaled Δ is strictly inside every limit, as the controller's
        // filter checks it (`|d_i| > axis_i`, overflow-safe norm), for many
        // directions and sizes: no STEP_CLAMPED from rounding.
        let mut x = 0.123_456_789f64;
        for _ in 0..20_000 {
            let mut r = [0.0; 3];
            for v in r.iter_mut() {
                x = (x * 9301.0 + 0.497_31).fract();
                *v = (x - 0.5) * 0.2;
            }
            let d = clamp_step(r, &LIM);
            for (di, ai) in d.iter().zip(LIM.axis) {
                assert!(di.abs() <= ai, "{d:?} over axis {ai}");
            }
            let m = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if m > 0.0 {
                let (a, b, c) = (d[0] / m, d[1] / m, d[2] / m);
                let n = m * (a * a + b * b + c * c).sqrt();
                assert!(n <= LIM.norm, "{d:?} norm {n} over {}", LIM.norm);
            }
        }
        // A target far from the waypoint (after a re-seed) is approached in limited steps.
        let acts = action_sequence([0.0; 3], &[[0.1, 0.0, 0.0]], &LIM);
        assert!((acts[0][0] - 0.01).abs() < 1e-10);
    }

    #[test]
    fn pick_place_rule_closes_at_the_first_low_point_and_opens_at_the_end() {
        // down to z 0.10 (grasp), up to 0.20, across, down to 0.05 (place)
        let mut path: Vec<[f64; 3]> = (0..=10)
            .map(|i| [0.0, 0.0, 0.2 - 0.01 * i as f64])
            .collect();
        path.extend((1..=10).map(|i| [0.0, 0.0, 0.1 + 0.01 * i as f64]));
        path.extend((1..=15).map(|i| [0.01 * i as f64, 0.0, 0.2 - 0.01 * i as f64]));
        assert_eq!(first_low_point(&path), Some(10));
        let (plan, settle) = gripper_plan(&path, GripperRule::PickPlace, 0.05, 0.0, 4).unwrap();
        assert_eq!(plan.len(), path.len() + 4);
        assert!(plan[..=10].iter().all(|p| p.1 == 0.05));
        assert!(plan[11..].iter().all(|p| p.1 == 0.0));
        assert!(
            plan[10..15].iter().all(|p| p.0 == path[10]),
            "waits at the grasp"
        );
        assert_eq!(settle, 0.05);
        // a path that only goes down has no grasp: refused, with the reason
        let down: Vec<[f64; 3]> = (0..10).map(|i| [0.0, 0.0, 0.2 - 0.01 * i as f64]).collect();
        let e = gripper_plan(&down, GripperRule::PickPlace, 0.05, 0.0, 4).unwrap_err();
        assert!(e.to_string().contains("no low point"), "{e}");
        let (hold, s) = gripper_plan(&down, GripperRule::Hold, 0.0, 0.0, 4).unwrap();
        assert_eq!((hold.len(), s), (10, 0.0));
    }

    #[test]
    fn scripted_path_via_visits_the_grasp_and_ends_on_the_place() {
        let (start, via, end) = ([-0.3, -0.1, 0.25], [-0.33, -0.2, 0.14], [-0.3, 0.06, 0.1]);
        let p = scripted_path_via(start, &[via], end, 0.1, 100);
        assert_eq!(p.len(), 100);
        assert!(dist(p[0], start) < 1e-9 && dist(p[99], end) < 1e-9);
        let near = p
            .iter()
            .map(|q| dist(*q, via))
            .fold(f64::INFINITY, f64::min);
        assert!(near < 0.01, "passes {near} m from the via point");
        // the rule finds the grasp at the via point
        let g = first_low_point(&p).unwrap();
        assert!(dist(p[g], via) < 0.01);
        // it comes down onto the place from above
        assert!(p[95][2] > p[99][2] && (p[95][0] - end[0]).abs() < 0.01);
    }

    #[test]
    fn collect_degenerate_paths() {
        assert!(plan_waypoints([0.0; 3], &[[0.0; 3], [0.0; 3]], 0.01).is_empty());
        assert!(plan_waypoints([0.0; 3], &[[0.1, 0.0, 0.0]], 0.0).is_empty());
        let w = plan_waypoints([0.0; 3], &[[0.025, 0.0, 0.0]], 0.01);
        assert_eq!(w.len(), 3);
        assert!((w[2][0] - 0.025).abs() < 1e-12);
    }

    fn obs(seq: u64) -> Observation {
        Observation {
            seq,
            tick: seq + 10,
            episode_id: 2,
            episode_step: seq as u32,
            tcp_pose: [-0.3, -0.2, 0.2 - 0.001 * seq as f64, 0.0, 3.0, 0.0],
            target_xyz: [-0.3, -0.2, 0.19],
            state: ControllerState::Servo as u8,
            ..Default::default()
        }
    }

    #[test]
    fn collect_demo_file_round_trip_and_torn_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("demo-000.jsonl");
        let header = DemoHeader {
            version: DEMO_FORMAT_VERSION,
            demo: 0,
            namespace: "ns".into(),
            trajectory_file: "gen.json".into(),
            trajectory: vec![[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]],
            waypoints: vec![[0.0, 0.0, 0.05], [0.0, 0.0, 0.0]],
            start_tcp: [0.0, 0.0, 0.1],
            gripper: 0.0,
            gripper_rule: None,
            step: 0.009,
            episode_id: 2,
            controller: ControllerInfo::of(&ControllerStatus {
                rate_hz: 7.5,
                step_max_axis: [0.01; 3],
                step_max_norm: 0.015,
                ..Default::default()
            }),
        };
        let rec = StepRecord {
            tick: 11,
            obs_seq: 1,
            action_obs_seq: 1,
            limit_flags: 2,
            proposed: [0.0, 0.0, -0.009, 0.0],
            executed: [0.0, 0.0, -0.009, 0.0],
            ..Default::default()
        };
        let steps = vec![
            DemoStep {
                obs: ObsRec::from(&obs(1)),
                action: Some(ActionRec {
                    delta_xyz: [0.0, 0.0, -0.009],
                    gripper: 0.0,
                    waypoint: [0.0, 0.0, 0.05],
                    policy_version: 1,
                }),
                record: Some(StepRec::from(&rec)),
            },
            DemoStep {
                obs: ObsRec::from(&Observation {
                    terminal: 1,
                    reward: 1.0,
                    ..obs(2)
                }),
                action: None,
                record: None,
            },
        ];
        let end = DemoEnd {
            outcome: Outcome::Success,
            steps: 2,
            reward: 1.0,
            final_tcp: [-0.3, -0.2, 0.198],
        };
        {
            let mut w = DemoWriter::create(&path).unwrap();
            w.push(&DemoLine::Header(header.clone())).unwrap();
            for s in &steps {
                w.push(&DemoLine::Step(s.clone())).unwrap();
            }
            w.push(&DemoLine::End(end.clone())).unwrap();
            w.sync().unwrap();
        }
        let d = read_demo(&path).unwrap();
        assert_eq!(d.header, header);
        assert_eq!(d.steps, steps);
        assert_eq!(d.end, Some(end));
        assert!(d.steps[1].obs.terminal);
        assert_eq!(demo_files(dir.path()).unwrap(), vec![path.clone()]);

        // A crash mid-line: the steps written before it survive.
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        lines.pop();
        let torn = format!(
            "{}\n{{\"type\":\"step\",\"obs\":{{\"seq\":",
            lines.join("\n")
        );
        std::fs::write(&path, torn).unwrap();
        let d = read_demo(&path).unwrap();
        assert_eq!(d.steps.len(), 2);
        assert_eq!(d.end, None);
    }

    #[test]
    fn collect_scripted_path_goes_from_start_down_onto_the_end() {
        let p = scripted_path([-0.3, -0.2, 0.2], [-0.3, -0.05, 0.025], 0.08, 100);
        assert_eq!(p.len(), 100);
        assert_eq!(p[0], [-0.3, -0.2, 0.2]);
        assert!(dist(p[99], [-0.3, -0.05, 0.025]) < 1e-12);
        // Arrives (nearly) vertically: the last 10 points move mostly in z.
        let d = sub(p[99], p[90]);
        assert!(d[2].abs() > 2.0 * (d[0].abs() + d[1].abs()), "{d:?}");
    }

    /// `report --sketch`: the end error splits into the sketch's own
    /// offset (its end dots, triangulated, vs the reference end) and the
    /// demo's offset from those dots.
    #[test]
    fn report_splits_the_end_error_at_the_sketch_dots() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let cal = d.join("calibration.json");
        Calibration::default_ur3e().save(&cal).unwrap();
        let end = [-0.25, -0.05, 0.03];
        let sketch_for = |seed: Option<u64>, name: &str| {
            let a = SketchArgs {
                calibration: cal.clone(),
                start: "-0.30,-0.10,0.25".into(),
                end: format!("{},{},{}", end[0], end[1], end[2]),
                approach: 0.08,
                via: vec![],
                hand_drawn_seed: seed,
                out: d.join(format!("{name}.json")),
                path_out: d.join(format!("{name}-path.json")),
                snapshots: None,
                overlay_dir: None,
            };
            sketch(&a).unwrap();
            (a.out, a.path_out)
        };
        let demos = d.join("demos");
        std::fs::create_dir_all(&demos).unwrap();
        let final_tcp = [end[0] + 0.003, end[1], end[2] + 0.004];
        {
            let mut w = DemoWriter::create(&demos.join("demo-000.jsonl")).unwrap();
            w.push(&DemoLine::Header(DemoHeader {
                version: DEMO_FORMAT_VERSION,
                demo: 0,
                namespace: "ns".into(),
                trajectory_file: "gen.json".into(),
                trajectory: vec![[-0.3, -0.1, 0.25], end],
                waypoints: vec![[-0.3, -0.1, 0.25], end],
                start_tcp: [-0.3, -0.1, 0.25],
                gripper: 0.0,
                gripper_rule: None,
                step: 0.009,
                episode_id: 1,
                controller: ControllerInfo::of(&ControllerStatus::default()),
            }))
            .unwrap();
            w.push(&DemoLine::End(DemoEnd {
                outcome: Outcome::Success,
                steps: 0,
                reward: 1.0,
                final_tcp,
            }))
            .unwrap();
            w.sync().unwrap();
        }
        let args = |sk: &Path, path: &Path| ReportArgs {
            dir: demos.clone(),
            reference: Some(path.to_path_buf()),
            plot: None,
            out: None,
            bc_eval: None,
            rl_dir: None,
            sketch: Some(sk.to_path_buf()),
            calibration: Some(cal.clone()),
        };
        // The exact projection: its dots triangulate onto the reference end.
        let (sk, path) = sketch_for(None, "exact");
        let r = report(&args(&sk, &path)).unwrap();
        let t = r.totals.clone().unwrap();
        assert!(t.sketch_end_offset_mm.unwrap() < 0.5, "{t:?}");
        let e = r.demos[0].final_error_mm.unwrap();
        assert!((e - 5.0).abs() < 1e-6, "{e}");
        assert!((r.demos[0].final_vs_sketch_end_mm.unwrap() - 5.0).abs() < 0.5);
        // A person's hand: the dots move, and the two parts bound the whole.
        let (sk, path) = sketch_for(Some(3), "hand");
        let r = report(&args(&sk, &path)).unwrap();
        let t = r.totals.clone().unwrap();
        let (o, f) = (
            t.sketch_end_offset_mm.unwrap(),
            t.mean_final_vs_sketch_end_mm.unwrap(),
        );
        assert!(
            o > 1.0,
            "the hand-drawn dots should be off the reference: {t:?}"
        );
        assert!(
            e <= o + f + 1e-6 && e >= (o - f).abs() - 1e-6,
            "{e} vs {o} + {f}"
        );
        assert!(r.text().contains("off the intended end"));
        // --sketch without a readable calibration names the file.
        let mut bad = args(&sk, &path);
        bad.calibration = Some(d.join("missing.json"));
        let err = report(&bad).unwrap_err().to_string();
        assert!(err.contains("missing.json"), "{err}");
    }
}
