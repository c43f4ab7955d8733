//! `s2s-rtde`: the Universal Robots Real-Time Data Exchange protocol (v2),
//! client and server side, plus the s2s servo contract.
//!
//! The controller uses the [`client`] against a real UR3e (e-Series, 500 Hz)
//! and against the simulator; the simulator (`hil-sim`) embeds the
//! [`server`]; both share [`servo_contract`] (register map + URScript
//! program) without depending on each other. Plain std threads and socket2;
//! no async runtime.
//!
//! # Layout
//! - [`types`]: [`DataType`] (BOOL … VECTOR6UINT32, wire sizes, names) and a
//!   `Copy` [`Value`].
//! - [`vars`]: the full variable table of `shared/docs/rtde.md` — every
//!   standard output ([`vars::StdOutput`]) and input ([`vars::StdInput`]) with
//!   its exact type, the register families (int/double 0..47, bits 64..127,
//!   the UINT32 bit bundles; input registers readable as outputs) as
//!   [`OutputVar`] / [`InputVar`], and the two fixed-size `Copy` structs they
//!   live in: [`RobotState`] (all outputs, ~3 KB; field names = wire names,
//!   e.g. `state.actual_TCP_pose`) and [`InputState`] (all inputs).
//! - [`codec`]: [`PackageType`] (`#[repr(u8)]`, `b'V'` …), framing on one
//!   persistent [`codec::FrameBuffer`] per connection
//!   ([`codec::FrameError::Incomplete`] = read more,
//!   [`codec::FrameError::Protocol`] = malformed), and typed payloads of every
//!   package both ways: [`codec::Request`] (client → server) and
//!   [`codec::Reply`] (server → client), each with `from_frame` and `encode`.
//! - [`recipe`]: [`OutputRecipe`] / [`InputRecipe`]: built once (allocates),
//!   then `decode_into(&payload, &mut RobotState)`, `encode(&RobotState, ..)`,
//!   `InputRecipe::encode(&InputState, ..)` and `apply` — none allocate.
//! - [`client`]: [`client::Connection`] (synchronous request/reply) and
//!   [`client::Client`] (receiver thread + [`latest::Latest`] cell, reconnect
//!   with backoff).
//! - [`server`]: [`server::Server`] (accepts several clients, shared robot
//!   and I/O state, injectable [`server::Clock`]).
//! - [`servo_contract`]: typed register constants, [`servo_contract::Mode`],
//!   [`servo_contract::ProgramState`], the URScript program
//!   [`servo_contract::SCRIPT`] (`# s2s-servo v2`).
//! - [`ur_codes`]: the UR controller's own codes as `#[repr]` enums —
//!   [`ur_codes::RobotMode`], [`ur_codes::SafetyMode`],
//!   [`ur_codes::RuntimeState`], [`ur_codes::JointMode`] — for both sides.
//! - [`latest`]: the single-writer/many-reader latest-value cell the client
//!   publishes through (no locks, no data race; checked under Miri).
//!
//! # Client (controller side)
//! ```no_run
//! use std::time::Duration;
//! use s2s_rtde::client::{Client, ClientConfig};
//! use s2s_rtde::{InputState, RobotState, servo_contract as sc};
//!
//! let mut cfg = ClientConfig::new("192.168.56.101"); // port 30004
//! cfg.outputs = ["timestamp", "actual_q", "actual_TCP_pose", "actual_TCP_force",
//!                "robot_mode", "safety_mode", "runtime_state"]
//!     .iter().map(|s| s.to_string())
//!     .chain(sc::STATUS_OUTPUTS.iter().map(|s| s.to_string()))
//!     .collect();
//! cfg.inputs = vec![sc::COMMAND_INPUTS.iter().map(|s| s.to_string()).collect()];
//! // cfg.frequency = None -> 500 Hz on e-Series, 125 Hz on CB3 (from `v`)
//! let client = Client::connect(cfg)?; // V(2), v, O, I, S; spawns "rtde-recv"
//! let cmd = client.input_recipe(0).unwrap();
//!
//! let mut state = RobotState::default();  // caller-owned
//! let mut inputs = InputState::default(); // caller-owned
//! let mut seen = 0;
//! loop {
//!     // non-blocking: copy the latest state (or block with wait_newer)
//!     let Some(sample) = client.wait_newer(seen, &mut state, Duration::from_millis(20)) else {
//!         break; // stale: stop streaming targets
//!     };
//!     seen = sample.seq;
//!     sc::PC_HEARTBEAT.set(&mut inputs, seen as i32);
//!     sc::TARGET_POSE[2].set(&mut inputs, state.actual_TCP_pose[2]);
//!     client.send(cmd, &inputs)?; // no allocation
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//! Errors are typed: [`client::ClientConnectError`] (`VersionRefused`,
//! `ConnectTimeout`, `Setup(NotFound { names })`, `Setup(InUse { names })`,
//! `Setup(Refused)` for e.g. an unsupported frequency, `Link(Timeout|Closed|
//! Protocol)`), [`client::ClientSendError`] and [`client::ClientControlError`]
//! (small `Copy` enums for the hot path). [`client::Client::pause`] /
//! [`client::Client::start`] work any number of times;
//! [`client::Client::link_state`], [`client::Client::stats`] and
//! [`client::Client::last_error`] report reconnects.
//!
//! # Server (simulator side)
//! ```
//! use std::sync::Arc;
//! use std::time::Duration;
//! use s2s_rtde::server::{ManualClock, Server, ServerConfig};
//! use s2s_rtde::servo_contract as sc;
//!
//! let clock = Arc::new(ManualClock::new(0)); // or WallClock for real time
//! let cfg = ServerConfig { bind: "127.0.0.1:0".parse().unwrap(), ..Default::default() };
//! let server = Server::bind(cfg, clock.clone())?; // accepts clients on threads
//! let mut t_ns = 0u64;
//! for _tick in 0..3 {
//!     // read what the controller wrote (lockstep: wait_io blocks for it)
//!     let io = server.io();
//!     let _mode = sc::MODE.get(&io.inputs);
//!     let _target = sc::TARGET_POSE.map(|r| r.get(&io.inputs));
//!     // ... step physics ...
//!     t_ns += 2_000_000;
//!     server.step(&clock, t_ns, |s| {
//!         s.timestamp = t_ns as f64 * 1e-9;
//!         s.actual_q = [0.0; 6];
//!         sc::PROGRAM_STATE.set(s, sc::ProgramState::Servoing as i32);
//!     }); // state first, then time, then wake the streamers
//! }
//! # Ok::<(), s2s_rtde::server::ServerBindError>(())
//! ```
//! The server answers `NOT_FOUND` for unknown names and `IN_USE` for inputs
//! owned by another connection (per connection, reusable by its own recipes,
//! released on close), refuses frequencies ≤ 0 / non-finite / above
//! `max_frequency` with recipe id 0 and a log line, streams each client's
//! recipes at their own frequencies in the clock's time (late periods are
//! skipped and counted, never burst), applies input packages to the shared
//! [`server::IoState`] (digital-output/analog/speed-slider masks included)
//! and mirrors them into the robot state, and closes only the offending
//! connection on malformed input. [`server::Server::drop_clients`] forces
//! clients to reconnect (e.g. to emulate a controller restart).
//!
//! # Measured
//! Decode of a 58-variable (1176-byte, ur_rtde's default recipe) data package: ~0.23 µs, zero
//! allocations; client CPU receiving it at 500 Hz: < 1 % of one core. See
//! `rtde/BENCHMARKS.md` for the commands and full numbers.
#![warn(missing_docs)]

pub mod client;
pub mod clock;
pub mod codec;
pub mod latest;
mod plan;
pub mod recipe;
pub mod server;
pub mod servo_contract;
pub mod types;
pub mod ur_codes;
pub mod vars;

pub use codec::{ControllerVersion, PackageType};
pub use recipe::{InputRecipe, OutputRecipe};
pub use types::{DataType, Value};
pub use vars::{InputState, InputVar, OutputVar, RobotState};
