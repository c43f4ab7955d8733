//! Generated trajectories (`generate --out FILE`, `learner/FORMATS.md`
//! "Generated trajectories"): the file, the end-point anchoring it records,
//! and the checked reader the collector plans demos from.
use super::json_err;
use crate::support::error::{LearnerError, Result, io_err, write_json};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A generated-trajectory file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GeneratedFile {
    /// Always `"base"` (robot base frame).
    pub frame: String,
    /// Always `"m"`.
    pub units: String,
    /// Points per trajectory.
    pub n_points: usize,
    /// Number of trajectories.
    pub m: usize,
    /// Latent noise scale used.
    pub noise: f64,
    /// Sketch style of the model.
    pub gradient: bool,
    /// The trajectories.
    pub trajectories: Vec<Vec<[f64; 3]>>,
    /// End-point anchoring, when it was applied (`generate --anchor ends`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor: Option<AnchorInfo>,
}

impl GeneratedFile {
    /// Writes the JSON file.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }
}

/// A triangulated point and how well the two views agree on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Triangulated {
    /// Base-frame point (m): the midpoint of the two rays' closest approach.
    pub point: [f64; 3],
    /// Largest reprojection error of the point over the two views (image px).
    pub reproj_px: f64,
    /// Closest distance between the two rays (m).
    pub ray_gap_m: f64,
}

/// What `generate --anchor ends` did, recorded in the generated file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AnchorInfo {
    /// The triangulated start dot.
    pub start: Triangulated,
    /// The triangulated end dot.
    pub end: Triangulated,
    /// Fraction of the path (from each end) the correction is blended over.
    pub blend: f64,
}

/// Reads a generated-trajectory file (`generate --out`): base frame, metres, every trajectory ≥ 2 finite points.
pub fn load_trajectories(path: &Path) -> Result<Vec<Vec<[f64; 3]>>> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let f: GeneratedFile = serde_json::from_str(&text).map_err(json_err(path))?;
    if f.frame != "base" || f.units != "m" {
        return Err(LearnerError::Format(format!(
            "{}: frame {:?} units {:?}; expected base / m",
            path.display(),
            f.frame,
            f.units
        )));
    }
    if f.trajectories.is_empty() {
        return Err(LearnerError::Format(format!(
            "{}: no trajectories",
            path.display()
        )));
    }
    for (i, t) in f.trajectories.iter().enumerate() {
        if t.len() < 2 || t.iter().flatten().any(|v| !v.is_finite()) {
            return Err(LearnerError::Format(format!(
                "{}: trajectory {i} has < 2 points or non-finite values",
                path.display()
            )));
        }
    }
    Ok(f.trajectories)
}
