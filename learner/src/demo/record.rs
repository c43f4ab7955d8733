//! Executing trajectories as demos: [`record_demos`] runs one episode of
//! the learner's episode loop per trajectory with a waypoint-following
//! [`Driver`] and records every step to a demo file; [`run`] is
//! `collect run` (trajectory file in, controller found by namespace).
use super::plan::{GripperRule, PlanTick, StepLimits, delta_towards, gripper_plan, plan_waypoints};
use super::{DemoError, Result, io, json_err};
use crate::client::{Client, ClientError, Driver, Waits, run_episode};
use crate::formats::demo::{
    ActionRec, ControllerInfo, DEMO_FORMAT_VERSION, DemoEnd, DemoHeader, DemoLine, DemoStep,
    DemoWriter, Outcome,
};
pub use crate::formats::demo::{CollectSummary, DemoSummary};
use crate::formats::generated::load_trajectories;
use crate::support::error::write_atomic;
use s2s_shm::{Action, ControllerState, ControllerStatus, Observation, StepRecord};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// How demos are executed (what `collect run` takes besides the files and
/// the controller).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordOptions {
    /// Gripper opening held, m (the open opening under a gripper rule).
    pub gripper: f64,
    /// When the gripper moves.
    pub gripper_rule: GripperRule,
    /// Ticks the pick-place rule waits at the grasp point.
    pub grip_ticks: usize,
    /// Waypoint spacing, m per tick (default and maximum: 0.9 × step_max).
    pub max_step: Option<f64>,
    /// Ticks to hold the last waypoint before the demo counts as complete.
    pub settle_ticks: u32,
    /// Collect at most this many demos (default: one per trajectory).
    pub limit: Option<usize>,
}

/// The waypoint follower of one demo, writing its file as it goes.
struct Follower<'a> {
    opts: &'a RecordOptions,
    demo: usize,
    namespace: String,
    source: String,
    traj: &'a [[f64; 3]],
    status: ControllerStatus,
    lim: StepLimits,
    step: f64,
    file: std::path::PathBuf,
    w: Option<DemoWriter>,
    start: [f64; 3],
    waypoints: Vec<[f64; 3]>,
    plan: Vec<PlanTick>,
    settle_gripper: f64,
    k: usize,
    settle: u32,
    /// The waypoint the latest action aimed at.
    aim: [f64; 3],
    pending: Vec<(Observation, Option<ActionRec>)>,
    records: BTreeMap<u64, StepRecord>,
    written: usize,
}

impl Follower<'_> {
    fn writer(&mut self) -> Result<&mut DemoWriter> {
        self.w
            .as_mut()
            .ok_or_else(|| DemoError::Invalid("demo file not open".into()))
    }

    fn drain(&mut self, c: &mut Client) {
        let r = &mut self.records;
        c.drain_records(|x| {
            r.insert(x.obs_seq, x);
        });
    }

    /// Writes, in order, every step whose record arrived (or all of them).
    fn flush(&mut self, all: bool) -> Result<()> {
        while let Some((o, _)) = self.pending.first() {
            let rec = self.records.remove(&o.seq);
            if rec.is_none() && !all {
                break;
            }
            let (o, act) = self.pending.remove(0);
            let line = DemoLine::Step(DemoStep {
                obs: o,
                action: act,
                record: rec,
            });
            self.writer()?.push(&line)?;
            self.written += 1;
        }
        Ok(())
    }
}

impl Driver for Follower<'_> {
    type Error = DemoError;

    fn begin(&mut self, c: &mut Client, episode: u64, first: &Observation) -> Result<()> {
        // Records of earlier ticks are of no interest.
        self.drain(c);
        self.records.retain(|k, _| *k >= first.seq);
        let mut w = DemoWriter::create(&self.file)?;
        let gripper = self
            .opts
            .gripper
            .clamp(self.status.gripper_min, self.status.gripper_max);
        self.start = [first.tcp_pose[0], first.tcp_pose[1], first.tcp_pose[2]];
        self.waypoints = plan_waypoints(self.start, self.traj, self.step);
        (self.plan, self.settle_gripper) = gripper_plan(
            &self.waypoints,
            self.opts.gripper_rule,
            gripper,
            self.status.gripper_min,
            self.opts.grip_ticks,
        )?;
        w.push(&DemoLine::Header(DemoHeader {
            version: DEMO_FORMAT_VERSION,
            demo: self.demo,
            namespace: self.namespace.clone(),
            trajectory_file: self.source.clone(),
            trajectory: self.traj.to_vec(),
            waypoints: self.waypoints.clone(),
            start_tcp: self.start,
            gripper,
            gripper_rule: (self.opts.gripper_rule != GripperRule::Hold)
                .then_some(self.opts.gripper_rule),
            step: self.step,
            episode_id: episode,
            controller: ControllerInfo::of(&self.status),
        }))?;
        self.w = Some(w);
        Ok(())
    }

    fn act(&mut self, _c: &mut Client, obs: &Observation) -> Result<Option<Action>> {
        let (wp, gripper) = if self.k < self.plan.len() {
            self.k += 1;
            self.plan[self.k - 1]
        } else if self.settle < self.opts.settle_ticks {
            self.settle += 1;
            (
                *self.waypoints.last().unwrap_or(&self.start),
                self.settle_gripper,
            )
        } else {
            return Ok(None);
        };
        let tcp = [obs.tcp_pose[0], obs.tcp_pose[1], obs.tcp_pose[2]];
        // Servoing: the controller integrates its own target; otherwise it
        // re-seeds the target from the measured pose on this action.
        let base = if crate::client::state_of(obs.state) == Some(ControllerState::Servo) {
            obs.target_xyz
        } else {
            tcp
        };
        self.aim = wp;
        Ok(Some(Action {
            obs_seq: obs.seq,
            policy_version: self.demo as u64 + 1,
            delta_xyz: delta_towards(base, wp, &self.lim),
            gripper,
        }))
    }

    fn step(
        &mut self,
        c: &mut Client,
        obs: &Observation,
        sent: &Action,
        _next: &Observation,
        _end: Option<Outcome>,
    ) -> Result<()> {
        self.pending.push((
            *obs,
            Some(ActionRec {
                delta_xyz: sent.delta_xyz,
                gripper: sent.gripper,
                waypoint: self.aim,
                policy_version: sent.policy_version,
            }),
        ));
        self.drain(c);
        self.flush(false)
    }
}

/// Executes one trajectory as one episode and records it.
fn record_demo(c: &mut Client, f: &mut Follower<'_>) -> Result<(u64, Outcome, Observation)> {
    let stats = match run_episode(c, f, 0) {
        Ok(s) => s,
        Err(e) => {
            // Stop proposing (the controller holds); keep what was recorded.
            if f.w.is_some() {
                let _ = f.flush(true);
                let _ = f.writer().and_then(|w| w.sync().map_err(DemoError::from));
            }
            return Err(e);
        }
    };
    let obs = stats.last;
    f.pending.push((obs, None));
    // The record of the last observation's tick follows it; wait briefly.
    let until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < until && !f.records.contains_key(&obs.seq) {
        f.drain(c);
        std::thread::sleep(Duration::from_millis(5));
    }
    f.flush(true)?;
    let end = DemoLine::End(DemoEnd {
        outcome: stats.end,
        steps: f.written,
        reward: obs.reward,
        final_tcp: [obs.tcp_pose[0], obs.tcp_pose[1], obs.tcp_pose[2]],
    });
    let w = f.writer()?;
    w.push(&end)?;
    w.sync()?;
    Ok((stats.episode, stats.end, obs))
}

/// The waypoint spacing for the controller's limits: `max_step` (> 0,
/// at most the isotropic step limit) or 0.9 × that limit.
pub fn waypoint_step(status: &ControllerStatus, max_step: Option<f64>) -> Result<f64> {
    let lim = StepLimits::of(status);
    let iso = lim.isotropic().ok_or_else(|| {
        DemoError::Client(ClientError::Limits(format!(
            "publishes no positive step_max ({lim:?})"
        )))
    })?;
    match max_step {
        Some(s) if s > 0.0 => Ok(s.min(iso)),
        Some(s) => Err(DemoError::Invalid(format!("--max-step {s}: must be > 0"))),
        None => Ok(0.9 * iso),
    }
}

/// Executes `trajectories` (base frame, m) as demos through the controller
/// `client` is connected to: one episode each, recorded to
/// `out/demo-NNN.jsonl`, `out/collect.json` rewritten after each. `source`
/// names where the trajectories came from (the header's `trajectory_file`).
/// This is the entry point for any front end that has trajectories in hand
/// (`collect run` reads them from a file).
pub fn record_demos(
    client: &mut Client,
    trajectories: &[Vec<[f64; 3]>],
    source: &str,
    out: &Path,
    opts: &RecordOptions,
) -> Result<CollectSummary> {
    if trajectories.is_empty() {
        return Err(DemoError::Invalid("no trajectories to record".into()));
    }
    if let Some(i) = trajectories
        .iter()
        .position(|t| t.len() < 2 || t.iter().flatten().any(|v| !v.is_finite()))
    {
        return Err(DemoError::Invalid(format!(
            "{source}: trajectory {i} has < 2 points or non-finite values"
        )));
    }
    std::fs::create_dir_all(out).map_err(io(out))?;
    let status = client.wait_status()?;
    let step = waypoint_step(&status, opts.max_step)?;
    tracing::info!(
        rate_hz = status.rate_hz,
        step,
        trajectories = trajectories.len(),
        "controller found; collecting"
    );
    let mut summary = CollectSummary {
        namespace: client.namespace().to_string(),
        trajectories: source.to_string(),
        demos: Vec::new(),
    };
    let n = opts
        .limit
        .unwrap_or(trajectories.len())
        .min(trajectories.len());
    let summary_path = out.join("collect.json");
    for (i, t) in trajectories.iter().take(n).enumerate() {
        let status = client.wait_status()?;
        let file = out.join(format!("demo-{i:03}.jsonl"));
        let mut f = Follower {
            opts,
            demo: i,
            namespace: client.namespace().to_string(),
            source: source.to_string(),
            traj: t,
            status,
            lim: StepLimits::of(&status),
            step,
            file: file.clone(),
            w: None,
            start: [0.0; 3],
            waypoints: Vec::new(),
            plan: Vec::new(),
            settle_gripper: 0.0,
            k: 0,
            settle: 0,
            aim: [0.0; 3],
            pending: Vec::new(),
            records: BTreeMap::new(),
            written: 0,
        };
        let (episode_id, outcome, last) = record_demo(client, &mut f)?;
        let d = DemoSummary {
            demo: i,
            file: file.display().to_string(),
            episode_id,
            outcome,
            steps: f.written,
            reward: last.reward,
        };
        tracing::info!(demo = i, outcome = %d.outcome, steps = d.steps, "demo recorded");
        summary.demos.push(d);
        let text = serde_json::to_string_pretty(&summary).map_err(json_err(&summary_path))?;
        write_atomic(&summary_path, &text)?;
    }
    Ok(summary)
}

/// `collect run`: one demo per trajectory of `--trajectories`; writes
/// `collect.json` after each.
pub fn run(
    namespace: &str,
    trajectories: &Path,
    out: &Path,
    waits: Waits,
    opts: &RecordOptions,
) -> Result<CollectSummary> {
    let trajs = load_trajectories(trajectories)?;
    let (mut client, _) = Client::connect(namespace, waits)?;
    record_demos(
        &mut client,
        &trajs,
        &trajectories.display().to_string(),
        out,
        opts,
    )
}
