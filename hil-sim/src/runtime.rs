//! The simulator process: the physics thread (time modes), the RTDE server
//! (from `s2s-rtde`), and the script, dashboard and gripper sockets.
//!
//! The physics thread owns the [`Sim`]; the socket threads send it requests
//! over a channel and wait for the reply, so every change happens between
//! two 2 ms cycles and nothing needs a lock on the simulation.
//!
//! Time modes (robot-contract.md):
//! - real time (`--time-scale 1`, default): cycle `n` starts at wall time
//!   `t0 + n · 2 ms` (absolute deadlines; after a hiccup of more than 50 ms
//!   the schedule is re-anchored and the overrun counted, never burst);
//!   the state a cycle computed is published at the cycle's end (the wall
//!   instant of its timestamp, after the sleep and, under SCHED_FIFO, a
//!   short spin) and its RTDE packages are sent from this thread, so the
//!   step's cost never moves the stream's send instants;
//! - accelerated (`--time-scale K`): the same schedule K times faster;
//!   RTDE timestamps are simulated time;
//! - lockstep (`--lockstep`): advance one control period (1/rate of robot
//!   time, boundaries rounded to whole 2 ms cycles by
//!   `servo_contract::lockstep_period_end_cycle`, the formula the controller
//!   ticks by), then wait until input_int 27 changes. The rate is the
//!   controller's (input_double 38, before the first period) unless
//!   `--lockstep-rate` fixes one; a fixed one is published in
//!   output_double 25, and a controller that says otherwise is refused. Inputs are sampled once per period, right after
//!   the tick moved, so the same seed and the same commands give the same
//!   trajectory. The watchdog checks that input_int 24 changed between ticks.

use crate::camera;
use crate::dashboard;
use crate::gripper_socket;
use crate::program::{ServoProgram, reg};
pub use crate::requests::{Ctx, Envelope, NetEffects, Request, Shared, ask};
use crate::script_socket;
use crate::sim::{DT, Sim, SimConfig, StopCause};
use crate::state::{Registers, RobotState};
use s2s_rtde::server::{ManualClock, Server, ServerConfig};
use s2s_rtde::servo_contract as sc;
use std::collections::VecDeque;
use std::net::{IpAddr, SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

/// How simulated time relates to wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeMode {
    /// `scale` × faster than wall time (1 = real time).
    Scaled {
        /// The factor K.
        scale: f64,
    },
    /// Advance one control period, then wait for input_int 27.
    Lockstep {
        /// Controller rate (Hz): one period = 1/rate of robot time. `None`:
        /// the controller's, from its first input package
        /// ([`s2s_rtde::servo_contract::CONTROL_RATE`]); a fixed one that
        /// the controller contradicts is refused.
        rate_hz: Option<f64>,
    },
}

/// Everything the process needs.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// The simulation.
    pub sim: SimConfig,
    /// Address the sockets listen on.
    pub host: IpAddr,
    /// RTDE port.
    pub rtde_port: u16,
    /// Script (secondary) port.
    pub script_port: u16,
    /// Dashboard port.
    pub dashboard_port: u16,
    /// Gripper (Robotiq URCap) port.
    pub gripper_port: u16,
    /// Time mode.
    pub time: TimeMode,
    /// Where calibration.json and snapshots go.
    pub out_dir: PathBuf,
    /// Render snapshots of the two sketch views at start and on reset.
    pub snapshots: bool,
    /// Stop after this much simulated time (s); `None`: run until killed.
    pub duration: Option<f64>,
    /// SCHED_FIFO priority of the physics thread in real time (0: off).
    pub rt_priority: i32,
    /// Real time only: sleep until this long before each cycle boundary,
    /// then spin to it (0: sleep all the way). `None`: [`DEFAULT_SPIN`]
    /// when SCHED_FIFO was granted, else 0 (a spinning normal-priority
    /// thread uses up its time slice and is preempted right at the
    /// boundary: measured worse, see BENCHMARKS.md).
    pub spin: Option<Duration>,
    /// Real time only: send the RTDE packages from the physics thread at
    /// the cycle boundary (no hop to the streamer threads).
    pub direct_send: bool,
    /// Cameras on the bus (`crate::frames`); `None`: none.
    pub frames: Option<crate::frames::FrameConfig>,
}

/// Spin before each cycle boundary under SCHED_FIFO (10 % of one core).
pub const DEFAULT_SPIN: Duration = Duration::from_micros(200);

/// Cycles of input/output history kept for `sim latency` (≥ 1 s).
const HISTORY: usize = 520;

/// Counters of the physics loop.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoopStats {
    /// Cycles run.
    pub steps: u64,
    /// Re-anchors of the real-time schedule.
    pub overruns: u64,
    /// Wall time spent in `Sim::step` (s).
    pub step_time: f64,
    /// Wall time spent waiting for the controller in lockstep (s).
    pub lockstep_wait: f64,
    /// Wall time spent spinning before cycle boundaries in real time.
    pub spin: Duration,
}

fn fill_rtde(d: &mut s2s_rtde::RobotState, s: &RobotState, out_bits: u64) {
    // Motor current ≈ torque / (torque constant × gear ratio), per joint size.
    const KT: [f64; 6] = [10.0, 10.0, 10.0, 5.0, 5.0, 5.0];
    d.timestamp = s.timestamp;
    d.target_q = s.target_q;
    d.target_qd = s.target_qd;
    d.target_qdd = s.target_qdd;
    d.target_moment = s.target_moment;
    d.actual_q = s.actual_q;
    d.actual_qd = s.actual_qd;
    for i in 0..6 {
        d.target_current[i] = s.target_moment[i] / KT[i];
        d.actual_current[i] = s.actual_torque[i] / KT[i];
        d.joint_control_output[i] = d.actual_current[i];
        d.actual_current_window[i] = 0.1;
    }
    d.actual_current_as_torque = s.actual_torque;
    d.actual_TCP_pose = s.actual_tcp_pose;
    d.actual_TCP_speed = s.actual_tcp_speed;
    d.actual_TCP_force = s.actual_tcp_force;
    d.ft_raw_wrench = s.actual_tcp_force;
    d.wrench_calc_from_currents = s.actual_tcp_force;
    let f = &s.actual_tcp_force;
    d.tcp_force_scalar = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    d.target_TCP_pose = s.target_tcp_pose;
    d.target_TCP_speed = s.target_tcp_speed;
    d.tcp_offset = s.tcp_offset;
    d.elbow_position = s.elbow_position;
    d.elbow_velocity = s.elbow_velocity;
    d.robot_mode = s.robot_mode as i32;
    d.safety_mode = s.safety_mode as i32;
    d.safety_status = s.safety_mode as i32;
    d.safety_status_bits = s.safety_mode.status_bits();
    d.robot_status_bits = s.robot_status_bits();
    d.runtime_state = s.runtime_state.code();
    d.joint_mode = s.joint_mode();
    d.actual_digital_input_bits = s.digital_inputs;
    d.speed_scaling = s.speed_scaling;
    d.payload = s.payload;
    d.payload_cog = [0.0, 0.0, 0.06];
    d.actual_execution_time = s.execution_time * 1e3;
    d.target_execution_time = DT * 1e3;
    d.output_int_registers = s.outputs.int;
    d.output_double_registers = s.outputs.double;
    d.output_bit_registers = (out_bits as u128) << 64;
}

/// The lockstep rate in force: the fixed one (`--lockstep-rate`, or one
/// already taken), else the controller's `told` one once it is a usable
/// rate (0 < r ≤ 500 Hz); `None` while no controller said one. The second
/// value is a refusal to log: a fixed rate that the controller contradicts
/// (more than 1e-9 relative) is kept — it is published in output_double 25,
/// and the controller stops with both values named.
pub fn lockstep_rate(fixed: Option<f64>, told: f64) -> (Option<f64>, Option<String>) {
    let usable = told.is_finite() && told > 0.0 && told <= 500.0;
    match fixed {
        Some(f) if usable && (f - told).abs() > 1e-9 * f.abs() => (
            Some(f),
            Some(format!(
                "--lockstep-rate {f} Hz contradicts the controller's rate {told} Hz (input_double_register_38): not taken; leave --lockstep-rate out to take the controller's"
            )),
        ),
        Some(f) => (Some(f), None),
        None => (usable.then_some(told), None),
    }
}

fn registers_of(io: &s2s_rtde::InputState) -> Registers {
    Registers {
        int: io.input_int_registers,
        double: io.input_double_registers,
        bits: (io.input_bit_registers >> 64) as u64,
    }
}

/// Ports actually bound.
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    /// RTDE.
    pub rtde: SocketAddr,
    /// Script.
    pub script: SocketAddr,
    /// Dashboard.
    pub dashboard: SocketAddr,
    /// Gripper.
    pub gripper: SocketAddr,
}

/// The last [`HISTORY`] values of a link with their times: what the link
/// delivers now with `sim latency` on (one type for the inputs and the
/// outputs). The history is always kept, so switching a latency on never
/// freezes the link.
struct DelayLine<T: Copy> {
    q: VecDeque<(f64, T)>,
}

impl<T: Copy> DelayLine<T> {
    fn new() -> Self {
        Self {
            q: VecDeque::with_capacity(HISTORY),
        }
    }

    /// Records `v` at time `t`; returns the newest value at least
    /// `latency` old (the oldest kept while none is), `v` itself without a
    /// latency.
    fn pass(&mut self, t: f64, v: T, latency: f64) -> T {
        if self.q.len() >= HISTORY {
            self.q.pop_front();
        }
        self.q.push_back((t, v));
        if latency <= 0.0 {
            return v;
        }
        self.q
            .iter()
            .rev()
            .find(|(s, _)| t - s >= latency - 1e-9)
            .or(self.q.front())
            .map_or(v, |e| e.1)
    }
}

/// Lockstep's state across periods: the rate in force (None until the
/// controller tells it), the one fixed on the command line, the period,
/// the inputs latched at the last tick.
struct Lockstep {
    rate: Option<f64>,
    fixed: f64,
    refused: f64,
    period: u64,
    last_tick: i32,
    packages_seen: u64,
    latched: Registers,
    latched_slider: f64,
}

impl Lockstep {
    fn new(rate_hz: Option<f64>, rtde: &Server) -> Self {
        let io = rtde.io();
        Self {
            rate: rate_hz,
            fixed: rate_hz.unwrap_or(0.0),
            refused: 0.0,
            period: 1,
            last_tick: io.inputs.input_int_registers[reg::IN_TICK],
            packages_seen: 0,
            latched: registers_of(&io.inputs),
            latched_slider: io.speed_slider,
        }
    }

    /// The inputs of this cycle: the latched ones, after waiting for the
    /// controller's next tick at a period boundary (serving requests
    /// meanwhile). None: no controller has told its rate yet.
    fn inputs(
        &mut self,
        stats: &mut LoopStats,
        frames: Option<&mut crate::frames::FrameThread>,
        sim: &mut Sim,
        ctx: &mut Ctx<'_>,
        rx: &mpsc::Receiver<Envelope>,
    ) -> Option<Registers> {
        let rtde = ctx.rtde;
        let told = sc::CONTROL_RATE.get(&rtde.io().inputs);
        let (rate, refusal) = lockstep_rate(self.rate, told);
        if let Some(e) = refusal
            && told != self.refused
        {
            tracing::error!("{e}");
            self.refused = told;
        }
        let Some(rate_hz) = rate else {
            // No controller yet: nothing to step for.
            let io = rtde.wait_io(self.packages_seen, Duration::from_millis(2));
            self.packages_seen = io.packages;
            return None;
        };
        if self.rate.is_none() {
            tracing::info!(rate_hz, "lockstep at the controller's rate");
            self.rate = Some(rate_hz);
        }
        if stats.steps >= sc::lockstep_period_end_cycle(self.period, rate_hz) {
            // The period's end: the state this tick's observation is built
            // from is the one the cameras show.
            if let Some(f) = frames {
                f.capture(sim, true);
            }
            let w0 = Instant::now();
            loop {
                let io = rtde.wait_io(self.packages_seen, Duration::from_millis(2));
                self.packages_seen = io.packages;
                let tick = io.inputs.input_int_registers[reg::IN_TICK];
                if tick != self.last_tick {
                    self.last_tick = tick;
                    self.latched = registers_of(&io.inputs);
                    self.latched_slider = io.speed_slider;
                    break;
                }
                serve_requests(rx, sim, ctx);
                if ctx.shared.shutdown.load(Ordering::Relaxed) {
                    break;
                }
            }
            stats.lockstep_wait += w0.elapsed().as_secs_f64();
            self.period += 1;
            sim.set_inputs(&self.latched);
            sim.set_speed_slider(self.latched_slider);
            sim.feed_tick();
        }
        Some(self.latched)
    }
}

/// The real-time and accelerated schedule: cycle `n` at `anchor + n · DT /
/// scale`, re-anchored (and counted) after a hiccup of more than 50 ms.
struct Pacer {
    anchor: (Instant, u64),
    realtime: bool,
    spin: Duration,
}

impl Pacer {
    fn wait(&mut self, scale: f64, stats: &mut LoopStats) {
        let (a_t, a_n) = self.anchor;
        let due = a_t + Duration::from_secs_f64((stats.steps - a_n) as f64 * DT / scale);
        let now = Instant::now();
        if due > now {
            if self.realtime {
                stats.spin += sleep_until_precise(due, self.spin);
            } else if due - now > Duration::from_micros(500) {
                sleep_until(due);
            }
        } else if now - due > Duration::from_millis(50) {
            stats.overruns += 1;
            self.anchor = (now, stats.steps);
        }
    }
}

/// Answers the sockets' requests waiting in `rx`.
fn serve_requests(rx: &mpsc::Receiver<Envelope>, sim: &mut Sim, ctx: &mut Ctx<'_>) {
    while let Ok(env) = rx.try_recv() {
        let r = handle(sim, ctx, env.req);
        let _ = env.reply.send(r);
    }
}

/// The snapshot thread when `--snapshots` and EGL allow it, with the first
/// pair requested.
fn start_snapshots(sim: &Sim, cfg: &RunConfig) -> Option<camera::SnapshotThread> {
    if !cfg.snapshots {
        tracing::info!("snapshots are off (--no-snapshots)");
        return None;
    }
    match camera::SnapshotThread::start(sim.model().clone()) {
        Ok(s) => {
            s.request(sim, &cfg.out_dir);
            Some(s)
        }
        Err(e) => {
            tracing::warn!("snapshots are OFF: offscreen rendering (EGL) is unavailable: {e}");
            None
        }
    }
}

/// SCHED_FIFO and mlockall when asked for and the loop runs in real time
/// (before any thread is spawned, so the RTDE streamers inherit it);
/// whether SCHED_FIFO was granted.
fn request_realtime(cfg: &RunConfig) -> bool {
    if cfg.rt_priority <= 0 {
        return false;
    }
    if matches!(cfg.time, TimeMode::Scaled { scale } if scale <= 1.0) {
        set_realtime(cfg.rt_priority)
    } else {
        tracing::warn!(
            "--rt-priority applies to real time only (an accelerated or lockstep loop never sleeps); ignored"
        );
        false
    }
}

/// The RTDE server, holding the state at robot time 0 before any client
/// can connect: a client that starts streaming before the first cycle is
/// published must not get an all-zero package (in real time that publish
/// comes 2 ms later).
fn serve_rtde(cfg: &RunConfig, sim: &Sim, clock: Arc<ManualClock>) -> anyhow::Result<Server> {
    let rtde = Server::bind(
        ServerConfig {
            bind: SocketAddr::new(cfg.host, cfg.rtde_port),
            ..Default::default()
        },
        clock,
    )?;
    let st = sim.state(0.0);
    let mut d = s2s_rtde::RobotState::default();
    fill_rtde(&mut d, &st, st.outputs.bits);
    let io = rtde.io();
    rtde.update(|s| {
        *s = d;
        io.apply_to(s);
    });
    Ok(rtde)
}

/// The script, dashboard and gripper sockets, each served by its thread;
/// their requests arrive on the returned channel.
fn serve_sockets(
    cfg: &RunConfig,
    rtde: &Server,
    shared: &Arc<Shared>,
) -> anyhow::Result<(Bound, mpsc::Receiver<Envelope>)> {
    let (tx, rx) = mpsc::channel::<Envelope>();
    let listen = |port: u16| TcpListener::bind(SocketAddr::new(cfg.host, port));
    let script_l = listen(cfg.script_port)?;
    let dash_l = listen(cfg.dashboard_port)?;
    let grip_l = listen(cfg.gripper_port)?;
    let bound = Bound {
        rtde: rtde.local_addr(),
        script: script_l.local_addr()?,
        dashboard: dash_l.local_addr()?,
        gripper: grip_l.local_addr()?,
    };
    script_socket::spawn(script_l, tx.clone(), shared.clone());
    dashboard::spawn(dash_l, tx.clone(), shared.clone());
    gripper_socket::spawn(grip_l, tx, shared.clone());
    Ok((bound, rx))
}

/// The log line and the one machine-readable line for scripts and tests.
fn announce(cfg: &RunConfig, bound: &Bound, calib_path: &std::path::Path) {
    let mode = match cfg.time {
        TimeMode::Scaled { scale: 1.0 } => "real time".to_string(),
        TimeMode::Scaled { scale } => format!("{scale}x real time"),
        TimeMode::Lockstep { rate_hz: Some(r) } => format!("lockstep at {r} Hz control periods"),
        TimeMode::Lockstep { rate_hz: None } => {
            "lockstep at the controller's control rate".to_string()
        }
    };
    tracing::info!(
        task = ?cfg.sim.task,
        seed = cfg.sim.seed,
        %mode,
        "s2s-hil-sim ready"
    );
    println!(
        "s2s-hil-sim ready rtde={} script={} dashboard={} gripper={} calibration={}",
        bound.rtde,
        bound.script,
        bound.dashboard,
        bound.gripper,
        calib_path.display()
    );
}

/// Runs the simulator until `duration` (if any) or a `sim quit`.
pub fn run(cfg: RunConfig) -> anyhow::Result<LoopStats> {
    let mut sim = Sim::new(cfg.sim.clone())?;
    std::fs::create_dir_all(&cfg.out_dir)?;
    let calib_path = cfg.out_dir.join("calibration.json");
    camera::write_calibration(&sim, &calib_path)?;
    tracing::info!(path = %calib_path.display(), "wrote camera calibration");
    let mut snapshotter = start_snapshots(&sim, &cfg);
    let fifo = request_realtime(&cfg);
    let clock = Arc::new(ManualClock::new(0));
    let rtde = serve_rtde(&cfg, &sim, clock.clone())?;
    let shared = Arc::new(Shared::default());
    let (bound, rx) = serve_sockets(&cfg, &rtde, &shared)?;
    announce(&cfg, &bound, &calib_path);

    let mut stats = LoopStats::default();
    let mut effects = NetEffects::default();
    let mut rtde_state = s2s_rtde::RobotState::default();
    let mut in_delay = DelayLine::<Registers>::new();
    let mut out_delay = DelayLine::<RobotState>::new();
    let mut lockstep = match cfg.time {
        TimeMode::Lockstep { rate_hz } => Some(Lockstep::new(rate_hz, &rtde)),
        TimeMode::Scaled { .. } => None,
    };
    let fixed_rate = lockstep.as_ref().map_or(0.0, |l| l.fixed);
    sim.set_speed_slider(rtde.io().speed_slider);
    let mut ctx = Ctx {
        rtde: &rtde,
        shared: &shared,
        effects: &mut effects,
        snapshotter: &mut snapshotter,
        out_dir: &cfg.out_dir,
        lockstep: lockstep.is_some(),
    };
    let mut frames = match &cfg.frames {
        Some(fc) => match crate::frames::FrameThread::start(sim.model().clone(), fc) {
            Ok(f) => {
                tracing::info!(cameras = ?fc.cameras, size = fc.size, namespace = %fc.namespace, "cameras on the bus");
                Some(f)
            }
            Err(e) => anyhow::bail!("--cameras: {e}"),
        },
        None => None,
    };
    let realtime = matches!(cfg.time, TimeMode::Scaled { scale } if scale <= 1.0);
    let mut pacer = Pacer {
        anchor: (Instant::now(), 0),
        realtime,
        spin: cfg
            .spin
            .unwrap_or(if fifo { DEFAULT_SPIN } else { Duration::ZERO }),
    };
    if realtime {
        // A normal-priority thread's timer wake-ups are otherwise deferred
        // by up to 50 µs to be coalesced (SCHED_FIFO threads have no slack).
        if let Err(e) = s2s_rt::set_timer_slack(1) {
            tracing::warn!("{e}");
        }
        tracing::info!(
            spin_us = pacer.spin.as_micros() as u64,
            direct_send = cfg.direct_send,
            "real-time cycle"
        );
    }
    loop {
        serve_requests(&rx, &mut sim, &mut ctx);
        if shared.shutdown.load(Ordering::Relaxed) {
            break;
        }
        if let Some(d) = cfg.duration
            && sim.time() >= d - 1e-9
        {
            break;
        }
        // Inputs, through the link's latency.
        let inputs = match &mut lockstep {
            Some(l) => match l.inputs(&mut stats, frames.as_mut(), &mut sim, &mut ctx, &rx) {
                Some(i) => i,
                None => continue,
            },
            None => {
                if let Some(f) = frames.as_mut() {
                    f.capture_if_due(&sim);
                }
                let io = rtde.io();
                sim.set_speed_slider(io.speed_slider);
                registers_of(&io.inputs)
            }
        };
        let inputs = in_delay.pass(sim.time(), inputs, ctx.effects.latency);
        sim.set_inputs(&inputs);

        let s0 = Instant::now();
        sim.step();
        let exec = s0.elapsed().as_secs_f64();
        stats.step_time += exec;
        stats.steps += 1;
        while let Some(e) = sim.events.pop_front() {
            tracing::warn!("{e}");
        }

        // Outputs, through the link's latency; the timestamp says when the
        // packet is sent.
        let now = sim.state(exec);
        let mut state = out_delay.pass(now.timestamp, now, ctx.effects.latency);
        state.timestamp = now.timestamp;
        fill_rtde(&mut rtde_state, &state, state.outputs.bits);
        sc::LOCKSTEP_RATE.set(&mut rtde_state, fixed_rate);
        let ns = sim.cycles() * (DT * 1e9) as u64;

        if !realtime {
            publish(&mut ctx, &clock, &rtde_state, ns, false);
        }

        // Pacing. In real time this step's state is published after the
        // sleep, at the wall instant of its timestamp (the end of its
        // cycle, as a UR sends the state it computed during a cycle): how
        // long the step took (contacts, IK) then never moves the send
        // instant. Accelerated and lockstep runs publish at once, as soon
        // as the step is done.
        if let TimeMode::Scaled { scale } = cfg.time {
            pacer.wait(scale, &mut stats);
        }
        if realtime {
            publish(&mut ctx, &clock, &rtde_state, ns, cfg.direct_send);
        }
    }
    if let Some(f) = &frames {
        tracing::info!(queued = f.queued, dropped = f.dropped, "camera frames");
    }
    tracing::info!(?stats, rtde = ?rtde.stats(), "s2s-hil-sim stopping");
    rtde.shutdown();
    Ok(stats)
}

/// SCHED_FIFO for the calling thread (and the threads it spawns later: the
/// RTDE acceptor, its connection and streamer threads) and mlockall
/// (`s2s-rt`); warns when not permitted. Returns whether SCHED_FIFO was
/// granted.
fn set_realtime(priority: i32) -> bool {
    let r = s2s_rt::apply(&s2s_rt::Request {
        fifo_priority: priority,
        mlockall: true,
        ..Default::default()
    });
    for w in &r.warnings {
        tracing::warn!("{w}; running without it");
    }
    if r.fifo {
        tracing::info!("physics thread runs SCHED_FIFO {priority}");
    }
    r.fifo
}

/// Sleeps until `due` on the monotonic clock (absolute deadline).
fn sleep_until(due: Instant) {
    let now = Instant::now();
    if due <= now {
        return;
    }
    let d = due - now;
    // clock_nanosleep(TIMER_ABSTIME) on CLOCK_MONOTONIC, which is what
    // Instant reads on Linux.
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    let total = ts.tv_nsec as u64 + d.as_nanos() as u64;
    ts.tv_sec += (total / 1_000_000_000) as libc::time_t;
    ts.tv_nsec = (total % 1_000_000_000) as libc::c_long;
    // SAFETY: ts is valid; a null remainder is allowed with TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// Publishes one cycle's RTDE state at robot time `ns` (unless RTDE is
/// stalled by `sim stall_rtde`). `send`: the packages due go out from this
/// thread, now (real time), instead of from the streamer threads.
fn publish(
    ctx: &mut Ctx<'_>,
    clock: &ManualClock,
    state: &s2s_rtde::RobotState,
    ns: u64,
    send: bool,
) {
    if ctx.effects.stall_until.is_some_and(|u| Instant::now() < u) {
        return;
    }
    ctx.effects.stall_until = None;
    // Clock and state change in one critical section, so a streamer that
    // sees the new time also sees the new state (otherwise the last sample
    // of a lockstep period could be lost).
    let io = ctx.rtde.io();
    let f = |s: &mut s2s_rtde::RobotState| {
        *s = *state;
        io.apply_to(s);
        clock.set_ns(ns);
    };
    if send {
        ctx.rtde.update_and_send(f);
        // A client woken on this CPU reads its package now rather than
        // after the next step (measured: lower median under CFS).
        std::thread::yield_now();
    } else {
        ctx.rtde.update(f);
    }
}

/// Sleeps until `spin` before `due`, then spins (re-reading the monotonic
/// clock) until `due`: a timer wake-up is late by tens of µs (more on a
/// virtual machine whose idle vCPU halts), a spin is not. Costs `spin` of
/// CPU per cycle (`spin` / 2 ms of one core). Returns the time spun.
fn sleep_until_precise(due: Instant, spin: Duration) -> Duration {
    if let Some(early) = due.checked_sub(spin) {
        sleep_until(early);
    }
    let s0 = Instant::now();
    while Instant::now() < due {
        std::hint::spin_loop();
    }
    s0.elapsed()
}

fn handle(sim: &mut Sim, ctx: &mut Ctx<'_>, req: Request) -> Result<String, String> {
    match req {
        Request::Dashboard(line) => Ok(dashboard::execute(sim, ctx, &line)),
        Request::Gripper(line) => gripper_socket::execute(sim, &line),
        Request::Script(text) => match ServoProgram::parse(&text) {
            Ok(mut p) => {
                p.watchdog_in_robot_time = !ctx.lockstep;
                match sim.start_program(p) {
                    Ok(()) => {
                        tracing::info!("script port: s2s-servo v2 program started");
                        Ok("s2s-hil-sim: s2s-servo v2 program started".into())
                    }
                    Err(e) => {
                        tracing::warn!("script port: program loaded but not started: {e}");
                        Ok(format!("s2s-hil-sim: program loaded but not started: {e}"))
                    }
                }
            }
            Err(e) => {
                tracing::warn!("script port: {e}");
                Err(format!("s2s-hil-sim: {e}"))
            }
        },
    }
}

/// Raises an injected protective stop (dashboard `sim protective_stop`).
pub fn inject_protective_stop(sim: &mut Sim) {
    sim.protective_stop(StopCause::Injected);
}

#[cfg(test)]
mod tests {
    use super::{DelayLine, HISTORY, lockstep_rate};

    #[test]
    fn the_delay_line_delivers_the_newest_value_old_enough() {
        let mut d = DelayLine::new();
        // No latency: the value itself.
        assert_eq!(d.pass(0.0, 0, 0.0), 0);
        // 5 ms latency on 2 ms cycles: while nothing is 5 ms old, the oldest.
        assert_eq!(d.pass(0.002, 1, 0.005), 0);
        assert_eq!(d.pass(0.004, 2, 0.005), 0);
        assert_eq!(d.pass(0.006, 3, 0.005), 0);
        assert_eq!(d.pass(0.008, 4, 0.005), 1);
        assert_eq!(d.pass(0.010, 5, 0.005), 2);
        // Latency off again: no freeze, the newest at once.
        assert_eq!(d.pass(0.012, 5, 0.0), 5);
        // The history is bounded.
        for i in 0..2 * HISTORY {
            d.pass(0.014 + i as f64 * 0.002, 6 + i, 0.0);
        }
        assert_eq!(d.q.len(), HISTORY);
    }

    #[test]
    fn lockstep_takes_the_controllers_rate_and_keeps_a_fixed_one() {
        // No rate of its own: nothing until the controller tells one.
        assert_eq!(lockstep_rate(None, 0.0), (None, None));
        assert_eq!(lockstep_rate(None, f64::NAN), (None, None));
        assert_eq!(lockstep_rate(None, 7.5), (Some(7.5), None));
        // A fixed rate: kept; a controller that says the same is fine, a
        // silent one (a robot's client, an old controller) too.
        assert_eq!(lockstep_rate(Some(25.0), 0.0), (Some(25.0), None));
        assert_eq!(lockstep_rate(Some(7.5), 7.5), (Some(7.5), None));
        // One that contradicts it is refused, naming both.
        let (r, e) = lockstep_rate(Some(10.0), 7.5);
        assert_eq!(r, Some(10.0));
        let e = e.unwrap();
        assert!(e.contains("10 Hz") && e.contains("7.5 Hz"), "{e}");
    }
}
