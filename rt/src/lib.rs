//! Real-time set-up of the calling thread, one definition for the three
//! processes: the controller's loop (`[realtime]` in its config), the
//! simulator's physics thread (`--rt-priority`) and the learner's actor and
//! update threads (`--actor-cpu`, `--update-cpu`).
//!
//! Each setting degrades: what the process may not do (no `CAP_SYS_NICE`,
//! a low `LimitMEMLOCK`, a CPU outside its set) is reported as a warning
//! naming the setting and the reason, and the thread runs on without it.
//!
//! # Layout
//! - [`Request`]: what to apply; [`apply`] applies it and returns a
//!   [`Report`] of what took effect and the warnings.
//! - [`pin_thread`], [`set_timer_slack`]: the single settings, for callers
//!   that need only one (and an error rather than a warning).
//!
//! ```
//! let r = s2s_rt::apply(&s2s_rt::Request::default());
//! assert_eq!(r, s2s_rt::Report::default()); // nothing asked, nothing done
//! ```

/// What [`apply`] sets on the calling thread (and, for `mlockall`, the
/// process). The defaults ask for nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Request {
    /// SCHED_FIFO priority (0: leave the scheduler alone; 1 … 99).
    pub fifo_priority: i32,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub mlockall: bool,
    /// Pin the thread to this CPU.
    pub cpu: Option<usize>,
    /// Timer slack, ns (`PR_SET_TIMERSLACK`; 0: the default, 50 µs).
    pub timer_slack_ns: u64,
}

/// What [`apply`] could apply.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Report {
    /// SCHED_FIFO applied.
    pub fifo: bool,
    /// mlockall applied.
    pub mlockall: bool,
    /// Affinity applied.
    pub affinity: bool,
    /// Timer slack applied.
    pub timer_slack: bool,
    /// One line per setting that was asked for and not permitted.
    pub warnings: Vec<String>,
}

/// A setting the kernel refused: which, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtSetError {
    /// The setting, e.g. `affinity to CPU 3`.
    pub setting: String,
    /// The reason (the OS error, with a hint where one helps).
    pub reason: String,
}

impl std::fmt::Display for RtSetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.setting, self.reason)
    }
}

impl std::error::Error for RtSetError {}

fn errno() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Sets the calling thread's timer slack (how late a timer wake-up may be
/// coalesced), ns.
pub fn set_timer_slack(ns: u64) -> Result<(), RtSetError> {
    // SAFETY: prctl with PR_SET_TIMERSLACK takes an unsigned long value.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtSetError {
            setting: format!("timer slack {ns} ns"),
            reason: errno(),
        })
    }
}

/// Pins the calling thread to one CPU.
pub fn pin_thread(cpu: usize) -> Result<(), RtSetError> {
    let setting = format!("affinity to CPU {cpu}");
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(RtSetError {
            setting,
            reason: "beyond the CPU set size".into(),
        });
    }
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes within it (checked
    // above); sched_setaffinity(0, …) applies to the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        Err(RtSetError {
            setting,
            reason: format!("{}; this process may use {n} CPUs", errno()),
        })
    }
}

fn set_fifo(priority: i32) -> Result<(), RtSetError> {
    let p = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid sched_param for the calling thread (pid 0).
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
        Ok(())
    } else {
        Err(RtSetError {
            setting: format!("SCHED_FIFO {priority}"),
            reason: format!("{} (needs CAP_SYS_NICE or LimitRTPRIO)", errno()),
        })
    }
}

fn lock_memory() -> Result<(), RtSetError> {
    // SAFETY: plain syscall with flags.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        Ok(())
    } else {
        Err(RtSetError {
            setting: "mlockall".into(),
            reason: format!("{} (raise LimitMEMLOCK)", errno()),
        })
    }
}

/// Applies `req` to the calling thread (mlockall: the process), in the
/// order timer slack, mlockall, affinity, SCHED_FIFO; what is not permitted
/// becomes a warning in the report.
pub fn apply(req: &Request) -> Report {
    let mut r = Report::default();
    let mut note = |res: Result<(), RtSetError>, ok: &mut bool| match res {
        Ok(()) => *ok = true,
        Err(e) => r.warnings.push(e.to_string()),
    };
    let (mut slack, mut locked, mut pinned, mut fifo) = (false, false, false, false);
    if req.timer_slack_ns > 0 {
        note(set_timer_slack(req.timer_slack_ns), &mut slack);
    }
    if req.mlockall {
        note(lock_memory(), &mut locked);
    }
    if let Some(cpu) = req.cpu {
        note(pin_thread(cpu), &mut pinned);
    }
    if req.fifo_priority > 0 {
        note(set_fifo(req.fifo_priority), &mut fifo);
    }
    Report {
        fifo,
        mlockall: locked,
        affinity: pinned,
        timer_slack: slack,
        ..r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_beyond_the_set_is_an_error_naming_it() {
        let e = pin_thread(libc::CPU_SETSIZE as usize + 1).unwrap_err();
        assert!(e.to_string().contains("CPU"), "{e}");
    }

    #[test]
    fn what_is_asked_is_applied_or_warned_about() {
        // Run on a thread of its own: the settings stay with it.
        std::thread::spawn(|| {
            let r = apply(&Request {
                cpu: Some(0),
                timer_slack_ns: 1000,
                ..Request::default()
            });
            assert!(r.affinity, "CPU 0 is always in the set: {:?}", r.warnings);
            assert!(r.timer_slack, "{:?}", r.warnings);
            assert!(!r.fifo && !r.mlockall);
            // SCHED_FIFO 99 may or may not be permitted here: either it took
            // effect or the warning says why.
            let r = apply(&Request {
                fifo_priority: 99,
                ..Request::default()
            });
            assert!(
                r.fifo || r.warnings.iter().any(|w| w.contains("SCHED_FIFO 99")),
                "{r:?}"
            );
        })
        .join()
        .unwrap();
    }
}
