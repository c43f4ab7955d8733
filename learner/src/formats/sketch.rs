//! The user sketch (`generate --sketch`, the pad's `sketch.json`,
//! `learner/FORMATS.md` "User sketch JSON"): one polyline per camera view,
//! in full-image pixels. Validation against the calibration and
//! rasterisation: [`crate::generator::sketch`].
use crate::support::error::{Result, read_json};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One view of a user sketch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SketchView {
    /// Camera name, as in `calibration.json`.
    pub camera: String,
    /// Width of the image the sketch was drawn on.
    pub width: u32,
    /// Height of the image the sketch was drawn on.
    pub height: u32,
    /// The polyline, image pixels, in drawing order.
    pub points: Vec<[f64; 2]>,
}

/// A user sketch: one polyline per sketch view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SketchFile {
    /// Render with the colour gradient along time.
    #[serde(default)]
    pub gradient: bool,
    /// The views.
    pub views: Vec<SketchView>,
}

impl SketchFile {
    /// Reads a sketch JSON file (not yet validated).
    pub fn load(path: &Path) -> Result<Self> {
        read_json(path)
    }
}
