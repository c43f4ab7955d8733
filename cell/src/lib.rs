//! The work cell's fixed facts, one definition each, shared by the
//! processes that would otherwise write them twice:
//!
//! - [`ur3e`]: the UR3e's published DH parameters, joint limits and forward
//!   kinematics (the controller's region and home checks, the simulator's
//!   model and inverse kinematics);
//! - [`calibration`]: `calibration.json`, the cameras' intrinsics and
//!   poses (written by the simulator, read by the learner; contract in
//!   `docs/robot-contract.md`).
//!
//! A leaf crate: no MuJoCo, no libtorch, no I/O beyond reading and writing
//! the calibration file.
//!
//! # Layout
//! | module | what |
//! |---|---|
//! | [`ur3e`] | DH parameters, joint limits, `fk_tcp`, `tcp_xyz` |
//! | [`calibration`] | [`Calibration`], [`Camera`], projection, the sketch raster's pixel mapping |
//!
//! # Example
//! ```
//! use s2s_cell::{Calibration, ur3e};
//! let cal = Calibration::default_ur3e();
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("calibration.json");
//! cal.save(&path).unwrap();
//! assert_eq!(Calibration::load(&path).unwrap(), cal);
//! let p = ur3e::tcp_xyz(&[0.0; 6], 0.0);
//! assert!((p[0] + 0.45675).abs() < 1e-12);
//! ```
#![warn(missing_docs)]

pub mod calibration;
pub mod ur3e;

pub use calibration::{Calibration, CalibrationError, Camera};
