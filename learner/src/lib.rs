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
//! Layers, each importing only those below it (no import circle):
//! * [`cli`] — the command line, all of it: every clap definition
//!   (`generator`, `collect`, `bc`, `rl`, `pad`) and the dispatch; the
//!   binary's `main` parses and calls [`cli::run`].
//! * [`pad`] — the browser sketch pad (`s2s-learner pad`, axum): draw on the
//!   two camera views, preview the trajectories, record the demos.
//! * [`rl`] — behaviour cloning, IBRL / TD3 / BC-only agents of one online
//!   loop (actor and learner threads), persisted replay, checkpoints,
//!   resume, `rl run`, plots, `rl bench-update`.
//! * [`demo`] — demo collection: trajectories executed as demos through the
//!   controller (the episode loop + a waypoint follower), the scripted
//!   sketch, `collect report`.
//! * [`client`] — the controller client: iceoryx2 ports, the episode
//!   lifecycle (typed [`client::ClientError`] carrying the controller's
//!   state) and the one episode loop every job drives.
//! * [`generator`] — the Sketch-to-3D generator: the rasteriser, sketch
//!   validation, trajectories, B-splines, augmentation, datasets, the model,
//!   training, evaluation, the triangulations and end-point anchoring
//!   ([`generator::anchor`]), and [`generator::generate`], the one
//!   sketch → trajectories of `generate` and the pad.
//! * [`formats`] — one type per on-disk contract of `learner/FORMATS.md`
//!   with its typed reader: the user sketch, generated trajectories, demo
//!   files, `policy.json`, the RL run files and evaluations.
//! * [`support`] — errors ([`LearnerError`]), the calibration
//!   ([`support::camera`]), Adam ([`support::optim`]), the fused kernels on
//!   tensors, the heap, small geometry, and the one crash-safe checkpoint
//!   protocol ([`support::checkpoint`]) of `train` and `rl run`.
//!
//! `client` and `generator` sit side by side: neither imports the other.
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
