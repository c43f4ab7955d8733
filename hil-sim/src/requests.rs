//! The request envelope between the socket threads (dashboard, script,
//! gripper; [`crate::netutil`]) and the physics thread ([`crate::runtime`]),
//! and what a request handler may touch besides the simulation. Its own
//! module so that the sockets and the loop that spawns them do not import
//! each other.

use crate::camera;
use s2s_rtde::server::Server;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

/// A request to the physics thread.
#[derive(Debug)]
pub enum Request {
    /// One dashboard line.
    Dashboard(String),
    /// A script uploaded on the script port.
    Script(String),
    /// One gripper socket line.
    Gripper(String),
}

/// A request and where its reply goes.
#[derive(Debug)]
pub struct Envelope {
    /// The request.
    pub req: Request,
    /// Reply channel; `Err` closes the connection (malformed traffic).
    pub reply: mpsc::SyncSender<Result<String, String>>,
}

/// State shared between the socket threads and the physics thread.
#[derive(Debug, Default)]
pub struct Shared {
    /// Incremented by `sim drop`: socket threads close their connections.
    pub drop_generation: AtomicU64,
    /// Set when the process should end.
    pub shutdown: AtomicBool,
}

/// Sends a request to the physics thread and waits for the reply.
pub fn ask(tx: &mpsc::Sender<Envelope>, req: Request) -> Result<String, String> {
    let (rtx, rrx) = mpsc::sync_channel(1);
    tx.send(Envelope { req, reply: rtx })
        .map_err(|_| "simulator is shutting down".to_string())?;
    rrx.recv_timeout(Duration::from_secs(10))
        .map_err(|_| "simulator did not answer".to_string())?
}

/// Sim-only network effects set from the dashboard.
#[derive(Debug, Default)]
pub struct NetEffects {
    /// RTDE outputs are not published before this wall instant.
    pub stall_until: Option<Instant>,
    /// Added latency on RTDE inputs and outputs (robot time, s).
    pub latency: f64,
}

/// What request handlers may touch besides the simulation.
pub struct Ctx<'a> {
    /// The RTDE server.
    pub rtde: &'a Server,
    /// Shared flags.
    pub shared: &'a Arc<Shared>,
    /// Sim-only network effects.
    pub effects: &'a mut NetEffects,
    /// The snapshot thread, if EGL works.
    pub snapshotter: &'a mut Option<camera::SnapshotThread>,
    /// Output folder.
    pub out_dir: &'a PathBuf,
    /// Lockstep mode.
    pub lockstep: bool,
}
