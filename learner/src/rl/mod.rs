//! Behaviour cloning and IBRL with the discriminator reward, online against
//! the running controller (`s2s-learner bc …`, `s2s-learner rl …`).
//!
//! State-based: the paper's policies see camera images; on this CPU-only
//! set-up pixel RL does not fit in minutes, so the policies see the TCP
//! position, the gripper opening and the task info g (the sketch
//! trajectory's end point) — see [`features`].
//!
//! # Layout
//! * [`features`] — observation, action and discriminator-input construction.
//! * [`nets`] — LayerNorm MLP policy (π_IL and the actor), discriminator,
//!   soft target update.
//! * [`critic`] — the critic ensemble: stacked heads, batched matmuls, fused
//!   LayerNorm/ReLU kernels (`s2s-kernels`) and a hand-written backward.
//! * [`replay`] — the replay: the persisted, crash-safe file, the in-memory
//!   demos ∪ online transitions, n-step returns and batch sampling.
//! * [`agent`] — `trait Agent` (act, update, save, load): what the one RL
//!   loop is generic over; the BC-only agent.
//! * [`ibrl`] — the IBRL agent (and TD3-only, its `--agent td3` variant):
//!   action selection, TD targets, the update, checkpoints.
//! * [`bc`] — demos → transitions, BC training, policy folders, roll-outs.
//! * [`env`] — episodes through the controller (the client's episode loop
//!   driven by a policy over normalised observations and actions).
//! * [`session`] — the online session generic over the agent: acting,
//!   the learner thread, checkpoints, resume.
//! * [`curve`] — episode log, learning-curve CSV/JSON/SVG.
//! * [`run`] — the work of `bc` and `rl`: BC training and evaluation, `rl run`
//!   (set-up, resume, the BC baseline, evaluations, selection, summary), plots.
//! * [`bench`](mod@bench) — `rl bench-update`: act and update timed on a synthetic replay.
//!
//! File formats: `learner/FORMATS.md`; measurements: `learner/RL_BENCHMARKS.md`.
use crate::LearnerError;
use crate::client::ClientError;
use crate::demo::DemoError;
use std::path::{Path, PathBuf};

pub mod agent;
pub mod bc;
pub mod bench;
pub mod critic;
pub mod curve;
pub mod env;
pub mod features;
pub mod ibrl;
pub mod nets;
pub mod replay;
pub mod run;
pub mod session;

/// Errors of BC and RL.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    /// Talking to the controller (no controller, timeouts, refused commands, faults).
    #[error(transparent)]
    Client(#[from] ClientError),
    /// Reading demo files.
    #[error(transparent)]
    Demo(#[from] DemoError),
    /// Learner file or libtorch error.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// The replay file.
    #[error(transparent)]
    Replay(#[from] replay::ReplayError),
    /// Limits or a NaN action.
    #[error(transparent)]
    Spaces(#[from] features::SpacesError),
    /// I/O on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint or policy folder that cannot be used.
    #[error("checkpoint {path}: {msg}")]
    Checkpoint {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// A fused kernel's inputs did not fit together (`s2s-kernels`).
    #[error(transparent)]
    Kernel(#[from] s2s_kernels::ShapeError),
    /// A network produced NaN/inf.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// Bad arguments or input.
    #[error("{0}")]
    Invalid(String),
}

impl RlError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        RlError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}
