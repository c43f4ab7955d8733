//! `s2s-shm`: the messages the controller and the learner exchange over
//! iceoryx2 shared memory, and the services that carry them.
//!
//! # Layout
//! - [`msg`]: the six message types ([`Observation`], [`Action`],
//!   [`StepRecord`], [`ControllerStatus`], [`Command`], [`CommandResult`]) — `#[repr(C)]`, fixed
//!   size, no implicit padding, `ZeroCopySend`, each with an explicit,
//!   versioned iceoryx2 type name (`s2s::<Name>/v1`) so that a build with a
//!   different layout fails to connect with `IncompatibleTypes` instead of
//!   reading garbage. The byte layout is documented in `shm/LAYOUT.md` and
//!   pinned by `tests/layout.rs`.
//! - [`flags`]: bit sets carried in the messages (status, limits, faults).
//! - [`frame`]: camera frames, one service per camera (`<ns>/camera/<name>`):
//!   the pixels as a zero-copy `[u8]` slice with a [`FrameHeader`] as the
//!   user header, checked by [`FrameHeader::check`].
//! - [`services`]: service names under a namespace (`<ns>/observation`, …) and
//!   helpers that open every service with the QoS both sides must agree on.
//!
//! # Example
//! ```no_run
//! use iceoryx2::prelude::*;
//! use s2s_shm::{services, Action};
//!
//! let config = services::config(None);
//! let node = NodeBuilder::new().config(&config).create::<ipc::Service>().unwrap();
//! let ns = "rig1";
//! let obs = services::observation(&node, ns).unwrap().subscriber_builder().create().unwrap();
//! let act = services::action(&node, ns).unwrap().publisher_builder().create().unwrap();
//! let act_evt = services::action_event(&node, ns).unwrap().notifier_builder().create().unwrap();
//! while let Ok(Some(o)) = obs.receive() {
//!     let a = Action { obs_seq: o.seq, policy_version: 1, delta_xyz: [0.0, 0.0, 0.001], gripper: 0.02 };
//!     act.send_copy(a).unwrap();
//!     act_evt.notify().unwrap();
//! }
//! ```
#![warn(missing_docs)]

pub mod flags;
pub mod frame;
pub mod msg;
pub mod services;

pub use flags::{FaultFlags, LimitFlags, StatusFlags};
pub use frame::{FrameError, FrameHeader, PixelFormat};
pub use msg::{
    Action, Command, CommandKind, CommandRefusal, CommandResult, CommandSource, ControllerState,
    ControllerStatus, Observation, PendingRequest, StepMode, StepRecord,
};

/// Version of the message schema; part of every iceoryx2 type name.
pub const SCHEMA_VERSION: u32 = 1;

/// CLOCK_MONOTONIC now, ns: the clock of every `mono_ns` field of these
/// messages, which the controller stamps and a learner compares against (an
/// observation's age). One definition for both sides.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always
    // exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
