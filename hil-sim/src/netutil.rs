//! Shared plumbing of the line-based sockets: accept loop, one thread per
//! connection, closing on `sim drop_connections` and on malformed traffic.

use crate::requests::{Envelope, Shared};
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::Duration;

/// Longest accepted line (bytes); longer is malformed.
pub const MAX_LINE: usize = 4096;

/// Accepts connections on a thread; `serve` runs per connection.
pub fn accept_loop<F>(name: &'static str, listener: TcpListener, shared: Arc<Shared>, serve: F)
where
    F: Fn(TcpStream, &Arc<Shared>) + Send + Sync + 'static,
{
    let serve = Arc::new(serve);
    let _ = std::thread::Builder::new()
        .name(format!("{name}-accept"))
        .spawn(move || {
            for conn in listener.incoming() {
                if shared.shutdown.load(Ordering::Relaxed) {
                    break;
                }
                let Ok(stream) = conn else { continue };
                let _ = stream.set_nodelay(true);
                let peer = stream
                    .peer_addr()
                    .map(|a| a.to_string())
                    .unwrap_or_default();
                tracing::info!("{name}: connection from {peer}");
                let serve = serve.clone();
                let shared = shared.clone();
                let _ = std::thread::Builder::new()
                    .name(format!("{name}-conn"))
                    .spawn(move || {
                        serve(stream, &shared);
                        tracing::info!("{name}: {peer} closed");
                    });
            }
        });
}

/// Serves a line protocol: each line goes through `on_line`; `Ok(reply)`
/// is written back with a newline, `Err(why)` closes the connection.
pub fn serve_lines(
    name: &str,
    stream: TcpStream,
    shared: &Arc<Shared>,
    greeting: Option<&str>,
    tx: &mpsc::Sender<Envelope>,
    on_line: impl Fn(&mpsc::Sender<Envelope>, &str) -> Result<Option<String>, String>,
) {
    let generation = shared.drop_generation.load(Ordering::SeqCst);
    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    if let Some(g) = greeting
        && writer.write_all(format!("{g}\n").as_bytes()).is_err()
    {
        return;
    }
    let mut reader = BufReader::new(stream);
    let mut buf = Vec::with_capacity(256);
    loop {
        if shared.drop_generation.load(Ordering::SeqCst) != generation
            || shared.shutdown.load(Ordering::Relaxed)
        {
            tracing::info!("{name}: dropping connection (sim drop_connections)");
            return;
        }
        match reader.read_until(b'\n', &mut buf) {
            Ok(0) => return,
            Ok(_) if buf.ends_with(b"\n") => {}
            Ok(_) => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if buf.len() > MAX_LINE {
                    tracing::warn!("{name}: line longer than {MAX_LINE} bytes, closing");
                    return;
                }
                continue;
            }
            Err(_) => return,
        }
        if buf.len() > MAX_LINE {
            tracing::warn!("{name}: line longer than {MAX_LINE} bytes, closing");
            return;
        }
        let Ok(line) = std::str::from_utf8(&buf) else {
            tracing::warn!("{name}: non-UTF-8 input, closing the connection");
            return;
        };
        let line = line.trim_end_matches(['\r', '\n']).to_string();
        buf.clear();
        match on_line(tx, &line) {
            Ok(Some(reply)) => {
                if writer.write_all(format!("{reply}\n").as_bytes()).is_err() {
                    return;
                }
            }
            Ok(None) => return,
            Err(why) => {
                tracing::warn!("{name}: malformed input {line:?}: {why}; closing the connection");
                let _ = writer.write_all(format!("{why}\n").as_bytes());
                return;
            }
        }
    }
}
