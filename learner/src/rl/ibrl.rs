//! IBRL (Hu et al. 2023) with the Sketch-to-Skill discriminator reward:
//! TD3 actor and critic ensemble, the frozen BC policy π_IL as a second
//! actor, action selection by the target critic, n-step TD targets with
//! r̂ = r + λ·log D(p, Δp, g).
use super::RlError;
use super::agent::{Acting, AdamSteps, Agent, AgentKind, Decision, UpdateStats, explore_noise};
use super::critic::{Critic, Want};
use super::features::{ACT_DIM, OBS_DIM, Spaces};
use super::nets::{Discriminator, Policy, PolicyConfig, scalar, soft_update};
use super::replay::{Batch, Replay, SampleConfig};
pub use crate::formats::run::{IbrlConfig, SelectMode};
use crate::support::optim::Adam;
use rand::Rng;
use std::path::Path;
use tch::{Kind, Tensor};

impl IbrlConfig {
    /// What sampling a batch needs.
    pub fn sample_config(&self) -> SampleConfig {
        SampleConfig {
            batch: self.batch,
            n_step: self.n_step,
            gamma: self.gamma,
            disc_recent: self.disc_recent,
        }
    }
}

/// `true` (as a bool tensor `[B]`) where the IL proposal is taken.
/// Greedy: `q_il > q_rl`; soft: `u < softmax(β·[q_rl, q_il])_il`, with `u`
/// uniform in [0, 1) per row.
pub fn choose_il(q_rl: &Tensor, q_il: &Tensor, mode: SelectMode, beta: f64, u: &Tensor) -> Tensor {
    match mode {
        SelectMode::Ibrl => q_il.gt_tensor(q_rl),
        SelectMode::IbrlSoft => {
            let p_il = ((q_il - q_rl) * beta).sigmoid();
            u.lt_tensor(&p_il)
        }
    }
}

/// TD3's target action: `clip(a + clip(ε, −c, c), −1, 1)`.
pub fn target_action(a: &Tensor, noise: &Tensor, c: f64) -> Tensor {
    (a + noise.clamp(-c, c)).clamp(-1.0, 1.0)
}

/// The TD target `R + γ^m · Q(s', a')` where `a'` is chosen between the
/// (noisy) RL proposal and the IL proposal by the same rule as when acting,
/// with `q` the target critic's min over its subset. `boot_discount` is 0
/// where the n-step return reached a terminal state. Returns the target and
/// where the IL proposal was bootstrapped from.
#[allow(clippy::too_many_arguments)]
pub fn td_target<E>(
    ret: &Tensor,
    boot_discount: &Tensor,
    next_obs: &Tensor,
    a_rl: &Tensor,
    a_il: &Tensor,
    q: impl Fn(&Tensor, &Tensor) -> Result<Tensor, E>,
    mode: SelectMode,
    beta: f64,
    u: &Tensor,
) -> Result<(Tensor, Tensor), E> {
    // Both proposals through the critic in one batch of 2B.
    let bsz = next_obs.size()[0];
    let both = q(
        &Tensor::cat(&[next_obs, next_obs], 0),
        &Tensor::cat(&[a_rl, a_il], 0),
    )?;
    let (q_rl, q_il) = (both.narrow(0, 0, bsz), both.narrow(0, bsz, bsz));
    let il = choose_il(&q_rl, &q_il, mode, beta, u);
    let q_next = q_il.where_self(&il, &q_rl);
    Ok((ret + boot_discount * q_next, il))
}

/// The IBRL agent: actor, critics, their targets, π_IL, the discriminator
/// and the optimisers. With `use_il` off it is TD3 alone (π_IL acts only
/// during the warm-up and is never bootstrapped from).
pub struct Ibrl {
    /// Hyper-parameters.
    pub cfg: IbrlConfig,
    /// What it acts with: the RL actor, the target critic, π_IL (a snapshot
    /// is a copy of it).
    pub acting: IbrlActing,
    /// Target actor.
    pub actor_t: Policy,
    /// Critic ensemble.
    pub critic: Critic,
    /// Discriminator.
    pub disc: Discriminator,
    /// Adam of the actor.
    pub opt_actor: Adam,
    /// Adam of the critic.
    pub opt_critic: Adam,
    /// Adam of the discriminator.
    pub opt_disc: Adam,
}

/// The weights IBRL acts with: held by the agent (and trained there),
/// copied into each snapshot; one acting rule for both.
pub struct IbrlActing {
    /// π_IL takes part in selection and TD targets (IBRL); off: TD3.
    pub use_il: bool,
    /// RL actor.
    pub actor: Policy,
    /// Target critic.
    pub critic_t: Critic,
    /// Frozen BC policy π_IL.
    pub bc: Policy,
}

impl IbrlActing {
    /// A copy of every weight.
    fn copy(&self) -> Self {
        Self {
            use_il: self.use_il,
            actor: self.actor.copy(),
            critic_t: self.critic_t.copy(),
            bc: self.bc.copy(),
        }
    }

    /// IBRL's acting rule: π_IL during the warm-up, else the RL proposal (+
    /// noise when exploring) or π_IL's, whichever the target critic's min
    /// over heads values more (TD3: always the RL one).
    fn act(
        &self,
        cfg: &IbrlConfig,
        obs: &[f32; OBS_DIM],
        explore: bool,
        warmup: bool,
        rng: &mut impl Rng,
    ) -> Result<Decision, RlError> {
        let noise = |a: [f32; ACT_DIM], rng: &mut _| {
            if explore {
                explore_noise(a, cfg.sigma, rng)
            } else {
                a
            }
        };
        if warmup {
            return Ok(Decision {
                action: noise(self.bc.act(obs), rng),
                il: true,
            });
        }
        let a_rl = noise(self.actor.act(obs), rng);
        if !self.use_il {
            return Ok(Decision {
                action: a_rl,
                il: false,
            });
        }
        let a_il = self.bc.act(obs);
        tch::no_grad(|| {
            // Both proposals in one batch of two through the ensemble.
            let o = Tensor::from_slice(obs).view([1, -1]).repeat([2, 1]);
            let a = Tensor::from_slice(&[a_rl, a_il].concat()).view([2, -1]);
            let q = self.critic_t.forward(&o, &a)?.min_dim(0, false).0;
            let (q_rl, q_il) = (q.narrow(0, 0, 1), q.narrow(0, 1, 1));
            let u = Tensor::from_slice(&[rng.random::<f32>()]);
            let il = choose_il(&q_rl, &q_il, cfg.mode, cfg.beta, &u).int64_value(&[0]) != 0;
            Ok(Decision {
                action: if il { a_il } else { a_rl },
                il,
            })
        })
    }
}

/// A copy of what IBRL acts with, for the actor thread.
pub struct IbrlSnapshot {
    cfg: IbrlConfig,
    acting: IbrlActing,
}

impl Acting for IbrlSnapshot {
    fn act(
        &self,
        obs: &[f32; OBS_DIM],
        explore: bool,
        warmup: bool,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Decision, RlError> {
        self.acting.act(&self.cfg, obs, explore, warmup, rng)
    }
}

impl Ibrl {
    /// Fresh networks (the actor is NOT initialised from π_IL), targets as
    /// copies; `kind` [`AgentKind::Td3`] switches π_IL out of selection.
    pub fn new(cfg: IbrlConfig, mut bc: Policy, kind: AgentKind) -> Self {
        bc.vs.freeze();
        let actor = Policy::new(&cfg.actor);
        let actor_t = Policy::new(&cfg.actor);
        soft_update(&actor_t.vs, &actor.vs, 1.0);
        let critic = Critic::new(cfg.critic_heads, &cfg.critic_hidden);
        let critic_t = Critic::new(cfg.critic_heads, &cfg.critic_hidden);
        soft_update(&critic_t.vs, &critic.vs, 1.0);
        let disc = Discriminator::new();
        let opt_actor = Adam::new(&actor.vs, cfg.lr);
        let opt_critic = Adam::new(&critic.vs, cfg.lr);
        let opt_disc = Adam::new(&disc.vs, cfg.lr);
        Self {
            cfg,
            acting: IbrlActing {
                use_il: kind != AgentKind::Td3,
                actor,
                critic_t,
                bc,
            },
            actor_t,
            critic,
            disc,
            opt_actor,
            opt_critic,
            opt_disc,
        }
    }

    /// The action for one observation. `explore` adds N(0, σ²) to the RL
    /// proposal; `warmup` acts with π_IL (+ noise when exploring).
    pub fn act(
        &self,
        obs: &[f32; OBS_DIM],
        explore: bool,
        warmup: bool,
        rng: &mut impl Rng,
    ) -> Result<Decision, RlError> {
        self.acting.act(&self.cfg, obs, explore, warmup, rng)
    }

    /// One update: critic (n-step TD with the discriminator reward), actor
    /// (−min over all heads), targets (EMA), discriminator (BCE).
    pub fn update_batch(&mut self, b: &Batch, rng: &mut impl Rng) -> Result<UpdateStats, RlError> {
        let cfg = self.cfg.clone();
        let bsz = b.obs.size()[0];
        let n = b.disc_w.size()[1];
        // Discriminator reward of the sampled steps.
        let disc_ret = if cfg.disc_weight > 0.0 {
            (self.disc.log_d(&b.disc_f).view([bsz, n]) * &b.disc_w).sum_dim_intlist(
                [1i64].as_slice(),
                false,
                Kind::Float,
            ) * cfg.disc_weight
        } else {
            b.env_ret.zeros_like()
        };
        let ret = &b.env_ret + &disc_ret;
        // Random subset of the target heads.
        let mut heads: Vec<usize> = (0..self.acting.critic_t.len()).collect();
        for i in (1..heads.len()).rev() {
            heads.swap(i, rng.random_range(0..=i));
        }
        heads.truncate(cfg.critic_subset.clamp(1, self.acting.critic_t.len()));
        let (y, il_frac) = tch::no_grad(|| {
            let a_t = self.actor_t.forward(&b.boot_obs, false);
            let noise = Tensor::randn([bsz, ACT_DIM as i64], tch::kind::FLOAT_CPU) * cfg.sigma;
            let a_rl = target_action(&a_t, &noise, cfg.noise_clip);
            let a_il = self.acting.bc.forward(&b.boot_obs, false);
            let u = Tensor::rand([bsz], tch::kind::FLOAT_CPU);
            let q = |o: &Tensor, a: &Tensor| {
                self.acting
                    .critic_t
                    .forward_heads(o, a, &heads)
                    .map(|q| q.min_dim(0, false).0)
            };
            if !self.acting.use_il {
                // TD3: bootstrap from the RL proposal only.
                let y = &ret + &b.boot_discount * q(&b.boot_obs, &a_rl)?;
                return Ok((y, 0.0));
            }
            let (y, il) = td_target(
                &ret,
                &b.boot_discount,
                &b.boot_obs,
                &a_rl,
                &a_il,
                q,
                cfg.mode,
                cfg.beta,
                &u,
            )?;
            Ok::<_, RlError>((y, scalar(&il.to_kind(Kind::Float).mean(Kind::Float))))
        })?;
        // Critic: Σ_e mean_b (Q_e − y)², differentiated by hand (the fused
        // kernels' backward; no autograd graph).
        let (q, tape) = self.critic.forward_taped(&b.obs, &b.act)?;
        let err = q - y.unsqueeze(0);
        let critic_loss = err
            .square()
            .mean_dim([1i64].as_slice(), false, Kind::Float)
            .sum(Kind::Float);
        let weights = Want {
            weights: true,
            input: false,
        };
        let back = self
            .critic
            .backward(&tape, &(err * (2.0 / bsz as f64)), weights)?;
        self.opt_critic.step_with(&back.grads)?;
        // Actor: maximise the min over all heads. ∂(−mean_b min_e Q_e)/∂a
        // comes from the critic's backward through each row's minimising
        // head only (to its input, no weight gradients), then the actor's
        // own hand-written backward.
        let (a, actor_tape) = self.acting.actor.forward_taped(&b.obs)?;
        let (qa, tape) = self.critic.forward_taped(&b.obs, &a)?;
        let (q_min, dx) = self.critic.min_backward(&tape, &qa, -1.0 / bsz as f64)?;
        let actor_loss = -q_min.mean(Kind::Float);
        let da = dx.narrow(1, OBS_DIM as i64, ACT_DIM as i64);
        let grads = self.acting.actor.backward(&actor_tape, &da)?;
        self.opt_actor.step_with(&grads)?;
        soft_update(&self.acting.critic_t.vs, &self.critic.vs, cfg.tau);
        soft_update(&self.actor_t.vs, &self.acting.actor.vs, cfg.tau);
        // Discriminator: demos vs the current policy's data.
        let mut disc_loss = f64::NAN;
        if cfg.disc_weight > 0.0
            && let Some(neg) = &b.neg
        {
            let (l, grads) = self.disc.loss_and_grads(&b.pos, neg);
            self.opt_disc.step_with(&grads)?;
            disc_loss = scalar(&l);
        }
        Ok(UpdateStats {
            critic_loss: scalar(&critic_loss),
            actor_loss: scalar(&actor_loss),
            disc_loss,
            disc_reward: scalar(&disc_ret.mean(Kind::Float)),
            il_target_frac: il_frac,
        })
    }

    /// Writes every network and optimiser moment into `dir` (which exists).
    pub fn save(&self, dir: &Path) -> crate::Result<AdamSteps> {
        self.acting.actor.vs.save(dir.join("actor.safetensors"))?;
        self.actor_t.vs.save(dir.join("actor_target.safetensors"))?;
        self.critic.vs.save(dir.join("critic.safetensors"))?;
        self.acting
            .critic_t
            .vs
            .save(dir.join("critic_target.safetensors"))?;
        self.disc.vs.save(dir.join("disc.safetensors"))?;
        self.opt_actor.save(&dir.join("adam_actor.safetensors"))?;
        self.opt_critic.save(&dir.join("adam_critic.safetensors"))?;
        self.opt_disc.save(&dir.join("adam_disc.safetensors"))?;
        Ok(AdamSteps {
            actor: self.opt_actor.t,
            critic: self.opt_critic.t,
            disc: self.opt_disc.t,
        })
    }

    /// Loads what [`Ibrl::save`] wrote; every file must be there.
    pub fn load(&mut self, dir: &Path, t: &AdamSteps) -> crate::Result<()> {
        let need = |name: &str| -> crate::Result<std::path::PathBuf> {
            let p = dir.join(name);
            if p.is_file() {
                Ok(p)
            } else {
                Err(crate::LearnerError::Checkpoint {
                    path: dir.to_path_buf(),
                    msg: format!("{name} is missing"),
                })
            }
        };
        let ck = |name: &str, e: tch::TchError| crate::LearnerError::Checkpoint {
            path: dir.join(name),
            msg: e.to_string(),
        };
        for (name, vs) in [
            ("actor.safetensors", &mut self.acting.actor.vs),
            ("actor_target.safetensors", &mut self.actor_t.vs),
            ("critic.safetensors", &mut self.critic.vs),
            ("critic_target.safetensors", &mut self.acting.critic_t.vs),
            ("disc.safetensors", &mut self.disc.vs),
        ] {
            vs.load(need(name)?).map_err(|e| ck(name, e))?;
        }
        self.opt_actor
            .load(&need("adam_actor.safetensors")?, t.actor)?;
        self.opt_critic
            .load(&need("adam_critic.safetensors")?, t.critic)?;
        self.opt_disc
            .load(&need("adam_disc.safetensors")?, t.disc)?;
        Ok(())
    }
}

impl Acting for Ibrl {
    fn act(
        &self,
        obs: &[f32; OBS_DIM],
        explore: bool,
        warmup: bool,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Decision, RlError> {
        Ibrl::act(self, obs, explore, warmup, rng)
    }
}

impl Agent for Ibrl {
    type Snapshot = IbrlSnapshot;

    fn snapshot(&self) -> IbrlSnapshot {
        IbrlSnapshot {
            cfg: self.cfg.clone(),
            acting: self.acting.copy(),
        }
    }

    fn learns(&self) -> bool {
        true
    }

    fn update_every(&self) -> u64 {
        self.cfg.update_every.max(1)
    }

    fn warmup_episodes(&self) -> u32 {
        self.cfg.warmup_episodes
    }

    fn update(
        &mut self,
        replay: &Replay,
        online: usize,
        sp: &Spaces,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Option<UpdateStats>, RlError> {
        let Some(b) = replay.sample_first(online, sp, &self.cfg.sample_config(), rng) else {
            return Ok(None);
        };
        self.update_batch(&b, rng).map(Some)
    }

    fn save(&self, dir: &Path) -> crate::Result<AdamSteps> {
        Ibrl::save(self, dir)
    }

    fn load(&mut self, dir: &Path, steps: &AdamSteps) -> crate::Result<()> {
        Ibrl::load(self, dir, steps)
    }

    fn actor(&self) -> Option<(&Policy, &PolicyConfig)> {
        Some((&self.acting.actor, &self.cfg.actor))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fake data (a hand-made replay, not robot data): one update, a
    /// checkpoint, a fresh agent loaded from it acts the same and continues
    /// with the same Adam step counters; a missing file is named.
    #[test]
    fn ibrl_checkpoint_round_trip_and_missing_file_is_named() {
        use super::super::features::test_spaces;
        use super::super::replay::Transition;
        use rand::SeedableRng;
        let _g = crate::torch_rng_lock();
        let cfg = IbrlConfig {
            batch: 16,
            critic_hidden: vec![32],
            actor: PolicyConfig {
                hidden: vec![32],
                dropout: 0.0,
            },
            ..Default::default()
        };
        let bc = || {
            Policy::new(&PolicyConfig {
                hidden: vec![16],
                dropout: 0.0,
            })
        };
        let tr = |e: u32, s: u32, last: bool| Transition {
            episode: e,
            step: s,
            prop: [-0.3 + 0.01 * f64::from(s), -0.1, 0.1, 0.0],
            goal: [-0.3, -0.1, 0.03],
            action: [0.5, 0.0, -0.5, -1.0],
            reward: f32::from(u8::from(last)),
            next_prop: [-0.29 + 0.01 * f64::from(s), -0.1, 0.1, 0.0],
            terminal: last,
            last,
        };
        let replay = Replay {
            demos: (0..5).map(|s| tr(0, s, s == 4)).collect(),
            online: (0..5).map(|s| tr(1, s, false)).collect(),
        };
        let sp = test_spaces();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut a = Ibrl::new(cfg.clone(), bc(), AgentKind::Ibrl);
        let b = replay.sample(&sp, &cfg.sample_config(), &mut rng).unwrap();
        let st = a.update_batch(&b, &mut rng).unwrap();
        assert!(
            st.critic_loss.is_finite() && st.disc_loss.is_finite(),
            "{st:?}"
        );
        let dir = tempfile::tempdir().unwrap();
        let steps = a.save(dir.path()).unwrap();
        assert_eq!(
            steps,
            AdamSteps {
                actor: 1,
                critic: 1,
                disc: 1
            }
        );
        let mut c = Ibrl::new(cfg.clone(), bc(), AgentKind::Ibrl);
        c.load(dir.path(), &steps).unwrap();
        let o = sp.obs(&[-0.28, -0.1, 0.1, 0.0], &[-0.3, -0.1, 0.03]);
        assert_eq!(a.acting.actor.act(&o), c.acting.actor.act(&o));
        assert_eq!(c.opt_critic.t, 1);
        std::fs::remove_file(dir.path().join("critic_target.safetensors")).unwrap();
        let e = Ibrl::new(cfg, bc(), AgentKind::Ibrl)
            .load(dir.path(), &steps)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("critic_target.safetensors"), "{e}");
    }

    #[test]
    fn ibrl_greedy_and_soft_selection_with_hand_set_q() {
        let q_rl = Tensor::from_slice(&[1.0f32, 0.0, 0.5, 0.30]);
        let q_il = Tensor::from_slice(&[0.0f32, 1.0, 0.5, 0.35]);
        let u = Tensor::from_slice(&[0.5f32; 4]);
        let g = choose_il(&q_rl, &q_il, SelectMode::Ibrl, 10.0, &u);
        assert_eq!(
            Vec::<bool>::try_from(g).unwrap(),
            [false, true, false, true]
        );
        // Soft: P(il) = sigmoid(β (q_il − q_rl)) = [4.5e-5, 0.99995, 0.5, 0.62].
        let frac = |qr: f32, qi: f32| {
            let n = 20_000;
            let u = Tensor::rand([n], tch::kind::FLOAT_CPU);
            let c = choose_il(
                &Tensor::full([n], f64::from(qr), tch::kind::FLOAT_CPU),
                &Tensor::full([n], f64::from(qi), tch::kind::FLOAT_CPU),
                SelectMode::IbrlSoft,
                10.0,
                &u,
            );
            scalar(&c.to_kind(Kind::Float).mean(Kind::Float))
        };
        let _g = crate::torch_rng_lock();
        assert!(frac(1.0, 0.0) < 0.01);
        assert!(frac(0.0, 1.0) > 0.99);
        assert!((frac(0.5, 0.5) - 0.5).abs() < 0.03);
        let p = 1.0 / (1.0 + (-0.5f64).exp());
        assert!((frac(0.30, 0.35) - p).abs() < 0.03, "{}", frac(0.30, 0.35));
        // Deterministic u: takes IL exactly where u < P(il).
        let s = choose_il(
            &Tensor::from_slice(&[0.0f32, 0.0]),
            &Tensor::from_slice(&[0.0f32, 0.0]),
            SelectMode::IbrlSoft,
            10.0,
            &Tensor::from_slice(&[0.49f32, 0.51]),
        );
        assert_eq!(Vec::<bool>::try_from(s).unwrap(), [true, false]);
    }

    #[test]
    fn ibrl_td_target_clips_target_noise_and_picks_by_q() {
        // Target noise beyond ±c is clipped, then the action to [−1, 1].
        let a = Tensor::from_slice(&[0.0f32, 0.9, -0.5, 0.2]).view([1, 4]);
        let noise = Tensor::from_slice(&[5.0f32, 0.2, -5.0, 0.1]).view([1, 4]);
        let t = target_action(&a, &noise, 0.3);
        let v: Vec<f32> = Vec::try_from(t.view([-1])).unwrap();
        for (x, w) in v.iter().zip([0.3f32, 1.0, -0.8, 0.3]) {
            assert!((x - w).abs() < 1e-6, "{v:?}");
        }
        // A hand-written Q (a fake critic): Q(s, a) = −|a − a*|², a* = 0.5·1.
        let q = |_o: &Tensor, a: &Tensor| {
            Ok::<_, std::convert::Infallible>(-(a - 0.5).square().sum_dim_intlist(
                [1i64].as_slice(),
                false,
                Kind::Float,
            ))
        };
        let obs = Tensor::zeros([2, OBS_DIM as i64], tch::kind::FLOAT_CPU);
        let a_rl =
            Tensor::from_slice(&[0.5f32, 0.5, 0.5, 0.5, -1.0, -1.0, -1.0, -1.0]).view([2, 4]);
        let a_il = Tensor::from_slice(&[0.0f32; 8]).view([2, 4]);
        let ret = Tensor::from_slice(&[1.0f32, 2.0]);
        let disc = Tensor::from_slice(&[0.5f32, 0.0]); // row 2: terminal
        let u = Tensor::from_slice(&[0.5f32, 0.5]);
        let (y, il) = td_target(
            &ret,
            &disc,
            &obs,
            &a_rl,
            &a_il,
            q,
            SelectMode::Ibrl,
            10.0,
            &u,
        )
        .unwrap();
        let y: Vec<f32> = Vec::try_from(y).unwrap();
        assert_eq!(Vec::<bool>::try_from(il).unwrap(), [false, true]);
        // Row 1: RL is optimal (Q 0 > Q_il −1): 1 + 0.5·0 = 1.
        // Row 2: terminal: the return only.
        assert_eq!(y, [1.0, 2.0]);
        let disc = Tensor::from_slice(&[0.5f32, 0.5]);
        let y: Vec<f32> = Vec::try_from(
            td_target(
                &ret,
                &disc,
                &obs,
                &a_rl,
                &a_il,
                q,
                SelectMode::Ibrl,
                10.0,
                &u,
            )
            .unwrap()
            .0,
        )
        .unwrap();
        // Row 2: Q_rl = −4·2.25 = −9 < Q_il = −1: bootstraps the IL value.
        assert_eq!(y, [1.0, 2.0 - 0.5]);
    }
}
