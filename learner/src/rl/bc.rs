//! Behaviour cloning: the demos (`collect run` JSONL files) → transitions
//! and (observation, action) pairs; π_IL trained by MSE; policy folders
//! (`policy.json` + `policy.safetensors`); roll-outs through the controller.
use super::RlError;
use super::env::{Env, EpisodeEnd, FnActor, Proposal};
use super::features::{ACT_DIM, OBS_DIM, Spaces};
use super::nets::{Policy, PolicyConfig, scalar, tensor2};
use super::replay::Transition;
use crate::formats::demo::{ControllerInfo, Outcome, demo_files, read_demo};
pub use crate::formats::policy::{POLICY_FORMAT_VERSION, PolicyFile};
pub use crate::formats::run::EvalEpisode;
use crate::support::optim::Adam;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

/// The demos of a folder as transitions, with the goal and limits.
#[derive(Debug, Clone)]
pub struct Demos {
    /// In demo order, each demo in step order.
    pub transitions: Vec<Transition>,
    /// Task info g: `--goal`, or the mean end point of the demos' trajectories.
    pub goal: [f64; 3],
    /// Spaces from the limits recorded in the first demo header.
    pub spaces: Spaces,
    /// Files read.
    pub files: Vec<PathBuf>,
    /// Demos that ended in success.
    pub successes: usize,
}

fn spaces_of(c: &ControllerInfo) -> Result<Spaces, RlError> {
    let sp = Spaces {
        feature_version: super::features::FEATURE_VERSION,
        step_max_axis: c.step_max.axis,
        gripper_min: c.gripper_min,
        gripper_max: c.gripper_max,
        box_min: c.box_min,
        box_max: c.box_max,
    };
    sp.validate()?;
    Ok(sp)
}

/// Reads every `demo-*.jsonl` of `dir`.
pub fn load_demos(dir: &Path, goal: Option<[f64; 3]>) -> Result<Demos, RlError> {
    let files = demo_files(dir)?;
    if files.is_empty() {
        return Err(RlError::Invalid(format!(
            "no demo-*.jsonl in {}",
            dir.display()
        )));
    }
    let mut transitions = Vec::new();
    let mut ends = Vec::new();
    let mut spaces = None;
    let mut successes = 0;
    for (k, f) in files.iter().enumerate() {
        let d = read_demo(f)?;
        if let Some(e) = d.header.trajectory.last() {
            ends.push(*e);
        }
        if spaces.is_none() {
            spaces = Some(spaces_of(&d.header.controller)?);
        }
        if d.end.as_ref().map(|e| e.outcome) == Some(Outcome::Success) {
            successes += 1;
        }
        let g = goal.unwrap_or([0.0; 3]); // patched below when derived
        let n = d.steps.len();
        for i in 0..n.saturating_sub(1) {
            let (s, nx) = (&d.steps[i], &d.steps[i + 1]);
            let Some(a) = &s.action else { continue };
            let p = |o: &s2s_shm::Observation| {
                [
                    o.tcp_pose[0],
                    o.tcp_pose[1],
                    o.tcp_pose[2],
                    o.gripper_opening,
                ]
            };
            let sp = spaces
                .as_ref()
                .ok_or_else(|| RlError::Invalid("no limits".into()))?;
            transitions.push(Transition {
                episode: k as u32,
                step: i as u32,
                prop: p(&s.obs),
                goal: g,
                action: sp.from_robot(a.delta_xyz, a.gripper),
                reward: nx.obs.reward as f32,
                next_prop: p(&nx.obs),
                terminal: nx.obs.terminal != 0,
                last: i + 2 == n || nx.obs.terminal != 0 || nx.obs.truncated != 0,
            });
        }
    }
    if transitions.is_empty() {
        return Err(RlError::Invalid(format!(
            "the demos in {} hold no (observation, action) steps",
            dir.display()
        )));
    }
    let goal = match goal {
        Some(g) => g,
        None => {
            let n = ends.len().max(1) as f64;
            let mut g = [0.0; 3];
            for e in &ends {
                for i in 0..3 {
                    g[i] += e[i] / n;
                }
            }
            g
        }
    };
    for t in &mut transitions {
        t.goal = goal;
    }
    Ok(Demos {
        transitions,
        goal,
        spaces: spaces.ok_or_else(|| RlError::Invalid("no demo header".into()))?,
        files,
        successes,
    })
}

/// Writes `policy.json` + `policy.safetensors` into `dir`.
pub fn save_policy(dir: &Path, p: &Policy, meta: &PolicyFile) -> Result<(), RlError> {
    std::fs::create_dir_all(dir).map_err(|e| RlError::io(dir, e))?;
    p.vs.save(dir.join("policy.safetensors"))?;
    crate::support::error::write_json(&dir.join("policy.json"), meta)?;
    Ok(())
}

/// Reads a policy folder; names the missing or bad file.
pub fn load_policy(dir: &Path) -> Result<(Policy, PolicyFile), RlError> {
    let j = dir.join("policy.json");
    let w = dir.join("policy.safetensors");
    for f in [&j, &w] {
        if !f.is_file() {
            return Err(RlError::Checkpoint {
                path: f.clone(),
                msg: "missing (not a policy folder? `bc train --out` writes one)".into(),
            });
        }
    }
    let meta: PolicyFile = crate::support::error::read_json(&j)?;
    if meta.version != POLICY_FORMAT_VERSION {
        return Err(RlError::Checkpoint {
            path: j,
            msg: format!(
                "version {} (this build reads {POLICY_FORMAT_VERSION})",
                meta.version
            ),
        });
    }
    meta.spaces.validate()?;
    let mut p = Policy::new(&meta.policy);
    p.vs.load(&w).map_err(|e| RlError::Checkpoint {
        path: w.clone(),
        msg: e.to_string(),
    })?;
    Ok((p, meta))
}

/// BC hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcConfig {
    /// Network shape.
    pub policy: PolicyConfig,
    /// Optimiser steps.
    pub steps: usize,
    /// Batch size.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Held-out fraction of the (observation, action) pairs.
    pub val_frac: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            policy: PolicyConfig::default(),
            steps: 2000,
            batch: 256,
            lr: 1e-3,
            val_frac: 0.2,
            seed: 0,
        }
    }
}

/// The result of BC training (`bc.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BcReport {
    /// Hyper-parameters.
    pub config: BcConfig,
    /// Pairs trained on / held out.
    pub train_pairs: usize,
    /// Held-out pairs.
    pub val_pairs: usize,
    /// MSE on the training pairs at the start.
    pub train_loss_start: f64,
    /// MSE on the training pairs at the end (dropout off).
    pub train_loss: f64,
    /// MSE on the held-out pairs at the end (NaN without any).
    pub val_loss: f64,
    /// Training seconds.
    pub seconds: f64,
}

/// MSE of `p` (dropout off) on pairs `(obs, act)`.
fn mse(p: &Policy, obs: &Tensor, act: &Tensor) -> f64 {
    if obs.size()[0] == 0 {
        return f64::NAN;
    }
    tch::no_grad(|| scalar(&(p.forward(obs, false) - act).square().mean(Kind::Float)))
}

/// Trains π_IL by MSE on `(obs, act)` pairs.
pub fn train_bc(
    obs: &[[f32; OBS_DIM]],
    act: &[[f32; ACT_DIM]],
    cfg: &BcConfig,
    mut log: impl FnMut(usize, f64, f64),
) -> Result<(Policy, BcReport), RlError> {
    if obs.is_empty() || obs.len() != act.len() {
        return Err(RlError::Invalid(format!(
            "BC needs (observation, action) pairs; got {} / {}",
            obs.len(),
            act.len()
        )));
    }
    if !(cfg.lr > 0.0 && cfg.batch > 0 && (0.0..1.0).contains(&cfg.val_frac)) {
        return Err(RlError::Invalid(format!("bad BC config {cfg:?}")));
    }
    let t0 = std::time::Instant::now();
    tch::manual_seed(cfg.seed as i64);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut idx: Vec<usize> = (0..obs.len()).collect();
    idx.shuffle(&mut rng);
    let n_val = ((obs.len() as f64) * cfg.val_frac).floor() as usize;
    let (val, tr) = idx.split_at(n_val);
    let pack = |ix: &[usize]| {
        let o: Vec<f32> = ix.iter().flat_map(|&i| obs[i]).collect();
        let a: Vec<f32> = ix.iter().flat_map(|&i| act[i]).collect();
        (tensor2(&o, OBS_DIM), tensor2(&a, ACT_DIM))
    };
    let (to, ta) = pack(tr);
    let (vo, va) = pack(val);
    let p = Policy::new(&cfg.policy);
    let mut opt = Adam::new(&p.vs, cfg.lr);
    let start = mse(&p, &to, &ta);
    let n = tr.len() as i64;
    for step in 0..cfg.steps {
        let b = Tensor::randint(n, [cfg.batch.min(tr.len()) as i64], tch::kind::INT64_CPU);
        opt.zero_grad();
        let loss = (p.forward(&to.index_select(0, &b), true) - ta.index_select(0, &b))
            .square()
            .mean(Kind::Float);
        loss.backward();
        opt.step()?;
        if step % 100 == 0 || step + 1 == cfg.steps {
            let l = scalar(&loss);
            if !l.is_finite() {
                return Err(RlError::NonFinite(format!("BC loss at step {step}")));
            }
            log(step, l, mse(&p, &vo, &va));
        }
    }
    let rep = BcReport {
        config: cfg.clone(),
        train_pairs: tr.len(),
        val_pairs: val.len(),
        train_loss_start: start,
        train_loss: mse(&p, &to, &ta),
        val_loss: mse(&p, &vo, &va),
        seconds: t0.elapsed().as_secs_f64(),
    };
    Ok((p, rep))
}

/// Rolls `act` out for `episodes` episodes (no learning); the actions
/// carry `policy_version` `version`.
pub fn rollout(
    env: &mut Env,
    goal: &[f64; 3],
    episodes: usize,
    mut act: impl FnMut(&[f32; OBS_DIM]) -> Result<[f32; ACT_DIM], RlError>,
    who: &'static str,
    version: u64,
) -> Result<Vec<EvalEpisode>, RlError> {
    let mut out = Vec::new();
    for _ in 0..episodes {
        let mut ret = 0.0;
        let mut prop = None;
        let mut a = FnActor(
            |o: &[f32; OBS_DIM]| {
                Ok(Proposal {
                    action: act(o)?,
                    who,
                    version,
                })
            },
            |s: super::env::Step| {
                ret += s.reward;
                prop = Some(s.next_prop);
                Ok(())
            },
        );
        let st = env.episode(goal, &mut a)?;
        let end = st.end;
        let steps = st.steps;
        let p = prop.unwrap_or([
            st.last.tcp_pose[0],
            st.last.tcp_pose[1],
            st.last.tcp_pose[2],
            st.last.gripper_opening,
        ]);
        let d =
            ((p[0] - goal[0]).powi(2) + (p[1] - goal[1]).powi(2) + (p[2] - goal[2]).powi(2)).sqrt();
        tracing::info!(?end, steps, ret, goal_dist_mm = d * 1e3, "{who} episode");
        out.push(EvalEpisode {
            end,
            steps,
            env_return: ret,
            final_goal_dist: d,
        });
    }
    Ok(out)
}

/// The success rate of evaluated episodes.
pub fn success_rate(e: &[EvalEpisode]) -> f64 {
    if e.is_empty() {
        return f64::NAN;
    }
    e.iter().filter(|x| x.end == EpisodeEnd::Success).count() as f64 / e.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fake data (not robot data): actions a fixed smooth function of the
    /// observation; BC must fit it.
    #[test]
    fn bc_loss_decreases_on_a_tiny_fake_dataset() {
        let _g = crate::torch_rng_lock();
        let mut obs = Vec::new();
        let mut act = Vec::new();
        for i in 0..200 {
            let x = (i as f32 * 0.37).sin();
            let y = (i as f32 * 0.11).cos();
            obs.push([x, y, 0.5 * x, -1.0, 0.1, -0.2, 0.3]);
            act.push([(-x).tanh(), (-y).tanh(), 0.5 * x * y, -1.0]);
        }
        let cfg = BcConfig {
            steps: 300,
            batch: 64,
            policy: PolicyConfig {
                hidden: vec![64, 64],
                dropout: 0.0,
            },
            ..Default::default()
        };
        let (p, rep) = train_bc(&obs, &act, &cfg, |_, _, _| {}).unwrap();
        assert!(rep.train_loss < 0.25 * rep.train_loss_start, "{rep:?}");
        assert!(rep.val_loss < 0.25 * rep.train_loss_start, "{rep:?}");
        assert_eq!(rep.train_pairs + rep.val_pairs, 200);
        // Round trip through a policy folder gives the same actions.
        let dir = tempfile::tempdir().unwrap();
        let meta = PolicyFile {
            version: POLICY_FORMAT_VERSION,
            kind: "bc".into(),
            policy: cfg.policy.clone(),
            spaces: super::super::features::test_spaces(),
            goal: [0.0, 0.0, 0.1],
        };
        save_policy(dir.path(), &p, &meta).unwrap();
        let (q, m2) = load_policy(dir.path()).unwrap();
        assert_eq!(m2, meta);
        assert_eq!(p.act(&obs[3]), q.act(&obs[3]));
        // A missing weights file is named.
        std::fs::remove_file(dir.path().join("policy.safetensors")).unwrap();
        let e = load_policy(dir.path()).err().unwrap().to_string();
        assert!(e.contains("policy.safetensors"), "{e}");
    }
}
