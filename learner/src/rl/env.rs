//! The robot as an RL environment: the learner's one episode loop
//! ([`crate::client::run_episode`]) driven by a policy over normalised
//! observations and actions.
//!
//! One step: the latest observation → the policy's normalised action →
//! sent (NaN/inf refused here; the controller would reject it too) → the
//! next observation, checked (NaN/inf proprio or reward is an error, never
//! recorded) and handed to the caller as a [`Step`]. An episode ends on
//! `terminal` (DI 0, success), `truncated` (the controller's step limit),
//! the learner's own `max_steps`, a fault/stop (the next episode's start
//! clears it where the controller allows the learner to, else fails naming
//! the faults), or a reset by someone else (aborted).
use super::RlError;
use super::features::{ACT_DIM, OBS_DIM, Prop, Spaces};
pub use crate::client::EpisodeEnd;
use crate::client::{Client, Driver, EpisodeStats, Waits, run_episode};
use s2s_shm::{Action, ControllerStatus, Observation};

/// What a policy proposes for one observation.
#[derive(Debug, Clone, Copy)]
pub struct Proposal {
    /// The normalised action.
    pub action: [f32; ACT_DIM],
    /// Who proposed it (named when it is NaN).
    pub who: &'static str,
    /// The `policy_version` sent with it.
    pub version: u64,
}

/// One step of an episode, as the caller sees it.
#[derive(Debug, Clone, Copy)]
pub struct Step {
    /// Proprio the action answered.
    pub prop: Prop,
    /// The normalised action sent.
    pub action: [f32; ACT_DIM],
    /// Reward of the next observation.
    pub reward: f64,
    /// Proprio of the next observation.
    pub next_prop: Prop,
    /// Set when the episode ended with this step.
    pub end: Option<EpisodeEnd>,
}

/// What an online session runs its episodes in: the controller ([`Env`]);
/// unit tests use a fake.
pub trait Environment {
    /// The normalisation of observations and actions.
    fn spaces(&self) -> &Spaces;
    /// One episode: `actor` answers every (normalised) observation of it
    /// with g = `goal` and sees every step.
    fn episode<A: Actor>(
        &mut self,
        goal: &[f64; 3],
        actor: &mut A,
    ) -> Result<EpisodeStats, RlError>;
}

impl Environment for Env {
    fn spaces(&self) -> &Spaces {
        &self.spaces
    }

    fn episode<A: Actor>(
        &mut self,
        goal: &[f64; 3],
        actor: &mut A,
    ) -> Result<EpisodeStats, RlError> {
        Env::episode(self, goal, actor)
    }
}

/// The controller as an environment.
pub struct Env {
    client: Client,
    /// Status at connection.
    pub status: ControllerStatus,
    /// Normalisation from the status.
    pub spaces: Spaces,
    max_steps: u32,
    /// Ticks the controller held during episodes (an answer missed the deadline).
    pub holds: u64,
    /// Wall time in episode starts (home + scene reset), s.
    pub reset_s: f64,
    /// Wall time waiting for the next observation after an action, s.
    pub wait_s: f64,
}

fn prop_of(o: &Observation) -> Prop {
    [
        o.tcp_pose[0],
        o.tcp_pose[1],
        o.tcp_pose[2],
        o.gripper_opening,
    ]
}

/// What answers an episode's observations and sees its steps.
pub trait Actor {
    /// The proposal for one normalised observation.
    fn propose(&mut self, obs: &[f32; OBS_DIM]) -> Result<Proposal, RlError>;
    /// One step (the next observation checked finite).
    fn record(&mut self, step: Step) -> Result<(), RlError>;
}

/// An [`Actor`] of two closures.
pub struct FnActor<P, S>(pub P, pub S);

impl<P, S> Actor for FnActor<P, S>
where
    P: FnMut(&[f32; OBS_DIM]) -> Result<Proposal, RlError>,
    S: FnMut(Step) -> Result<(), RlError>,
{
    fn propose(&mut self, obs: &[f32; OBS_DIM]) -> Result<Proposal, RlError> {
        (self.0)(obs)
    }
    fn record(&mut self, step: Step) -> Result<(), RlError> {
        (self.1)(step)
    }
}

struct PolicyDriver<'a, A> {
    spaces: &'a Spaces,
    goal: [f64; 3],
    actor: &'a mut A,
    last: Option<[f32; ACT_DIM]>,
}

impl<A: Actor> Driver for PolicyDriver<'_, A> {
    type Error = RlError;

    fn act(&mut self, _c: &mut Client, obs: &Observation) -> Result<Option<Action>, RlError> {
        let o = self.spaces.obs(&prop_of(obs), &self.goal);
        let p = self.actor.propose(&o)?;
        let (d, g) = self.spaces.to_robot(&p.action, p.who)?;
        self.last = Some(p.action);
        Ok(Some(Action {
            obs_seq: obs.seq,
            policy_version: p.version,
            delta_xyz: d,
            gripper: g,
        }))
    }

    fn step(
        &mut self,
        _c: &mut Client,
        obs: &Observation,
        _sent: &Action,
        next: &Observation,
        end: Option<EpisodeEnd>,
    ) -> Result<(), RlError> {
        // A NaN in the replay would poison every later update and resume:
        // refuse the observation (the controller holds without an action).
        let p = prop_of(next);
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(RlError::NonFinite(format!(
                "observation seq {}: proprio component {i} is {} (TCP x y z, gripper)",
                next.seq, p[i]
            )));
        }
        if !next.reward.is_finite() {
            return Err(RlError::NonFinite(format!(
                "observation seq {}: reward is {}",
                next.seq, next.reward
            )));
        }
        self.actor.record(Step {
            prop: prop_of(obs),
            action: self.last.unwrap_or([0.0; ACT_DIM]),
            reward: next.reward,
            next_prop: p,
            end,
        })
    }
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
        let waits = Waits::new(timeout, reset_timeout)?;
        let (client, status) = Client::connect(namespace, waits)?;
        let spaces = Spaces::from_status(&status)?;
        Ok(Self {
            client,
            status,
            spaces,
            max_steps,
            holds: 0,
            reset_s: 0.0,
            wait_s: 0.0,
        })
    }

    /// One episode: `actor` answers every (normalised) observation of it
    /// with g = `goal` and sees every step.
    pub fn episode(
        &mut self,
        goal: &[f64; 3],
        actor: &mut impl Actor,
    ) -> Result<EpisodeStats, RlError> {
        let mut d = PolicyDriver {
            spaces: &self.spaces,
            goal: *goal,
            actor,
            last: None,
        };
        let s = run_episode(&mut self.client, &mut d, self.max_steps)?;
        self.holds += u64::from(s.holds);
        self.reset_s += s.reset_s;
        self.wait_s += s.wait_s;
        Ok(s)
    }

    /// Answer latencies (observation received → action sent, ms) since the
    /// last call.
    pub fn take_answer_ms(&mut self) -> Vec<f64> {
        self.client.take_answer_ms()
    }

    /// The controller's newest status.
    pub fn poll_status(&mut self) -> Option<ControllerStatus> {
        self.client.poll_status()
    }
}
