//! The injected clock. [`MonotonicClock`] sleeps to absolute deadlines with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` plus an optional short
//! spin; [`FakeClock`] lets tests drive time.

use std::cell::Cell;
use std::rc::Rc;

pub use s2s_rtde::clock::Now;

/// The tick's clock: a monotonic reading ([`Now`], the one the RTDE side
/// reads too) and sleeping to an absolute deadline.
pub trait Clock: Now {
    /// Blocks until `deadline_ns` (absolute). Returns immediately if past.
    fn sleep_until(&mut self, deadline_ns: u64);
}

/// CLOCK_MONOTONIC now, ns (the messages' `mono_ns` clock).
pub use s2s_shm::monotonic_ns;

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns`, retrying on EINTR.
#[inline]
pub fn sleep_until_abs(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            break;
        }
    }
}

/// The wall clock: CLOCK_MONOTONIC, `clock_nanosleep` to `deadline - spin`,
/// then a busy spin to the deadline.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock {
    /// Busy-spin this long before the deadline, ns.
    pub spin_ns: u64,
}

impl Now for MonotonicClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

impl Clock for MonotonicClock {
    #[inline]
    fn sleep_until(&mut self, deadline_ns: u64) {
        let coarse = deadline_ns.saturating_sub(self.spin_ns);
        if monotonic_ns() < coarse {
            sleep_until_abs(coarse);
        }
        while monotonic_ns() < deadline_ns {
            std::hint::spin_loop();
        }
    }
}

/// A clock for tests: `sleep_until` jumps to the deadline (plus an optional
/// lateness), `advance` moves time on.
#[derive(Debug, Clone, Default)]
pub struct FakeClock {
    now: Rc<Cell<u64>>,
    /// Added to every wake-up (simulated lateness), ns.
    pub late_ns: Rc<Cell<u64>>,
}

impl FakeClock {
    /// A fake clock at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        FakeClock {
            now: Rc::new(Cell::new(start_ns)),
            late_ns: Rc::new(Cell::new(0)),
        }
    }
    /// Moves time forward.
    pub fn advance(&self, ns: u64) {
        self.now.set(self.now.get() + ns);
    }
    /// Sets the time.
    pub fn set(&self, ns: u64) {
        self.now.set(ns);
    }
}

impl Now for FakeClock {
    fn now_ns(&self) -> u64 {
        self.now.get()
    }
}

impl Clock for FakeClock {
    fn sleep_until(&mut self, deadline_ns: u64) {
        if self.now.get() < deadline_ns {
            self.now.set(deadline_ns + self.late_ns.get());
        }
    }
}

/// Deadline arithmetic of the tick: the next deadline after `now` on the
/// grid `start + k·period`, skipping whole periods on overrun.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    /// First deadline, ns.
    pub start_ns: u64,
    /// Period, ns.
    pub period_ns: u64,
    /// Index of the next deadline.
    pub next_k: u64,
}

impl Schedule {
    /// A schedule whose first deadline is `start_ns`.
    pub fn new(start_ns: u64, period_ns: u64) -> Self {
        Schedule {
            start_ns,
            period_ns: period_ns.max(1),
            next_k: 0,
        }
    }

    /// The next deadline, ns.
    pub fn next_deadline(&self) -> u64 {
        self.start_ns + self.next_k * self.period_ns
    }

    /// Called after a tick finished at `now`: advances to the next deadline
    /// that is still in the future. Returns how many whole periods were
    /// skipped (0 when on time). Never bursts to catch up.
    pub fn advance(&mut self, now_ns: u64) -> u64 {
        self.next_k += 1;
        let d = self.next_deadline();
        if now_ns < d {
            return 0;
        }
        let behind = (now_ns - d) / self.period_ns + 1;
        self.next_k += behind;
        behind
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_skips_whole_periods_without_drift() {
        let mut s = Schedule::new(1000, 100);
        assert_eq!(s.next_deadline(), 1000);
        assert_eq!(s.advance(1050), 0);
        assert_eq!(s.next_deadline(), 1100);
        // Overrun: the tick ended at 1350; deadlines 1200 and 1300 are skipped.
        assert_eq!(s.advance(1350), 2);
        assert_eq!(s.next_deadline(), 1400);
        // Still on the original grid.
        assert_eq!((s.next_deadline() - 1000) % 100, 0);
        // Exactly on a deadline counts as missed.
        assert_eq!(s.advance(1500), 1);
        assert_eq!(s.next_deadline(), 1600);
    }

    #[test]
    fn monotonic_sleep_reaches_the_deadline() {
        let mut c = MonotonicClock { spin_ns: 50_000 };
        let d = c.now_ns() + 2_000_000;
        c.sleep_until(d);
        assert!(c.now_ns() >= d);
    }
}
