//! Demo collection (`s2s-learner collect …`): generated trajectories
//! executed open-loop on the robot through the running `s2s-controller`,
//! every step recorded to disk.
//!
//! A demo is one episode of the learner's one episode loop
//! ([`crate::client::run_episode`]) driven by a waypoint follower: it
//! answers every observation with an `Action` that moves the controller's
//! target along the trajectory (resampled to one waypoint per tick, spacing
//! within `step_max` so the controller's clamp never distorts the path), the
//! gripper held or moved by the gripper rule. A demo ends on `terminal`
//! (DI 0, success), `truncated`, a fault, or `--settle-ticks` after the last
//! waypoint. The learner only proposes: when it stops (end, error, Ctrl-C,
//! kill) the controller holds the arm after its action deadline.
//!
//! # Layout
//! * [`record`] — executing trajectories as demos: [`record::record_demos`]
//!   (an open [`Client`](crate::client::Client), trajectories in memory: the
//!   entry point for other front ends) and [`record::run`] (`collect run`).
//! * [`plan`] — waypoints, step limits, the Δ towards a waypoint, the
//!   gripper rule.
//! * [`sketch`] — `collect sketch`, the scripted person who draws.
//! * [`report`] — `collect report`: summary and plot (RL's files read
//!   through [`crate::formats::run`]).
//!
//! The demo file format and the generated-trajectory files are
//! [`crate::formats::demo`] and [`crate::formats::generated`]; the command
//! line is [`crate::cli::collect`].
use crate::client::ClientError;
use crate::support::error::LearnerError;
use std::path::Path;

pub mod plan;
pub mod record;
pub mod report;
pub mod sketch;

pub use crate::formats::demo::{
    Demo, DemoHeader, DemoLine, DemoStep, DemoWriter, Outcome, demo_files, read_demo,
};
pub use plan::{GripperRule, StepLimits};
pub use record::{CollectSummary, DemoSummary, RecordOptions, record_demos, run};

/// Errors of demo collection.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// A learner file error (I/O, JSON, PNG, calibration, plot).
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// Talking to the controller.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// Bad input (trajectory file, limits, arguments).
    #[error("{0}")]
    Invalid(String),
}

/// Result of demo functions.
pub type Result<T> = std::result::Result<T, DemoError>;

pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DemoError + '_ {
    move |source| {
        DemoError::Learner(LearnerError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

pub(crate) fn json_err(path: &Path) -> impl FnOnce(serde_json::Error) -> DemoError + '_ {
    move |source| {
        DemoError::Learner(LearnerError::Json {
            path: path.to_path_buf(),
            source,
        })
    }
}
