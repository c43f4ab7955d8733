//! The learner channel's command intake: a thread with its own iceoryx2
//! node that takes every command off `<ns>/command` within about 0.2 ms and queues it for the loop (a bounded channel the tick drains
//! with `try_recv`). Commands are thus not lost when their sender exits
//! right after sending (iceoryx2 drops a publisher's undelivered samples
//! with the publisher unless the subscriber had already connected to it),
//! even while the loop blocks for seconds waiting for an action or for robot
//! time (lockstep). A publisher that lives less than the poll period can
//! still be missed: `shm/LAYOUT.md` asks senders to keep theirs until the
//! answer (or ≥ 5 ms).
//!
//! A command on the learner channel also answers the tick's observation: a
//! learner that resets, homes, stops or clears a fault sends no action for
//! it. So the intake notifies `<ns>/action` after queueing commands, and
//! [`Intake::pending`] tells the loop's action wait to end (the tick holds;
//! the next one applies the command). Without this a lockstep tick waited
//! the whole `lockstep_action_timeout` (2 s) for an action that was never
//! coming, at every episode the learner ended itself.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::Duration;

use iceoryx2::prelude::*;
use s2s_shm::{Command, services};

/// Commands queued for the loop at most (the intake thread waits beyond).
pub const QUEUE: usize = 256;
/// How often the intake thread polls the subscriber. Measured: about 3 % of
/// one core (0.1 ms: 6.6 %, 2026-12-18, this 2-core VM); iceoryx2 offers no
/// wake-up on a publisher's first sample without the sender's cooperation.
pub const POLL: Duration = Duration::from_micros(200);

/// The loop's end of the intake.
pub struct Intake {
    rx: Receiver<Command>,
    stop: Arc<AtomicBool>,
    /// Commands queued and not yet taken by [`Intake::poll`].
    queued: Arc<AtomicUsize>,
}

/// Starting the intake failed.
#[derive(Debug, thiserror::Error)]
#[error("command intake: {0}")]
pub struct IntakeStartError(pub String);

impl Intake {
    /// Starts the thread on namespace `ns`; returns once its subscriber
    /// exists (so nothing sent after this returns is missed).
    pub fn start(config: &iceoryx2::config::Config, ns: &str) -> Result<Self, IntakeStartError> {
        let (tx, rx) = sync_channel::<Command>(QUEUE);
        let (ready_tx, ready_rx) = sync_channel::<Result<(), String>>(1);
        let stop = Arc::new(AtomicBool::new(false));
        let queued = Arc::new(AtomicUsize::new(0));
        let (config, ns, st, q) = (config.clone(), ns.to_string(), stop.clone(), queued.clone());
        std::thread::Builder::new()
            .name("command-intake".into())
            .spawn(move || run(config, ns, tx, ready_tx, st, q))
            .map_err(|e| IntakeStartError(e.to_string()))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Intake { rx, stop, queued }),
            Ok(Err(e)) => Err(IntakeStartError(e)),
            Err(_) => Err(IntakeStartError("the thread died at start".into())),
        }
    }

    /// The next queued command (never blocks).
    pub fn poll(&self) -> Option<Command> {
        let c = self.rx.try_recv().ok();
        if c.is_some() {
            self.queued.fetch_sub(1, Ordering::AcqRel);
        }
        c
    }

    /// Whether a command is queued that [`Intake::poll`] has not taken yet
    /// (the learner answered with a command instead of an action).
    pub fn pending(&self) -> bool {
        self.queued.load(Ordering::Acquire) > 0
    }
}

impl Drop for Intake {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn run(
    config: iceoryx2::config::Config,
    ns: String,
    tx: SyncSender<Command>,
    ready: SyncSender<Result<(), String>>,
    stop: Arc<AtomicBool>,
    queued: Arc<AtomicUsize>,
) {
    let setup = || -> Result<_, String> {
        let name = NodeName::new("s2s-controller-intake").map_err(|e| format!("{e:?}"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| format!("node: {e:?}"))?;
        let sub = services::command(&node, &ns)
            .map_err(|e| e.to_string())?
            .subscriber_builder()
            .buffer_size(services::COMMAND_MAX_BUFFER)
            .create()
            .map_err(|e| format!("command subscriber: {e:?}"))?;
        let wake = services::action_event(&node, &ns)
            .map_err(|e| e.to_string())?
            .notifier_builder()
            .create()
            .map_err(|e| format!("action notifier: {e:?}"))?;
        Ok((node, sub, wake))
    };
    let (_node, sub, wake) = match setup() {
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    while !stop.load(Ordering::Relaxed) {
        let mut any = false;
        loop {
            match sub.receive() {
                Ok(Some(s)) => {
                    // Counted before it is queued, so that `pending` is
                    // never behind `poll`.
                    queued.fetch_add(1, Ordering::AcqRel);
                    // Blocks only when the loop has QUEUE commands unread.
                    if tx.send(*s).is_err() {
                        return;
                    }
                    any = true;
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("command intake: receive: {e:?}");
                    break;
                }
            }
        }
        // Wake the loop's action wait (see the module doc).
        if any && let Err(e) = wake.notify() {
            tracing::warn!("command intake: notify the action wait: {e:?}");
        }
        std::thread::sleep(POLL);
    }
}
