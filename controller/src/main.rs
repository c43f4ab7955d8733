//! `s2s-controller` binary: `run` the loop, or talk to a running one with `ctl`.
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use iceoryx2::prelude::*;

use s2s_controller::clock::MonotonicClock;
use s2s_controller::config::{self, ClockMode, Config};
use s2s_controller::core::CoreParams;
use s2s_controller::io::ColdIo;
use s2s_controller::operator::{self, OperatorPolicy};
use s2s_controller::rt;
use s2s_controller::rtde_io::RtdeRobot;
use s2s_controller::runner::{Runner, RunnerParams};
use s2s_controller::shm_bus::ShmBus;
use s2s_shm::{
    Command, CommandKind, CommandRefusal, CommandSource, ControllerState, ControllerStatus,
    PendingRequest, StatusFlags, services,
};

#[derive(Parser)]
#[command(
    name = "s2s-controller",
    version,
    about = "The 7.5 Hz loop that moves (and keeps safe) the UR3e"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the controller.
    Run {
        /// Config file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// Override the config's namespace.
        #[arg(long)]
        namespace: Option<String>,
        /// Override robot.host.
        #[arg(long)]
        host: Option<String>,
        /// Override robot.rtde_port / script_port / dashboard_port (tests).
        #[arg(long, num_args = 3, value_names = ["RTDE", "SCRIPT", "DASHBOARD"])]
        ports: Option<Vec<u16>>,
        /// Stop after this many ticks (tests, benchmarks).
        #[arg(long)]
        ticks: Option<u64>,
    },
    /// Validate a config file and print it.
    CheckConfig {
        /// Config file (TOML).
        #[arg(long, short)]
        config: PathBuf,
    },
    /// Operator commands to a running controller.
    Ctl {
        /// Namespace of the controller (default: from --config, else "s2s").
        #[arg(long)]
        namespace: Option<String>,
        /// Read the namespace and the operator socket from this config.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// The controller's operator socket (default: from --config, else
        /// /tmp/s2s-controller-<namespace>.sock).
        #[arg(long)]
        socket: Option<String>,
        /// How long to wait for the controller's answer, s.
        #[arg(long, default_value_t = 3.0)]
        timeout: f64,
        #[command(subcommand)]
        what: CtlCmd,
    },
}

#[derive(Subcommand, Clone, Copy)]
enum CtlCmd {
    /// Print the controller status.
    Status,
    /// Clear a fault (after its cause is gone): unlock/replay, re-seed, hold.
    ClearFault,
    /// Move home (no new episode).
    Home,
    /// Reset the episode: home, scene reset, new episode id.
    Reset,
    /// Stop motion and the robot program (latched until clear-fault).
    Stop,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() {
    // SAFETY: the handler only stores to an atomic (async-signal-safe).
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
    }
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    set_log_level_from_env_or(LogLevel::Warn);
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Run {
            config,
            namespace,
            host,
            ports,
            ticks,
        } => {
            let mut c = Config::load(&config)?;
            if let Some(ns) = namespace {
                c.namespace = ns;
            }
            if let Some(h) = host {
                c.robot.host = h;
            }
            if let Some(p) = ports {
                c.robot.rtde_port = p[0];
                c.robot.script_port = p[1];
                c.robot.dashboard_port = p[2];
            }
            c.validate()
                .context("config after command-line overrides")?;
            run(c, ticks)
        }
        Cmd::CheckConfig { config } => {
            let c = Config::load(&config)?;
            println!("{c:#?}");
            for w in c.warnings() {
                println!("warning: {w}");
            }
            Ok(())
        }
        Cmd::Ctl {
            namespace,
            config,
            socket,
            timeout,
            what,
        } => {
            let file = config.map(|p| Config::load(&p)).transpose()?;
            let ns = match (namespace, &file) {
                (Some(ns), _) => ns,
                (None, Some(c)) => c.namespace.clone(),
                (None, None) => services::DEFAULT_NAMESPACE.to_string(),
            };
            let socket = match (socket, &file) {
                (Some(s), _) => s,
                (None, Some(c)) if !c.operator.socket.is_empty() => c.operator.socket.clone(),
                _ => config::default_operator_socket(&ns),
            };
            ctl(&ns, &socket, what, Duration::from_secs_f64(timeout))
        }
    }
}

fn run(mut c: Config, ticks: Option<u64>) -> anyhow::Result<()> {
    install_signal_handlers();
    let shm_cfg = services::config(None);
    let bus = ShmBus::open(&shm_cfg, &c.namespace).context("open iceoryx2 services")?;
    tracing::info!(namespace = %c.namespace, "iceoryx2 services open");

    let mut robot = loop {
        match RtdeRobot::connect(&c) {
            Ok(r) => break r,
            Err(e) => {
                tracing::warn!("{e}; retrying in 1 s");
                if STOP.load(Ordering::SeqCst) {
                    return Ok(());
                }
                std::thread::sleep(Duration::from_secs(1));
            }
        }
    };
    tracing::info!(host = %c.robot.host, "RTDE connected");
    // The time base: derived from (or checked against) the rate of the
    // robot's timestamp; lockstep robot time only moves with our ticks.
    let observed = if c.timing.clock == ClockMode::Lockstep {
        None
    } else {
        robot.measure_time_scale(
            Duration::from_millis(500),
            Duration::from_secs_f64(c.robot.startup_timeout),
        )
    };
    let k = config::resolve_time_scale(&c.timing, observed)?;
    tracing::info!(
        clock = ?c.timing.clock,
        time_scale = k,
        observed = ?observed,
        configured = ?c.timing.time_scale,
        "time base"
    );
    c.timing.time_scale = Some(k);
    robot.set_time_scale(k);
    if c.robot.upload_program {
        robot.upload_program().context("upload the servo program")?;
        tracing::info!(port = c.robot.script_port, "servo program uploaded");
    }

    let rep = rt::apply(&c.realtime);
    for w in &rep.warnings {
        tracing::warn!("realtime: {w} — continuing without it");
    }
    tracing::info!(
        fifo = rep.fifo,
        mlockall = rep.mlockall,
        affinity = rep.affinity,
        "realtime settings"
    );

    let clock = MonotonicClock {
        spin_ns: (c.timing.spin * 1e9) as u64,
    };
    for w in c.warnings() {
        tracing::warn!("{w}");
    }
    let mut runner = Runner::new(
        CoreParams::from_config(&c),
        RunnerParams::from_config(&c),
        robot,
        bus,
        clock,
    );
    let (link, peer) = operator::channel();
    let sock = c.operator_socket();
    operator::serve(
        &sock,
        c.operator.group,
        OperatorPolicy {
            uids: c.operator_uids(),
            gids: c.operator.gids.clone(),
        },
        peer,
        // Long enough for a tick in lockstep with a slow learner.
        Duration::from_secs_f64(2.0 / c.timing.rate_hz + c.timing.lockstep_action_timeout + 1.0),
    )
    .context("operator socket (operator.socket)")?;
    runner.set_operator(link);
    tracing::info!(socket = %sock, uids = ?c.operator_uids(), gids = ?c.operator.gids, "operator socket");

    // systemd: READY now, WATCHDOG from a thread while the loop ticks.
    let tick_count = Arc::new(AtomicU64::new(0));
    if rt::sd_notify("READY=1") {
        tracing::info!("sd_notify READY");
    }
    if let Some(iv) = rt::watchdog_interval() {
        let tc = tick_count.clone();
        let period = Duration::from_secs_f64(1.0 / c.timing.rate_hz);
        std::thread::Builder::new()
            .name("sd-watchdog".into())
            .spawn(move || {
                let mut last = 0;
                let mut last_change = Instant::now();
                loop {
                    std::thread::sleep(iv / 3);
                    let now = tc.load(Ordering::Relaxed);
                    if now != last {
                        last = now;
                        last_change = Instant::now();
                    }
                    // Robot-clock modes may legitimately pause; a stuck wall loop does not.
                    if last_change.elapsed() < iv.max(period * 4) {
                        rt::sd_notify("WATCHDOG=1");
                    }
                }
            })?;
    }

    let stop_after = ticks.unwrap_or(u64::MAX);
    let tc = tick_count.clone();
    let lockstep = c.timing.clock == ClockMode::Lockstep;
    let rate_hz = c.timing.rate_hz;
    let refused = runner.run(&STOP, |_, snap| {
        let n = tc.fetch_add(1, Ordering::Relaxed) + 1;
        // A lockstep simulator that fixed a rate of its own must run ours.
        if lockstep && let Err(e) = config::check_lockstep_rate(rate_hz, snap.lockstep_rate_hz) {
            return std::ops::ControlFlow::Break(Some(e));
        }
        if n >= stop_after {
            return std::ops::ControlFlow::Break(None);
        }
        std::ops::ControlFlow::Continue(())
    });
    let _ = std::fs::remove_file(&sock);
    // Safe state first: hold where it is, then report.
    if let Err(e) = runner.stop() {
        tracing::error!("could not command hold on the way out: {e}");
    }
    let k = runner.core.counters();
    tracing::info!(
        ticks = k.ticks,
        missed = k.missed_periods,
        holds = k.holds,
        faults = k.faults,
        late_p50_us = runner.late.percentile(50.0) as f64 / 1e3,
        late_p99_us = runner.late.percentile(99.0) as f64 / 1e3,
        late_max_us = runner.late.max() as f64 / 1e3,
        cycle_p99_us = runner.cycle.percentile(99.0) as f64 / 1e3,
        "controller stopped"
    );
    let _ = rt::sd_notify("STOPPING=1");
    if let Some(Some(e)) = refused {
        return Err(e.into());
    }
    Ok(())
}

fn print_status(s: &ControllerStatus) {
    let state = u8::try_from(s.state)
        .ok()
        .and_then(ControllerState::from_u8);
    println!("state:            {state:?}");
    println!("faults:           {:?}", s.faults());
    println!(
        "pending request:  {}",
        match s.pending() {
            Some(PendingRequest::None) if s.status().contains(StatusFlags::REQUEST_PENDING) => {
                "handed to the worker thread".to_string()
            }
            Some(PendingRequest::None) => "none".to_string(),
            Some(p) => format!("{p:?} (running on the worker thread; ticks continue)"),
            None => format!("unknown ({})", s.pending_request),
        }
    );
    println!(
        "episode:          {} step {} / {}",
        s.episode_id, s.episode_step, s.max_episode_steps
    );
    println!(
        "ticks:            {} (missed periods {}, holds {}, faults {}, stale actions {})",
        s.ticks, s.missed_periods, s.holds, s.faults, s.stale_actions
    );
    println!(
        "rate:             {} Hz, action deadline {} s",
        s.rate_hz, s.action_deadline_s
    );
    println!(
        "step_max:         axis {:?} m, norm {} m, mode {}",
        s.step_max_axis,
        s.step_max_norm,
        if s.step_mode == 0 { "clamp" } else { "reject" }
    );
    println!(
        "box:              {:?} … {:?}, z_min {}",
        s.box_min, s.box_max, s.z_min
    );
    println!(
        "gripper:          {} … {} m, ≤ {} m/tick",
        s.gripper_min, s.gripper_max, s.gripper_step_max
    );
    println!(
        "reach:            ρ ≥ {} m, stretch ≤ {} m; pose watch margin {} m; home TCP {:?}",
        s.reach_min_radius, s.reach_max, s.watch_margin, s.home_xyz
    );
    println!(
        "learner clear:    {}{}",
        s.allow_learner_clear == 1,
        if s.status().contains(StatusFlags::OPERATOR_REQUIRED) {
            " (the current fault needs the operator)"
        } else {
            ""
        }
    );
    println!(
        "wake lateness:    p99 {:.1} µs, max {:.1} µs",
        s.late_p99_ns as f64 / 1e3,
        s.late_max_ns as f64 / 1e3
    );
    println!(
        "commands:         {} accepted, {} refused",
        s.commands_accepted, s.commands_refused
    );
}

fn latest_status(
    sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, ControllerStatus, ()>,
    until: Instant,
) -> Option<ControllerStatus> {
    loop {
        let mut last = None;
        while let Ok(Some(s)) = sub.receive() {
            last = Some(*s);
        }
        if last.is_some() || Instant::now() > until {
            return last;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn ctl(ns: &str, socket: &str, what: CtlCmd, timeout: Duration) -> anyhow::Result<()> {
    let cfg = services::config(None);
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .context("iceoryx2 node")?;
    let status = services::status(&node, ns)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("status subscriber: {e:?}"))?;
    let kind = match what {
        CtlCmd::Status => {
            let Some(st) = latest_status(&status, Instant::now() + timeout) else {
                bail!(
                    "no controller status on namespace {ns:?} within {timeout:?} (is s2s-controller running?)"
                );
            };
            print_status(&st);
            return Ok(());
        }
        CtlCmd::ClearFault => CommandKind::ClearFault,
        CtlCmd::Home => CommandKind::Home,
        CtlCmd::Reset => CommandKind::ResetEpisode,
        CtlCmd::Stop => CommandKind::Stop,
    };
    // Unique per sender: pid and time.
    let seq = ((std::process::id() as u64) << 32)
        | (std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_micros() as u64)
            .unwrap_or(1)
            & 0xffff_ffff);
    let print_after =
        |status: &iceoryx2::port::subscriber::Subscriber<ipc::Service, ControllerStatus, ()>| {
            if let Some(s) = latest_status(status, Instant::now() + Duration::from_millis(500)) {
                print_status(&s);
            }
        };
    match operator::send(socket, seq, kind, timeout) {
        Ok(r) if r.accepted => {
            println!("{kind:?}: accepted ({})", r.line);
            print_after(&status);
            return Ok(());
        }
        Ok(r)
            if r.reason == CommandRefusal::NotOperator as u32
                && kind != CommandKind::ClearFault =>
        {
            eprintln!(
                "{kind:?}: not an operator on {socket} ({}); sending it on the learner channel",
                r.line
            );
        }
        Ok(r) => {
            print_after(&status);
            bail!("{kind:?}: refused by the controller: {}", r.line);
        }
        Err(e) if kind == CommandKind::ClearFault => {
            bail!("{kind:?} needs the operator socket: {e}");
        }
        Err(e) => {
            eprintln!("{kind:?}: {e}; sending it on the learner channel");
        }
    }
    // Home, reset and stop are a learner's to ask for too.
    let results = services::command_result(&node, ns)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("command result subscriber: {e:?}"))?;
    let publisher = services::command(&node, ns)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("command publisher: {e:?}"))?;
    publisher
        .send_copy(Command::new(seq, kind, CommandSource::Learner))
        .map_err(|e| anyhow::anyhow!("send command: {e:?}"))?;
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        while let Ok(Some(r)) = results.receive() {
            if r.seq != seq {
                continue;
            }
            let line = operator::format_result(&r);
            if r.accepted == 1 {
                println!("{kind:?}: accepted ({line})");
                print_after(&status);
                return Ok(());
            }
            print_after(&status);
            bail!("{kind:?}: refused by the controller: {line}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    bail!("{kind:?}: no answer from the controller within {timeout:?}")
}
