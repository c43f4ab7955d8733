//! The bottom layer: what every other layer uses and that knows nothing of
//! the generator, the robot or RL.
//!
//! * [`error`] — [`LearnerError`](error::LearnerError), JSON and atomic
//!   file helpers.
//! * [`camera`] — `calibration.json` (the work cell's
//!   `s2s_cell::Calibration`): pinhole cameras, projection into the views.
//! * [`checkpoint`] — the one crash-safe checkpoint protocol (temporary
//!   folder, fsync, rename, atomic pointer, pruning) of train and rl run.
//! * [`optim`] — Adam, shared by the generator's and the RL trainers.
//! * [`fused`] — the fused kernels of `s2s-kernels` on libtorch tensors.
//! * [`geometry`] — small 3-vector helpers (sub, dot, norm, dist, lerp).
//! * [`heap`] — the process heap, tuned for libtorch's CPU tensors.
pub mod camera;
pub mod checkpoint;
pub mod error;
pub mod fused;
pub mod geometry;
pub mod heap;
pub mod optim;
