//! What the one RL loop ([`super::session`]) is generic over: an
//! [`Agent`] acts on normalised observations, updates from the replay,
//! saves and loads its state; a [`Snapshot`] of its acting weights is what
//! the actor answers observations with while the learner thread updates.
//!
//! Agents: [`super::ibrl::Ibrl`] (IBRL, and TD3-only when π_IL is never
//! chosen after the warm-up) and [`BcOnly`] (π_IL with exploration noise,
//! no updates: the loop records its data like any other agent's).
use super::RlError;
use super::features::{ACT_DIM, OBS_DIM, Spaces};
use super::nets::{Policy, PolicyConfig};
use super::replay::Replay;
pub use crate::formats::run::{AdamSteps, AgentKind, UpdateStats};
use rand::Rng;
use rand_distr::StandardNormal;
use std::path::Path;

/// What `act` decided.
#[derive(Debug, Clone, Copy)]
pub struct Decision {
    /// The normalised action.
    pub action: [f32; ACT_DIM],
    /// π_IL's proposal was taken.
    pub il: bool,
}

/// N(0, σ²) exploration noise from `rng` (not libtorch's global generator,
/// which the learner thread's updates draw from), clipped to [−1, 1].
pub fn explore_noise(a: [f32; ACT_DIM], sigma: f64, rng: &mut impl Rng) -> [f32; ACT_DIM] {
    let mut out = a;
    for v in &mut out {
        let n: f64 = rng.sample(StandardNormal);
        *v = (f64::from(*v) + n * sigma).clamp(-1.0, 1.0) as f32;
    }
    out
}

/// Acting: the answer to one normalised observation.
pub trait Acting: Send + 'static {
    /// `explore` adds N(0, σ²) to the proposal; `warmup` acts with π_IL.
    fn act(
        &self,
        obs: &[f32; OBS_DIM],
        explore: bool,
        warmup: bool,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Decision, RlError>;
}

/// An RL agent: act, update, save, load.
pub trait Agent: Acting {
    /// A copy of the weights acting needs, published to the actor.
    type Snapshot: Acting;

    /// The copy.
    fn snapshot(&self) -> Self::Snapshot;

    /// Whether [`Agent::update`] does anything (the loop schedules no
    /// updates otherwise).
    fn learns(&self) -> bool;

    /// Updates per env step (the loop's fixed ratio; `update_every`).
    fn update_every(&self) -> u64;

    /// Warm-up episodes acted by π_IL before any update.
    fn warmup_episodes(&self) -> u32;

    /// One update on a batch of the demos and the first `online` online
    /// transitions; `None` when there is nothing to learn from yet.
    fn update(
        &mut self,
        replay: &Replay,
        online: usize,
        sp: &Spaces,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Option<UpdateStats>, RlError>;

    /// Writes the agent's state into `dir` (which exists).
    fn save(&self, dir: &Path) -> crate::Result<AdamSteps>;

    /// Loads what [`Agent::save`] wrote.
    fn load(&mut self, dir: &Path, steps: &AdamSteps) -> crate::Result<()>;

    /// The RL actor as a policy (`rl run` writes it to `actor/`), if any.
    fn actor(&self) -> Option<(&Policy, &PolicyConfig)> {
        None
    }
}

/// π_IL alone: the BC policy with exploration noise, no learning.
pub struct BcOnly {
    /// π_IL.
    pub bc: Policy,
    /// Its shape (for copies).
    pub cfg: PolicyConfig,
    /// Exploration noise σ.
    pub sigma: f64,
}

impl Acting for BcOnly {
    fn act(
        &self,
        obs: &[f32; OBS_DIM],
        explore: bool,
        _warmup: bool,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Decision, RlError> {
        let a = self.bc.act(obs);
        Ok(Decision {
            action: if explore {
                explore_noise(a, self.sigma, rng)
            } else {
                a
            },
            il: true,
        })
    }
}

impl Agent for BcOnly {
    type Snapshot = BcOnly;

    fn snapshot(&self) -> BcOnly {
        BcOnly {
            bc: self.bc.copy(),
            cfg: self.cfg.clone(),
            sigma: self.sigma,
        }
    }

    fn learns(&self) -> bool {
        false
    }

    fn update_every(&self) -> u64 {
        1
    }

    fn warmup_episodes(&self) -> u32 {
        0
    }

    fn update(
        &mut self,
        _: &Replay,
        _: usize,
        _: &Spaces,
        _: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Option<UpdateStats>, RlError> {
        Ok(None)
    }

    fn save(&self, _dir: &Path) -> crate::Result<AdamSteps> {
        Ok(AdamSteps::default())
    }

    fn load(&mut self, _dir: &Path, _steps: &AdamSteps) -> crate::Result<()> {
        Ok(())
    }
}
