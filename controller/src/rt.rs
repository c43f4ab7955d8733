//! The loop's real-time set-up from `[realtime]` (SCHED_FIFO, mlockall, CPU
//! affinity, timer slack: `s2s-rt`, degrading with a warning when not
//! permitted), and systemd's sd_notify.

use crate::config::RealtimeConfig;

/// Applies `[realtime]` to the calling thread (the loop): `s2s_rt`'s one
/// set-up, shared with the simulator and the learner.
pub fn apply(c: &RealtimeConfig) -> s2s_rt::Report {
    s2s_rt::apply(&s2s_rt::Request {
        fifo_priority: c.fifo_priority,
        mlockall: c.mlockall,
        cpu: c.cpu,
        timer_slack_ns: c.timer_slack_ns,
    })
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
