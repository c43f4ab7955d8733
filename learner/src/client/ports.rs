//! [`Client`]: the learner's iceoryx2 ports to one controller.
use super::{ClientError, Result, Waits, state_of};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use s2s_shm::{
    Action, Command, CommandKind, CommandSource, ControllerStatus, Observation, StepRecord,
    services,
};
use std::time::{Duration, Instant};

fn shm<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> ClientError {
    move |e| ClientError::Shm(format!("{what}: {e:?}"))
}

/// The learner's ports to one controller (namespace `<ns>/…`) and the
/// wall-clock bounds of waiting for it.
pub struct Client {
    namespace: String,
    /// How long to wait for the controller.
    pub waits: Waits,
    node: Node<ipc::Service>,
    obs: Subscriber<ipc::Service, Observation, ()>,
    obs_listener: Listener<ipc::Service>,
    act: Publisher<ipc::Service, Action, ()>,
    act_notifier: Notifier<ipc::Service>,
    steps: Subscriber<ipc::Service, StepRecord, ()>,
    status: Subscriber<ipc::Service, ControllerStatus, ()>,
    cmd: Publisher<ipc::Service, Command, ()>,
    cmd_seq: u64,
    last_status: Option<ControllerStatus>,
    /// When the latest observation was received (for the answer latency).
    obs_at: Option<Instant>,
    /// Answer latencies, ms: observation received → action sent.
    answer_ms: Vec<f64>,
    /// Tick of the observation that ended the last episode in a fault.
    pub(super) faulted_at: Option<u64>,
    /// An observation already taken off the bus (while waiting for an
    /// episode reset) that `next_obs` hands out first.
    peeked: Option<Observation>,
}

impl Client {
    /// Opens the controller's services on namespace `ns`.
    pub fn open(ns: &str, waits: Waits) -> Result<Self> {
        services::validate_namespace(ns)
            .map_err(|e| ClientError::Invalid(format!("--namespace {ns:?}: {e}")))?;
        let cfg = services::config(None);
        let node = NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .map_err(shm("node"))?;
        let e = |x: services::ServiceOpenError| ClientError::Shm(x.to_string());
        let obs = services::observation(&node, ns)
            .map_err(e)?
            .subscriber_builder()
            .buffer_size(services::OBSERVATION_MAX_BUFFER)
            .create()
            .map_err(shm("observation subscriber"))?;
        let obs_listener = services::observation_event(&node, ns)
            .map_err(e)?
            .listener_builder()
            .create()
            .map_err(shm("observation listener"))?;
        let act = services::action(&node, ns)
            .map_err(e)?
            .publisher_builder()
            .create()
            .map_err(shm("action publisher"))?;
        let act_notifier = services::action_event(&node, ns)
            .map_err(e)?
            .notifier_builder()
            .create()
            .map_err(shm("action notifier"))?;
        let steps = services::step(&node, ns)
            .map_err(e)?
            .subscriber_builder()
            .buffer_size(services::STEP_MAX_BUFFER)
            .create()
            .map_err(shm("step subscriber"))?;
        let status = services::status(&node, ns)
            .map_err(e)?
            .subscriber_builder()
            .create()
            .map_err(shm("status subscriber"))?;
        let cmd = services::command(&node, ns)
            .map_err(e)?
            .publisher_builder()
            .create()
            .map_err(shm("command publisher"))?;
        Ok(Self {
            namespace: ns.to_string(),
            waits,
            node,
            obs,
            obs_listener,
            act,
            act_notifier,
            steps,
            status,
            cmd,
            cmd_seq: 0,
            last_status: None,
            obs_at: None,
            answer_ms: Vec::new(),
            faulted_at: None,
            peeked: None,
        })
    }

    /// Opens the services and waits for the controller's first status.
    pub fn connect(ns: &str, waits: Waits) -> Result<(Self, ControllerStatus)> {
        let mut c = Self::open(ns, waits)?;
        let st = c.wait_status()?;
        Ok((c, st))
    }

    /// The namespace.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// `Err(Interrupted)` once SIGINT/SIGTERM arrived.
    pub fn check_signal(&self) -> Result<()> {
        match self.node.wait(Duration::ZERO) {
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => {
                Err(ClientError::Interrupted)
            }
            _ => Ok(()),
        }
    }

    /// The newest status received so far (drains the subscriber).
    pub fn poll_status(&mut self) -> Option<ControllerStatus> {
        while let Ok(Some(s)) = self.status.receive() {
            self.last_status = Some(*s);
        }
        self.last_status
    }

    /// The newest status, waiting at most `waits.timeout` for a first one.
    pub fn wait_status(&mut self) -> Result<ControllerStatus> {
        let timeout = self.waits.timeout;
        let until = Instant::now() + Duration::from_secs_f64(timeout);
        loop {
            self.check_signal()?;
            if let Some(s) = self.poll_status() {
                return Ok(s);
            }
            if Instant::now() > until {
                return Err(ClientError::NoController {
                    namespace: self.namespace.clone(),
                    secs: timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends a command (source: learner).
    pub fn command(&mut self, kind: CommandKind) -> Result<()> {
        self.cmd_seq += 1;
        self.cmd
            .send_copy(Command::new(self.cmd_seq, kind, CommandSource::Learner))
            .map(|_| ())
            .map_err(shm("send command"))
    }

    /// The latest observation newer than `after_seq`, waiting at most
    /// `waits.timeout` (wall) for one.
    pub fn next_obs(&mut self, after_seq: u64) -> Result<Observation> {
        let timeout = self.waits.timeout;
        let until = Instant::now() + Duration::from_secs_f64(timeout);
        loop {
            self.check_signal()?;
            let mut latest = self.peeked.take().filter(|o| o.seq > after_seq);
            while let Ok(Some(o)) = self.obs.receive() {
                if o.seq > after_seq {
                    latest = Some(*o);
                }
            }
            if let Some(o) = latest {
                self.obs_at = Some(Instant::now());
                return Ok(o);
            }
            if Instant::now() > until {
                let state = self.poll_status().and_then(|s| state_of(s.state as u8));
                return Err(ClientError::Timeout {
                    what: "the controller's next observation (is it running?)",
                    secs: timeout,
                    state,
                });
            }
            let _ = self
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(20));
        }
    }

    /// The newest observation on the bus, waiting at most `wait` for one
    /// (woken by the controller's notification), without consuming it:
    /// the next [`Client::next_obs`] returns it (or a newer one).
    pub fn peek_obs(&mut self, wait: Duration) -> Option<Observation> {
        if !self.take_newer() {
            let _ = self.obs_listener.timed_wait(|_| {}, wait);
            self.take_newer();
        }
        self.peeked
    }

    /// Moves every observation on the bus newer than the peeked one into
    /// it; whether there was one.
    fn take_newer(&mut self) -> bool {
        let mut newer = false;
        while let Ok(Some(o)) = self.obs.receive() {
            if self.peeked.is_none_or(|p| o.seq > p.seq) {
                self.peeked = Some(*o);
                self.obs_at = Some(Instant::now());
                newer = true;
            }
        }
        newer
    }

    /// Sends an action (and wakes the controller's listener); records the
    /// answer latency since the latest observation.
    pub fn send(&mut self, a: Action) -> Result<()> {
        self.act.send_copy(a).map_err(shm("send action"))?;
        self.act_notifier.notify().map_err(shm("notify action"))?;
        if let Some(t) = self.obs_at.take() {
            self.answer_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok(())
    }

    /// Every step record received so far, oldest first.
    pub fn drain_records(&mut self, mut into: impl FnMut(StepRecord)) {
        while let Ok(Some(r)) = self.steps.receive() {
            into(*r);
        }
    }

    /// Answer latencies (observation received → action sent, ms) since the
    /// last call.
    pub fn take_answer_ms(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.answer_ms)
    }
}
