//! The robot as an RL environment: episodes through the running
//! `s2s-controller` over iceoryx2 (the ports and the reset/clear-fault
//! handshake of [`crate::collect`]).
//!
//! One step: the latest observation → the policy's normalised action →
//! [`Env::send`] (refuses NaN/inf; the controller would reject it too) →
//! [`Env::observe`] the next observation. An episode ends on `terminal`
//! (DI 0, success), `truncated` (the controller's step limit), the learner's
//! own `max_steps`, a fault/stop (the next [`Env::reset`] clears it where the
//! controller allows the learner to, else fails naming the faults), or a
//! reset by someone else (aborted).
use super::RlError;
use super::features::{ACT_DIM, Prop, Spaces};
use crate::collect::{self, CollectError, ControllerEnd, Ports, Waits};
use s2s_shm::{Action, ControllerState, ControllerStatus, Observation};
use serde::{Deserialize, Serialize};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// `terminal`: DI 0.
    Success,
    /// `truncated`: the controller's step limit.
    Truncated,
    /// The learner's `max_steps`.
    StepLimit,
    /// Fault or stop.
    Fault,
    /// Reset or homed by someone else.
    Aborted,
}

impl EpisodeEnd {
    /// Success is terminal (no bootstrap); every other end bootstraps.
    pub fn terminal(self) -> bool {
        self == EpisodeEnd::Success
    }
}

/// The result of one step.
#[derive(Debug, Clone, Copy)]
pub struct StepOut {
    /// Proprio of the next observation.
    pub prop: Prop,
    /// Its reward.
    pub reward: f64,
    /// Set when the episode ended with this step.
    pub end: Option<EpisodeEnd>,
}

/// The controller as an environment.
pub struct Env {
    ports: Ports,
    waits: Waits,
    /// Status at connection.
    pub status: ControllerStatus,
    /// Normalisation from the status.
    pub spaces: Spaces,
    episode: u64,
    obs: Observation,
    steps: u32,
    max_steps: u32,
    /// Ticks the controller held during an episode (an answer missed the deadline).
    pub holds: u64,
    /// `policy_version` sent with the actions.
    pub policy_version: u64,
    last_end: Option<EpisodeEnd>,
}

fn prop_of(o: &Observation) -> Prop {
    [
        o.tcp_pose[0],
        o.tcp_pose[1],
        o.tcp_pose[2],
        o.gripper_opening,
    ]
}

impl Env {
    /// Opens the ports and waits for the controller's status. `max_steps`
    /// (0: none) ends episodes on the learner's side.
    pub fn connect(
        namespace: &str,
        timeout: f64,
        reset_timeout: f64,
        max_steps: u32,
    ) -> Result<Self, RlError> {
        if !(timeout > 0.0 && reset_timeout > 0.0) {
            return Err(RlError::Invalid("timeouts must be > 0".into()));
        }
        let waits = Waits {
            namespace: namespace.into(),
            timeout,
            reset_timeout,
        };
        let mut ports = Ports::open(namespace)?;
        let status = ports.wait_status(namespace, timeout)?;
        let spaces = Spaces::from_status(&status)?;
        Ok(Self {
            ports,
            waits,
            status,
            spaces,
            episode: 0,
            obs: Observation::default(),
            steps: 0,
            max_steps,
            holds: 0,
            policy_version: 1,
            last_end: None,
        })
    }

    /// Starts a new episode (home + scene reset); the first proprio.
    pub fn reset(&mut self) -> Result<Prop, RlError> {
        if self.last_end.take() == Some(EpisodeEnd::Fault) {
            self.await_fault_status();
        }
        let (episode, first) = match collect::start_episode(&mut self.ports, &self.waits) {
            // The status can lag the observation that showed the fault: the
            // reset then meets a fault it did not clear. Once more, now that
            // the status shows it (start_episode clears it if allowed).
            Err(e @ CollectError::ResetRefused(_)) => {
                tracing::warn!("{e}; retrying after the controller's status catches up");
                self.await_fault_status();
                collect::start_episode(&mut self.ports, &self.waits)?
            }
            r => r?,
        };
        self.episode = episode;
        self.obs = first;
        self.steps = 0;
        Ok(prop_of(&first))
    }

    /// After a fault seen in an observation, waits (at most `timeout`) until
    /// the controller's status shows it too, or shows it has moved on.
    fn await_fault_status(&mut self) {
        let until =
            std::time::Instant::now() + std::time::Duration::from_secs_f64(self.waits.timeout);
        while std::time::Instant::now() < until {
            if let Some(st) = self.ports.poll_status() {
                let state = ControllerState::from_u8(st.state as u8);
                if matches!(
                    state,
                    Some(ControllerState::Fault | ControllerState::Stopped)
                ) || st.ticks > self.obs.tick + 5
                {
                    return;
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    /// Sends the action answering the latest observation. NaN/inf is refused
    /// here (nothing is sent; the controller holds after its deadline).
    pub fn send(&mut self, a: &[f32; ACT_DIM], who: &'static str) -> Result<(), RlError> {
        let (d, g) = self.spaces.to_robot(a, who)?;
        self.ports.send(Action {
            obs_seq: self.obs.seq,
            policy_version: self.policy_version,
            delta_xyz: d,
            gripper: g,
        })?;
        Ok(())
    }

    /// Waits for the next observation and classifies it.
    pub fn observe(&mut self) -> Result<StepOut, RlError> {
        let o = self.ports.next_obs(self.obs.seq, self.waits.timeout)?;
        // A NaN in the replay would poison every later update and resume:
        // refuse the observation (the controller holds without an action).
        let p = prop_of(&o);
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(RlError::NonFinite(format!(
                "observation seq {}: proprio component {i} is {} (TCP x y z, gripper)",
                o.seq, p[i]
            )));
        }
        if !o.reward.is_finite() {
            return Err(RlError::NonFinite(format!(
                "observation seq {}: reward is {}",
                o.seq, o.reward
            )));
        }
        self.obs = o;
        self.steps += 1;
        let state = collect::state_of(&o);
        if state == Some(ControllerState::Hold) {
            self.holds += 1;
        }
        let end = match collect::controller_end(&o, self.episode) {
            Some(ControllerEnd::Aborted) => Some(EpisodeEnd::Aborted),
            Some(ControllerEnd::Fault) => {
                tracing::warn!(faults = ?self.ports.poll_status().map(|s| s.faults()), "controller fault: episode ends");
                Some(EpisodeEnd::Fault)
            }
            Some(ControllerEnd::Success) => Some(EpisodeEnd::Success),
            Some(ControllerEnd::Truncated) => Some(EpisodeEnd::Truncated),
            None if self.max_steps > 0 && self.steps >= self.max_steps => {
                Some(EpisodeEnd::StepLimit)
            }
            None => None,
        };
        self.last_end = end;
        Ok(StepOut {
            prop: p,
            reward: o.reward,
            end,
        })
    }

    /// The goal-independent proprio of the latest observation.
    pub fn prop(&self) -> Prop {
        prop_of(&self.obs)
    }
}
