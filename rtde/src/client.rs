//! The RTDE client.
//!
//! Two layers:
//! - [`Connection`]: one synchronous TCP connection (socket2: TCP_NODELAY,
//!   connect timeout, keepalive) with request/reply calls — negotiate v2,
//!   controller version, output/input recipes, start/pause, receive a data
//!   package into a caller-owned [`RobotState`], send an input package.
//! - [`Client`]: a [`Connection`] driven by a receiver thread that parses
//!   every data package into its own [`RobotState`] (no allocation per
//!   packet) and publishes it with its receive time through a
//!   [`crate::latest::Latest`] cell, so readers ([`Client::latest`]) never
//!   block it and it never waits for them. Input packages go out from
//!   the caller's thread ([`Client::send`]) without allocating. On a lost
//!   connection it reconnects with exponential backoff and replays the setup.
//!
//! ```no_run
//! use s2s_rtde::client::{Client, ClientConfig};
//! use s2s_rtde::{InputState, RobotState, servo_contract as sc};
//!
//! let mut cfg = ClientConfig::new("192.168.1.10");
//! cfg.outputs = vec!["timestamp".into(), "actual_q".into(), "actual_TCP_pose".into()];
//! cfg.inputs = vec![sc::COMMAND_INPUTS.iter().map(|s| s.to_string()).collect()];
//! let client = Client::connect(cfg)?; // negotiates, sets up, starts streaming
//! let mut state = RobotState::default();
//! if let Some(sample) = client.latest(&mut state) {
//!     println!("t = {} q = {:?} (age {:?})", state.timestamp, state.actual_q, sample.received.elapsed());
//! }
//! let mut inputs = InputState::default();
//! sc::PC_HEARTBEAT.set(&mut inputs, 1);
//! client.send(client.input_recipe(0).unwrap(), &inputs)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::io::{self, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, Socket, TcpKeepalive, Type};

use crate::codec::{
    ControllerVersion, FrameBuffer, FrameError, MAX_FRAME_LEN, PROTOCOL_VERSION, PackageType,
    ProtocolError, RTDE_PORT, Reply, Request, TypeEntry, check_frame,
};
use crate::latest::Latest;
use crate::recipe::{InputEncodeError, InputRecipe, OutputRecipe};
use crate::types::{DataType, Value};
use crate::vars::{InputState, InputVar, OutputVar, RobotState};

/// A failure of the link itself. Small and `Copy` (hot path).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LinkError {
    /// No reply of the expected type in time.
    #[error("no {0} reply in time")]
    Timeout(PackageType),
    /// The peer closed the connection.
    #[error("connection closed by the peer")]
    Closed,
    /// A socket error.
    #[error("socket error: {0}")]
    Io(io::ErrorKind),
    /// The peer sent malformed bytes.
    #[error("protocol error: {0}")]
    Protocol(#[from] ProtocolError),
}

impl From<io::Error> for LinkError {
    fn from(e: io::Error) -> Self {
        match e.kind() {
            io::ErrorKind::UnexpectedEof
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::BrokenPipe => LinkError::Closed,
            k => LinkError::Io(k),
        }
    }
}

/// Setting up a recipe failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClientSetupError {
    /// The server does not know these variables.
    #[error("variables not found: {}", names.join(", "))]
    NotFound {
        /// The names the server answered `NOT_FOUND` for.
        names: Vec<String>,
    },
    /// These inputs are owned by another connection or a fieldbus.
    #[error("variables in use by another client or a fieldbus: {}", names.join(", "))]
    InUse {
        /// The names the server answered `IN_USE` for.
        names: Vec<String>,
    },
    /// Recipe id 0 with all variables known: e.g. an unsupported frequency.
    #[error("{package} setup refused (recipe id 0); types {types:?}")]
    Refused {
        /// `O` or `I`.
        package: PackageType,
        /// The type list the server sent.
        types: String,
    },
    /// The reply's types do not match the table (count or type).
    #[error("reply for {name}: server says {got}, expected {expected}")]
    TypeMismatch {
        /// The variable.
        name: String,
        /// Type from the table.
        expected: DataType,
        /// What the server said.
        got: String,
    },
    /// The reply has a different number of types than names were asked.
    #[error("{names} names asked, {types} types in the reply")]
    TypeCount {
        /// Names in the request.
        names: usize,
        /// Types in the reply.
        types: usize,
    },
    /// Names this crate does not know (it decodes only known variables).
    #[error("unknown variable names: {}", names.join(", "))]
    UnknownNames {
        /// The names.
        names: Vec<String>,
    },
    /// An empty recipe.
    #[error("a recipe needs at least one variable")]
    Empty,
    /// The request does not fit one package.
    #[error("recipe request too long")]
    TooLong,
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// Connecting (and the initial setup) failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientConnectError {
    /// The host name did not resolve.
    #[error("cannot resolve {host}: {source}")]
    Resolve {
        /// The host.
        host: String,
        /// Why.
        source: io::Error,
    },
    /// TCP connect timed out.
    #[error("connect to {addr} timed out")]
    ConnectTimeout {
        /// The address.
        addr: SocketAddr,
    },
    /// TCP connect or socket options failed.
    #[error("connect to {addr}: {source}")]
    Connect {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: io::Error,
    },
    /// The server refused protocol version 2.
    #[error("server refused RTDE protocol version {version}")]
    VersionRefused {
        /// The version asked for.
        version: u16,
    },
    /// The link failed during negotiation.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A recipe setup failed.
    #[error(transparent)]
    Setup(#[from] ClientSetupError),
    /// Start was refused or failed.
    #[error(transparent)]
    Control(#[from] ClientControlError),
    /// The receiver thread could not be spawned.
    #[error("cannot spawn the receiver thread: {0}")]
    Spawn(io::Error),
}

/// Start/pause failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ClientControlError {
    /// The server answered "not accepted".
    #[error("server refused {0}")]
    Refused(PackageType),
    /// Not connected right now (reconnecting or closed).
    #[error("not connected")]
    Disconnected,
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// Sending an input package failed. `Copy`: the send path does not allocate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ClientSendError {
    /// Not connected right now (reconnecting or closed).
    #[error("not connected")]
    Disconnected,
    /// No input recipe with this handle.
    #[error("no input recipe #{0}")]
    UnknownRecipe(usize),
    /// The values do not fit the recipe.
    #[error(transparent)]
    Encode(#[from] InputEncodeError),
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// Socket options for [`Connection::connect`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConnectOptions {
    /// TCP connect timeout.
    pub connect_timeout: Duration,
    /// How long to wait for each reply.
    pub reply_timeout: Duration,
    /// TCP keepalive idle time (probes every second after it, 3 retries).
    pub keepalive: Option<Duration>,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        ConnectOptions {
            connect_timeout: Duration::from_secs(2),
            reply_timeout: Duration::from_secs(2),
            keepalive: Some(Duration::from_secs(2)),
        }
    }
}

/// What [`Connection::poll`] got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// A data package was decoded into the state.
    Data,
    /// A start/pause reply (`S`/`P`) and whether it was accepted.
    Control(PackageType, bool),
    /// A text message (already logged).
    Message,
    /// Nothing arrived within the poll timeout.
    Idle,
}

/// One synchronous RTDE connection (protocol v2).
pub struct Connection {
    stream: TcpStream,
    rbuf: FrameBuffer,
    wbuf: Box<[u8]>,
    reply_timeout: Duration,
    peer: SocketAddr,
    read_timeout: Option<Duration>,
}

impl std::fmt::Debug for Connection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Connection")
            .field("peer", &self.peer)
            .finish()
    }
}

/// Resolves `host:port` to its first address.
pub fn resolve(host: &str, port: u16) -> Result<SocketAddr, ClientConnectError> {
    let mut it = (host, port)
        .to_socket_addrs()
        .map_err(|source| ClientConnectError::Resolve {
            host: host.to_string(),
            source,
        })?;
    it.next().ok_or_else(|| ClientConnectError::Resolve {
        host: host.to_string(),
        source: io::Error::new(io::ErrorKind::NotFound, "no address"),
    })
}

/// The variables of an accepted recipe, or the names our table does not know
/// (the server accepted them, but we could not decode them).
fn known_vars<V>(names: &[&str], vars: Vec<Option<V>>) -> Result<Vec<V>, ClientSetupError> {
    let unknown: Vec<String> = names
        .iter()
        .zip(&vars)
        .filter(|(_, v)| v.is_none())
        .map(|(n, _)| n.to_string())
        .collect();
    if !unknown.is_empty() {
        return Err(ClientSetupError::UnknownNames { names: unknown });
    }
    Ok(vars.into_iter().flatten().collect())
}

fn check_recipe(
    package: PackageType,
    names: &[&str],
    recipe_id: u8,
    types: crate::codec::TypeList<'_>,
    expected: &[Option<DataType>],
) -> Result<(), ClientSetupError> {
    let entries: Vec<TypeEntry<'_>> = types.iter().collect();
    let mut not_found = Vec::new();
    let mut in_use = Vec::new();
    for (i, e) in entries.iter().enumerate() {
        let name = names.get(i).copied().unwrap_or("?");
        match e {
            TypeEntry::NotFound => not_found.push(name.to_string()),
            TypeEntry::InUse => in_use.push(name.to_string()),
            _ => {}
        }
    }
    if !not_found.is_empty() {
        return Err(ClientSetupError::NotFound { names: not_found });
    }
    if !in_use.is_empty() {
        return Err(ClientSetupError::InUse { names: in_use });
    }
    if recipe_id == 0 {
        return Err(ClientSetupError::Refused {
            package,
            types: types.0.to_string(),
        });
    }
    for (i, (name, want)) in names.iter().zip(expected).enumerate() {
        let Some(want) = want else {
            continue; // unknown to this crate: reported by the caller
        };
        match entries.get(i) {
            Some(TypeEntry::Type(t)) if t == want => {}
            other => {
                return Err(ClientSetupError::TypeMismatch {
                    name: name.to_string(),
                    expected: *want,
                    got: other.map_or("nothing", |e| e.as_str()).to_string(),
                });
            }
        }
    }
    if entries.len() != names.len() {
        return Err(ClientSetupError::TypeCount {
            names: names.len(),
            types: entries.len(),
        });
    }
    Ok(())
}

impl Connection {
    /// Opens a TCP connection with TCP_NODELAY, keepalive and a connect
    /// timeout. Sends nothing yet.
    pub fn connect(addr: SocketAddr, opts: &ConnectOptions) -> Result<Self, ClientConnectError> {
        let err = |source: io::Error| ClientConnectError::Connect { addr, source };
        let sock = Socket::new(Domain::for_address(addr), Type::STREAM, Some(Protocol::TCP))
            .map_err(err)?;
        sock.set_tcp_nodelay(true).map_err(err)?;
        if let Some(idle) = opts.keepalive {
            let ka = TcpKeepalive::new()
                .with_time(idle)
                .with_interval(Duration::from_secs(1))
                .with_retries(3);
            sock.set_tcp_keepalive(&ka).map_err(err)?;
        }
        sock.connect_timeout(&addr.into(), opts.connect_timeout)
            .map_err(|e| match e.kind() {
                io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock => {
                    ClientConnectError::ConnectTimeout { addr }
                }
                _ => err(e),
            })?;
        let stream: TcpStream = sock.into();
        stream
            .set_write_timeout(Some(Duration::from_millis(500)))
            .map_err(err)?;
        Ok(Connection {
            stream,
            rbuf: FrameBuffer::new(),
            wbuf: vec![0u8; MAX_FRAME_LEN].into_boxed_slice(),
            reply_timeout: opts.reply_timeout,
            peer: addr,
            read_timeout: None,
        })
    }

    /// The server's address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// A second handle on the socket (for a writer on another thread).
    pub fn try_clone_stream(&self) -> io::Result<TcpStream> {
        self.stream.try_clone()
    }

    fn send_request(&mut self, req: &Request<'_>) -> Result<(), LinkError> {
        let n = req
            .encode(&mut self.wbuf)
            .map_err(|_| LinkError::Io(io::ErrorKind::InvalidInput))?;
        self.stream.write_all(&self.wbuf[..n])?;
        Ok(())
    }

    fn set_read_timeout(&mut self, t: Duration) -> Result<(), LinkError> {
        let t = t.max(Duration::from_millis(1));
        if self.read_timeout != Some(t) {
            self.stream.set_read_timeout(Some(t))?;
            self.read_timeout = Some(t);
        }
        Ok(())
    }

    /// One read into the buffer. `Ok(false)` on timeout.
    fn fill(&mut self, timeout: Duration) -> Result<bool, LinkError> {
        self.set_read_timeout(timeout)?;
        match self.rbuf.fill_from(&mut self.stream) {
            Ok(0) => Err(LinkError::Closed),
            Ok(_) => Ok(true),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(false)
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Waits for the reply of type `want`, skipping data packages and logging
    /// text messages in between.
    fn wait_reply(&mut self, want: PackageType) -> Result<Reply<'_>, LinkError> {
        let deadline = Instant::now() + self.reply_timeout;
        loop {
            match check_frame(self.rbuf.buffered()) {
                Ok(_) => {
                    if self.rbuf.buffered()[2] == want.code() {
                        let f = self.rbuf.next_frame().map_err(frame_err)?;
                        return Ok(Reply::from_frame(f)?);
                    }
                    let f = self.rbuf.next_frame().map_err(frame_err)?;
                    match Reply::from_frame(f)? {
                        Reply::Message(m) => log_message(&m),
                        Reply::Data { .. } => {}
                        _ => return Err(ProtocolError::Unexpected(f.package).into()),
                    }
                }
                Err(FrameError::Incomplete { .. }) => {
                    let now = Instant::now();
                    if now >= deadline {
                        return Err(LinkError::Timeout(want));
                    }
                    self.fill(deadline - now)?;
                }
                Err(FrameError::Protocol(p)) => return Err(p.into()),
            }
        }
    }

    /// `V`: asks for protocol v2.
    pub fn negotiate_protocol_version(&mut self) -> Result<(), ClientConnectError> {
        self.send_request(&Request::ProtocolVersion(PROTOCOL_VERSION))?;
        match self.wait_reply(PackageType::RequestProtocolVersion)? {
            Reply::ProtocolVersion { accepted: true } => Ok(()),
            _ => Err(ClientConnectError::VersionRefused {
                version: PROTOCOL_VERSION,
            }),
        }
    }

    /// `v`: the controller version.
    pub fn controller_version(&mut self) -> Result<ControllerVersion, LinkError> {
        self.send_request(&Request::ControllerVersion)?;
        match self.wait_reply(PackageType::GetUrControlVersion)? {
            Reply::ControllerVersion(v) => Ok(v),
            _ => Err(ProtocolError::Unexpected(PackageType::GetUrControlVersion).into()),
        }
    }

    fn names_request(
        &mut self,
        package: PackageType,
        frequency: f64,
        names: &[&str],
    ) -> Result<(), ClientSetupError> {
        if names.is_empty() {
            return Err(ClientSetupError::Empty);
        }
        let mut w = crate::codec::PacketWriter::new(&mut self.wbuf, package);
        if package == PackageType::ControlPackageSetupOutputs {
            w.put_f64(frequency);
        }
        w.put_list(names);
        let n = w.finish().map_err(|_| ClientSetupError::TooLong)?;
        self.stream
            .write_all(&self.wbuf[..n])
            .map_err(LinkError::from)?;
        Ok(())
    }

    /// `O`: an output recipe at `frequency` Hz. Unknown names give
    /// [`ClientSetupError::NotFound`] listing them.
    pub fn setup_outputs<S: AsRef<str>>(
        &mut self,
        frequency: f64,
        names: &[S],
    ) -> Result<OutputRecipe, ClientSetupError> {
        let names: Vec<&str> = names.iter().map(|s| s.as_ref().trim()).collect();
        let vars: Vec<Option<OutputVar>> = names.iter().map(|n| OutputVar::from_name(n)).collect();
        self.names_request(PackageType::ControlPackageSetupOutputs, frequency, &names)?;
        let (id, types) = match self.wait_reply(PackageType::ControlPackageSetupOutputs)? {
            Reply::SetupOutputs { recipe_id, types } => (recipe_id, types),
            _ => {
                return Err(LinkError::Protocol(ProtocolError::Unexpected(
                    PackageType::ControlPackageSetupOutputs,
                ))
                .into());
            }
        };
        let expected: Vec<Option<DataType>> =
            vars.iter().map(|v| v.map(|v| v.data_type())).collect();
        check_recipe(
            PackageType::ControlPackageSetupOutputs,
            &names,
            id,
            types,
            &expected,
        )?;
        Ok(OutputRecipe::new(id, frequency, known_vars(&names, vars)?))
    }

    /// `I`: an input recipe. `NOT_FOUND`/`IN_USE` names are listed in the error.
    pub fn setup_inputs<S: AsRef<str>>(
        &mut self,
        names: &[S],
    ) -> Result<InputRecipe, ClientSetupError> {
        let names: Vec<&str> = names.iter().map(|s| s.as_ref().trim()).collect();
        let vars: Vec<Option<InputVar>> = names.iter().map(|n| InputVar::from_name(n)).collect();
        self.names_request(PackageType::ControlPackageSetupInputs, 0.0, &names)?;
        let (id, types) = match self.wait_reply(PackageType::ControlPackageSetupInputs)? {
            Reply::SetupInputs { recipe_id, types } => (recipe_id, types),
            _ => {
                return Err(LinkError::Protocol(ProtocolError::Unexpected(
                    PackageType::ControlPackageSetupInputs,
                ))
                .into());
            }
        };
        let expected: Vec<Option<DataType>> =
            vars.iter().map(|v| v.map(|v| v.data_type())).collect();
        check_recipe(
            PackageType::ControlPackageSetupInputs,
            &names,
            id,
            types,
            &expected,
        )?;
        Ok(InputRecipe::new(id, known_vars(&names, vars)?))
    }

    /// `S`: start streaming.
    pub fn start(&mut self) -> Result<(), ClientControlError> {
        self.send_request(&Request::Start)?;
        match self.wait_reply(PackageType::ControlPackageStart)? {
            Reply::Start { accepted: true } => Ok(()),
            _ => Err(ClientControlError::Refused(
                PackageType::ControlPackageStart,
            )),
        }
    }

    /// `P`: pause streaming. Data packages still in flight are discarded.
    pub fn pause(&mut self) -> Result<(), ClientControlError> {
        self.send_request(&Request::Pause)?;
        match self.wait_reply(PackageType::ControlPackagePause)? {
            Reply::Pause { accepted: true } => Ok(()),
            _ => Err(ClientControlError::Refused(
                PackageType::ControlPackagePause,
            )),
        }
    }

    /// Receives whatever comes next (waiting at most `timeout`): a data
    /// package of `recipe` is decoded into `state` without allocating.
    pub fn poll(
        &mut self,
        recipe: &OutputRecipe,
        state: &mut RobotState,
        timeout: Duration,
    ) -> Result<Event, LinkError> {
        loop {
            match self.rbuf.next_frame() {
                Ok(f) => {
                    return match Reply::from_frame(f)? {
                        Reply::Data { recipe_id, payload } => {
                            if recipe_id != recipe.id() {
                                return Err(ProtocolError::UnknownRecipe(recipe_id).into());
                            }
                            recipe.decode_into(payload, state)?;
                            Ok(Event::Data)
                        }
                        Reply::Start { accepted } => {
                            Ok(Event::Control(PackageType::ControlPackageStart, accepted))
                        }
                        Reply::Pause { accepted } => {
                            Ok(Event::Control(PackageType::ControlPackagePause, accepted))
                        }
                        Reply::Message(m) => {
                            log_message(&m);
                            Ok(Event::Message)
                        }
                        _ => Err(ProtocolError::Unexpected(f.package).into()),
                    };
                }
                Err(FrameError::Incomplete { .. }) => {
                    if !self.fill(timeout)? {
                        return Ok(Event::Idle);
                    }
                }
                Err(FrameError::Protocol(p)) => return Err(p.into()),
            }
        }
    }

    /// Receives the next data package into `state`, skipping messages.
    pub fn recv_data(
        &mut self,
        recipe: &OutputRecipe,
        state: &mut RobotState,
    ) -> Result<(), LinkError> {
        let deadline = Instant::now() + self.reply_timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(LinkError::Timeout(PackageType::DataPackage));
            }
            if self.poll(recipe, state, left)? == Event::Data {
                return Ok(());
            }
        }
    }

    /// Sends one input package built from `inputs`. Does not allocate.
    pub fn send_inputs(
        &mut self,
        recipe: &InputRecipe,
        inputs: &InputState,
    ) -> Result<(), LinkError> {
        let n = recipe
            .encode(inputs, &mut self.wbuf)
            .map_err(|_| LinkError::Io(io::ErrorKind::InvalidInput))?;
        self.stream.write_all(&self.wbuf[..n])?;
        Ok(())
    }

    /// Shuts the socket down (both directions).
    pub fn shutdown(&self) {
        let _ = self.stream.shutdown(Shutdown::Both);
    }
}

fn frame_err(e: FrameError) -> LinkError {
    match e {
        FrameError::Protocol(p) => p.into(),
        FrameError::Incomplete { .. } => LinkError::Timeout(PackageType::DataPackage),
    }
}

fn log_message(m: &crate::codec::TextMessage<'_>) {
    tracing::info!(
        target: "s2s_rtde::client",
        level = ?m.level,
        source = %String::from_utf8_lossy(m.source),
        "controller message: {}",
        String::from_utf8_lossy(m.message)
    );
}

/// Reconnect policy: exponential backoff from `initial` to `max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backoff {
    /// First wait.
    pub initial: Duration,
    /// Longest wait.
    pub max: Duration,
    /// Give up after this many failed attempts in a row (`None`: never).
    pub max_attempts: Option<u32>,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            initial: Duration::from_millis(50),
            max: Duration::from_secs(2),
            max_attempts: None,
        }
    }
}

/// Everything [`Client::connect`] needs.
#[derive(Debug, Clone, PartialEq)]
pub struct ClientConfig {
    /// Robot or simulator host name / IP.
    pub host: String,
    /// Port (30004).
    pub port: u16,
    /// Socket options and reply timeout.
    pub options: ConnectOptions,
    /// Output frequency in Hz; `None`: the controller's maximum (500 Hz on
    /// e-Series, 125 Hz on CB3, by the `v` reply).
    pub frequency: Option<f64>,
    /// Output variable names (empty: an input-only client, no output recipe).
    pub outputs: Vec<String>,
    /// Input recipes, each a list of names; [`Client::input_recipe`]`(i)` is
    /// the i-th.
    pub inputs: Vec<Vec<String>>,
    /// Reconnect policy; `None`: the client stops at the first link failure.
    pub reconnect: Option<Backoff>,
    /// Streaming but no data package for this long counts as a lost link
    /// (and triggers a reconnect). `None`: never (e.g. a lockstep simulator
    /// that may wait for a slow peer); TCP keepalive still detects dead links.
    pub data_timeout: Option<Duration>,
}

impl ClientConfig {
    /// Defaults for `host`: port 30004, frequency by version, `timestamp`
    /// and `actual_q` outputs, no inputs, reconnect with default backoff.
    pub fn new(host: impl Into<String>) -> Self {
        ClientConfig {
            host: host.into(),
            port: RTDE_PORT,
            options: ConnectOptions::default(),
            frequency: None,
            outputs: vec!["timestamp".into(), "actual_q".into()],
            inputs: Vec::new(),
            reconnect: Some(Backoff::default()),
            data_timeout: Some(Duration::from_secs(1)),
        }
    }
}

/// Link state of a [`Client`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum LinkState {
    /// Connected and streaming.
    Streaming = 0,
    /// Connected, paused.
    Paused = 1,
    /// Lost; trying to reconnect.
    Reconnecting = 2,
    /// Closed for good (closed by the user, or reconnecting gave up).
    Closed = 3,
}

impl LinkState {
    fn from_u8(v: u8) -> LinkState {
        match v {
            0 => LinkState::Streaming,
            1 => LinkState::Paused,
            2 => LinkState::Reconnecting,
            _ => LinkState::Closed,
        }
    }
}

/// When and in which order a published state arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sample {
    /// Count of data packages received so far (1 for the first).
    pub seq: u64,
    /// When the receiver thread finished decoding it.
    pub received: Instant,
}

/// Counters of a [`Client`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClientStats {
    /// Data packages decoded.
    pub packets: u64,
    /// Successful reconnects.
    pub reconnects: u64,
    /// Links lost (errors, closes, data timeouts).
    pub link_losses: u64,
}

/// Handle on one of the client's input recipes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct InputHandle(usize);

#[derive(Clone, Copy)]
struct Published {
    state: RobotState,
    received: Instant,
    seq: u64,
}

struct Writer {
    stream: Option<TcpStream>,
    buf: Box<[u8]>,
    inputs: Vec<InputRecipe>,
}

#[derive(Default)]
struct ControlSlot {
    waiting: Option<PackageType>,
    reply: Option<bool>,
}

struct Shared {
    latest: Latest<Published>,
    has_data: AtomicBool,
    writer: Mutex<Writer>,
    control: Mutex<ControlSlot>,
    control_cv: Condvar,
    data_cv: Condvar,
    data_mx: Mutex<()>,
    waiters: AtomicU64,
    stop: AtomicBool,
    state: AtomicU8,
    want_streaming: AtomicBool,
    packets: AtomicU64,
    reconnects: AtomicU64,
    link_losses: AtomicU64,
    last_error: Mutex<Option<LinkError>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A connected RTDE client with a receiver thread.
pub struct Client {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    version: ControllerVersion,
    output: OutputRecipe,
    reply_timeout: Duration,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("version", &self.version)
            .field("state", &self.link_state())
            .finish()
    }
}

/// A connection after setup: what the receiver needs.
struct Session {
    conn: Connection,
    version: ControllerVersion,
    output: OutputRecipe,
    inputs: Vec<InputRecipe>,
}

fn open_session(cfg: &ClientConfig, start: bool) -> Result<Session, ClientConnectError> {
    let addr = resolve(&cfg.host, cfg.port)?;
    let mut conn = Connection::connect(addr, &cfg.options)?;
    conn.negotiate_protocol_version()?;
    let version = conn.controller_version()?;
    let freq = cfg.frequency.unwrap_or(version.max_frequency());
    let output = if cfg.outputs.is_empty() {
        // an input-only client (like a pure I/O writer)
        OutputRecipe::new(0, freq, Vec::new())
    } else {
        conn.setup_outputs(freq, &cfg.outputs)?
    };
    let mut inputs = Vec::with_capacity(cfg.inputs.len());
    for names in &cfg.inputs {
        inputs.push(conn.setup_inputs(names)?);
    }
    if start {
        conn.start()?;
    }
    Ok(Session {
        conn,
        version,
        output,
        inputs,
    })
}

impl Client {
    /// Connects, negotiates v2, reads the controller version, sets up the
    /// output recipe (at `cfg.frequency` or the controller's maximum) and the
    /// input recipes, starts streaming, and spawns the receiver thread.
    pub fn connect(cfg: ClientConfig) -> Result<Client, ClientConnectError> {
        let session = open_session(&cfg, true)?;
        let writer_stream = session.conn.try_clone_stream().map_err(LinkError::from)?;
        let shared = Arc::new(Shared {
            latest: Latest::new(Published {
                state: RobotState::default(),
                received: Instant::now(),
                seq: 0,
            }),
            has_data: AtomicBool::new(false),
            writer: Mutex::new(Writer {
                stream: Some(writer_stream),
                buf: vec![0u8; MAX_FRAME_LEN].into_boxed_slice(),
                inputs: session.inputs.clone(),
            }),
            control: Mutex::new(ControlSlot::default()),
            control_cv: Condvar::new(),
            data_cv: Condvar::new(),
            data_mx: Mutex::new(()),
            waiters: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            state: AtomicU8::new(LinkState::Streaming as u8),
            want_streaming: AtomicBool::new(true),
            packets: AtomicU64::new(0),
            reconnects: AtomicU64::new(0),
            link_losses: AtomicU64::new(0),
            last_error: Mutex::new(None),
        });
        let version = session.version;
        let output = session.output.clone();
        let reply_timeout = cfg.options.reply_timeout;
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("rtde-recv".into())
            .spawn(move || receiver(sh, session, cfg))
            .map_err(ClientConnectError::Spawn)?;
        Ok(Client {
            shared,
            thread: Some(thread),
            version,
            output,
            reply_timeout,
        })
    }

    /// The controller version read at connect.
    pub fn controller_version(&self) -> ControllerVersion {
        self.version
    }

    /// The output recipe (its variables and frequency).
    pub fn output_recipe(&self) -> &OutputRecipe {
        &self.output
    }

    /// Handle on the i-th input recipe of the config.
    pub fn input_recipe(&self, i: usize) -> Option<InputHandle> {
        (i < lock(&self.shared.writer).inputs.len()).then_some(InputHandle(i))
    }

    /// Copies the latest state into `out`; `None` before the first data
    /// package. Never blocks the receiver thread (nor waits for it, except
    /// for a retry if a new state is published in the instant of the call).
    pub fn latest(&self, out: &mut RobotState) -> Option<Sample> {
        if !self.shared.has_data.load(Ordering::Acquire) {
            return None;
        }
        let (p, _) = self.shared.latest.read();
        *out = p.state;
        Some(Sample {
            seq: p.seq,
            received: p.received,
        })
    }

    /// Count of data packages received so far (cheap, no copy).
    pub fn packets(&self) -> u64 {
        self.shared.packets.load(Ordering::Acquire)
    }

    /// Blocks until a data package newer than `after` (a [`Sample::seq`] or
    /// [`Client::packets`] value) arrived, then copies it like
    /// [`Client::latest`]. `None` on timeout.
    pub fn wait_newer(
        &self,
        after: u64,
        out: &mut RobotState,
        timeout: Duration,
    ) -> Option<Sample> {
        let deadline = Instant::now() + timeout;
        self.shared.waiters.fetch_add(1, Ordering::SeqCst);
        let mut g = lock(&self.shared.data_mx);
        while self.shared.packets.load(Ordering::SeqCst) <= after {
            let now = Instant::now();
            if now >= deadline || self.shared.stop.load(Ordering::Relaxed) {
                break;
            }
            g = match self.shared.data_cv.wait_timeout(g, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
        drop(g);
        self.shared.waiters.fetch_sub(1, Ordering::SeqCst);
        match self.latest(out) {
            Some(s) if s.seq > after => Some(s),
            _ => None,
        }
    }

    /// Sends one input package of recipe `h` built from `inputs` (only the
    /// recipe's fields are read). Does not allocate.
    pub fn send(&self, h: InputHandle, inputs: &InputState) -> Result<(), ClientSendError> {
        let mut w = lock(&self.shared.writer);
        let Writer {
            stream,
            buf,
            inputs: recipes,
        } = &mut *w;
        let recipe = recipes
            .get(h.0)
            .ok_or(ClientSendError::UnknownRecipe(h.0))?;
        let n = recipe.encode(inputs, buf).map_err(InputEncodeError::from)?;
        write_or_drop(stream, &buf[..n])
    }

    /// Sends one input package of recipe `h` from values in recipe order,
    /// type-checked. Does not allocate.
    pub fn send_values(&self, h: InputHandle, values: &[Value]) -> Result<(), ClientSendError> {
        let mut w = lock(&self.shared.writer);
        let Writer {
            stream,
            buf,
            inputs: recipes,
        } = &mut *w;
        let recipe = recipes
            .get(h.0)
            .ok_or(ClientSendError::UnknownRecipe(h.0))?;
        let n = recipe.encode_values(values, buf)?;
        write_or_drop(stream, &buf[..n])
    }

    fn control(&self, req: Request<'_>, package: PackageType) -> Result<(), ClientControlError> {
        {
            let mut c = lock(&self.shared.control);
            c.waiting = Some(package);
            c.reply = None;
        }
        {
            let mut w = lock(&self.shared.writer);
            let Writer { stream, buf, .. } = &mut *w;
            let n = req
                .encode(buf)
                .map_err(|_| LinkError::Io(io::ErrorKind::InvalidInput))?;
            write_or_drop(stream, &buf[..n]).map_err(|e| match e {
                ClientSendError::Link(l) => ClientControlError::Link(l),
                _ => ClientControlError::Disconnected,
            })?;
        }
        let deadline = Instant::now() + self.reply_timeout;
        let mut c = lock(&self.shared.control);
        loop {
            if let Some(ok) = c.reply.take() {
                c.waiting = None;
                return if ok {
                    Ok(())
                } else {
                    Err(ClientControlError::Refused(package))
                };
            }
            let now = Instant::now();
            if now >= deadline {
                c.waiting = None;
                return Err(LinkError::Timeout(package).into());
            }
            c = match self.shared.control_cv.wait_timeout(c, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
    }

    /// `P`: pauses streaming (stays paused across reconnects).
    pub fn pause(&self) -> Result<(), ClientControlError> {
        self.control(Request::Pause, PackageType::ControlPackagePause)?;
        self.shared.want_streaming.store(false, Ordering::SeqCst);
        self.shared
            .state
            .store(LinkState::Paused as u8, Ordering::SeqCst);
        Ok(())
    }

    /// `S`: (re)starts streaming.
    pub fn start(&self) -> Result<(), ClientControlError> {
        self.control(Request::Start, PackageType::ControlPackageStart)?;
        self.shared.want_streaming.store(true, Ordering::SeqCst);
        self.shared
            .state
            .store(LinkState::Streaming as u8, Ordering::SeqCst);
        Ok(())
    }

    /// The link state.
    pub fn link_state(&self) -> LinkState {
        LinkState::from_u8(self.shared.state.load(Ordering::SeqCst))
    }

    /// The last link failure, if any.
    pub fn last_error(&self) -> Option<LinkError> {
        *lock(&self.shared.last_error)
    }

    /// Counters.
    pub fn stats(&self) -> ClientStats {
        ClientStats {
            packets: self.shared.packets.load(Ordering::Relaxed),
            reconnects: self.shared.reconnects.load(Ordering::Relaxed),
            link_losses: self.shared.link_losses.load(Ordering::Relaxed),
        }
    }

    /// Stops the receiver thread and closes the socket.
    pub fn close(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(s) = lock(&self.shared.writer).stream.take() {
            let _ = s.shutdown(Shutdown::Both);
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.shared
            .state
            .store(LinkState::Closed as u8, Ordering::SeqCst);
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn write_or_drop(stream: &mut Option<TcpStream>, bytes: &[u8]) -> Result<(), ClientSendError> {
    let s = stream.as_mut().ok_or(ClientSendError::Disconnected)?;
    match s.write_all(bytes) {
        Ok(()) => Ok(()),
        Err(e) => {
            // Wake the receiver, which reconnects.
            let _ = s.shutdown(Shutdown::Both);
            *stream = None;
            Err(ClientSendError::Link(e.into()))
        }
    }
}

fn receiver(sh: Arc<Shared>, session: Session, cfg: ClientConfig) {
    let Session {
        mut conn,
        mut output,
        ..
    } = session;
    let mut state = RobotState::default();
    let poll = Duration::from_millis(50);
    let mut last_data = Instant::now();
    loop {
        if sh.stop.load(Ordering::Relaxed) {
            break;
        }
        let res = conn.poll(&output, &mut state, poll);
        let lost = match res {
            Ok(Event::Data) => {
                let now = Instant::now();
                last_data = now;
                let seq = sh.packets.load(Ordering::Relaxed) + 1;
                sh.latest.publish(&Published {
                    state,
                    received: now,
                    seq,
                });
                sh.has_data.store(true, Ordering::Release);
                sh.packets.store(seq, Ordering::SeqCst);
                if sh.waiters.load(Ordering::SeqCst) > 0 {
                    let _g = lock(&sh.data_mx);
                    sh.data_cv.notify_all();
                }
                None
            }
            Ok(Event::Control(p, ok)) => {
                let mut c = lock(&sh.control);
                if c.waiting == Some(p) {
                    c.reply = Some(ok);
                    sh.control_cv.notify_all();
                }
                if p == PackageType::ControlPackageStart {
                    last_data = Instant::now();
                }
                None
            }
            Ok(Event::Message) => None,
            Ok(Event::Idle) => {
                if sh.want_streaming.load(Ordering::Relaxed)
                    && !output.vars().is_empty()
                    && cfg.data_timeout.is_some_and(|t| last_data.elapsed() > t)
                {
                    Some(LinkError::Timeout(PackageType::DataPackage))
                } else {
                    None
                }
            }
            Err(e) => Some(e),
        };
        let Some(err) = lost else { continue };
        if sh.stop.load(Ordering::Relaxed) {
            break;
        }
        tracing::warn!(target: "s2s_rtde::client", error = %err, "RTDE link lost");
        *lock(&sh.last_error) = Some(err);
        sh.link_losses.fetch_add(1, Ordering::Relaxed);
        conn.shutdown();
        if let Some(s) = lock(&sh.writer).stream.take() {
            let _ = s.shutdown(Shutdown::Both);
        }
        let Some(backoff) = cfg.reconnect else { break };
        sh.state
            .store(LinkState::Reconnecting as u8, Ordering::SeqCst);
        let mut wait = backoff.initial;
        let mut attempts = 0u32;
        let new = loop {
            if sh.stop.load(Ordering::Relaxed) {
                break None;
            }
            sleep_unless_stopped(&sh, wait);
            if sh.stop.load(Ordering::Relaxed) {
                break None;
            }
            let want = sh.want_streaming.load(Ordering::SeqCst);
            match open_session(&cfg, want) {
                Ok(s) if s.output.vars() == output.vars() => break Some(s),
                Ok(_) => {
                    tracing::error!(target: "s2s_rtde::client", "output recipe changed on reconnect; giving up");
                    break None;
                }
                Err(e) => {
                    tracing::debug!(target: "s2s_rtde::client", error = %e, "reconnect failed");
                    attempts += 1;
                    if backoff.max_attempts.is_some_and(|m| attempts >= m) {
                        break None;
                    }
                    wait = (wait * 2).min(backoff.max);
                }
            }
        };
        let Some(s) = new else { break };
        let Ok(ws) = s.conn.try_clone_stream() else {
            break;
        };
        {
            let mut w = lock(&sh.writer);
            w.stream = Some(ws);
            w.inputs = s.inputs;
        }
        conn = s.conn;
        // same variables (checked above), possibly another recipe id
        output = s.output;
        let want = sh.want_streaming.load(Ordering::SeqCst);
        sh.state.store(
            if want {
                LinkState::Streaming
            } else {
                LinkState::Paused
            } as u8,
            Ordering::SeqCst,
        );
        sh.reconnects.fetch_add(1, Ordering::Relaxed);
        last_data = Instant::now();
        tracing::info!(target: "s2s_rtde::client", peer = %conn.peer(), "RTDE reconnected");
    }
    sh.state.store(LinkState::Closed as u8, Ordering::SeqCst);
    let _g = lock(&sh.data_mx);
    sh.data_cv.notify_all();
}

fn sleep_unless_stopped(sh: &Shared, d: Duration) {
    let end = Instant::now() + d;
    while !sh.stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= end {
            break;
        }
        std::thread::sleep((end - now).min(Duration::from_millis(20)));
    }
}
