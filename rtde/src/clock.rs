//! Reading a clock: the one `now_ns` that the RTDE server's streaming clock
//! ([`crate::server::Clock`]: wall, or set by a simulator) and the
//! controller's tick clock (`s2s_controller::clock::Clock`: sleeps to
//! absolute deadlines) both extend. Each adds only what its role needs.

/// A monotonic time reading in nanoseconds (any fixed origin).
pub trait Now {
    /// Current time, ns.
    fn now_ns(&self) -> u64;
}
