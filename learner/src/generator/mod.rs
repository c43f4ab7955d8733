//! The Sketch-to-3D trajectory generator: a pair of 2D sketches, one per
//! fixed camera, becomes several smooth 3D TCP trajectories in the UR3e base
//! frame (VAE encoder + MLP → B-spline control points).
//!
//! * [`raster`] — the one sketch rasteriser (64×64) and PNG I/O.
//! * [`sketch`] — user sketches: per-view polyline JSON and PNG pairs,
//!   validated against the calibration.
//! * [`traj`] — the workspace box, random smooth trajectories, play data.
//! * [`bspline`] — clamped uniform knots, the basis matrix, fitting,
//!   arc-length resampling.
//! * [`augment`] — the paper's two augmentation kinds and the
//!   evaluation-only hand-drawn-like deformation family.
//! * [`dataset`] — dataset folders (safetensors + JSON).
//! * [`model`] — the VAE encoder/decoder + MLP + B-spline generator,
//!   TorchScript export.
//! * [`train`] — loss, batches, checkpoints, resumption, metrics.
//! * [`eval`] — error metrics, timing, plots.
//! * [`generate`] — sketch → the m trajectories (anchored), the one
//!   generation of `generate` and the sketch pad.
//! * [`anchor`] — the triangulation of the sketch's dots and the blending of
//!   the trajectories' ends onto them.
pub mod anchor;
pub mod augment;
pub mod bspline;
pub mod dataset;
pub mod eval;
pub mod generate;
pub mod model;
pub mod raster;
pub mod sketch;
pub mod train;
pub mod traj;
