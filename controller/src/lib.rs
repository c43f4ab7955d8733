//! `s2s-controller`: the hard 7.5 Hz loop between the UR3e and the learner.
//!
//! It is the only process that moves the robot and keeps running — holding
//! the arm safely — whatever the learner does.
//!
//! # Layout
//! - [`filter`]: the safety filter, a pure function on fixed-size data.
//! - [`region`]: the safe region (box ∩ floor ∩ the arm's reach), the
//!   measured-pose watch, the joint move home checked along its path.
//! - [`kin`]: the joint move home for those checks (DH parameters and
//!   forward kinematics: [`s2s_cell::ur3e`], shared with the simulator).
//! - [`operator`]: the operator socket (`SO_PEERCRED`), the only channel
//!   with operator authority; `ctl`'s client side.
//! - [`intake`]: the learner channel's command intake thread.
//! - [`config`]: the TOML config, validated with errors that name the field.
//! - [`core`]: the state machine and per-tick logic (hold, fault, episodes), no I/O.
//! - [`io`]: the [`io::RobotIo`] and [`io::Bus`] traits the loop runs against.
//! - [`runner`]: the tick (read state → commands → filter → finite check →
//!   write → records), `run`/`stop`, histograms.
//! - [`pacer`]: when a tick starts, one [`pacer::Pacer`] per clock mode
//!   (wall, robot time, lockstep): absolute deadlines, overrun skipping.
//! - [`clock`]: the injected clock (`clock_nanosleep` absolute deadlines; a fake).
//! - [`hist`]: preallocated latency histogram.
//! - [`rtde_io`]: the real robot over `s2s-rtde` (RTDE, script upload, dashboard, heartbeat thread).
//! - [`shm_bus`]: the real bus over iceoryx2 (`s2s-shm` services).
//! - [`rt`]: SCHED_FIFO, mlockall, affinity, timer slack, sd_notify.
//! - [`fake`]: a fake robot and bus for tests and benchmarks.
//!
//! # Example
//! ```
//! use s2s_controller::filter::{filter, Limits};
//! let f = filter(&Limits::default(), [-0.3, -0.1, 0.2], 0.02, [0.5, 0.0, 0.0, 0.02]);
//! assert!(f.delta[0] <= 0.01 + 1e-12); // clamped to step_max
//! ```
#![warn(missing_docs)]

pub mod clock;
pub mod config;
pub mod core;
pub mod fake;
pub mod filter;
pub mod hist;
pub mod intake;
pub mod io;
pub mod kin;
pub mod operator;
pub mod pacer;
pub mod region;
pub mod rt;
pub mod rtde_io;
pub mod runner;
pub mod shm_bus;
