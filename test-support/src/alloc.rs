//! The counting allocator. Install it in a test or bench binary:
//!
//! ```ignore
//! #[global_allocator]
//! static A: s2s_test_support::alloc::CountingAlloc = s2s_test_support::alloc::CountingAlloc;
//! ```
//!
//! Every `alloc`/`realloc` adds one to [`total`]; on a thread that set a
//! role with [`set_role`] (1 … [`ROLES`]−1) it adds one to that role's
//! [`role_count`] too. Deallocations are not counted. Counting takes no
//! lock and allocates nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// How many roles there are (role 0 is [`NO_ROLE`]).
pub const ROLES: usize = 8;
/// The role of a thread that set none: counted in [`total`] only.
pub const NO_ROLE: u8 = 0;

static TOTAL: AtomicU64 = AtomicU64::new(0);
static BY_ROLE: [AtomicU64; ROLES] = [const { AtomicU64::new(0) }; ROLES];
static BACKTRACE: AtomicBool = AtomicBool::new(false);

thread_local! {
    static ROLE: Cell<u8> = const { Cell::new(NO_ROLE) };
}

/// The counting global allocator (forwards to the system allocator).
pub struct CountingAlloc;

fn count() {
    TOTAL.fetch_add(1, Ordering::Relaxed);
    let role = ROLE.try_with(|r| r.get()).unwrap_or(NO_ROLE);
    if role == NO_ROLE {
        return;
    }
    BY_ROLE[role as usize % ROLES].fetch_add(1, Ordering::Relaxed);
    if BACKTRACE.swap(false, Ordering::Relaxed) {
        // Stop counting on this thread while the backtrace allocates.
        let _ = ROLE.try_with(|r| r.set(NO_ROLE));
        eprintln!(
            "first counted allocation (role {role}):\n{}",
            std::backtrace::Backtrace::force_capture()
        );
        let _ = ROLE.try_with(|r| r.set(role));
    }
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

/// Allocations on every thread so far.
pub fn total() -> u64 {
    TOTAL.load(Ordering::SeqCst)
}

/// Counts this thread's allocations in `role` from now on
/// ([`NO_ROLE`]: stop).
pub fn set_role(role: u8) {
    ROLE.with(|r| r.set(role));
}

/// Allocations counted in `role` so far.
pub fn role_count(role: u8) -> u64 {
    BY_ROLE[role as usize % ROLES].load(Ordering::SeqCst)
}

/// Prints a backtrace of the next allocation counted in any role (once).
pub fn backtrace_next() {
    BACKTRACE.store(true, Ordering::Relaxed);
}
