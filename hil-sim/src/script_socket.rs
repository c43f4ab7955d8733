//! The script port (30002, the controller's secondary interface): accepts
//! URScript text. A text is complete when the sender pauses for 50 ms or
//! closes. The servo program (`# s2s-servo v2`) is started (replacing a
//! running one); anything else is refused with a clear message written back
//! and logged. Non-UTF-8 text or more than 1 MiB closes the connection.
//! The binary robot-state stream a real secondary interface also sends is
//! not emulated.

use crate::requests::{Envelope, Request, Shared, ask};
use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

/// Largest program accepted (bytes).
pub const MAX_SCRIPT: usize = 1 << 20;

/// Serves the script port.
pub fn spawn(listener: TcpListener, tx: mpsc::Sender<Envelope>, shared: Arc<Shared>) {
    let tx = std::sync::Mutex::new(tx);
    crate::netutil::accept_loop("script", listener, shared, move |mut stream, shared| {
        let tx = match tx.lock() {
            Ok(t) => t.clone(),
            Err(p) => p.into_inner().clone(),
        };
        let generation = shared.drop_generation.load(Ordering::SeqCst);
        let _ = stream.set_read_timeout(Some(Duration::from_millis(10)));
        let mut buf: Vec<u8> = Vec::new();
        let mut last = Instant::now();
        let mut chunk = [0u8; 8192];
        loop {
            if shared.drop_generation.load(Ordering::SeqCst) != generation
                || shared.shutdown.load(Ordering::Relaxed)
            {
                return;
            }
            let (eof, got) = match stream.read(&mut chunk) {
                Ok(0) => (true, 0),
                Ok(n) => (false, n),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    (false, 0)
                }
                Err(_) => (true, 0),
            };
            if got > 0 {
                buf.extend_from_slice(&chunk[..got]);
                last = Instant::now();
                if buf.len() > MAX_SCRIPT {
                    tracing::warn!("script: more than {MAX_SCRIPT} bytes, closing the connection");
                    return;
                }
                continue;
            }
            let complete = !buf.is_empty() && (eof || last.elapsed() >= Duration::from_millis(50));
            if complete {
                let Ok(text) = String::from_utf8(std::mem::take(&mut buf)) else {
                    tracing::warn!("script: non-UTF-8 text, closing the connection");
                    return;
                };
                let reply = match ask(&tx, Request::Script(text)) {
                    Ok(m) | Err(m) => m,
                };
                let _ = stream.write_all(format!("{reply}\n").as_bytes());
            }
            if eof {
                return;
            }
        }
    });
}
