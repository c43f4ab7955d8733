//! The tick loop: robot I/O, the bus, timing histograms. Generic over
//! [`RobotIo`], [`Bus`] and [`Clock`] so tests run it with fakes; the
//! binary wires the real ones. When a tick starts is the [`Pacer`]'s job
//! (one per clock mode, [`crate::pacer`]), not the tick's.
//!
//! One tick, in libfranka's order:
//! 1. **read state**: the pacer waits for the deadline and reads the latest
//!    robot state;
//! 2. **commands**: pending operator and learner commands, the state
//!    machine, publish the Observation, wait (until the action deadline) for
//!    the Action answering it;
//! 3. **filter**: the safety filter turns the action (or a hold) into the
//!    robot command;
//! 4. **finite check** of everything written: a command with a NaN/inf
//!    field is never written — the last written one goes out in hold and
//!    the loop faults ([`Core::check_command`]);
//! 5. **write** the registers;
//! 6. **records**: the pacer says how many whole periods this tick overran
//!    (skipping them), then the StepRecord (with `skipped_periods`) and the
//!    ControllerStatus are published;
//!
//! then the cold-path requests (fault clearing, scene reset) are handed
//! over.
//!
//! Cold-path requests (dashboard unlock, program upload, scene reset; up to
//! 3 s each) run on a worker thread when the robot offers a handle for one
//! ([`RobotIo::cold_io`], the real robot does): the tick hands the request
//! over and keeps its period; a later tick collects the result. While one is
//! outstanding every Observation carries `StatusFlags::REQUEST_PENDING` and
//! every ControllerStatus names it (`pending_request`). Robots without a
//! handle (the fakes) run them inline after the tick, deterministically.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use s2s_shm::{CommandSource, PendingRequest, StatusFlags};

use crate::clock::{Clock, monotonic_ns};
use crate::config::{ClockMode, Config};
use crate::core::{Core, CoreParams, IoRequest};
use crate::hist::Histogram;
use crate::io::{ActionWait, Bus, ColdIo, RobotCommand, RobotIo, RobotSnapshot, RobotWriteError};
use crate::operator::OperatorLink;
use crate::pacer::{Pacer, TickStart};
pub use crate::pacer::{lockstep_deadline_ns, next_lockstep_boundary_ns};

/// Loop parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunnerParams {
    /// Period, ns (controller clock).
    pub period_ns: u64,
    /// Action deadline after the tick deadline, ns (controller clock).
    pub action_deadline_ns: u64,
    /// Clock source.
    pub clock: ClockMode,
    /// Robot time per wall time (clock = robot; resolved at start, see
    /// [`crate::config::resolve_time_scale`]).
    pub time_scale: f64,
    /// Lockstep wall timeout for the action, ns.
    pub lockstep_action_timeout_ns: u64,
    /// Robot-clock wall timeout for reaching the next deadline, ns.
    pub robot_clock_timeout_ns: u64,
    /// Commands applied per tick at most (per channel).
    pub max_commands_per_tick: usize,
    /// Tick rate, Hz (lockstep: the simulator's period grid).
    pub rate_hz: f64,
}

impl RunnerParams {
    /// From a validated config.
    pub fn from_config(c: &Config) -> Self {
        let ns = |s: f64| (s * 1e9).round() as u64;
        RunnerParams {
            period_ns: c.period_ns(),
            action_deadline_ns: ns(c.timing.action_deadline),
            clock: c.timing.clock,
            time_scale: c.timing.time_scale.unwrap_or(1.0),
            lockstep_action_timeout_ns: ns(c.timing.lockstep_action_timeout),
            robot_clock_timeout_ns: ns(c.timing.robot_clock_timeout),
            max_commands_per_tick: 32,
            rate_hz: c.timing.rate_hz,
        }
    }
}

/// What one tick did (for tests and benches).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickReport {
    /// The step record published.
    pub record: s2s_shm::StepRecord,
    /// The observation published.
    pub observation: s2s_shm::Observation,
    /// The command written.
    pub command: crate::io::RobotCommand,
}

/// The loop.
pub struct Runner<R: RobotIo, B: Bus, C: Clock> {
    /// The core (state machine).
    pub core: Core,
    /// The robot.
    pub robot: R,
    /// The bus.
    pub bus: B,
    /// The wall clock (also the controller clock in wall mode).
    pub clock: C,
    p: RunnerParams,
    pacer: Pacer,
    snap: RobotSnapshot,
    /// Wake-up lateness, ns.
    pub late: Histogram,
    /// Compute time per tick excluding the action wait, ns.
    pub cycle: Histogram,
    /// Observation → action receipt, ns.
    pub action_wait: Histogram,
    /// The last command written.
    pub last_cmd: crate::io::RobotCommand,
    worker: Option<ColdWorker>,
    operator: Option<OperatorLink>,
}

/// The cold-path worker thread: one request at a time, handed over and
/// collected through two bounded channels (no allocation per request).
struct ColdWorker {
    tx: SyncSender<IoRequest>,
    rx: Receiver<(IoRequest, Option<bool>)>,
    /// The [`PendingRequest`] being carried out (0 none).
    current: Arc<AtomicU32>,
    busy: bool,
}

impl ColdWorker {
    fn spawn(mut cold: Box<dyn ColdIo + Send>) -> std::io::Result<Self> {
        let (tx, req_rx) = sync_channel::<IoRequest>(1);
        let (done_tx, rx) = sync_channel(1);
        let current = Arc::new(AtomicU32::new(0));
        let cur = current.clone();
        std::thread::Builder::new()
            .name("cold-io".into())
            .spawn(move || {
                // Ends when the runner (the sender) is dropped.
                while let Ok(req) = req_rx.recv() {
                    let mark = |p: PendingRequest| cur.store(p as u32, Ordering::Relaxed);
                    let r = execute(&mut *cold, req, &mark);
                    mark(PendingRequest::None);
                    if done_tx.send((req, r)).is_err() {
                        break;
                    }
                }
            })?;
        Ok(ColdWorker {
            tx,
            rx,
            current,
            busy: false,
        })
    }
}

/// The first thing a request does (what the status shows once submitted).
fn first_step(req: IoRequest) -> PendingRequest {
    match req {
        IoRequest::None => PendingRequest::None,
        IoRequest::ResetScene => PendingRequest::SceneReset,
        IoRequest::Recover { unlock: true, .. } => PendingRequest::UnlockProtectiveStop,
        IoRequest::Recover { .. } => PendingRequest::UploadProgram,
    }
}

/// Carries out a cold-path request, reporting each step to `mark`. `None`:
/// not done yet, retry on a later tick.
fn execute(cold: &mut dyn ColdIo, req: IoRequest, mark: &dyn Fn(PendingRequest)) -> Option<bool> {
    match req {
        IoRequest::None => Some(true),
        IoRequest::ResetScene => {
            mark(PendingRequest::SceneReset);
            match cold.reset_scene() {
                Ok(()) => Some(true),
                Err(e) => {
                    tracing::error!("scene reset failed: {e}");
                    Some(false)
                }
            }
        }
        IoRequest::Recover { unlock, upload } => {
            if unlock {
                mark(PendingRequest::UnlockProtectiveStop);
                match cold.unlock_protective_stop() {
                    Ok(true) => {}
                    Ok(false) => return None,
                    Err(e) => {
                        tracing::error!("clear-fault: {e}");
                        return Some(false);
                    }
                }
            }
            if upload {
                mark(PendingRequest::UploadProgram);
                if let Err(e) = cold.upload_program() {
                    tracing::error!("clear-fault: {e}");
                    return Some(false);
                }
            }
            tracing::info!(
                unlock,
                upload,
                "clear-fault: recovery done, waiting for health"
            );
            Some(true)
        }
    }
}

impl<R: RobotIo, B: Bus, C: Clock> Runner<R, B, C> {
    /// A runner; allocates everything it will use, and starts the
    /// cold-path worker thread if the robot offers a handle for one.
    pub fn new(core_params: CoreParams, p: RunnerParams, robot: R, bus: B, clock: C) -> Self {
        let now = clock.now_ns();
        let worker = robot.cold_io().and_then(|c| match ColdWorker::spawn(c) {
            Ok(w) => Some(w),
            Err(e) => {
                tracing::warn!("cold-path worker thread: {e}; running dashboard calls inline");
                None
            }
        });
        Runner {
            core: Core::new(core_params, now),
            robot,
            bus,
            clock,
            pacer: Pacer::new(
                p.clock,
                p.period_ns,
                p.action_deadline_ns,
                p.time_scale,
                p.rate_hz,
                p.lockstep_action_timeout_ns,
                p.robot_clock_timeout_ns,
            ),
            p,
            snap: RobotSnapshot::default(),
            late: Histogram::new(),
            cycle: Histogram::new(),
            action_wait: Histogram::new(),
            last_cmd: crate::io::RobotCommand::default(),
            worker,
            operator: None,
        }
    }

    /// Attaches the operator channel (the operator socket's loop end):
    /// the only source of commands with operator authority.
    pub fn set_operator(&mut self, link: OperatorLink) {
        self.operator = Some(link);
    }

    /// The cold-path request running on the worker thread, if any
    /// (`Some(PendingRequest::None)`: handed over, not yet started).
    pub fn pending_request(&self) -> Option<PendingRequest> {
        let w = self.worker.as_ref().filter(|w| w.busy)?;
        Some(PendingRequest::from_u32(w.current.load(Ordering::Relaxed)).unwrap_or_default())
    }

    /// The robot state the last tick read.
    pub fn snapshot(&self) -> &RobotSnapshot {
        &self.snap
    }

    /// Controller-clock now.
    fn ctl_now(&self) -> u64 {
        self.pacer.now_ns(&self.clock, &self.snap)
    }

    /// Waits for the next deadline and runs one tick (see the module doc
    /// for its steps). Never allocates once running (checked by the
    /// counting-allocator test).
    pub fn tick(&mut self) -> TickReport {
        // 1. Read state, at the deadline.
        let start = self
            .pacer
            .wait(&mut self.robot, &mut self.clock, &mut self.snap);
        let t0 = self.clock.now_ns();
        self.late.record(start.late_ns);

        // 2. Commands, the state machine, the observation, the action.
        let now = self.ctl_now();
        self.apply_commands(now);
        let mut obs = self.core.begin_tick(now, &self.snap);
        obs.mono_ns = monotonic_ns();
        let pending = self.pending_request();
        if pending.is_some() {
            obs.status_flags |= StatusFlags::REQUEST_PENDING.0;
        }
        self.bus.publish_observation(&obs);
        let t_wait = self.clock.now_ns();
        let wait = if self.core.wants_action() {
            let timeout = self.pacer.action_timeout_ns(start, t_wait);
            self.bus.wait_action(obs.seq, timeout)
        } else {
            self.bus.drain_actions();
            ActionWait::default()
        };
        let waited = self.clock.now_ns().saturating_sub(t_wait);
        if wait.fresh.is_some() {
            self.action_wait.record(wait.waited_ns);
        }

        // 3. Filter: the robot command and the step record.
        let (cmd, mut rec) = self.core.finish_tick(&self.snap, &wait);

        // 4. Finite check of everything written.
        let now = self.ctl_now();
        let cmd = self.core.check_command(cmd, &self.last_cmd, &mut rec, now);

        // 5. Write.
        self.last_cmd = cmd;
        if self.robot.write(&cmd).is_err() {
            let now = self.ctl_now();
            self.core.write_failed(now);
        }

        // 6. Records: the overrun first, so the record carries it.
        let skipped = self
            .pacer
            .overrun(&mut self.robot, &self.clock, &mut self.snap);
        self.core.add_missed(skipped);
        let t_end = self.clock.now_ns();
        let cycle = t_end.saturating_sub(t0).saturating_sub(waited);
        self.cycle.record(cycle);
        self.fill_timing(&mut rec, start, &wait, cycle, skipped);
        self.bus.publish_step(&rec);
        let mut st = self
            .core
            .status(monotonic_ns(), self.late.percentile(99.0), self.late.max());
        st.status_flags = obs.status_flags;
        st.pending_request = pending.unwrap_or_default() as u32;
        self.bus.publish_status(&st);

        // Then the cold-path requests.
        self.cold_requests();
        TickReport {
            record: rec,
            observation: obs,
            command: cmd,
        }
    }

    fn fill_timing(
        &self,
        rec: &mut s2s_shm::StepRecord,
        start: TickStart,
        wait: &ActionWait,
        cycle_ns: u64,
        skipped: u64,
    ) {
        rec.deadline_ns = start.deadline_ns;
        rec.wake_late_ns = start.late_ns;
        rec.action_wait_ns = if wait.fresh.is_some() {
            wait.waited_ns
        } else {
            0
        };
        rec.cycle_ns = cycle_ns;
        rec.skipped_periods = skipped.min(u32::MAX as u64) as u32;
    }

    /// Every command gets an answer; the intake queues the rest for the
    /// next ticks, nothing is dropped.
    fn apply_commands(&mut self, now: u64) {
        for _ in 0..self.p.max_commands_per_tick {
            let Some(req) = self.operator.as_ref().and_then(|o| o.poll()) else {
                break;
            };
            let res = self
                .core
                .command(&req.cmd, CommandSource::Operator, &self.snap, now);
            self.bus.publish_result(&res);
            if let Some(o) = self.operator.as_ref() {
                o.answer(req.id, &res);
            }
        }
        for _ in 0..self.p.max_commands_per_tick {
            match self.bus.poll_command() {
                Some(c) => {
                    let res = self
                        .core
                        .command(&c, CommandSource::Learner, &self.snap, now);
                    self.bus.publish_result(&res);
                }
                None => break,
            }
        }
    }

    /// Cold-path requests (only in states that stream no motion): on the
    /// worker thread if there is one (collect a finished one, hand over the
    /// next), else inline.
    fn cold_requests(&mut self) {
        let now = self.ctl_now();
        match self.worker.as_mut() {
            Some(w) => {
                if w.busy
                    && let Ok((req, r)) = w.rx.try_recv()
                {
                    w.busy = false;
                    match r {
                        Some(ok) => self.core.request_done(req, ok, now),
                        None => self.core.request_retry(req),
                    }
                }
                if !w.busy {
                    let req = self.core.take_request();
                    if req != IoRequest::None {
                        w.current.store(first_step(req) as u32, Ordering::Relaxed);
                        if w.tx.try_send(req).is_ok() {
                            w.busy = true;
                        } else {
                            self.core.request_retry(req);
                        }
                    }
                }
            }
            None => {
                let req = self.core.take_request();
                if req != IoRequest::None {
                    match execute(&mut self.robot, req, &|_| {}) {
                        Some(ok) => self.core.request_done(req, ok, now),
                        None => self.core.request_retry(req),
                    }
                }
            }
        }
    }

    /// Stops the loop's motion: commands hold (mode 0 at the measured pose,
    /// through the same finite check) and writes it once; the caller then
    /// drops the runner. Returns the command written.
    pub fn stop(&mut self) -> Result<RobotCommand, RobotWriteError> {
        self.robot.read(&mut self.snap);
        let now = self.ctl_now();
        let cmd = self.core.hold_command(&self.snap, &self.last_cmd);
        let mut rec = s2s_shm::StepRecord::default();
        let cmd = self.core.check_command(cmd, &self.last_cmd, &mut rec, now);
        self.last_cmd = cmd;
        self.robot.write(&cmd).map(|()| cmd)
    }

    /// Runs ticks until `stop` is set or `on_tick` breaks; logs state
    /// changes (outside the tick). Does not stop the arm: call
    /// [`Runner::stop`] after.
    pub fn run<T>(
        &mut self,
        stop: &AtomicBool,
        mut on_tick: impl FnMut(&TickReport, &RobotSnapshot) -> std::ops::ControlFlow<T>,
    ) -> Option<T> {
        let mut last_state = self.core.state();
        while !stop.load(Ordering::Relaxed) {
            let rep = self.tick();
            let s = self.core.state();
            if s != last_state {
                tracing::info!(from = ?last_state, to = ?s, fault = ?self.core.fault(), tick = rep.record.tick, "state change");
                last_state = s;
            }
            if let std::ops::ControlFlow::Break(t) = on_tick(&rep, &self.snap) {
                return Some(t);
            }
        }
        None
    }
}
