//! Server building blocks: an RTDE controller endpoint for a simulator.
//!
//! [`Server::bind`] listens on a port and serves any number of clients
//! (each on its own reader and streamer thread):
//! - protocol v2 only (`V` with another version is answered "not accepted");
//!   `v` may be asked any number of times; trailing commas are tolerated;
//! - per-connection output recipes (several, each at its own frequency) and
//!   input recipes; `NOT_FOUND` for unknown names, `IN_USE` for inputs owned
//!   by another connection (ownership is per connection and reusable across
//!   that connection's recipes; released when it closes);
//! - a frequency ≤ 0, non-finite or above [`ServerConfig::max_frequency`] is
//!   refused with recipe id 0 and a log line;
//! - outputs are encoded from the shared [`RobotState`] the simulator updates
//!   ([`Server::update`] / [`Server::publish`]), input registers read as
//!   outputs from the shared [`IoState`];
//! - input packages are applied to the shared [`IoState`] (mask semantics of
//!   digital/analog outputs and the speed slider included) and mirrored into
//!   the robot state; [`Server::wait_io`] lets a lockstep simulator block
//!   until the controller wrote something;
//! - time comes from an injectable [`Clock`]: [`WallClock`] for real time,
//!   [`ManualClock`] for simulated time (accelerated or lockstep — the
//!   simulator sets the clock, then publishes; each publish wakes the
//!   streamers, which send whatever is due, skipping whole periods when late,
//!   never bursting);
//! - [`Server::update_and_send`] sends what is due from the publishing
//!   thread itself, without blocking (a real-time simulator at its cycle
//!   boundary: no wake-up of another thread between the publish and the
//!   send), and wakes the streamers only for what it could not send;
//! - malformed input closes only the offending connection.
//!
//! ```
//! use std::sync::Arc;
//! use s2s_rtde::server::{ManualClock, Server, ServerConfig};
//!
//! let clock = Arc::new(ManualClock::new(0));
//! let mut cfg = ServerConfig::default();
//! cfg.bind = "127.0.0.1:0".parse().unwrap();
//! let server = Server::bind(cfg, clock.clone()).unwrap();
//! // simulator loop: step physics, then publish the state at the new time
//! server.step(&clock, 2_000_000, |s| {
//!     s.timestamp = 0.002;
//!     s.actual_q = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];
//! });
//! let io = server.io(); // what the controller wrote
//! let _mode = io.inputs.input_int_registers[25];
//! ```

use std::collections::HashMap;
use std::io::{self, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, SockRef, Socket, TcpKeepalive, Type};

use crate::codec::{
    ControllerVersion, FrameBuffer, FrameError, MAX_FRAME_LEN, PROTOCOL_VERSION, ProtocolError,
    RTDE_PORT, Reply, Request, TypeList,
};
use crate::recipe::{InputRecipe, OutputRecipe};
use crate::vars::{InputState, InputVar, OutputVar, RobotState, StdInput};

pub use crate::clock::Now;

/// The server's time source: a monotonic reading ([`Now`]) that streamer
/// threads share, and, where known, how far away a time is in wall time.
pub trait Clock: Now + Send + Sync + 'static {
    /// How long to sleep in wall time until the clock reads `until_ns`, if
    /// known (a wall clock knows; a simulated clock does not and returns
    /// `None`: streamers then wake on each publish, or after
    /// [`ServerConfig::poll_interval`]).
    fn wall_until(&self, until_ns: u64) -> Option<Duration> {
        let _ = until_ns;
        None
    }
}

/// The monotonic wall clock (origin: creation).
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    origin: Instant,
}

impl Default for WallClock {
    fn default() -> Self {
        WallClock {
            origin: Instant::now(),
        }
    }
}

impl Now for WallClock {
    fn now_ns(&self) -> u64 {
        self.origin.elapsed().as_nanos() as u64
    }
}

impl Clock for WallClock {
    fn wall_until(&self, until_ns: u64) -> Option<Duration> {
        Some(Duration::from_nanos(until_ns.saturating_sub(self.now_ns())))
    }
}

/// A clock the simulator sets (simulated time: real-time, accelerated or
/// lockstep).
#[derive(Debug, Default)]
pub struct ManualClock {
    ns: AtomicU64,
}

impl ManualClock {
    /// A clock reading `ns`.
    pub fn new(ns: u64) -> Self {
        ManualClock {
            ns: AtomicU64::new(ns),
        }
    }
    /// Sets the time. It may go backwards (a simulator resetting its time):
    /// the streamers then restart their schedules from the new time.
    pub fn set_ns(&self, ns: u64) {
        self.ns.store(ns, Ordering::Release);
    }
    /// Advances the time.
    pub fn advance_ns(&self, dt: u64) {
        self.ns.fetch_add(dt, Ordering::AcqRel);
    }
}

impl Now for ManualClock {
    fn now_ns(&self) -> u64 {
        self.ns.load(Ordering::Acquire)
    }
}

impl Clock for ManualClock {}

/// Server settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerConfig {
    /// Address to listen on (`0.0.0.0:30004`).
    pub bind: SocketAddr,
    /// Answer to `v`.
    pub controller_version: ControllerVersion,
    /// Highest output frequency accepted, Hz (500 for e-Series).
    pub max_frequency: f64,
    /// Connections beyond this are closed at once.
    pub max_clients: usize,
    /// Answer `IN_USE` for input registers 0..23 (as when a fieldbus/PLC
    /// owns them). Off by default.
    pub fieldbus_registers_in_use: bool,
    /// With a clock that cannot say how long to sleep ([`ManualClock`]),
    /// streamers re-check it at least this often even without publishes.
    pub poll_interval: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            bind: SocketAddr::from(([0, 0, 0, 0], RTDE_PORT)),
            controller_version: ControllerVersion {
                major: 5,
                minor: 15,
                bugfix: 0,
                build: 12345,
            },
            max_frequency: 500.0,
            max_clients: 16,
            fieldbus_registers_in_use: false,
            poll_interval: Duration::from_millis(5),
        }
    }
}

/// Binding the listening socket failed.
#[derive(Debug, thiserror::Error)]
#[error("cannot listen on {addr}: {source}")]
pub struct ServerBindError {
    /// The address.
    pub addr: SocketAddr,
    /// Why.
    pub source: io::Error,
}

/// The I/O state the clients write: raw inputs plus their effect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IoState {
    /// Last value of every input variable as written by any client.
    pub inputs: InputState,
    /// Standard digital outputs 0..7 after masks.
    pub standard_digital_outputs: u8,
    /// Configurable digital outputs 0..7 after masks.
    pub configurable_digital_outputs: u8,
    /// Tool digital outputs 0..1 after masks.
    pub tool_digital_outputs: u8,
    /// Speed slider fraction in effect (set when a package has mask bit 0).
    pub speed_slider: f64,
    /// Standard analog outputs 0/1 in effect (after `standard_analog_output_mask`).
    pub analog_outputs: [f64; 2],
    /// Input packages applied so far (all clients).
    pub packages: u64,
    /// Server clock time (ns) of the last input package that wrote each
    /// `input_int_register_N`; 0 = never (or at clock time 0). For emulating
    /// `rtde_set_watchdog` (it watches updates, not value changes).
    pub int_register_write_ns: [u64; crate::vars::REGISTER_COUNT],
    /// Server clock time (ns) of the last input package (any client).
    pub last_package_ns: u64,
}

impl Default for IoState {
    fn default() -> Self {
        IoState {
            inputs: InputState::default(),
            standard_digital_outputs: 0,
            configurable_digital_outputs: 0,
            tool_digital_outputs: 0,
            speed_slider: 1.0,
            analog_outputs: [0.0; 2],
            packages: 0,
            int_register_write_ns: [0; crate::vars::REGISTER_COUNT],
            last_package_ns: 0,
        }
    }
}

impl IoState {
    /// The `actual_digital_output_bits` layout: standard 0..7,
    /// configurable 8..15, tool 16..17.
    pub fn digital_output_bits(&self) -> u64 {
        self.standard_digital_outputs as u64
            | (self.configurable_digital_outputs as u64) << 8
            | ((self.tool_digital_outputs & 3) as u64) << 16
    }

    /// Mirrors the I/O into a robot state: input registers (read as
    /// outputs), `actual_digital_output_bits`, `target_speed_fraction`,
    /// `standard_analog_output0/1`. The server does this on every input
    /// package; call it yourself if you replace the whole state.
    pub fn apply_to(&self, s: &mut RobotState) {
        s.input_int_registers = self.inputs.input_int_registers;
        s.input_double_registers = self.inputs.input_double_registers;
        s.input_bit_registers = self.inputs.input_bit_registers;
        s.actual_digital_output_bits = self.digital_output_bits();
        s.target_speed_fraction = self.speed_slider;
        s.standard_analog_output0 = self.analog_outputs[0];
        s.standard_analog_output1 = self.analog_outputs[1];
    }

    /// Applies one input package's effects (after its fields were written
    /// into `inputs`).
    fn apply_masks(&mut self, vars: &[InputVar]) {
        let has = |v: StdInput| vars.contains(&InputVar::Std(v));
        let i = &self.inputs;
        let merge = |cur: u8, mask: u8, val: u8| (cur & !mask) | (val & mask);
        if has(StdInput::standard_digital_output_mask) {
            self.standard_digital_outputs = merge(
                self.standard_digital_outputs,
                i.standard_digital_output_mask,
                i.standard_digital_output,
            );
        }
        if has(StdInput::configurable_digital_output_mask) {
            self.configurable_digital_outputs = merge(
                self.configurable_digital_outputs,
                i.configurable_digital_output_mask,
                i.configurable_digital_output,
            );
        }
        if has(StdInput::tool_digital_output_mask) {
            self.tool_digital_outputs = merge(
                self.tool_digital_outputs,
                i.tool_digital_output_mask,
                i.tool_digital_output,
            ) & 3;
        }
        if has(StdInput::speed_slider_mask) && i.speed_slider_mask & 1 == 1 {
            self.speed_slider = i.speed_slider_fraction.clamp(0.0, 1.0);
        }
        if has(StdInput::standard_analog_output_mask) {
            if i.standard_analog_output_mask & 1 != 0 {
                self.analog_outputs[0] = i.standard_analog_output_0;
            }
            if i.standard_analog_output_mask & 2 != 0 {
                self.analog_outputs[1] = i.standard_analog_output_1;
            }
        }
    }
}

/// Counters of a [`Server`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ServerStats {
    /// Connections accepted.
    pub accepted: u64,
    /// Connections open now.
    pub active: usize,
    /// Connections closed for malformed input.
    pub protocol_errors: u64,
    /// Data packages sent.
    pub packets_sent: u64,
    /// Output periods skipped because a streamer was late.
    pub periods_skipped: u64,
    /// Input packages applied.
    pub inputs_applied: u64,
}

struct RobotSlot {
    state: RobotState,
    generation: u64,
}

struct Inner {
    cfg: ServerConfig,
    clock: Arc<dyn Clock>,
    robot: Mutex<RobotSlot>,
    robot_cv: Condvar,
    io: Mutex<IoState>,
    io_cv: Condvar,
    owners: Mutex<HashMap<InputVar, u64>>,
    conns: Mutex<HashMap<u64, TcpStream>>,
    /// The open connections, for [`Server::update_and_send`].
    live: Mutex<Vec<Arc<Conn>>>,
    stop: AtomicBool,
    next_conn: AtomicU64,
    accepted: AtomicU64,
    active: AtomicUsize,
    protocol_errors: AtomicU64,
    packets_sent: AtomicU64,
    periods_skipped: AtomicU64,
    inputs_applied: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// An RTDE server (the controller side), for a simulator or a test.
pub struct Server {
    inner: Arc<Inner>,
    addr: SocketAddr,
    acceptor: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Server {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server").field("addr", &self.addr).finish()
    }
}

impl Server {
    /// Binds `cfg.bind` and starts accepting clients on a thread.
    pub fn bind(cfg: ServerConfig, clock: Arc<dyn Clock>) -> Result<Server, ServerBindError> {
        let addr = cfg.bind;
        let err = |source| ServerBindError { addr, source };
        let sock = Socket::new(Domain::for_address(addr), Type::STREAM, Some(Protocol::TCP))
            .map_err(err)?;
        sock.set_reuse_address(true).map_err(err)?;
        sock.bind(&addr.into()).map_err(err)?;
        sock.listen(16).map_err(err)?;
        let listener: TcpListener = sock.into();
        listener.set_nonblocking(true).map_err(err)?;
        let local = listener.local_addr().map_err(err)?;
        let inner = Arc::new(Inner {
            cfg,
            clock,
            robot: Mutex::new(RobotSlot {
                state: RobotState::default(),
                generation: 0,
            }),
            robot_cv: Condvar::new(),
            io: Mutex::new(IoState::default()),
            io_cv: Condvar::new(),
            owners: Mutex::new(HashMap::new()),
            conns: Mutex::new(HashMap::new()),
            live: Mutex::new(Vec::new()),
            stop: AtomicBool::new(false),
            next_conn: AtomicU64::new(1),
            accepted: AtomicU64::new(0),
            active: AtomicUsize::new(0),
            protocol_errors: AtomicU64::new(0),
            packets_sent: AtomicU64::new(0),
            periods_skipped: AtomicU64::new(0),
            inputs_applied: AtomicU64::new(0),
        });
        let inn = inner.clone();
        let acceptor = std::thread::Builder::new()
            .name("rtde-accept".into())
            .spawn(move || accept_loop(inn, listener))
            .map_err(err)?;
        tracing::info!(target: "s2s_rtde::server", %local, "RTDE server listening");
        Ok(Server {
            inner,
            addr: local,
            acceptor: Some(acceptor),
        })
    }

    /// The address actually bound (port 0 resolved).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The clock the server streams by.
    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.inner.clock
    }

    /// Changes the robot state in place and wakes the streamers.
    pub fn update<R>(&self, f: impl FnOnce(&mut RobotState) -> R) -> R {
        let r = {
            let mut g = lock(&self.inner.robot);
            let r = f(&mut g.state);
            g.generation += 1;
            r
        };
        self.inner.robot_cv.notify_all();
        r
    }

    /// Like [`Server::update`], then sends every data package now due from
    /// the calling thread instead of waking the streamer threads: for a
    /// simulator in real time, so that a package leaves at the instant the
    /// caller publishes (a precise cycle boundary) rather than after another
    /// thread's wake-up (tens of µs, more on a virtual machine). Returns the
    /// closure's result.
    ///
    /// Never blocks on a client: a connection whose writer is busy (a reply
    /// being written, its streamer sending) or whose send buffer is full is
    /// left to its streamer, which is woken only then. On Linux only (the
    /// non-blocking send); elsewhere it is [`Server::update`].
    pub fn update_and_send<R>(&self, f: impl FnOnce(&mut RobotState) -> R) -> R {
        let r = {
            let mut g = lock(&self.inner.robot);
            let r = f(&mut g.state);
            g.generation += 1;
            r
        };
        if !send_due_now(&self.inner) {
            self.inner.robot_cv.notify_all();
        }
        r
    }

    /// One simulator step in simulated time: changes the state, *then* sets
    /// the clock to `now_ns`, then wakes the streamers — so a package due at
    /// `now_ns` always carries this step's state.
    pub fn step<R>(
        &self,
        clock: &ManualClock,
        now_ns: u64,
        f: impl FnOnce(&mut RobotState) -> R,
    ) -> R {
        let r = {
            let mut g = lock(&self.inner.robot);
            let r = f(&mut g.state);
            g.generation += 1;
            clock.set_ns(now_ns);
            r
        };
        self.inner.robot_cv.notify_all();
        r
    }

    /// Wakes the streamers (after changing the clock by hand).
    pub fn notify(&self) {
        lock(&self.inner.robot).generation += 1;
        self.inner.robot_cv.notify_all();
    }

    /// Replaces the whole robot state (then mirrors the I/O into it, see
    /// [`IoState::apply_to`]) and wakes the streamers.
    pub fn publish(&self, state: &RobotState) {
        let io = *lock(&self.inner.io);
        self.update(|s| {
            *s = *state;
            io.apply_to(s);
        });
    }

    /// A copy of the current robot state.
    pub fn robot_state(&self) -> RobotState {
        lock(&self.inner.robot).state
    }

    /// A copy of the current I/O state.
    pub fn io(&self) -> IoState {
        *lock(&self.inner.io)
    }

    /// Blocks until more than `after_packages` input packages have been
    /// applied (see [`IoState::packages`]) or `timeout` passes; returns the
    /// I/O state either way.
    pub fn wait_io(&self, after_packages: u64, timeout: Duration) -> IoState {
        let deadline = Instant::now() + timeout;
        let mut g = lock(&self.inner.io);
        while g.packages <= after_packages && !self.inner.stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            g = match self.inner.io_cv.wait_timeout(g, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
        *g
    }

    /// Changes the I/O state (e.g. reset registers between episodes).
    pub fn update_io<R>(&self, f: impl FnOnce(&mut IoState) -> R) -> R {
        let r = f(&mut lock(&self.inner.io));
        self.inner.io_cv.notify_all();
        r
    }

    /// Connections open now.
    pub fn clients(&self) -> usize {
        self.inner.active.load(Ordering::SeqCst)
    }

    /// Closes every client connection (they may reconnect).
    pub fn drop_clients(&self) {
        for s in lock(&self.inner.conns).values() {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    /// Counters.
    pub fn stats(&self) -> ServerStats {
        let i = &self.inner;
        ServerStats {
            accepted: i.accepted.load(Ordering::Relaxed),
            active: i.active.load(Ordering::Relaxed),
            protocol_errors: i.protocol_errors.load(Ordering::Relaxed),
            packets_sent: i.packets_sent.load(Ordering::Relaxed),
            periods_skipped: i.periods_skipped.load(Ordering::Relaxed),
            inputs_applied: i.inputs_applied.load(Ordering::Relaxed),
        }
    }

    /// Stops accepting, closes every connection and joins the acceptor.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.inner.stop.store(true, Ordering::SeqCst);
        self.drop_clients();
        self.inner.robot_cv.notify_all();
        self.inner.io_cv.notify_all();
        if let Some(t) = self.acceptor.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

fn accept_loop(inner: Arc<Inner>, listener: TcpListener) {
    let mut workers: Vec<JoinHandle<()>> = Vec::new();
    while !inner.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                workers.retain(|w| !w.is_finished());
                inner.accepted.fetch_add(1, Ordering::Relaxed);
                if inner.active.load(Ordering::SeqCst) >= inner.cfg.max_clients {
                    tracing::warn!(target: "s2s_rtde::server", %peer, "too many clients; closing");
                    let _ = stream.shutdown(Shutdown::Both);
                    continue;
                }
                let _ = stream.set_nonblocking(false);
                let _ = stream.set_nodelay(true);
                // A peer that vanishes without a FIN (cable, crash) is
                // detected in ~5 s and its inputs are released.
                let ka = TcpKeepalive::new()
                    .with_time(Duration::from_secs(2))
                    .with_interval(Duration::from_secs(1))
                    .with_retries(3);
                let _ = SockRef::from(&stream).set_tcp_keepalive(&ka);
                let id = inner.next_conn.fetch_add(1, Ordering::Relaxed);
                let inn = inner.clone();
                match std::thread::Builder::new()
                    .name(format!("rtde-conn-{id}"))
                    .spawn(move || serve_connection(inn, stream, peer, id))
                {
                    Ok(h) => workers.push(h),
                    Err(e) => {
                        tracing::error!(target: "s2s_rtde::server", error = %e, "cannot spawn connection thread")
                    }
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => {
                tracing::warn!(target: "s2s_rtde::server", error = %e, "accept failed");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    for w in workers {
        let _ = w.join();
    }
}

struct Scheduled {
    recipe: OutputRecipe,
    period_ns: u64,
    next_due_ns: u64,
}

impl Scheduled {
    /// Encodes the current robot state and inputs into `buf`.
    fn encode(&self, inner: &Inner, buf: &mut [u8]) -> Result<usize, crate::codec::EncodeError> {
        let g = lock(&inner.robot);
        let io = lock(&inner.io);
        self.recipe.encode(&g.state, &io.inputs, buf)
    }

    /// Moves the schedule past `now` (whole periods), counting the skipped
    /// ones.
    fn advance(&mut self, now: u64, inner: &Inner) {
        let late = (now - self.next_due_ns) / self.period_ns;
        self.next_due_ns += (late + 1) * self.period_ns;
        if late > 0 {
            inner.periods_skipped.fetch_add(late, Ordering::Relaxed);
        }
    }
}

struct ConnWriter {
    stream: TcpStream,
    buf: Box<[u8]>,
    started: bool,
    outputs: Vec<Scheduled>,
    closed: bool,
}

struct Conn {
    id: u64,
    peer: SocketAddr,
    writer: Mutex<ConnWriter>,
    closed: AtomicBool,
}

impl Conn {
    fn reply(&self, r: &Reply<'_>) -> io::Result<()> {
        let mut w = lock(&self.writer);
        Self::reply_locked(&mut w, r)
    }

    fn reply_locked(w: &mut ConnWriter, r: &Reply<'_>) -> io::Result<()> {
        let n = r
            .encode(&mut w.buf)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        let ConnWriter { stream, buf, .. } = w;
        stream.write_all(&buf[..n])
    }
}

fn serve_connection(inner: Arc<Inner>, stream: TcpStream, peer: SocketAddr, id: u64) {
    let Ok(wstream) = stream.try_clone() else {
        return;
    };
    let _ = wstream.set_write_timeout(Some(Duration::from_secs(1)));
    if let Ok(s) = stream.try_clone() {
        lock(&inner.conns).insert(id, s);
    }
    inner.active.fetch_add(1, Ordering::SeqCst);
    tracing::info!(target: "s2s_rtde::server", %peer, id, "client connected");
    let conn = Arc::new(Conn {
        id,
        peer,
        writer: Mutex::new(ConnWriter {
            stream: wstream,
            buf: vec![0u8; MAX_FRAME_LEN].into_boxed_slice(),
            started: false,
            outputs: Vec::new(),
            closed: false,
        }),
        closed: AtomicBool::new(false),
    });
    lock(&inner.live).push(conn.clone());
    let streamer = {
        let inner = inner.clone();
        let conn = conn.clone();
        std::thread::Builder::new()
            .name(format!("rtde-stream-{id}"))
            .spawn(move || stream_loop(inner, conn))
    };
    let result = read_loop(&inner, &conn, stream);
    match result {
        Ok(()) => tracing::info!(target: "s2s_rtde::server", %peer, id, "client disconnected"),
        Err(ConnEnd::Protocol(e)) => {
            inner.protocol_errors.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(target: "s2s_rtde::server", %peer, id, error = %e, "malformed input; closing this connection");
        }
        Err(ConnEnd::Io(e)) => {
            tracing::info!(target: "s2s_rtde::server", %peer, id, error = %e, "connection lost")
        }
    }
    conn.closed.store(true, Ordering::SeqCst);
    // Release its inputs at once, so that a client reconnecting right away
    // does not get IN_USE for its own registers.
    lock(&inner.owners).retain(|_, owner| *owner != conn.id);
    {
        let mut w = lock(&conn.writer);
        w.closed = true;
        let _ = w.stream.shutdown(Shutdown::Both);
    }
    inner.robot_cv.notify_all();
    if let Ok(h) = streamer {
        let _ = h.join();
    }
    lock(&inner.conns).remove(&id);
    lock(&inner.live).retain(|c| c.id != id);
    inner.active.fetch_sub(1, Ordering::SeqCst);
}

enum ConnEnd {
    Protocol(ProtocolError),
    Io(io::Error),
}

impl From<ProtocolError> for ConnEnd {
    fn from(e: ProtocolError) -> Self {
        ConnEnd::Protocol(e)
    }
}
impl From<io::Error> for ConnEnd {
    fn from(e: io::Error) -> Self {
        ConnEnd::Io(e)
    }
}

/// Per-connection state owned by the reader thread.
struct ReaderState {
    inputs: HashMap<u8, InputRecipe>,
    next_input_id: u16,
    next_output_id: u16,
}

fn read_loop(inner: &Arc<Inner>, conn: &Arc<Conn>, mut stream: TcpStream) -> Result<(), ConnEnd> {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
    let mut rbuf = FrameBuffer::new();
    let mut st = ReaderState {
        inputs: HashMap::new(),
        next_input_id: 1,
        next_output_id: 1,
    };
    loop {
        if inner.stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        match rbuf.fill_from(&mut stream) {
            Ok(0) => return Ok(()),
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e.into()),
        }
        loop {
            let frame = match rbuf.next_frame() {
                Ok(f) => f,
                Err(FrameError::Incomplete { .. }) => break,
                Err(FrameError::Protocol(p)) => return Err(p.into()),
            };
            let req = Request::from_frame(frame)?;
            handle_request(inner, conn, &mut st, req)?;
        }
    }
}

fn handle_request(
    inner: &Arc<Inner>,
    conn: &Arc<Conn>,
    st: &mut ReaderState,
    req: Request<'_>,
) -> Result<(), ConnEnd> {
    match req {
        Request::ProtocolVersion(v) => {
            let accepted = v == PROTOCOL_VERSION;
            if !accepted {
                tracing::info!(target: "s2s_rtde::server", peer = %conn.peer, version = v, "refusing protocol version");
            }
            conn.reply(&Reply::ProtocolVersion { accepted })?;
        }
        Request::ControllerVersion => {
            conn.reply(&Reply::ControllerVersion(inner.cfg.controller_version))?;
        }
        Request::SetupOutputs { frequency, names } => {
            tracing::debug!(target: "s2s_rtde::server", peer = %conn.peer, frequency, names = names.0, "output recipe requested");
            let mut types = String::new();
            let mut vars = Vec::new();
            let mut ok = true;
            for (i, name) in names.iter().enumerate() {
                if i > 0 {
                    types.push(',');
                }
                match OutputVar::from_name(name) {
                    Some(v) => {
                        types.push_str(v.data_type().name());
                        vars.push(v);
                    }
                    None => {
                        types.push_str("NOT_FOUND");
                        ok = false;
                    }
                }
            }
            let freq_ok =
                frequency.is_finite() && frequency > 0.0 && frequency <= inner.cfg.max_frequency;
            if !freq_ok {
                tracing::warn!(
                    target: "s2s_rtde::server",
                    peer = %conn.peer,
                    frequency,
                    max = inner.cfg.max_frequency,
                    "refusing output recipe: unsupported frequency"
                );
            } else if !ok {
                tracing::info!(target: "s2s_rtde::server", peer = %conn.peer, types = %types, "output recipe with unknown variables");
            }
            let id = if ok && freq_ok && !vars.is_empty() && st.next_output_id <= 255 {
                let id = st.next_output_id as u8;
                st.next_output_id += 1;
                Some(id)
            } else {
                None
            };
            let mut w = lock(&conn.writer);
            if let Some(id) = id {
                let period_ns = (1e9 / frequency).round().max(1.0) as u64;
                let now = inner.clock.now_ns();
                w.outputs.push(Scheduled {
                    recipe: OutputRecipe::new(id, frequency, vars),
                    period_ns,
                    next_due_ns: now,
                });
            }
            Conn::reply_locked(
                &mut w,
                &Reply::SetupOutputs {
                    recipe_id: id.unwrap_or(0),
                    types: TypeList(&types),
                },
            )?;
        }
        Request::SetupInputs { names } => {
            tracing::debug!(target: "s2s_rtde::server", peer = %conn.peer, names = names.0, "input recipe requested");
            let mut types = String::new();
            let mut vars = Vec::new();
            let mut ok = true;
            let mut owners = lock(&inner.owners);
            for (i, name) in names.iter().enumerate() {
                if i > 0 {
                    types.push(',');
                }
                match InputVar::from_name(name) {
                    None => {
                        types.push_str("NOT_FOUND");
                        ok = false;
                    }
                    Some(v) => {
                        let fieldbus = inner.cfg.fieldbus_registers_in_use
                            && matches!(v, InputVar::IntRegister(r) | InputVar::DoubleRegister(r) if r.get() < 24);
                        let other = owners.get(&v).is_some_and(|o| *o != conn.id);
                        if fieldbus || other {
                            types.push_str("IN_USE");
                            ok = false;
                        } else {
                            types.push_str(v.data_type().name());
                        }
                        vars.push(v);
                    }
                }
            }
            let id = if ok && !vars.is_empty() && st.next_input_id <= 255 {
                for v in &vars {
                    owners.insert(*v, conn.id);
                }
                let id = st.next_input_id as u8;
                st.next_input_id += 1;
                st.inputs.insert(id, InputRecipe::new(id, vars));
                id
            } else {
                0
            };
            drop(owners);
            if id == 0 {
                tracing::info!(target: "s2s_rtde::server", peer = %conn.peer, types = %types, "input recipe refused");
            }
            conn.reply(&Reply::SetupInputs {
                recipe_id: id,
                types: TypeList(&types),
            })?;
        }
        Request::Start => {
            let mut w = lock(&conn.writer);
            let accepted = !w.outputs.is_empty() || !st.inputs.is_empty();
            if accepted {
                w.started = true;
                let now = inner.clock.now_ns();
                for o in w.outputs.iter_mut() {
                    o.next_due_ns = now;
                }
            }
            Conn::reply_locked(&mut w, &Reply::Start { accepted })?;
            drop(w);
            inner.robot_cv.notify_all();
        }
        Request::Pause => {
            let mut w = lock(&conn.writer);
            w.started = false;
            Conn::reply_locked(&mut w, &Reply::Pause { accepted: true })?;
        }
        Request::Data { recipe_id, payload } => {
            let recipe = st
                .inputs
                .get(&recipe_id)
                .ok_or(ProtocolError::UnknownRecipe(recipe_id))?;
            let io = {
                let mut io = lock(&inner.io);
                recipe.apply(payload, &mut io.inputs)?;
                io.apply_masks(recipe.vars());
                io.packages += 1;
                let now = inner.clock.now_ns();
                io.last_package_ns = now;
                for v in recipe.vars() {
                    if let InputVar::IntRegister(r) = v {
                        io.int_register_write_ns[r.get() as usize % 48] = now;
                    }
                }
                *io
            };
            inner.io_cv.notify_all();
            inner.inputs_applied.fetch_add(1, Ordering::Relaxed);
            let mut g = lock(&inner.robot);
            io.apply_to(&mut g.state);
        }
        Request::Message(m) => {
            tracing::info!(
                target: "s2s_rtde::server",
                peer = %conn.peer,
                "client message: {}",
                String::from_utf8_lossy(m.message)
            );
        }
    }
    Ok(())
}

/// `send(2)` flag: do not block (the value is the same on every Linux
/// architecture; socket2 takes raw flags).
#[cfg(target_os = "linux")]
const MSG_DONTWAIT: std::ffi::c_int = 0x40;

/// Sends what is due on every connection from the calling thread (see
/// [`Server::update_and_send`]); `false` if a streamer must be woken for
/// what it could not send.
#[cfg(target_os = "linux")]
fn send_due_now(inner: &Inner) -> bool {
    let now = inner.clock.now_ns();
    let mut all = true;
    for conn in lock(&inner.live).iter() {
        let Ok(mut w) = conn.writer.try_lock() else {
            all = false;
            continue;
        };
        if !w.started || w.closed || conn.closed.load(Ordering::SeqCst) {
            continue;
        }
        let ConnWriter {
            stream,
            buf,
            outputs,
            closed,
            ..
        } = &mut *w;
        for o in outputs.iter_mut() {
            if o.next_due_ns > now {
                continue;
            }
            let Ok(n) = o.encode(inner, buf) else {
                // The streamer logs it.
                all = false;
                continue;
            };
            match SockRef::from(&*stream).send_with_flags(&buf[..n], MSG_DONTWAIT) {
                Ok(sent) if sent == n => {
                    o.advance(now, inner);
                    inner.packets_sent.fetch_add(1, Ordering::Relaxed);
                }
                Ok(_) => {
                    // Part of a frame is out and the buffer is full: the
                    // client has not read for seconds; the stream cannot
                    // be resumed mid-frame without blocking here.
                    tracing::warn!(target: "s2s_rtde::server", peer = %conn.peer, "send buffer full (client not reading); closing");
                    let _ = stream.shutdown(Shutdown::Both);
                    *closed = true;
                    all = false;
                    break;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    all = false;
                    break;
                }
                Err(e) => {
                    tracing::debug!(target: "s2s_rtde::server", peer = %conn.peer, error = %e, "send failed");
                    let _ = stream.shutdown(Shutdown::Both);
                    *closed = true;
                    all = false;
                    break;
                }
            }
        }
    }
    all
}

#[cfg(not(target_os = "linux"))]
fn send_due_now(_inner: &Inner) -> bool {
    false
}

fn stream_loop(inner: Arc<Inner>, conn: Arc<Conn>) {
    let clock = inner.clock.clone();
    let mut seen_gen = 0u64;
    loop {
        if conn.closed.load(Ordering::SeqCst) || inner.stop.load(Ordering::Relaxed) {
            return;
        }
        // When is the next package due?
        let now = clock.now_ns();
        let (started, next_due) = {
            let mut w = lock(&conn.writer);
            if w.closed {
                return;
            }
            for o in w.outputs.iter_mut() {
                // The clock went back (a simulator reset its time): start
                // the schedule again from now instead of going silent.
                if o.next_due_ns > now.saturating_add(o.period_ns) {
                    o.next_due_ns = now;
                }
            }
            let due = w.outputs.iter().map(|o| o.next_due_ns).min();
            (w.started, due)
        };
        let wait = match (started, next_due) {
            (true, Some(due)) if due <= now => None,
            (true, Some(due)) => Some(
                clock
                    .wall_until(due)
                    .unwrap_or(inner.cfg.poll_interval)
                    .min(Duration::from_millis(50)),
            ),
            _ => Some(Duration::from_millis(50)),
        };
        if let Some(wait) = wait {
            let g = lock(&inner.robot);
            if g.generation == seen_gen {
                let (g, _) = match inner.robot_cv.wait_timeout(g, wait) {
                    Ok(r) => r,
                    Err(p) => p.into_inner(),
                };
                seen_gen = g.generation;
            } else {
                seen_gen = g.generation;
            }
            continue;
        }
        // Send whatever is due, under the writer lock (so that no data
        // package follows a pause reply).
        let mut w = lock(&conn.writer);
        if !w.started || w.closed {
            continue;
        }
        let now = clock.now_ns();
        let ConnWriter {
            stream,
            buf,
            outputs,
            ..
        } = &mut *w;
        let mut failed = false;
        for o in outputs.iter_mut() {
            if o.next_due_ns > now {
                continue;
            }
            let n = o.encode(&inner, buf);
            o.advance(now, &inner);
            match n {
                Ok(n) => {
                    if let Err(e) = stream.write_all(&buf[..n]) {
                        tracing::debug!(target: "s2s_rtde::server", peer = %conn.peer, error = %e, "send failed");
                        let _ = stream.shutdown(Shutdown::Both);
                        failed = true;
                        break;
                    }
                    inner.packets_sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    tracing::error!(target: "s2s_rtde::server", error = %e, "cannot encode data package");
                }
            }
        }
        if failed {
            w.closed = true;
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::client::{ConnectOptions, Connection};

    fn server(clock: Arc<ManualClock>) -> Server {
        let cfg = ServerConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            ..Default::default()
        };
        Server::bind(cfg, clock).unwrap()
    }

    #[test]
    fn update_and_send_sends_each_due_package_once_with_its_state() {
        let clock = Arc::new(ManualClock::new(0));
        let s = server(clock.clone());
        let mut c = Connection::connect(s.local_addr(), &ConnectOptions::default()).unwrap();
        c.negotiate_protocol_version().unwrap();
        let out = c.setup_outputs(500.0, &["timestamp"]).unwrap();
        c.start().unwrap();
        let mut st = RobotState::default();
        // The package due at start (clock 0), sent by the streamer.
        c.recv_data(&out, &mut st).unwrap();
        for k in 1..=200u64 {
            s.update_and_send(|st| {
                st.timestamp = k as f64 * 0.002;
                clock.set_ns(k * 2_000_000);
            });
            c.recv_data(&out, &mut st).unwrap();
            assert!(
                (st.timestamp - k as f64 * 0.002).abs() < 1e-12,
                "{k}: {}",
                st.timestamp
            );
            // Half-way through a period nothing is due.
            s.update_and_send(|_| clock.set_ns(k * 2_000_000 + 1_000_000));
        }
        assert_eq!(s.stats().packets_sent, 1 + 200);
        assert_eq!(s.stats().periods_skipped, 0);
    }

    #[test]
    fn update_and_send_never_blocks_on_a_client_that_does_not_read() {
        let clock = Arc::new(ManualClock::new(0));
        let s = server(clock.clone());
        let mut c = Connection::connect(s.local_addr(), &ConnectOptions::default()).unwrap();
        c.negotiate_protocol_version().unwrap();
        let names = [
            "actual_q",
            "actual_qd",
            "target_q",
            "target_qd",
            "target_qdd",
            "target_moment",
            "actual_current",
            "actual_TCP_pose",
            "actual_TCP_speed",
            "actual_TCP_force",
        ];
        let _out = c.setup_outputs(500.0, &names).unwrap();
        c.start().unwrap();
        // ~500 bytes a package: enough to fill both socket buffers many
        // times over. A blocking send would stall for its 1 s timeout on
        // each package once they are full.
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        std::thread::scope(|sc| {
            sc.spawn(|| {
                for k in 1..=100_000u64 {
                    s.update_and_send(|_| clock.set_ns(k * 2_000_000));
                }
                done_tx.send(()).unwrap();
            });
            // A hang guard, not a timing claim.
            done_rx
                .recv_timeout(Duration::from_secs(120))
                .expect("update_and_send blocked on a client that does not read");
        });
        // Once a package cannot go out whole (or, from the streamer, within
        // its write timeout) the client is dropped; the publisher goes on.
        // Time keeps moving, so packages keep falling due: the streamer may
        // have caught up above by skipping periods, leaving the buffers not
        // quite full, and with a stopped clock nothing would fill them.
        let t0 = Instant::now();
        let mut k = 100_000u64;
        while s.clients() > 0 && t0.elapsed() < Duration::from_secs(30) {
            k += 1;
            s.update_and_send(|_| clock.set_ns(k * 2_000_000));
            if k.is_multiple_of(1000) {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        assert_eq!(s.clients(), 0, "{:?}", s.stats());
        drop(c);
    }
}
