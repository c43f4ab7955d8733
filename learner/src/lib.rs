//! `s2s-learner`: the Sketch-to-Skill learner (tch/libtorch).
//!
//! (Being built under issue 6 and later issues.)
#![warn(missing_docs)]

/// The libtorch device the learner trains on: CUDA where available, else CPU.
pub fn default_device() -> tch::Device {
    tch::Device::cuda_if_available()
}
