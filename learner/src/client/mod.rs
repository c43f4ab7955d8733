//! The learner's client of one running `s2s-controller`: the iceoryx2
//! ports (observations, actions, step records, status, commands), the
//! episode lifecycle (reset, clear a fault where the controller allows the
//! learner to, the first observation) and the one episode loop that demo
//! collection and RL both drive ([`episode::run_episode`]).
//!
//! # Layout
//! * [`ports`] — [`Client`]: opening the services, status, commands, the next
//!   observation, sending an action.
//! * [`episode`] — starting an episode, reading how it ended
//!   ([`EpisodeEnd`]), and the episode loop over an [`episode::Driver`].
//! * [`frames`] — [`Frames`]: each observation paired with its camera
//!   frames (exactly by robot time, else the newest before it).
//!
//! Errors are [`ClientError`]: typed, carrying the [`ControllerState`] and
//! faults the controller reported, so a caller can tell a refused reset
//! from a fault during homing without parsing text.
use s2s_shm::{ControllerState, FaultFlags};

pub mod episode;
pub mod frames;
pub mod ports;

pub use episode::{Driver, EpisodeEnd, EpisodeStats, run_episode};
pub use frames::Frames;
pub use ports::Client;

/// Errors of talking to the controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClientError {
    /// iceoryx2 refused a node, service or port.
    #[error("iceoryx2: {0}")]
    Shm(String),
    /// A namespace or wait that cannot be used.
    #[error("{0}")]
    Invalid(String),
    /// No controller answered on the namespace.
    #[error(
        "no controller status on namespace {namespace:?} within {secs} s (is s2s-controller running with this namespace?)"
    )]
    NoController {
        /// The namespace.
        namespace: String,
        /// The timeout, s.
        secs: f64,
    },
    /// The controller went silent or did not do what was asked in time.
    #[error("timed out after {secs} s waiting for {what} (controller state {state:?})")]
    Timeout {
        /// What was awaited.
        what: &'static str,
        /// The timeout, s.
        secs: f64,
        /// The controller's state in its last status, if any.
        state: Option<ControllerState>,
    },
    /// The controller is in a fault only the operator may clear.
    #[error(
        "controller: in {state:?} with faults {faults:?}, which only the operator may clear: `s2s-controller ctl clear-fault`"
    )]
    OperatorRequired {
        /// Its state.
        state: ControllerState,
        /// Its faults.
        faults: FaultFlags,
    },
    /// The controller is in a fault and does not let the learner clear it.
    #[error(
        "controller: in {state:?} with faults {faults:?}; clear it with `s2s-controller ctl clear-fault`"
    )]
    FaultNotClearable {
        /// Its state.
        state: ControllerState,
        /// Its faults.
        faults: FaultFlags,
    },
    /// The controller refused the episode reset.
    #[error("controller: refused the episode reset in state {state:?}")]
    ResetRefused {
        /// Its state when it refused.
        state: Option<ControllerState>,
    },
    /// The arm faulted while the controller homed it or reset the scene
    /// (e.g. a protective stop on contact); the next reset clears it where
    /// the controller allows the learner to.
    #[error("controller: faulted during the episode reset: {faults:?}")]
    ResetFaulted {
        /// The faults.
        faults: FaultFlags,
    },
    /// New episodes keep starting with `terminal` set before any action.
    #[error(
        "episode {episode} still starts terminal (DI 0 set at step 0) after {tries} resets: \
         is the success input stuck on, or the scene reset not clearing it?"
    )]
    StartsTerminal {
        /// The episode id.
        episode: u64,
        /// Resets tried.
        tries: u32,
    },
    /// The controller publishes limits the learner cannot use.
    #[error("controller: {0}")]
    Limits(String),
    /// SIGINT/SIGTERM: stopped proposing.
    #[error("interrupted (SIGINT/SIGTERM); the controller holds the arm")]
    Interrupted,
}

/// Result of the client.
pub type Result<T> = std::result::Result<T, ClientError>;

/// Wall-clock bounds of talking to the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct Waits {
    /// Wall seconds to wait for the controller's status or next observation.
    pub timeout: f64,
    /// Wall seconds an episode reset (home + scene reset) may take.
    pub reset_timeout: f64,
}

impl Waits {
    /// Both bounds, checked (> 0).
    pub fn new(timeout: f64, reset_timeout: f64) -> Result<Self> {
        if !(timeout > 0.0 && reset_timeout > 0.0) {
            return Err(ClientError::Invalid(format!(
                "timeouts must be > 0 (timeout {timeout}, reset timeout {reset_timeout})"
            )));
        }
        Ok(Self {
            timeout,
            reset_timeout,
        })
    }
}

/// The controller state an observation or status carries (`None`: unknown value).
pub fn state_of(state: u8) -> Option<ControllerState> {
    ControllerState::from_u8(state)
}
