//! `s2s-hil-sim`: a MuJoCo UR3e with a Hand-E-like gripper behind the real
//! UR interfaces (RTDE, script port, dashboard, gripper socket).
//!
//! # Layout
//! - [`kin`]: independent DH kinematics and IK of the UR3e.
//! - [`model`]: the hand-written MJCF (arm, gripper, table, tasks, cameras).
//! - [`sim`]: physics at 500 Hz, controller state machine, servo emulation.
//! - [`program`]: the `# s2s-servo v1` program's register semantics.
//! - [`scene`]: task randomisation and success detectors.
//! - [`state`]: UR mode numbers, registers, the RTDE state snapshot.
//! - [`camera`]: calibration.json and EGL snapshots of the sketch views.
//! - [`runtime`]: the process: physics thread and time modes, the RTDE
//!   server (`s2s-rtde`), [`script_socket`], [`dashboard`], [`gripper_socket`].
//!
//! # Example
//! ```
//! use s2s_hil_sim::sim::{Sim, SimConfig};
//! let mut sim = Sim::new(SimConfig::default()).unwrap();
//! for _ in 0..10 {
//!     sim.step();
//! }
//! assert!((sim.time() - 0.02).abs() < 1e-9);
//! ```
#![warn(missing_docs)]
// Per-joint loops index several arrays at once; iterators would obscure that.
#![allow(clippy::needless_range_loop)]

pub mod camera;
pub mod dashboard;
pub mod gripper_socket;
pub mod kin;
pub mod model;
mod netutil;
pub mod program;
pub mod runtime;
pub mod scene;
pub mod script_socket;
pub mod sim;
pub mod state;
