//! `s2s-test-support`: what the tests and benchmarks of several crates
//! share, written once.
//!
//! - [`alloc`]: a counting `#[global_allocator]` — in total (every thread)
//!   and per *role* (only threads that set one, so the test harness's own
//!   threads never make an allocation test flaky), with an optional
//!   backtrace of the first counted allocation.
//!
//! The cross-process set-up (spawning the simulator and the controller,
//! configs, child guards) is the `s2s-tests` crate's library.
//!
//! # Example
//! ```
//! use s2s_test_support::alloc::{self, CountingAlloc};
//! // In a test binary: #[global_allocator] static A: CountingAlloc = CountingAlloc;
//! alloc::set_role(1);
//! let before = alloc::role_count(1);
//! let x = 2 + 2; // no allocation
//! alloc::set_role(alloc::NO_ROLE);
//! assert_eq!(alloc::role_count(1), before);
//! assert_eq!(x, 4);
//! ```
#![warn(missing_docs)]

pub mod alloc;
