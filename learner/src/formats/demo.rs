//! The demo file format (learner/FORMATS.md, "demo files"): one
//! append-only JSON-lines file per demo — a header, one line per step
//! (observation, the action sent, the controller's step record), an end
//! line — and `collect.json`, the summary of a collection run.
pub use super::EpisodeEnd as Outcome;
use super::json_err;
use crate::support::error::{LearnerError, Result, io_err};
#[cfg(test)]
use s2s_shm::ControllerState;
use s2s_shm::{ControllerStatus, Observation, StepRecord};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// Version of the demo file format.
pub const DEMO_FORMAT_VERSION: u32 = 1;

// ---------------------------------------------------------------- demo file

/// How the gripper moves during a demo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GripperRule {
    /// The opening `--gripper` throughout.
    Hold,
    /// Open; closed from the path's first low point; open at the end.
    PickPlace,
}

/// The per-tick step limits the controller publishes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepLimits {
    /// Per axis, m per tick (≤ 0: none).
    pub axis: [f64; 3],
    /// Euclidean norm, m per tick (≤ 0: none).
    pub norm: f64,
}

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
    /// From the controller status.
    pub fn of(s: &ControllerStatus) -> Self {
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

/// One step: the observation, the action sent for it (none on the last
/// observation of a demo), and the controller's step record of that tick
/// (none if it did not arrive in time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoStep {
    /// The observation.
    pub obs: Observation,
    /// The action, if one was sent.
    pub action: Option<ActionRec>,
    /// The controller's record of the tick.
    pub record: Option<StepRecord>,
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
        let f = std::fs::File::create(path).map_err(io_err(path))?;
        Ok(Self {
            file: std::io::BufWriter::new(f),
            path: path.to_path_buf(),
        })
    }

    /// Appends one line and flushes it to the OS.
    pub fn push(&mut self, line: &DemoLine) -> Result<()> {
        let mut s = serde_json::to_string(line).map_err(json_err(&self.path))?;
        s.push('\n');
        self.file
            .write_all(s.as_bytes())
            .map_err(io_err(&self.path))?;
        self.file.flush().map_err(io_err(&self.path))
    }

    /// Flushes and fsyncs.
    pub fn sync(&mut self) -> Result<()> {
        self.file.flush().map_err(io_err(&self.path))?;
        self.file.get_ref().sync_all().map_err(io_err(&self.path))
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
    let f = std::fs::File::open(path).map_err(io_err(path))?;
    let lines: Vec<String> = std::io::BufReader::new(f)
        .lines()
        .collect::<std::result::Result<_, _>>()
        .map_err(io_err(path))?;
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
        .ok_or_else(|| LearnerError::Format(format!("{}: no header line", path.display())))?;
    Ok(Demo { header, steps, end })
}

/// The demo files of a folder, in order.
pub fn demo_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io_err(dir))?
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

// ---------------------------------------------------------------- collect.json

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

#[cfg(test)]
mod tests {
    use super::*;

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

    /// A step line as files before the shared-memory records were the
    /// file's records wrote it (`state` after `status_flags`, the step
    /// record's eight fields): it reads, the missing fields as 0.
    #[test]
    fn an_older_step_line_reads_with_missing_record_fields_as_zero() {
        let line = r#"{"type":"step","obs":{"seq":15,"tick":15,"robot_time_s":2.0,"episode_id":3,"episode_step":0,"status_flags":162,"state":1,"tcp_pose":[-0.3,-0.1,0.25,3.14,0.0,0.0],"tcp_speed":[0,0,0,0,0,0],"tcp_force":[0,0,0,0,0,0],"q":[0,0,0,0,0,0],"qd":[0,0,0,0,0,0],"target_xyz":[-0.3,-0.1,0.25],"gripper_opening":0.0,"reward":0.0,"last_action":[0,0,0,0],"terminal":true,"truncated":false},"action":null,"record":{"tick":15,"action_obs_seq":15,"limit_flags":512,"proposed":[0.001,0,0,0],"executed":[0.001,0,0,0],"target_xyz":[-0.3,-0.1,0.25],"measured_xyz":[-0.3,-0.1,0.25],"state":2}}"#;
        let DemoLine::Step(st) = serde_json::from_str::<DemoLine>(line).unwrap() else {
            panic!("not a step line");
        };
        assert_eq!((st.obs.seq, st.obs.state, st.obs.terminal), (15, 1, 1));
        assert_eq!((st.obs.mono_ns, st.obs.truncated), (0, 0));
        let r = st.record.expect("the record");
        assert_eq!(
            (r.tick, r.action_obs_seq, r.limit_flags, r.state),
            (15, 15, 512, 2)
        );
        assert_eq!((r.obs_seq, r.cycle_ns, r.skipped_periods), (0, 0, 0));
        // And what is written now reads back the same.
        let back: DemoLine =
            serde_json::from_str(&serde_json::to_string(&DemoLine::Step(st.clone())).unwrap())
                .unwrap();
        assert_eq!(back, DemoLine::Step(st));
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
                obs: obs(1),
                action: Some(ActionRec {
                    delta_xyz: [0.0, 0.0, -0.009],
                    gripper: 0.0,
                    waypoint: [0.0, 0.0, 0.05],
                    policy_version: 1,
                }),
                record: Some(rec),
            },
            DemoStep {
                obs: Observation {
                    terminal: 1,
                    reward: 1.0,
                    ..obs(2)
                },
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
        assert_eq!(d.steps[1].obs.terminal, 1);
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
}
