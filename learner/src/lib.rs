//! `s2s-learner`: the Sketch-to-Skill learner (tch/libtorch), the whole
//! method after the person's sketch:
//!
//! 1. **generate** — the Sketch-to-3D trajectory generator: a pair of 2D
//!    sketches, one per fixed camera, becomes several smooth 3D TCP
//!    trajectories in the UR3e base frame (VAE encoder + MLP → B-spline
//!    control points), their ends anchored on the sketch's triangulated
//!    start and end dots;
//! 2. **collect** — each trajectory is executed open-loop through the
//!    controller (iceoryx2, `s2s-shm`) and recorded as a demo;
//! 3. **bc** — behaviour cloning on the demos gives π_IL;
//! 4. **rl** — IBRL (TD3 + π_IL) online through the controller, with the
//!    discriminator reward that keeps exploration near the sketches;
//!    persisted replay, checkpoints, resume after any crash.
//!
//! The learner owns nothing safety-related: it proposes actions within the
//! limits the controller publishes, and the controller holds the arm
//! whenever it is silent.
//!
//! # Layout
//! * [`camera`] — `calibration.json` (the work cell's one type,
//!   `s2s_cell::Calibration`, which the simulator writes): pinhole cameras
//!   with OpenCV distortion, projection into the views and the sketch raster.
//! * [`anchor`] — triangulating the sketch's start and end dots and
//!   blending the generated trajectories' ends onto them.
//! * [`raster`] — the one sketch rasteriser (64×64, black background, yellow
//!   path or green→red gradient, green start / red end dot) and PNG I/O.
//! * [`sketch`] — user sketches: per-view polyline JSON and PNG pairs, with
//!   validation against the calibration.
//! * [`traj`] — the workspace box, random smooth trajectories, play-data CSV
//!   and its segmentation into training trajectories.
//! * [`bspline`] — clamped uniform knots, Cox–de Boor basis matrix, fitting,
//!   arc-length resampling.
//! * [`augment`] — the paper's two augmentation kinds and the
//!   evaluation-only hand-drawn-like deformation family.
//! * [`dataset`] — dataset folders (safetensors + JSON).
//! * [`model`] — the VAE encoder/decoder + MLP + B-spline generator,
//!   TorchScript export.
//! * [`train`] — loss, Adam, checkpoints, resumption, metrics.
//! * [`eval`] — error metrics, timing, generated-trajectory files, plots.
//! * [`optim`] — Adam, shared by the generator's and the RL trainers.
//! * [`args`] — command-line value parsers the subcommands share.
//!
//! The robot half, each layer depending only on those above it:
//! * [`client`] — the controller client: iceoryx2 ports, the episode
//!   lifecycle (typed [`client::ClientError`] carrying the controller's
//!   state) and the one episode loop every job drives.
//! * [`demo`] — demo collection: trajectories executed as demos through the
//!   controller (the episode loop + a waypoint follower), the demo file
//!   format, the scripted sketch, reports and plots.
//! * [`rl`] — behaviour cloning, IBRL / TD3 / BC-only agents of one online
//!   loop (actor and learner threads), persisted replay, checkpoints, resume.
//! * [`pad`] — the browser sketch pad (`s2s-learner pad`, axum): draw on the
//!   two camera views, preview the trajectories, record the demos.
//!
//! File formats are described in `learner/FORMATS.md`, measured results in
//! `learner/BENCHMARKS.md` and `learner/RL_BENCHMARKS.md`. The binary
//! `s2s-learner` wraps all of it (`info`, `write-calibration`,
//! `build-dataset`, `train`, `evaluate`, `generate`, `export`, `collect`,
//! `bc`, `rl`).
//!
//! # Example
//! ```
//! use s2s_learner::support::camera::Calibration;
//! use s2s_learner::generator::model::{Generator, ModelConfig, images_to_tensor};
//! use s2s_learner::generator::raster::Style;
//! use s2s_learner::formats::sketch::{SketchFile, SketchView};
//!
//! let cal = Calibration::default_ur3e();
//! let line = |k: f64| (0..20).map(|i| [150.0 + 10.0 * i as f64, 250.0 + k * i as f64]).collect();
//! let file = SketchFile {
//!     gradient: false,
//!     views: vec![
//!         SketchView { camera: "front".into(), width: 512, height: 512, points: line(2.0) },
//!         SketchView { camera: "side".into(), width: 512, height: 512, points: line(-3.0) },
//!     ],
//! };
//! let imgs = file.validate(&cal)?.rasterize(&Style::default());
//! // An untrained generator; `Generator::load(dir)` reads a trained one.
//! let vs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let g = Generator::new(&vs, ModelConfig::default());
//! let a = images_to_tensor(&imgs[0], 1);
//! let b = images_to_tensor(&imgs[1], 1);
//! let trajs = g.generate(&a, &b, 3, 1.0, true); // m = 3, metres, base frame
//! assert_eq!(trajs.size(), [3, 100, 3]);
//! # Ok::<(), s2s_learner::LearnerError>(())
//! ```
#![warn(missing_docs)]

pub mod cli;
pub mod client;
pub mod demo;
pub mod formats;
pub mod generator;
pub mod pad;
pub mod rl;
pub mod support;

pub use support::error::{LearnerError, Result};

/// Serialises the unit tests that use libtorch's process-global random
/// generator (weight init, `rand`, the training loop's `manual_seed`), so
/// that tests running in parallel threads cannot interleave their draws and
/// break the determinism the resume test checks.
#[cfg(test)]
pub(crate) fn torch_rng_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The libtorch device the learner trains on: CUDA where available, else CPU.
pub fn default_device() -> tch::Device {
    tch::Device::cuda_if_available()
}
