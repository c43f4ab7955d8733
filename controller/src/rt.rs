//! Real-time set-up (SCHED_FIFO, mlockall, CPU affinity, timer slack) that
//! degrades with a warning when not permitted, and systemd's sd_notify.

use crate::config::RealtimeConfig;

/// What could be applied.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtReport {
    /// SCHED_FIFO applied.
    pub fifo: bool,
    /// mlockall applied.
    pub mlockall: bool,
    /// Affinity applied.
    pub affinity: bool,
    /// Timer slack applied.
    pub timer_slack: bool,
    /// Warnings (not permitted, …).
    pub warnings: Vec<String>,
}

fn errno() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies the settings to the calling thread / process.
pub fn apply(c: &RealtimeConfig) -> RtReport {
    let mut r = RtReport::default();
    if c.timer_slack_ns > 0 {
        // SAFETY: prctl with PR_SET_TIMERSLACK takes an unsigned long value.
        let rc = unsafe {
            libc::prctl(
                libc::PR_SET_TIMERSLACK,
                c.timer_slack_ns as libc::c_ulong,
                0,
                0,
                0,
            )
        };
        if rc == 0 {
            r.timer_slack = true;
        } else {
            r.warnings
                .push(format!("timer slack {} ns: {}", c.timer_slack_ns, errno()));
        }
    }
    if c.mlockall {
        // SAFETY: plain syscall with flags.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            r.mlockall = true;
        } else {
            r.warnings
                .push(format!("mlockall: {} (raise LimitMEMLOCK)", errno()));
        }
    }
    if let Some(cpu) = c.cpu {
        // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes within it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
                r.affinity = true;
            } else {
                r.warnings
                    .push(format!("affinity to CPU {cpu}: {}", errno()));
            }
        }
    }
    if c.fifo_priority > 0 {
        let p = libc::sched_param {
            sched_priority: c.fifo_priority,
        };
        // SAFETY: valid sched_param for the calling thread (pid 0).
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
            r.fifo = true;
        } else {
            r.warnings.push(format!(
                "SCHED_FIFO {}: {} (needs CAP_SYS_NICE or LimitRTPRIO)",
                c.fifo_priority,
                errno()
            ));
        }
    }
    r
}

/// Sends `state` (e.g. `READY=1`, `WATCHDOG=1`) to systemd when run under
/// it (`NOTIFY_SOCKET` set). Returns false when not under systemd or on error.
pub fn sd_notify(state: &str) -> bool {
    use std::os::unix::net::UnixDatagram;
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
        return false;
    };
    let Ok(sock) = UnixDatagram::unbound() else {
        return false;
    };
    let p = path.to_string_lossy();
    if let Some(name) = p.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        match std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()) {
            Ok(a) => sock.send_to_addr(state.as_bytes(), &a).is_ok(),
            Err(_) => false,
        }
    } else {
        sock.send_to(state.as_bytes(), &*p).is_ok()
    }
}

/// The watchdog interval systemd asked for (`WATCHDOG_USEC`), if any.
pub fn watchdog_interval() -> Option<std::time::Duration> {
    let us: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    Some(std::time::Duration::from_micros(us))
}
