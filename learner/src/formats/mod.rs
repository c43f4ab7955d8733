//! One type per on-disk contract of `learner/FORMATS.md`, with its typed
//! reader and writer; every other layer reads and writes these files through
//! them. Below the generator and the robot layers: it knows only
//! [`crate::support`].
//!
//! * [`sketch`] — the user sketch JSON.
//! * [`generated`] — generated trajectories (`generate --out`), the
//!   anchoring they record.
//! * [`demo`] — demo files (`collect run --out`): header, steps, end; and
//!   `collect.json`.
//! * [`policy`] — policy folders' `policy.json`.
//! * [`run`] — the RL run folder: `run.json`, `latest.json`,
//!   checkpoints' `state.json`, `episodes.jsonl`, `evals.jsonl`,
//!   `summary.json`, and the evaluation files (`eval.json`, `bc_eval.json`,
//!   `bc eval --out`).
//! * [`EpisodeEnd`] — how an episode ended: a demo's `outcome`, an episode
//!   log's and an evaluation's `end`.
use crate::support::error::LearnerError;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub mod demo;
pub mod generated;
pub mod policy;
pub mod run;
pub mod sketch;

/// How an episode ended. The names are those of the demo files' `outcome`
/// and the RL episode log's `end` (learner/FORMATS.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// `terminal`: DI 0, the task succeeded (reward 1).
    Success,
    /// `truncated`: the controller's step limit.
    Truncated,
    /// The learner's own `max_steps`.
    StepLimit,
    /// The driver had no more actions (a demo's trajectory ended and settled).
    Completed,
    /// The controller faulted or stopped.
    Fault,
    /// Something else reset or homed the episode.
    Aborted,
}

impl EpisodeEnd {
    /// Success is terminal (no bootstrap); every other end bootstraps.
    pub fn terminal(self) -> bool {
        self == EpisodeEnd::Success
    }
}

impl std::fmt::Display for EpisodeEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            EpisodeEnd::Success => "success",
            EpisodeEnd::Truncated => "truncated",
            EpisodeEnd::StepLimit => "step_limit",
            EpisodeEnd::Completed => "completed",
            EpisodeEnd::Fault => "fault",
            EpisodeEnd::Aborted => "aborted",
        })
    }
}

/// A JSON (de)serialisation error on `path`.
pub(crate) fn json_err(path: &Path) -> impl FnOnce(serde_json::Error) -> LearnerError + '_ {
    move |source| LearnerError::Json {
        path: path.to_path_buf(),
        source,
    }
}
