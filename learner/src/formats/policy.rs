//! Policy folders (`bc train --out DIR`, `rl run`'s `RUN/actor`,
//! `learner/FORMATS.md` "Policy folder"): `policy.json`, with the network
//! shape and the feature normalisation it was trained with.
use serde::{Deserialize, Serialize};

/// Version of the policy folder format.
pub const POLICY_FORMAT_VERSION: u32 = 1;

/// `policy.json` of a policy folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyFile {
    /// [`POLICY_FORMAT_VERSION`].
    pub version: u32,
    /// "bc" or "ibrl-actor".
    pub kind: String,
    /// Network shape.
    pub policy: PolicyConfig,
    /// Feature normalisation (controller limits at training time).
    pub spaces: Spaces,
    /// Task info g, m.
    pub goal: [f64; 3],
}

/// Shape of a policy network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Hidden widths.
    pub hidden: Vec<i64>,
    /// Dropout after each hidden layer (training only).
    pub dropout: f64,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            dropout: 0.5,
        }
    }
}

/// Version of the feature definitions (stored in policy configs).
pub const FEATURE_VERSION: u32 = 1;

/// The controller's published limits the features are normalised with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spaces {
    /// [`FEATURE_VERSION`].
    pub feature_version: u32,
    /// Per-axis step limit, m per tick.
    pub step_max_axis: [f64; 3],
    /// Gripper range, m.
    pub gripper_min: f64,
    /// Gripper range, m.
    pub gripper_max: f64,
    /// Workspace box, m.
    pub box_min: [f64; 3],
    /// Workspace box, m.
    pub box_max: [f64; 3],
}
