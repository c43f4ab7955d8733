//! `rl bench-update`: `Agent::act` and `Agent::update` timed on a synthetic
//! replay (fake transitions, no controller); `learner/bench/run.sh` sets it
//! beside the PyTorch version (`learner/bench/ibrl_update.py`).
use super::RlError;
use super::agent::AgentKind;
use super::ibrl::{Ibrl, IbrlConfig};
use super::nets::PolicyConfig;
use super::replay::{Replay, Transition};
use super::run::{Timing, timing};
use crate::support::error::write_json;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// What `rl bench-update` times (see `s2s-learner rl bench-update --help`).
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Critic heads E.
    pub critic_heads: usize,
    /// Batch size.
    pub batch: usize,
    /// Updates to time (after 5 untimed).
    pub updates: usize,
    /// Also write the numbers as JSON here (the schema `learner/bench/ibrl_update.py`
    /// writes, for the side-by-side table).
    pub json: Option<PathBuf>,
}

/// What `rl bench-update --json` writes (and the PyTorch script beside it).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    /// `"s2s-learner (tch)"`.
    pub implementation: String,
    /// How the critic ensemble is computed (`"batched"`).
    pub critic: String,
    /// Critic heads E.
    pub critic_heads: usize,
    /// Batch size.
    pub batch: usize,
    /// libtorch intra-op threads.
    pub threads: i32,
    /// One act (actor, π_IL, target-critic selection).
    pub act: Timing,
    /// Drawing a batch from the synthetic replay.
    pub sample: Timing,
    /// One update on a drawn batch (critic, actor, targets, discriminator).
    pub update: Timing,
}

/// Times `Agent::act` and `Agent::update` on a synthetic replay (fake
/// transitions on a line towards a goal, not robot data).
pub fn bench_update(b: &BenchOptions) -> Result<(), RlError> {
    use super::features::{FEATURE_VERSION, Spaces};
    let sp = Spaces {
        feature_version: FEATURE_VERSION,
        step_max_axis: [0.01; 3],
        gripper_min: 0.0,
        gripper_max: 0.05,
        box_min: [-0.45, -0.45, 0.0],
        box_max: [0.45, 0.45, 0.5],
    };
    let cfg = IbrlConfig {
        critic_heads: b.critic_heads,
        critic_subset: 2.min(b.critic_heads),
        batch: b.batch,
        ..Default::default()
    };
    let goal = [-0.23, -0.18, 0.03];
    let fake = |e: u32| -> Vec<Transition> {
        (0..60)
            .map(|s| {
                let z = 0.15 - 0.002 * f64::from(s);
                Transition {
                    episode: e,
                    step: s,
                    prop: [-0.3, -0.13, z, 0.0],
                    goal,
                    action: [0.0, 0.0, -0.2, -1.0],
                    reward: 0.0,
                    next_prop: [-0.3, -0.13, z - 0.002, 0.0],
                    terminal: false,
                    last: s == 59,
                }
            })
            .collect()
    };
    let replay = Replay {
        demos: (0..3).flat_map(fake).collect(),
        online: (3..30).flat_map(fake).collect(),
    };
    let mut agent = Ibrl::new(
        cfg.clone(),
        super::nets::Policy::new(&PolicyConfig::default()),
        AgentKind::Ibrl,
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let (mut act, mut smp, mut upd) = (Vec::new(), Vec::new(), Vec::new());
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    for i in 0..b.updates + 5 {
        let o = sp.obs(&[-0.3, -0.13, 0.1, 0.0], &goal);
        let t0 = Instant::now();
        let _ = agent.act(&o, true, false, &mut rng)?;
        let a_ms = ms(t0);
        let t1 = Instant::now();
        let batch = replay
            .sample(&sp, &cfg.sample_config(), &mut rng)
            .ok_or_else(|| RlError::Invalid("empty replay".into()))?;
        let s_ms = ms(t1);
        let t2 = Instant::now();
        let _ = agent.update_batch(&batch, &mut rng)?;
        if i >= 5 {
            act.push(a_ms);
            smp.push(s_ms);
            upd.push(ms(t2));
        }
    }
    let rep = BenchReport {
        implementation: "s2s-learner (tch)".into(),
        critic: "batched".into(),
        critic_heads: b.critic_heads,
        batch: b.batch,
        threads: tch::get_num_threads(),
        act: timing(&act),
        sample: timing(&smp),
        update: timing(&upd),
    };
    println!(
        "E = {}, batch {}, {} threads: act {:.2} ms (p50 {:.2}, p99 {:.2}); sample {:.2} ms; update {:.1} ms (p50 {:.1}, p99 {:.1})",
        rep.critic_heads,
        rep.batch,
        rep.threads,
        rep.act.mean_ms,
        rep.act.p50_ms,
        rep.act.p99_ms,
        rep.sample.mean_ms,
        rep.update.mean_ms,
        rep.update.p50_ms,
        rep.update.p99_ms
    );
    if let Some(p) = &b.json {
        write_json(p, &rep)?;
    }
    Ok(())
}
