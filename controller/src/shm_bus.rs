//! The real [`Bus`] over iceoryx2 (`s2s-shm` services).
//!
//! The wait for the action does not busy-poll: it `ppoll`s the file
//! descriptor of the `<ns>/action` event listener with the remaining time
//! (WaitSet's own wait allocates a Vec per wake-up and `Listener::timed_wait`
//! overshoots its timeout by milliseconds, see dependencies.md), then drains
//! the subscriber.

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use s2s_shm::services::{self, ServiceOpenError};
use s2s_shm::{Action, Command, CommandResult, ControllerStatus, Observation, StepRecord};

use crate::clock::monotonic_ns;
use crate::intake::Intake;
use crate::io::{ActionWait, Bus};

/// Opening the controller's ports failed.
#[derive(Debug, thiserror::Error)]
pub enum ShmOpenError {
    /// The node could not be created.
    #[error("iceoryx2 node: {0}")]
    Node(String),
    /// A service could not be opened.
    #[error(transparent)]
    Service(#[from] ServiceOpenError),
    /// A port could not be created (a second controller on the same
    /// namespace gets this for the observation publisher).
    #[error("{what}: {reason}")]
    Port {
        /// Which port.
        what: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
}

fn port<T, E: std::fmt::Debug>(what: &'static str, r: Result<T, E>) -> Result<T, ShmOpenError> {
    r.map_err(|e| ShmOpenError::Port {
        what,
        reason: format!("{e:?}"),
    })
}

/// Counters of bus errors (never fatal in the loop).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusErrors {
    /// Failed sends.
    pub send: u64,
    /// Failed receives.
    pub receive: u64,
    /// Failed notifies.
    pub notify: u64,
}

/// The controller's side of the services.
pub struct ShmBus {
    /// The node (kept alive with the ports).
    pub node: Node<ipc::Service>,
    obs_pub: Publisher<ipc::Service, Observation, ()>,
    obs_notifier: Notifier<ipc::Service>,
    act_sub: Subscriber<ipc::Service, Action, ()>,
    act_listener: Listener<ipc::Service>,
    step_pub: Publisher<ipc::Service, StepRecord, ()>,
    status_pub: Publisher<ipc::Service, ControllerStatus, ()>,
    intake: Intake,
    result_pub: Publisher<ipc::Service, CommandResult, ()>,
    /// Error counters.
    pub errors: BusErrors,
}

impl ShmBus {
    /// Creates the node and every port in namespace `ns` with an explicit
    /// config. iceoryx2's own signal handling is disabled (the binary
    /// handles SIGTERM/SIGINT itself).
    pub fn open(config: &iceoryx2::config::Config, ns: &str) -> Result<Self, ShmOpenError> {
        let name =
            NodeName::new("s2s-controller").map_err(|e| ShmOpenError::Node(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| ShmOpenError::Node(format!("{e:?}")))?;
        let obs_pub = port(
            "observation publisher (another controller on this namespace?)",
            services::observation(&node, ns)?
                .publisher_builder()
                .create(),
        )?;
        let obs_notifier = port(
            "observation notifier",
            services::observation_event(&node, ns)?
                .notifier_builder()
                .create(),
        )?;
        let act_sub = port(
            "action subscriber",
            services::action(&node, ns)?
                .subscriber_builder()
                .buffer_size(services::ACTION_MAX_BUFFER)
                .create(),
        )?;
        let act_listener = port(
            "action listener",
            services::action_event(&node, ns)?
                .listener_builder()
                .create(),
        )?;
        let step_pub = port(
            "step publisher",
            services::step(&node, ns)?.publisher_builder().create(),
        )?;
        let status_pub = port(
            "status publisher",
            services::status(&node, ns)?.publisher_builder().create(),
        )?;
        let result_pub = port(
            "command result publisher",
            services::command_result(&node, ns)?
                .publisher_builder()
                .create(),
        )?;
        let intake = Intake::start(config, ns).map_err(|e| ShmOpenError::Port {
            what: "command intake",
            reason: e.to_string(),
        })?;
        Ok(ShmBus {
            node,
            obs_pub,
            obs_notifier,
            act_sub,
            act_listener,
            step_pub,
            status_pub,
            intake,
            result_pub,
            errors: BusErrors::default(),
        })
    }

    fn drain(&mut self, seq: u64, out: &mut ActionWait, t0: u64) {
        loop {
            match self.act_sub.receive() {
                Ok(Some(s)) => {
                    let a: Action = *s;
                    if a.obs_seq == seq {
                        out.fresh = Some(a);
                        out.waited_ns = monotonic_ns().saturating_sub(t0);
                    } else if a.obs_seq < seq {
                        out.stale = Some(a);
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.errors.receive += 1;
                    break;
                }
            }
        }
    }

    fn poll_listener(&self, timeout_ns: u64) {
        // SAFETY: the fd belongs to the listener, which outlives this call;
        // we only poll it, never close it.
        let fd = unsafe { self.act_listener.file_descriptor().native_handle() };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        let _ = self.act_listener.try_wait(|_| {});
    }
}

impl Bus for ShmBus {
    fn publish_observation(&mut self, obs: &Observation) {
        if self.obs_pub.send_copy(*obs).is_err() {
            self.errors.send += 1;
        }
        if self.obs_notifier.notify().is_err() {
            self.errors.notify += 1;
        }
    }

    fn wait_action(&mut self, seq: u64, timeout_ns: u64) -> ActionWait {
        let t0 = monotonic_ns();
        let deadline = t0.saturating_add(timeout_ns);
        let mut out = ActionWait::default();
        loop {
            self.drain(seq, &mut out, t0);
            // An action, or a command that answers instead of one (the
            // intake's module doc): stop waiting.
            if out.fresh.is_some() {
                return out;
            }
            if self.intake.pending() {
                out.by_command = true;
                return out;
            }
            let now = monotonic_ns();
            if now >= deadline {
                return out;
            }
            self.poll_listener(deadline - now);
        }
    }

    fn drain_actions(&mut self) {
        let _ = self.act_listener.try_wait(|_| {});
        while let Ok(Some(_)) = self.act_sub.receive() {}
    }

    fn publish_step(&mut self, rec: &StepRecord) {
        if self.step_pub.send_copy(*rec).is_err() {
            self.errors.send += 1;
        }
    }

    fn publish_status(&mut self, st: &ControllerStatus) {
        if self.status_pub.send_copy(*st).is_err() {
            self.errors.send += 1;
        }
    }

    fn poll_command(&mut self) -> Option<Command> {
        self.intake.poll()
    }

    fn publish_result(&mut self, res: &CommandResult) {
        if self.result_pub.send_copy(*res).is_err() {
            self.errors.send += 1;
        }
    }
}
