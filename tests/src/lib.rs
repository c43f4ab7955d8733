//! `s2s-tests`: cross-process and hardware-in-the-loop tests.
//!
//! The tests in `tests/tests/` spawn the real binaries (`s2s-hil-sim`,
//! `s2s-controller`, `s2s-learner`) as separate processes, talking RTDE over
//! loopback TCP and iceoryx2 shared memory, exactly as on the robot PC. This
//! library holds what they share: finding the binaries, picking free ports,
//! and a guard that kills a child process when a test ends or panics.
//!
//! `./dev test` builds the binaries before it runs the tests; a plain
//! `cargo test` after `cargo build --workspace --bins` works too.
#![warn(missing_docs)]

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command};

/// Path of a workspace binary built in the same profile as the running test.
///
/// Panics with the command to run when the binary has not been built: cargo
/// builds only the binaries of the package under test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test-binary> → target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("test binary lives in target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is not built: run `cargo build --workspace --bins` (./dev test does) first",
        path.display()
    );
    path
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("bind an ephemeral port")
}

/// A namespace unique to this test run, for iceoryx2 service names.
pub fn unique_namespace(test: &str) -> String {
    format!(
        "s2s-test-{test}-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0)
    )
}

/// Kills (SIGKILL) and reaps the child when dropped, so a failing test never
/// leaves a simulator or controller running.
pub struct ChildGuard {
    /// The child process.
    pub child: Child,
    /// A name for messages.
    pub name: String,
}

impl ChildGuard {
    /// Spawns `cmd` and guards it.
    pub fn spawn(name: &str, cmd: &mut Command) -> std::io::Result<Self> {
        Ok(Self {
            child: cmd.spawn()?,
            name: name.to_string(),
        })
    }

    /// True while the child has not exited.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
