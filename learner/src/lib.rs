//! `s2s-learner`: the Sketch-to-Skill learner (tch/libtorch). This crate holds
//! the Sketch-to-3D trajectory generator (issue 6).
#![warn(missing_docs)]

pub mod augment;
pub mod bspline;
pub mod camera;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod model;
pub mod raster;
pub mod sketch;
pub mod train;
pub mod traj;

pub use error::{LearnerError, Result};

/// The libtorch device the learner trains on: CUDA where available, else CPU.
pub fn default_device() -> tch::Device {
    tch::Device::cuda_if_available()
}
