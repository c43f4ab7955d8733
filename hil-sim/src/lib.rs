//! `s2s-hil-sim`: a MuJoCo UR3e with a Hand-E-like gripper behind the real
//! UR interfaces (RTDE, script port, dashboard, gripper socket).
//!
//! # Layout
//! - [`kin`]: the UR3e's Jacobian and IK on the work cell's DH parameters
//!   ([`s2s_cell::ur3e`], shared with the controller).
//! - [`model`]: the hand-written MJCF (arm, gripper, table, tasks, cameras).
//! - [`sim`]: physics at 500 Hz, controller state machine, servo emulation.
//! - [`program`]: the `# s2s-servo v2` program's register semantics.
//! - [`scene`]: task randomisation and success detectors.
//! - [`state`]: registers and the RTDE state snapshot; the UR mode codes
//!   are `s2s_rtde::ur_codes`' (the ones the controller checks).
//! - [`camera`]: calibration.json ([`s2s_cell::Calibration`], the type the
//!   learner reads) and EGL snapshots of the sketch views.
//! - [`requests`]: the request envelope between the socket threads and the
//!   physics thread.
//! - [`runtime`]: the process: physics thread and time modes (lockstep at
//!   the controller's rate), the RTDE server (`s2s-rtde`), and it spawns
//!   [`script_socket`], [`dashboard`], [`gripper_socket`].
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
pub mod frames;
pub mod gripper_socket;
pub mod kin;
pub mod model;
mod netutil;
pub mod program;
pub mod requests;
pub mod runtime;
pub mod scene;
pub mod script_socket;
pub mod sim;
pub mod state;
