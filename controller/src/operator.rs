//! The operator channel: a Unix socket whose peers are checked with
//! `SO_PEERCRED` against the configured operator uids/gids — the only way a
//! command gets operator authority (clearing a fault that needs the
//! operator, any clear without `allow_learner_clear`). The learner channel
//! (`<ns>/command` over iceoryx2) can claim `Operator` in `Command.source`;
//! the controller refuses that claim.
//!
//! Protocol, one request per connection, text lines:
//! `<seq> <clear-fault|home|reset|stop>\n` → `<seq> accepted <state>\n` or
//! `<seq> refused <reason code> <reason>\n` (codes: `CommandRefusal`).
//!
//! The socket thread hands an [`OperatorRequest`] to the loop through a
//! bounded channel ([`OperatorLink`]); the loop applies it at its next tick
//! and answers through the other bounded channel. Nothing here runs in the
//! tick but two `try_*` calls.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::io::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::time::{Duration, Instant};

use s2s_shm::{
    Command, CommandKind, CommandRefusal, CommandResult, CommandSource, ControllerState,
};

/// A command that came through the operator socket.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorRequest {
    /// The command (`source` is set to `Operator` by the socket thread).
    pub cmd: Command,
    /// The socket thread's id for the answer.
    pub id: u64,
}

/// The loop's end of the operator channel.
pub struct OperatorLink {
    rx: Receiver<OperatorRequest>,
    tx: SyncSender<(u64, CommandResult)>,
}

/// The socket thread's (or a test's) end of the operator channel.
pub struct OperatorPeer {
    tx: SyncSender<OperatorRequest>,
    rx: Receiver<(u64, CommandResult)>,
}

/// Requests the loop may have outstanding.
const CAPACITY: usize = 8;

/// A connected pair of channel ends.
pub fn channel() -> (OperatorLink, OperatorPeer) {
    let (tx, rx) = sync_channel(CAPACITY);
    let (rtx, rrx) = sync_channel(CAPACITY);
    (OperatorLink { rx, tx: rtx }, OperatorPeer { tx, rx: rrx })
}

impl OperatorLink {
    /// The next request, if any (never blocks).
    pub fn poll(&self) -> Option<OperatorRequest> {
        self.rx.try_recv().ok()
    }

    /// Answers request `id` (never blocks; a full channel drops it, the
    /// client then times out).
    pub fn answer(&self, id: u64, res: &CommandResult) {
        let _ = self.tx.try_send((id, *res));
    }
}

impl OperatorPeer {
    /// Hands an operator command to the loop without waiting (tests that
    /// tick the loop themselves); false when the channel is full.
    pub fn submit(&self, id: u64, cmd: Command) -> bool {
        let cmd = Command {
            source: CommandSource::Operator as u32,
            ..cmd
        };
        self.tx.try_send(OperatorRequest { cmd, id }).is_ok()
    }

    /// An answer, if one came back (never blocks).
    pub fn try_answer(&self) -> Option<(u64, CommandResult)> {
        self.rx.try_recv().ok()
    }

    /// Sends an operator command and waits up to `timeout` for its answer.
    pub fn request(&self, id: u64, cmd: Command, timeout: Duration) -> Option<CommandResult> {
        let cmd = Command {
            source: CommandSource::Operator as u32,
            ..cmd
        };
        self.tx.try_send(OperatorRequest { cmd, id }).ok()?;
        let until = Instant::now() + timeout;
        loop {
            let left = until.checked_duration_since(Instant::now())?;
            match self.rx.recv_timeout(left) {
                Ok((i, r)) if i == id => return Some(r),
                Ok(_) => continue, // an answer to a request that timed out
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return None,
            }
        }
    }
}

/// Who may act as the operator.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct OperatorPolicy {
    /// Operator uids.
    pub uids: Vec<u32>,
    /// Operator gids (primary or supplementary).
    pub gids: Vec<u32>,
}

/// The peer of a Unix socket: (pid, uid, gid).
pub fn peer_cred(s: &UnixStream) -> std::io::Result<(i32, u32, u32)> {
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: getsockopt writes at most `len` bytes into `cred`, a ucred.
    let rc = unsafe {
        libc::getsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            &mut cred as *mut libc::ucred as *mut libc::c_void,
            &mut len,
        )
    };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok((cred.pid, cred.uid, cred.gid))
}

/// Supplementary groups of `pid` (from `/proc/<pid>/status`; empty if gone).
fn groups_of(pid: i32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|t| {
            t.lines().find_map(|l| {
                l.strip_prefix("Groups:").map(|g| {
                    g.split_whitespace()
                        .filter_map(|x| x.parse().ok())
                        .collect()
                })
            })
        })
        .unwrap_or_default()
}

impl OperatorPolicy {
    /// Whether the peer (pid, uid, gid) is an operator.
    pub fn allows(&self, pid: i32, uid: u32, gid: u32) -> bool {
        self.uids.contains(&uid)
            || self.gids.contains(&gid)
            || (!self.gids.is_empty() && groups_of(pid).iter().any(|g| self.gids.contains(g)))
    }
}

/// Parses a command word of the protocol.
pub fn kind_of(word: &str) -> Option<CommandKind> {
    Some(match word {
        "clear-fault" => CommandKind::ClearFault,
        "home" => CommandKind::Home,
        "reset" => CommandKind::ResetEpisode,
        "stop" => CommandKind::Stop,
        _ => return None,
    })
}

/// The protocol word of a command kind.
pub fn word_of(kind: CommandKind) -> &'static str {
    match kind {
        CommandKind::ClearFault => "clear-fault",
        CommandKind::Home => "home",
        CommandKind::ResetEpisode => "reset",
        CommandKind::Stop => "stop",
    }
}

/// Setting up the operator socket failed.
#[derive(Debug, thiserror::Error)]
pub enum OperatorServeError {
    /// Binding, removing a stale file or setting permissions failed.
    #[error("operator socket {path}: {what}: {source}")]
    Io {
        /// The socket path.
        path: String,
        /// The step.
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
}

/// Binds the operator socket at `path` (a stale socket file is replaced),
/// makes it `0660` (group `group` if given) and serves it on a thread,
/// forwarding operator commands to `peer`.
pub fn serve(
    path: &str,
    group: Option<u32>,
    policy: OperatorPolicy,
    peer: OperatorPeer,
    answer_timeout: Duration,
) -> Result<std::thread::JoinHandle<()>, OperatorServeError> {
    let io = |what: &'static str| {
        let path = path.to_string();
        move |source| OperatorServeError::Io { path, what, source }
    };
    let p = Path::new(path);
    if let Ok(m) = std::fs::symlink_metadata(p) {
        use std::os::unix::fs::FileTypeExt;
        if m.file_type().is_socket() {
            std::fs::remove_file(p).map_err(io("remove the stale socket"))?;
        } else {
            return Err(io("exists and is not a socket")(std::io::Error::from(
                std::io::ErrorKind::AlreadyExists,
            )));
        }
    }
    let listener = UnixListener::bind(p).map_err(io("bind"))?;
    std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o660))
        .map_err(io("chmod 0660"))?;
    if let Some(g) = group {
        std::os::unix::fs::chown(p, None, Some(g)).map_err(io("chown to operator.group"))?;
    }
    std::thread::Builder::new()
        .name("operator-socket".into())
        .spawn(move || {
            let mut id = 0u64;
            for conn in listener.incoming() {
                let Ok(conn) = conn else { continue };
                id += 1;
                if let Err(e) = handle(conn, id, &policy, &peer, answer_timeout) {
                    tracing::warn!("operator socket: {e}");
                }
            }
        })
        .map_err(io("spawn thread"))
}

fn handle(
    conn: UnixStream,
    id: u64,
    policy: &OperatorPolicy,
    peer: &OperatorPeer,
    answer_timeout: Duration,
) -> std::io::Result<()> {
    conn.set_read_timeout(Some(Duration::from_secs(2)))?;
    conn.set_write_timeout(Some(Duration::from_secs(2)))?;
    let (pid, uid, gid) = peer_cred(&conn)?;
    let mut line = String::new();
    BufReader::new(&conn).take_line(&mut line)?;
    let mut w = line.split_whitespace();
    let seq: u64 = w.next().and_then(|s| s.parse().ok()).unwrap_or(0);
    let reply = match w.next().and_then(kind_of) {
        None => format!(
            "{seq} refused {} unknown command {line:?} (want: <seq> clear-fault|home|reset|stop)",
            CommandRefusal::UnknownKind as u32
        ),
        Some(kind) if !policy.allows(pid, uid, gid) => {
            tracing::warn!(
                pid,
                uid,
                gid,
                ?kind,
                "operator socket: refused a peer that is not an operator"
            );
            format!(
                "{seq} refused {} {} (peer uid {uid} gid {gid})",
                CommandRefusal::NotOperator as u32,
                CommandRefusal::NotOperator.describe()
            )
        }
        Some(kind) => {
            tracing::info!(pid, uid, gid, ?kind, seq, "operator command");
            match peer.request(
                id,
                Command::new(seq, kind, CommandSource::Operator),
                answer_timeout,
            ) {
                Some(r) => format_result(&r),
                None => format!(
                    "{seq} refused {} no answer from the loop",
                    CommandRefusal::QueueFull as u32
                ),
            }
        }
    };
    (&conn).write_all(format!("{reply}\n").as_bytes())
}

/// The reply line for a result.
pub fn format_result(r: &CommandResult) -> String {
    let state = u8::try_from(r.state)
        .ok()
        .and_then(ControllerState::from_u8);
    if r.accepted == 1 {
        format!("{} accepted {state:?}", r.seq)
    } else {
        let why = r
            .refusal()
            .map(|x| x.describe())
            .unwrap_or("unknown reason");
        format!("{} refused {} {why} (state {state:?})", r.seq, r.reason)
    }
}

trait TakeLine {
    fn take_line(&mut self, out: &mut String) -> std::io::Result<()>;
}

impl<R: BufRead> TakeLine for R {
    fn take_line(&mut self, out: &mut String) -> std::io::Result<()> {
        // At most 256 bytes: a request is short.
        let mut limited = std::io::Read::take(self, 256);
        let mut buf = Vec::new();
        limited.read_until(b'\n', &mut buf)?;
        *out = String::from_utf8_lossy(&buf).trim().to_string();
        Ok(())
    }
}

/// The operator's answer as `ctl` sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OperatorReply {
    /// Accepted.
    pub accepted: bool,
    /// The refusal code (0 when accepted).
    pub reason: u32,
    /// The whole reply line.
    pub line: String,
}

/// Sending an operator command failed.
#[derive(Debug, thiserror::Error)]
pub enum OperatorSendError {
    /// No controller listens there.
    #[error(
        "operator socket {path}: {source} (is s2s-controller running, with operator.socket = {path:?}?)"
    )]
    Connect {
        /// The path.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The controller did not answer in time or the reply was garbled.
    #[error("operator socket {path}: {what}")]
    Reply {
        /// The path.
        path: String,
        /// What went wrong.
        what: String,
    },
}

/// `ctl`'s side: sends `kind` with `seq` and waits up to `timeout` for the
/// controller's answer to exactly this request.
pub fn send(
    path: &str,
    seq: u64,
    kind: CommandKind,
    timeout: Duration,
) -> Result<OperatorReply, OperatorSendError> {
    let s = UnixStream::connect(path).map_err(|source| OperatorSendError::Connect {
        path: path.into(),
        source,
    })?;
    let reply_err = |what: String| OperatorSendError::Reply {
        path: path.into(),
        what,
    };
    s.set_read_timeout(Some(timeout))
        .map_err(|e| reply_err(e.to_string()))?;
    (&s).write_all(format!("{seq} {}\n", word_of(kind)).as_bytes())
        .map_err(|e| reply_err(format!("send: {e}")))?;
    let mut line = String::new();
    BufReader::new(&s)
        .read_line(&mut line)
        .map_err(|e| reply_err(format!("no answer within {timeout:?}: {e}")))?;
    let line = line.trim().to_string();
    let mut w = line.split_whitespace();
    if w.next().and_then(|x| x.parse::<u64>().ok()) != Some(seq) {
        return Err(reply_err(format!(
            "reply {line:?} does not answer seq {seq}"
        )));
    }
    match w.next() {
        Some("accepted") => Ok(OperatorReply {
            accepted: true,
            reason: 0,
            line,
        }),
        Some("refused") => Ok(OperatorReply {
            accepted: false,
            reason: w.next().and_then(|x| x.parse().ok()).unwrap_or(u32::MAX),
            line,
        }),
        _ => Err(reply_err(format!("garbled reply {line:?}"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policy_checks_uid_and_gid() {
        let p = OperatorPolicy {
            uids: vec![1000],
            gids: vec![2000],
        };
        assert!(p.allows(0, 1000, 1));
        assert!(p.allows(0, 5, 2000));
        assert!(!p.allows(-1, 5, 6));
    }

    #[test]
    fn a_peer_that_is_not_an_operator_is_refused_by_the_socket() {
        let dir = std::env::temp_dir().join(format!("s2s-op-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ctl.sock");
        let path = path.to_str().unwrap();
        let (link, peer) = channel();
        // Nobody is uid 4242 here: we are not an operator.
        let policy = OperatorPolicy {
            uids: vec![4242],
            gids: vec![],
        };
        serve(path, None, policy, peer, Duration::from_secs(1)).unwrap();
        let r = send(path, 7, CommandKind::ClearFault, Duration::from_secs(2)).unwrap();
        assert!(!r.accepted);
        assert_eq!(r.reason, CommandRefusal::NotOperator as u32, "{}", r.line);
        assert!(link.poll().is_none(), "nothing reached the loop");
    }

    #[test]
    fn an_operator_gets_the_loops_answer() {
        let dir = std::env::temp_dir().join(format!("s2s-op-test2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ctl.sock");
        let path = path.to_str().unwrap().to_string();
        let (link, peer) = channel();
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        let policy = OperatorPolicy {
            uids: vec![me],
            gids: vec![],
        };
        serve(&path, None, policy, peer, Duration::from_secs(5)).unwrap();
        let loop_side = std::thread::spawn(move || {
            let until = Instant::now() + Duration::from_secs(5);
            while Instant::now() < until {
                if let Some(req) = link.poll() {
                    assert_eq!(req.cmd.source, CommandSource::Operator as u32);
                    let r = CommandResult {
                        seq: req.cmd.seq,
                        kind: req.cmd.kind,
                        source: 1,
                        accepted: 1,
                        state: 1,
                        ..Default::default()
                    };
                    link.answer(req.id, &r);
                    return;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        });
        let r = send(&path, 99, CommandKind::Home, Duration::from_secs(5)).unwrap();
        assert!(r.accepted, "{}", r.line);
        assert!(r.line.starts_with("99 accepted"), "{}", r.line);
        loop_side.join().unwrap();
    }
}
