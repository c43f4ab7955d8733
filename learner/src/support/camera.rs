//! Pinhole cameras with OpenCV distortion, read from `calibration.json`.
//!
//! The file's one Rust definition is the work cell's
//! ([`s2s_cell::calibration`]): the simulator writes it with that type and
//! the learner reads it with the same one (a round-trip test in
//! `hil-sim/tests/camera.rs` loads the file the simulator writes). This
//! module re-exports it under the learner's names and turns its errors
//! into [`LearnerError::Calibration`].
use crate::support::error::LearnerError;

pub use s2s_cell::calibration::{
    Calibration, CalibrationError, Camera, STAND_IN_TARGET, image_to_sketch, sketch_to_image,
};

impl From<CalibrationError> for LearnerError {
    fn from(e: CalibrationError) -> Self {
        match e {
            CalibrationError::Invalid(m) => LearnerError::Calibration(m),
            other => LearnerError::Calibration(other.to_string()),
        }
    }
}
