//! The tick loop: absolute deadlines, robot I/O, the bus, timing
//! histograms. Generic over [`RobotIo`], [`Bus`] and [`Clock`] so tests run
//! it with fakes; `run` in the binary wires the real ones.
//!
//! One tick: sleep to the deadline → read the latest robot state → apply
//! pending commands → health/state machine → publish the Observation → wait
//! (until the action deadline) for the Action answering it → safety filter →
//! write the registers → publish StepRecord and ControllerStatus → cold-path
//! requests (fault clearing, scene reset) → next deadline, skipping whole
//! periods on overrun.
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

use crate::clock::{Clock, Schedule, monotonic_ns};
use crate::config::{ClockMode, Config};
use crate::core::{Core, CoreParams, IoRequest};
use crate::hist::Histogram;
use crate::io::{ActionWait, Bus, ColdIo, RobotIo, RobotSnapshot};
use crate::operator::OperatorLink;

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
    sched: Option<Schedule>,
    snap: RobotSnapshot,
    /// Wake-up lateness, ns.
    pub late: Histogram,
    /// Compute time per tick excluding the action wait, ns.
    pub cycle: Histogram,
    /// Observation → action receipt, ns.
    pub action_wait: Histogram,
    /// The last command written.
    pub last_cmd: crate::io::RobotCommand,
    last_lockstep_ns: Option<u64>,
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

/// Lockstep: the simulator's cycle, s.
pub const LOCKSTEP_CYCLE_S: f64 = 0.002;
/// Lockstep: slack for the robot timestamp's rounding to ns.
const LOCKSTEP_SLACK_NS: u64 = 1_000;

/// Lockstep: robot time of the simulator's first period boundary after
/// `t_ns`. The simulator (`s2s-hil-sim --lockstep --lockstep-rate R`) ends
/// period k after cycle ⌈k / (R · 2 ms)⌉ (66 or 67 cycles at 7.5 Hz) and
/// waits there for the tick counter; ticking exactly on that grid reads the
/// state while the simulator waits, so every observation is one period after
/// the previous one.
///
/// Issue 12 (about one run in ten had two observations 0.17–0.26 s of robot
/// time apart, period 0.133 s): the loop used to wait for "previous read +
/// period − 3 ms". A 67-cycle period was then read one cycle early, the read
/// phase drifted earlier every tick, and a tick counter written before the
/// simulator reached its boundary let it run on through the next period
/// without waiting; a read delayed in wall time (a slow first Servo step, a
/// Homing IK) then saw up to two periods at once. The very first tick also
/// read mid-period. Both now wait for a boundary of the grid.
pub fn next_lockstep_boundary_ns(t_ns: u64, rate_hz: f64) -> u64 {
    // The simulator's own formula (hil-sim runtime.rs), then ns.
    let at = |k: u64| {
        let cycles = ((k as f64) / rate_hz / LOCKSTEP_CYCLE_S - 1e-9).ceil();
        (cycles * LOCKSTEP_CYCLE_S * 1e9).round() as u64
    };
    let mut k = ((t_ns as f64) * 1e-9 * rate_hz).floor() as u64;
    while at(k) <= t_ns {
        k += 1;
    }
    at(k)
}

/// Lockstep: the robot time to wait for before the next tick, given the
/// robot time of the last tick (`None`: the first) and now.
pub fn lockstep_deadline_ns(last: Option<u64>, now: u64, rate_hz: f64) -> u64 {
    match last {
        // At a boundary (the simulator waits there): tick now; else the next.
        None => {
            let b = next_lockstep_boundary_ns(now.saturating_sub(LOCKSTEP_SLACK_NS), rate_hz);
            if b <= now + LOCKSTEP_SLACK_NS {
                now
            } else {
                b - LOCKSTEP_SLACK_NS
            }
        }
        Some(t) => next_lockstep_boundary_ns(t + LOCKSTEP_SLACK_NS, rate_hz) - LOCKSTEP_SLACK_NS,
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
            p,
            sched: None,
            snap: RobotSnapshot::default(),
            late: Histogram::new(),
            cycle: Histogram::new(),
            action_wait: Histogram::new(),
            last_cmd: crate::io::RobotCommand::default(),
            last_lockstep_ns: None,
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

    fn robot_now_ns(&self) -> u64 {
        if self.snap.valid && self.snap.timestamp.is_finite() && self.snap.timestamp > 0.0 {
            (self.snap.timestamp * 1e9) as u64
        } else {
            0
        }
    }

    /// Controller-clock now.
    fn ctl_now(&self) -> u64 {
        match self.p.clock {
            ClockMode::Wall => self.clock.now_ns(),
            _ => self.robot_now_ns(),
        }
    }

    /// Sleeps to the next deadline and runs one tick. Never allocates
    /// once running (checked by the counting-allocator test).
    pub fn tick(&mut self) -> TickReport {
        // 1. The deadline.
        let (deadline, late_ns) = match self.p.clock {
            ClockMode::Wall => {
                let start = self.clock.now_ns();
                let period = self.p.period_ns;
                let s = *self
                    .sched
                    .get_or_insert_with(|| Schedule::new(start, period));
                let d = s.next_deadline();
                self.clock.sleep_until(d);
                let woke = self.clock.now_ns();
                self.robot.read(&mut self.snap);
                (d, woke.saturating_sub(d))
            }
            ClockMode::Robot => {
                self.robot.read(&mut self.snap);
                if self.sched.is_none() && self.robot_now_ns() == 0 {
                    // No state yet: anchor the schedule on the first real
                    // robot time, not on 0.
                    self.robot
                        .wait_robot_time(1e-9, self.p.robot_clock_timeout_ns);
                    self.robot.read(&mut self.snap);
                }
                let start = self.robot_now_ns();
                let period = self.p.period_ns;
                let s = *self
                    .sched
                    .get_or_insert_with(|| Schedule::new(start, period));
                let d = s.next_deadline();
                if self.robot_now_ns() < d {
                    self.robot
                        .wait_robot_time(d as f64 * 1e-9, self.p.robot_clock_timeout_ns);
                    self.robot.read(&mut self.snap);
                }
                (d, self.robot_now_ns().saturating_sub(d))
            }
            ClockMode::Lockstep => {
                // The simulator advances one period (its boundaries rounded
                // to whole 2 ms cycles) once our tick counter moved, then
                // waits: tick on its next boundary (the first tick too, so
                // that no tick counter is ever written mid-period).
                self.robot.read(&mut self.snap);
                let now = self.robot_now_ns();
                let d = lockstep_deadline_ns(self.last_lockstep_ns, now, self.p.rate_hz);
                if self.robot_now_ns() < d {
                    self.robot
                        .wait_robot_time(d as f64 * 1e-9, self.p.robot_clock_timeout_ns);
                    self.robot.read(&mut self.snap);
                }
                // The simulator sends nothing while it waits for our tick,
                // so wall age means nothing: the state is fresh when robot
                // time reached the deadline (else the wait above timed out
                // and the real age makes it stale).
                if self.robot_now_ns() >= d {
                    self.snap.age_ns = 0;
                    self.last_lockstep_ns = Some(self.robot_now_ns());
                }
                // Lateness is not defined in lockstep.
                (d, 0)
            }
        };
        let t0 = self.clock.now_ns();
        self.late.record(late_ns);

        // 2. Commands, then phase 1.
        let now = self.ctl_now();
        // Every command gets an answer; the intake queues the rest for the
        // next ticks, nothing is dropped.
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
        let mut obs = self.core.begin_tick(now, &self.snap);
        obs.mono_ns = monotonic_ns();
        let pending = self.pending_request();
        if pending.is_some() {
            obs.status_flags |= StatusFlags::REQUEST_PENDING.0;
        }
        self.bus.publish_observation(&obs);

        // 3. The action.
        let t_wait = self.clock.now_ns();
        let wait = if self.core.wants_action() {
            let timeout = match self.p.clock {
                ClockMode::Wall => (deadline + self.p.action_deadline_ns).saturating_sub(t_wait),
                ClockMode::Robot => (self.p.action_deadline_ns as f64 / self.p.time_scale) as u64,
                ClockMode::Lockstep => self.p.lockstep_action_timeout_ns,
            };
            self.bus.wait_action(obs.seq, timeout)
        } else {
            self.bus.drain_actions();
            ActionWait::default()
        };
        let waited = self.clock.now_ns().saturating_sub(t_wait);
        if wait.fresh.is_some() {
            self.action_wait.record(wait.waited_ns);
        }

        // 4. Phase 2, write.
        let (cmd, mut rec) = self.core.finish_tick(&self.snap, &wait);
        self.last_cmd = cmd;
        if self.robot.write(&cmd).is_err() {
            let now = self.ctl_now();
            self.core.write_failed(now);
        }

        // 5. Records.
        let t_end = self.clock.now_ns();
        let cycle = t_end.saturating_sub(t0).saturating_sub(waited);
        self.cycle.record(cycle);
        rec.deadline_ns = deadline;
        rec.wake_late_ns = late_ns;
        rec.action_wait_ns = if wait.fresh.is_some() {
            wait.waited_ns
        } else {
            0
        };
        rec.cycle_ns = cycle;
        self.bus.publish_step(&rec);
        let mut st = self
            .core
            .status(monotonic_ns(), self.late.percentile(99.0), self.late.max());
        st.status_flags = obs.status_flags;
        st.pending_request = pending.unwrap_or_default() as u32;
        self.bus.publish_status(&st);

        // 6. Cold-path requests (only in states that stream no motion): on
        // the worker thread if there is one (collect a finished one, hand
        // over the next), else inline.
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

        // 7. Next deadline, skipping whole periods.
        let after = match self.p.clock {
            ClockMode::Wall => self.clock.now_ns(),
            _ => {
                self.robot.read(&mut self.snap);
                self.robot_now_ns()
            }
        };
        if let Some(s) = self.sched.as_mut() {
            // (Lockstep has no schedule: robot time only moves once the
            // tick counter moved on, so nothing is ever skipped.)
            let skipped = s.advance(after);
            rec.skipped_periods = skipped as u32;
            self.core.add_missed(skipped);
        }
        TickReport {
            record: rec,
            observation: obs,
            command: cmd,
        }
    }

    /// Runs until `stop` is set. Logs state changes (outside the tick's
    /// time-critical part).
    pub fn run(&mut self, stop: &AtomicBool, mut on_tick: impl FnMut(&TickReport)) {
        let mut last_state = self.core.state();
        while !stop.load(Ordering::Relaxed) {
            let rep = self.tick();
            on_tick(&rep);
            let s = self.core.state();
            if s != last_state {
                tracing::info!(from = ?last_state, to = ?s, fault = ?self.core.fault(), tick = rep.record.tick, "state change");
                last_state = s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_ticks_follow_the_simulators_period_grid() {
        // 7.5 Hz: boundaries after 67, 134, 200, 267, … cycles of 2 ms.
        let ms = 1_000_000u64;
        assert_eq!(next_lockstep_boundary_ns(0, 7.5), 134 * ms);
        assert_eq!(next_lockstep_boundary_ns(134 * ms, 7.5), 268 * ms);
        assert_eq!(next_lockstep_boundary_ns(268 * ms, 7.5), 400 * ms);
        // A first tick mid-period waits for the boundary; one at a
        // boundary (even rounded 1 ns low) ticks at once.
        assert_eq!(lockstep_deadline_ns(None, 50 * ms, 7.5), 134 * ms - 1_000);
        assert_eq!(lockstep_deadline_ns(None, 268 * ms - 1, 7.5), 268 * ms - 1);
        // Every later tick is exactly one boundary on, never one cycle
        // early (issue 12: the old "+ period − 3 ms" read 67-cycle periods
        // one cycle early and drifted).
        let mut prev = 134 * ms;
        let mut t = prev;
        for _ in 0..3000 {
            let d = lockstep_deadline_ns(Some(t), t, 7.5);
            let b = d + 1_000;
            let gap = b - prev;
            assert!(gap == 132 * ms || gap == 134 * ms, "{gap}");
            prev = b;
            t = b - 1; // a timestamp rounded down by a ns
        }
    }
}
