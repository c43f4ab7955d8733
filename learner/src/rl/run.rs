//! The work of the `bc` and `rl` subcommands (their command lines:
//! [`crate::cli::bc`], [`crate::cli::rl`]). `rl run` sets up (or resumes) a run
//! folder and runs the online session ([`super::session`]) with the agent
//! `--agent` names: episodes through the controller, updates on the
//! learner thread (one every `update_every` env steps), every transition
//! appended to `replay.bin`, a checkpoint every `--ckpt-every` env steps,
//! and `--resume` after a crash or kill from the latest checkpoint plus the
//! replay file.
use super::RlError;
use super::agent::{Agent, AgentKind, BcOnly};
use super::bc::{self, BcConfig, BcReport, EvalEpisode, PolicyFile};
use super::curve::{self, EpisodeLog};
use super::env::{Env, EpisodeEnd};
use super::features::{ACT_DIM, OBS_DIM};
use super::ibrl::{Ibrl, IbrlConfig, SelectMode};
use super::nets::PolicyConfig;
use super::replay::{Replay, ReplayFile, Transition};
pub use super::session::Pace;
use super::session::{SessionConfig, SessionStart, checkpoint_now, latest_path, run_session};
use crate::formats::run::policy_ibrl;
pub use crate::formats::run::{
    CheckpointState, EvalReport, Latest, RUN_FORMAT_VERSION, RunFile, RunSummary, Selected, Timing,
    TrainEval,
};
use crate::support::error::{read_json, write_json};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

// ---------------------------------------------------------------- bc

/// What `bc train` trains on and where it writes (see `s2s-learner bc train --help`).
#[derive(Debug, Clone)]
pub struct BcTrainOptions {
    /// Folder of demo files (`collect run --out`).
    pub demos: PathBuf,
    /// Output policy folder (policy.json, policy.safetensors, bc.json, bc.csv).
    pub out: PathBuf,
    /// Task info g, `x,y,z` m (default: mean end point of the demos' trajectories).
    pub goal: Option<[f64; 3]>,
    /// Optimiser steps.
    pub steps: usize,
    /// Batch size.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Dropout (paper's actor: 0.5).
    pub dropout: f64,
    /// Hidden widths.
    pub hidden: Vec<i64>,
    /// Held-out fraction.
    pub val_frac: f64,
    /// Seed.
    pub seed: u64,
}

/// `bc train`: π_IL by MSE on the demo files of `a.demos`, written as a
/// policy folder with `bc.json` and `bc.csv`. Returns the demos it trained on
/// and the report.
pub fn bc_train(a: &BcTrainOptions) -> Result<(bc::Demos, BcReport), RlError> {
    let demos = bc::load_demos(&a.demos, a.goal)?;
    let sp = &demos.spaces;
    let obs: Vec<[f32; OBS_DIM]> = demos
        .transitions
        .iter()
        .map(|t| sp.obs(&t.prop, &t.goal))
        .collect();
    let act: Vec<[f32; ACT_DIM]> = demos.transitions.iter().map(|t| t.action).collect();
    let cfg = BcConfig {
        policy: PolicyConfig {
            hidden: a.hidden.clone(),
            dropout: a.dropout,
        },
        steps: a.steps,
        batch: a.batch,
        lr: a.lr,
        val_frac: a.val_frac,
        seed: a.seed,
    };
    std::fs::create_dir_all(&a.out).map_err(|e| RlError::io(&a.out, e))?;
    let mut csv = String::from("step,train_batch_loss,val_loss\n");
    let (p, rep) = bc::train_bc(&obs, &act, &cfg, |s, l, v| {
        csv.push_str(&format!("{s},{l:.6},{v:.6}\n"));
    })?;
    let csv_path = a.out.join("bc.csv");
    std::fs::write(&csv_path, csv).map_err(|e| RlError::io(&csv_path, e))?;
    bc::save_policy(
        &a.out,
        &p,
        &PolicyFile {
            version: bc::POLICY_FORMAT_VERSION,
            kind: "bc".into(),
            policy: cfg.policy.clone(),
            spaces: demos.spaces.clone(),
            goal: demos.goal,
        },
    )?;
    write_json(&a.out.join("bc.json"), &rep)?;
    Ok((demos, rep))
}

/// `bc eval`: `episodes` roll-outs of the policy folder `policy` through
/// the controller (printed as they go).
pub fn bc_eval(
    policy: &Path,
    ctl: &ControllerOptions,
    episodes: usize,
) -> Result<EvalReport, RlError> {
    let (p, meta) = bc::load_policy(policy)?;
    let mut env = connect(ctl)?;
    check_spaces(&env, &meta, policy)?;
    let eps = bc::rollout(
        &mut env,
        &meta.goal,
        episodes,
        |o| Ok(p.act(o)),
        "policy",
        1,
    )?;
    Ok(eval_report(policy.display().to_string(), eps))
}

fn eval_report(policy: String, episodes: Vec<EvalEpisode>) -> EvalReport {
    EvalReport {
        policy,
        success_rate: bc::success_rate(&episodes),
        episodes,
    }
}

/// Prints an evaluation: one line per episode, then the success rate.
pub fn print_eval(r: &EvalReport) {
    for (i, e) in r.episodes.iter().enumerate() {
        println!(
            "  episode {i}: {:?} after {} steps, final TCP {:.1} mm from the goal",
            e.end,
            e.steps,
            e.final_goal_dist * 1e3
        );
    }
    println!(
        "{}: success rate {:.2} ({}/{})",
        r.policy,
        r.success_rate,
        r.episodes
            .iter()
            .filter(|e| e.end == EpisodeEnd::Success)
            .count(),
        r.episodes.len()
    );
}

/// Where the controller is and how long to wait for it.
#[derive(Debug, Clone)]
pub struct ControllerOptions {
    /// Controller namespace.
    pub namespace: String,
    /// Wall seconds to wait for a status or the next observation.
    pub timeout: f64,
    /// Wall seconds an episode reset may take.
    pub reset_timeout: f64,
    /// Learner-side episode step limit (0: only the controller's).
    pub max_steps: u32,
}

fn connect(c: &ControllerOptions) -> Result<Env, RlError> {
    Env::connect(&c.namespace, c.timeout, c.reset_timeout, c.max_steps)
}

fn check_spaces(env: &Env, meta: &PolicyFile, dir: &Path) -> Result<(), RlError> {
    if env.spaces != meta.spaces {
        return Err(RlError::Invalid(format!(
            "the controller's limits {:?} differ from those {} was trained with {:?}",
            env.spaces,
            dir.display(),
            meta.spaces
        )));
    }
    Ok(())
}

// ---------------------------------------------------------------- rl run

pub(crate) fn timing(v: &[f64]) -> Timing {
    if v.is_empty() {
        return Timing::default();
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
    Timing {
        n: s.len(),
        mean_ms: s.iter().sum::<f64>() / s.len() as f64,
        p50_ms: q(0.5),
        p99_ms: q(0.99),
    }
}

/// The candidate the final evaluation takes (`choose`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Choice {
    /// The agent of the best evaluation during training (`best/`).
    Best,
    /// The agent at the end of training.
    End,
    /// π_IL alone.
    Il,
}

/// The selection rule of `--select`, on the rates alone: which candidate
/// the final evaluation takes. `best` is the highest greedy rate during
/// training (`best_rate`, the later of equals), or π_IL before RL
/// (`bc_rate`) when it is strictly higher; `best-rl` the same without π_IL;
/// without evaluations during training, and with `last`, the agent at the end.
pub fn choose(rule: &str, bc_rate: Option<f64>, best_rate: Option<f64>) -> Choice {
    match (rule, best_rate, bc_rate) {
        ("best", Some(b), Some(il)) if il > b => Choice::Il,
        ("best" | "best-rl", Some(_), _) => Choice::Best,
        _ => Choice::End,
    }
}

/// `best/best.json`: the best agent so far, saved in `best/`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct BestFile {
    eval: TrainEval,
    adam: crate::rl::agent::AdamSteps,
}

fn write_curves(
    out: &Path,
    window: usize,
    bc_rate: Option<f64>,
) -> Result<Vec<EpisodeLog>, RlError> {
    let eps = curve::read_episodes(&out.join("episodes.jsonl"))?;
    let c = curve::curve(&eps, window);
    curve::write_csv(&out.join("curve.csv"), &c)?;
    write_json(&out.join("curve.json"), &c)?;
    let bc: Vec<(String, f64)> = bc_rate
        .map(|r| ("BC alone".to_string(), r))
        .into_iter()
        .collect();
    curve::plot(&out.join("curve.svg"), &[("IBRL".into(), c)], &bc)?;
    Ok(eps)
}

/// What `rl run` runs with (see `s2s-learner rl run --help`).
#[derive(Debug, Clone)]
pub struct RlRunOptions {
    /// The controller.
    pub ctl: ControllerOptions,
    /// Run folder.
    pub out: PathBuf,
    /// Demo folder (the replay is initialised with them; discriminator positives).
    pub demos: Option<PathBuf>,
    /// π_IL policy folder (`bc train --out`).
    pub bc: Option<PathBuf>,
    /// Continue the run in --out from its latest checkpoint and replay file.
    pub resume: bool,
    /// Online env-step budget of the whole run (all sessions); the last episode finishes.
    pub env_steps: u64,
    /// Checkpoint every this many env steps.
    pub ckpt_every: u64,
    /// The agent (new runs only; a resume uses the run's): IBRL, TD3 alone, or π_IL alone
    /// (no updates).
    pub agent: AgentKind,
    /// How acting waits for updates: `lockstep` (the action at env step t uses every update
    /// requested up to t − L: reproducible, for lockstep simulators), `realtime` (never
    /// waits: the real robot) or `inline` (every update before the next action: the
    /// benchmarks' baseline).
    pub pace: Pace,
    /// L of `--pace lockstep`, env steps (default: U, one update interval).
    pub lockstep_lag: Option<u64>,
    /// Pin the acting thread to this CPU (with `--update-cpu`: acting and the simulator's
    /// physics on one core, updates on the other).
    pub actor_cpu: Option<usize>,
    /// Pin the update thread to this CPU.
    pub update_cpu: Option<usize>,
    /// Selection rule.
    pub mode: SelectMode,
    /// λ of r̂ = r + λ·log D (0: no discriminator, the ablation).
    pub disc_weight: f64,
    /// Discriminator negatives: the newest this many online transitions.
    pub disc_recent: usize,
    /// Critic heads E (paper: 2; IBRL state-based: 10).
    pub critic_heads: usize,
    /// TD target: min over a random subset of this many heads.
    pub critic_subset: usize,
    /// Actor dropout (paper: 0.5).
    pub actor_dropout: f64,
    /// Warm-up episodes acted by π_IL + noise before updates (IBRL: 40–50).
    pub warmup_episodes: u32,
    /// Batch size.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// n-step return.
    pub n_step: usize,
    /// One update every this many env steps.
    pub update_every: u64,
    /// Exploration noise σ.
    pub sigma: f64,
    /// Greedy evaluation episodes at the end (IBRL selection, no noise), of the policy
    /// `--select` chose.
    pub eval_episodes: usize,
    /// Evaluate greedily every this many env steps during training (0: only at the end);
    /// each evaluation is a candidate for `--select`.
    pub eval_every: u64,
    /// Greedy episodes of each evaluation during training.
    pub eval_during: usize,
    /// Which policy the final evaluation takes: `best` (the highest greedy success rate
    /// among the evaluations during training and π_IL alone before RL,
    /// `--bc-eval-episodes`; π_IL only when it beat every one of them, else the latest of
    /// the best agents), `best-rl` (the same without π_IL) or `last` (the agent at the
    /// end).
    pub select: String,
    /// Episodes of π_IL alone before RL starts (the BC baseline; new runs only).
    pub bc_eval_episodes: usize,
    /// π_IL's evaluation made before this run (a `bc eval --out` file of the same policy),
    /// taken as the BC baseline instead of `--bc-eval-episodes` (copied into the run as
    /// `bc_eval.json`).
    pub bc_eval: Option<PathBuf>,
    /// Rolling window of the success-rate curve, episodes.
    pub window: usize,
    /// Seed.
    pub seed: u64,
}

/// `rl plot`: the learning curves of the runs `runs` (`label=run-folder`)
/// and the BC baselines `bcs` (`label=eval.json`) into one SVG.
pub fn plot_runs(
    runs: &[String],
    bcs: &[String],
    window: usize,
    out: &Path,
) -> Result<(), RlError> {
    let split = |s: &str| -> Result<(String, PathBuf), RlError> {
        s.split_once('=')
            .map(|(l, p)| (l.to_string(), PathBuf::from(p)))
            .ok_or_else(|| RlError::Invalid(format!("{s:?}: need label=path")))
    };
    let mut curves = Vec::new();
    for r in runs {
        let (l, dir) = split(r)?;
        let eps = curve::read_episodes(&dir.join("episodes.jsonl"))?;
        if eps.is_empty() {
            return Err(RlError::Invalid(format!(
                "{}: no episodes.jsonl lines",
                dir.display()
            )));
        }
        curves.push((l, curve::curve(&eps, window)));
    }
    let mut rates = Vec::new();
    for b in bcs {
        let (l, f) = split(b)?;
        let r: EvalReport = read_json(&f)?;
        rates.push((l, r.success_rate));
    }
    curve::plot(out, &curves, &rates)
}

/// `rl run`.
pub fn rl_run(a: &RlRunOptions) -> Result<RunSummary, RlError> {
    let t_start = Instant::now();
    if a.ckpt_every == 0 {
        return Err(RlError::Invalid("--ckpt-every must be > 0".into()));
    }
    if let Some(cpu) = a.actor_cpu {
        super::session::check_cpu(cpu, "--actor-cpu")?;
    }
    if let Some(cpu) = a.update_cpu {
        super::session::check_cpu(cpu, "--update-cpu")?;
        if a.pace == Pace::Inline {
            return Err(RlError::Invalid(
                "--update-cpu with --pace inline: inline updates run on the acting thread (use --actor-cpu)".into(),
            ));
        }
        let t = tch::get_num_threads();
        if t != 1 {
            return Err(RlError::Invalid(format!(
                "--update-cpu pins the update thread to one core, but --threads is {t}: its intra-op threads would share that core (use --threads 1)"
            )));
        }
    }
    let out = &a.out;
    let latest = latest_path(out);
    let run_json = out.join("run.json");
    let run: RunFile = if a.resume {
        if !latest.is_file() {
            return Err(RlError::Checkpoint {
                path: latest,
                msg: "missing: nothing to resume (no checkpoint was written)".into(),
            });
        }
        read_json(&run_json)?
    } else {
        if latest.exists() || run_json.exists() {
            return Err(RlError::Invalid(format!(
                "{} already holds a run: pass --resume, or a new --out",
                out.display()
            )));
        }
        let (Some(bc_dir), Some(demos)) = (&a.bc, &a.demos) else {
            return Err(RlError::Invalid("a new run needs --bc and --demos".into()));
        };
        let (_, meta) = bc::load_policy(bc_dir)?;
        std::fs::create_dir_all(out).map_err(|e| RlError::io(out, e))?;
        let r = RunFile {
            version: RUN_FORMAT_VERSION,
            agent: a.agent,
            ibrl: IbrlConfig {
                mode: a.mode,
                sigma: a.sigma,
                lr: a.lr,
                batch: a.batch,
                n_step: a.n_step,
                update_every: a.update_every,
                warmup_episodes: a.warmup_episodes,
                critic_heads: a.critic_heads,
                critic_subset: a.critic_subset,
                actor: PolicyConfig {
                    hidden: vec![256, 256],
                    dropout: a.actor_dropout,
                },
                disc_weight: a.disc_weight,
                disc_recent: a.disc_recent,
                ..Default::default()
            },
            bc: bc_dir.clone(),
            demos: demos.clone(),
            goal: meta.goal,
            seed: a.seed,
        };
        if r.ibrl.critic_heads == 0
            || r.ibrl.batch == 0
            || r.ibrl.update_every == 0
            || r.ibrl.disc_weight.is_nan()
            || r.ibrl.disc_weight < 0.0
        {
            return Err(RlError::Invalid(format!(
                "bad hyper-parameters {:?}",
                r.ibrl
            )));
        }
        write_json(&run_json, &r)?;
        r
    };
    if run.version != RUN_FORMAT_VERSION {
        return Err(RlError::Checkpoint {
            path: run_json,
            msg: format!("version {} (this build: {RUN_FORMAT_VERSION})", run.version),
        });
    }
    let (bc_policy, meta) = bc::load_policy(&run.bc)?;
    tch::manual_seed(run.seed as i64);
    match run.agent {
        AgentKind::Ibrl | AgentKind::Td3 => {
            let agent = Ibrl::new(run.ibrl.clone(), bc_policy, run.agent);
            rl_run_with(a, &run, &meta, agent, t_start)
        }
        AgentKind::Bc => {
            let agent = BcOnly {
                cfg: meta.policy.clone(),
                bc: bc_policy,
                sigma: run.ibrl.sigma,
            };
            rl_run_with(a, &run, &meta, agent, t_start)
        }
    }
}

/// The replay file and the counters a session starts from: a new run's
/// empty ones, or a resumed run's checkpoint (loaded into `agent`) and the
/// replay records it fsynced.
struct Resumed {
    file: ReplayFile,
    online: Vec<Transition>,
    updates: u64,
    next_episode: u32,
    resumed_from: Option<u64>,
}

/// Opens the run folder's replay and, with `--resume`, its latest checkpoint.
fn open_run<A: Agent>(a: &RlRunOptions, agent: &mut A) -> Result<Resumed, RlError> {
    let out = &a.out;
    let latest = latest_path(out);
    // On resume, the checkpoint says how many records were fsynced: every
    // write after them may be torn (power loss), not only the last.
    let ckpt = if a.resume {
        let l: Latest = read_json(&latest)?;
        let st: CheckpointState = read_json(&out.join(&l.dir).join("state.json"))?;
        Some((l, st))
    } else {
        None
    };
    let replay_path = out.join("replay.bin");
    let (file, online, torn) = match &ckpt {
        Some((_, st)) => ReplayFile::open_synced(&replay_path, st.env_steps)?,
        None => ReplayFile::open(&replay_path)?,
    };
    if let Some(t) = torn {
        println!(
            "replay {}: dropped a torn tail at byte offset {} ({} bytes)",
            replay_path.display(),
            t.offset,
            t.bytes
        );
    }
    let mut updates = 0;
    let mut next_episode = 0;
    let mut resumed_from = None;
    if let Some((l, st)) = &ckpt {
        let dir = out.join(&l.dir);
        agent.load(&dir, &st.adam)?;
        if (online.len() as u64) < st.env_steps {
            return Err(RlError::Checkpoint {
                path: replay_path,
                msg: format!(
                    "holds {} transitions but checkpoint {} was taken at {} env steps: the replay lost data",
                    online.len(),
                    l.dir,
                    st.env_steps
                ),
            });
        }
        updates = st.updates;
        next_episode = st.next_episode;
        resumed_from = Some(st.env_steps);
        println!(
            "resumed from {} ({} env steps, {} updates); replay holds {} online transitions ({} after the checkpoint kept)",
            l.dir,
            st.env_steps,
            st.updates,
            online.len(),
            online.len() as u64 - st.env_steps
        );
    }
    if let Some(t) = online.last() {
        next_episode = next_episode.max(t.episode + 1);
    }
    Ok(Resumed {
        file,
        online,
        updates,
        next_episode,
        resumed_from,
    })
}

/// π_IL's success rate before RL, once per run: `bc_eval.json` when the run
/// has it, else `--bc-eval`'s file copied in, else `--bc-eval-episodes`
/// episodes of π_IL alone (written to `bc_eval.json`), else none.
fn bc_baseline(a: &RlRunOptions, run: &RunFile, env: &mut Env) -> Result<Option<f64>, RlError> {
    let bc_eval_path = a.out.join("bc_eval.json");
    let mut bc_rate = read_json::<EvalReport>(&bc_eval_path)
        .ok()
        .map(|r| r.success_rate);
    if let (false, Some(given)) = (bc_eval_path.exists(), &a.bc_eval) {
        let r: EvalReport = read_json(given)?;
        write_json(&bc_eval_path, &r)?;
        bc_rate = Some(r.success_rate);
    }
    if !bc_eval_path.exists() && a.bc_eval_episodes > 0 {
        let (bcp, _) = bc::load_policy(&run.bc)?;
        let eps = bc::rollout(
            env,
            &run.goal,
            a.bc_eval_episodes,
            |o| Ok(bcp.act(o)),
            "BC policy",
            1,
        )?;
        let r = eval_report("BC alone (π_IL)".into(), eps);
        print_eval(&r);
        write_json(&bc_eval_path, &r)?;
        bc_rate = Some(r.success_rate);
        let _ = env.take_answer_ms();
    }
    Ok(bc_rate)
}

/// The greedy evaluations during training (`evals.jsonl`) and the best
/// agent so far (`best/`, crash-safe: written to a fresh folder, then
/// renamed).
struct Evaluations {
    path: PathBuf,
    best_dir: PathBuf,
    evals: Vec<TrainEval>,
    best: Option<BestFile>,
    rng: rand_chacha::ChaCha8Rng,
}

impl Evaluations {
    /// What the run folder `out` holds of them.
    fn open(out: &Path, seed: u64) -> Result<Self, RlError> {
        let path = out.join("evals.jsonl");
        let evals: Vec<TrainEval> = curve::read_jsonl(&path)?;
        let best_dir = out.join("best");
        let best: Option<BestFile> = read_json(&best_dir.join("best.json")).ok();
        Ok(Self {
            path,
            best_dir,
            evals,
            best,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xe7a1 ^ 0x5e9),
        })
    }

    /// `--eval-during` greedy episodes of `agent` at `env_steps`, logged;
    /// `best/` replaced when it is at least as good as the best so far.
    fn evaluate<A: Agent>(
        &mut self,
        a: &RlRunOptions,
        run: &RunFile,
        env: &mut Env,
        agent: &A,
        env_steps: u64,
        updates: u64,
    ) -> Result<(), RlError> {
        let out = &a.out;
        let eps = bc::rollout(
            env,
            &run.goal,
            a.eval_during,
            |o| Ok(agent.act(o, false, false, &mut self.rng)?.action),
            "IBRL greedy (during training)",
            updates + 1,
        )?;
        let e = TrainEval {
            env_steps,
            updates,
            success_rate: bc::success_rate(&eps),
            episodes: eps.len(),
        };
        println!(
            "greedy evaluation at {} env steps: success rate {:.2} over {} episodes",
            e.env_steps, e.success_rate, e.episodes
        );
        curve::append_jsonl(&self.path, &e)?;
        if self
            .best
            .as_ref()
            .is_none_or(|b| e.success_rate >= b.eval.success_rate)
        {
            let tmp = out.join("best.tmp");
            let _ = std::fs::remove_dir_all(&tmp);
            std::fs::create_dir_all(&tmp).map_err(|err| RlError::io(&tmp, err))?;
            let adam = agent.save(&tmp)?;
            let b = BestFile {
                eval: e.clone(),
                adam,
            };
            write_json(&tmp.join("best.json"), &b)?;
            let _ = std::fs::remove_dir_all(&self.best_dir);
            std::fs::rename(&tmp, &self.best_dir)
                .map_err(|err| RlError::io(&self.best_dir, err))?;
            self.best = Some(b);
        }
        self.evals.push(e);
        Ok(())
    }
}

/// `rl run` with its agent: resume state, the BC baseline, the session,
/// the greedy evaluation, curves and the summary.
fn rl_run_with<A: Agent>(
    a: &RlRunOptions,
    run: &RunFile,
    meta: &PolicyFile,
    mut agent: A,
    t_start: Instant,
) -> Result<RunSummary, RlError> {
    let out = &a.out;
    let demos = bc::load_demos(&run.demos, Some(run.goal))?;
    let mut env = connect(&a.ctl)?;
    check_spaces(&env, meta, &run.bc)?;
    let Resumed {
        mut file,
        online,
        updates,
        next_episode,
        resumed_from,
    } = open_run(a, &mut agent)?;
    let env_steps = online.len() as u64;
    let mut resumed_from_ckpt = resumed_from;
    println!(
        "{:?} ({:?}, λ = {}, E = {}, pace {:?}) from {} demo transitions; goal g = ({:.4}, {:.4}, {:.4}); {} of {} env steps done",
        run.agent,
        run.ibrl.mode,
        run.ibrl.disc_weight,
        run.ibrl.critic_heads,
        a.pace,
        demos.transitions.len(),
        run.goal[0],
        run.goal[1],
        run.goal[2],
        env_steps,
        a.env_steps
    );
    let cfg = SessionConfig {
        out: out.clone(),
        goal: run.goal,
        ckpt_every: a.ckpt_every,
        pace: a.pace,
        lockstep_lag: a.lockstep_lag,
        seed: run.seed,
        actor_cpu: a.actor_cpu,
        update_cpu: a.update_cpu,
    };
    let replay = Replay {
        demos: demos.transitions.clone(),
        online,
    };
    if !a.resume {
        // Checkpoint 0 at once: a crash from here on (even during the BC
        // evaluation) leaves a run that `--resume` continues.
        checkpoint_now(out, &file, &agent, env_steps, updates, next_episode)?;
        resumed_from_ckpt = Some(env_steps);
    }
    let start = SessionStart {
        env_steps,
        updates,
        next_episode,
        last_ckpt: resumed_from_ckpt,
    };
    let holds_before = env.holds;
    let _ = env.take_answer_ms();
    // The BC baseline, once per run.
    let bc_rate = bc_baseline(a, run, &mut env)?;
    let t_train = Instant::now();
    let (reset_before, wait_before) = (env.reset_s, env.wait_s);
    let steps_before = env_steps;
    // Training in segments of `eval_every` env steps, a greedy evaluation
    // after each (not recorded in the replay); the best agent so far is
    // kept in `best/` (crash-safe: written to a fresh folder, then renamed).
    let mut during = Evaluations::open(out, run.seed)?;
    let (mut agent, mut replay, mut start) = (agent, replay, start);
    let (mut update_ms, mut waited_s, mut last) = (Vec::new(), 0.0, None);
    let s = loop {
        let target = match start.env_steps.checked_div(a.eval_every) {
            Some(k) => ((k + 1) * a.eval_every).min(a.env_steps),
            None => a.env_steps,
        };
        let s = run_session(
            &cfg,
            agent,
            replay,
            &mut file,
            &mut env,
            start,
            target,
            |e| {
                println!(
                    "episode {}: {:?} after {} steps, return {:.1}, IL share {:.2}, {:.1} mm from g; env steps {}/{}, updates {}",
                    e.episode,
                    e.end,
                    e.steps,
                    e.env_return,
                    e.il_frac,
                    e.final_goal_dist * 1e3,
                    e.env_steps,
                    a.env_steps,
                    e.updates
                );
            },
        )?;
        update_ms.extend_from_slice(&s.update_ms);
        waited_s += s.waited_s;
        last = s.last.or(last);
        let done = s.error.is_some() || s.env_steps >= a.env_steps;
        let evaluate = s.error.is_none()
            && a.eval_every > 0
            && a.eval_during > 0
            && !during.evals.iter().any(|e| e.env_steps == s.env_steps);
        if evaluate {
            during.evaluate(a, run, &mut env, &s.agent, s.env_steps, s.updates)?;
        }
        if done {
            break s;
        }
        start = SessionStart {
            env_steps: s.env_steps,
            updates: s.updates,
            next_episode: s.next_episode,
            last_ckpt: Some(s.env_steps),
        };
        agent = s.agent;
        replay = s.replay;
    };
    let Evaluations {
        best_dir,
        evals,
        best,
        ..
    } = during;
    let train_s = t_train.elapsed().as_secs_f64();
    let act_ms = env.take_answer_ms();
    curve::write_latencies(
        &out.join("answer_ms.csv"),
        &out.join("answer-latency.svg"),
        &act_ms,
    )?;
    if let Some(e) = s.error {
        return Err(e);
    }
    let mut agent = s.agent;
    // The selection rule (`choose`): the best evaluation during training
    // (ties: the later), π_IL when it beat them all, else the agent at the end.
    // TD3 starts from scratch: π_IL is no candidate for it.
    let il_rate = bc_rate.filter(|_| run.agent == AgentKind::Ibrl);
    let choice = choose(
        &a.select,
        il_rate,
        best.as_ref().map(|b| b.eval.success_rate),
    );
    if let (Choice::Best | Choice::Il, Some(b)) = (choice, &best)
        && b.eval.env_steps != s.env_steps
    {
        agent.load(&best_dir, &b.adam)?;
    }
    let selected = match (choice, &best) {
        (Choice::Il, _) => Selected {
            rule: a.select.clone(),
            env_steps: 0,
            during_rate: bc_rate,
            policy: "il".into(),
        },
        (Choice::Best, Some(b)) => Selected {
            rule: a.select.clone(),
            env_steps: b.eval.env_steps,
            during_rate: Some(b.eval.success_rate),
            policy: policy_ibrl(),
        },
        _ => Selected {
            rule: a.select.clone(),
            env_steps: s.env_steps,
            during_rate: evals
                .iter()
                .find(|e| e.env_steps == s.env_steps)
                .map(|e| e.success_rate),
            policy: policy_ibrl(),
        },
    };
    let il_only = selected.policy == "il";
    if a.eval_every > 0 {
        if il_only {
            println!(
                "selected ({}): π_IL alone (greedy {:?} before RL; no evaluation during training reached it)",
                selected.rule, selected.during_rate
            );
        } else {
            println!(
                "selected ({}): the agent at {} env steps (greedy {:?} during training)",
                selected.rule, selected.env_steps, selected.during_rate
            );
        }
    }
    // The RL actor alone, as a policy folder (`bc eval --policy DIR/actor`).
    if let Some((actor, pcfg)) = agent.actor() {
        bc::save_policy(
            &out.join("actor"),
            actor,
            &PolicyFile {
                version: bc::POLICY_FORMAT_VERSION,
                kind: "ibrl-actor".into(),
                policy: pcfg.clone(),
                spaces: env.spaces.clone(),
                goal: run.goal,
            },
        )?;
    }
    let eval = if a.eval_episodes > 0 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(run.seed ^ 0xe7a1);
        let eps = bc::rollout(
            &mut env,
            &run.goal,
            a.eval_episodes,
            // π_IL alone is the agent's warm-up acting (no noise).
            |o| Ok(agent.act(o, false, il_only, &mut rng)?.action),
            if il_only {
                "π_IL (selected)"
            } else {
                "IBRL greedy"
            },
            s.updates + 1,
        )?;
        let label = if il_only {
            "π_IL (selected: no IBRL evaluation reached it; greedy, no noise)"
        } else {
            "IBRL (greedy selection, no noise)"
        };
        let r = eval_report(label.into(), eps);
        print_eval(&r);
        write_json(&out.join("eval.json"), &r)?;
        Some(r)
    } else {
        None
    };
    let eps = write_curves(out, a.window, bc_rate)?;
    let last_w = &eps[eps.len().saturating_sub(a.window)..];
    let sum = RunSummary {
        env_steps: s.env_steps,
        updates: s.updates,
        episodes: eps.len(),
        successes: eps.iter().filter(|e| e.end == EpisodeEnd::Success).count(),
        final_success_rate: if last_w.is_empty() {
            f64::NAN
        } else {
            last_w
                .iter()
                .filter(|e| e.end == EpisodeEnd::Success)
                .count() as f64
                / last_w.len() as f64
        },
        act: timing(&act_ms),
        update: timing(&update_ms),
        wall_s: t_start.elapsed().as_secs_f64(),
        env_steps_per_s: (s.env_steps - steps_before) as f64 / train_s.max(1e-9),
        waited_s,
        reset_s: env.reset_s - reset_before,
        env_wait_s: env.wait_s - wait_before,
        holds: env.holds - holds_before,
        resumed_from,
        last_update: last,
        eval,
        evals,
        selected: Some(selected),
    };
    write_json(&out.join("summary.json"), &sum)?;
    println!(
        "done: {} env steps, {} updates, {} episodes ({} successful, last {} episodes {:.2}); answer {:.2} ms (p99 {:.2}), update {:.1} ms (mean); {:.2} env steps/s; {}",
        sum.env_steps,
        sum.updates,
        sum.episodes,
        sum.successes,
        last_w.len(),
        sum.final_success_rate,
        sum.act.mean_ms,
        sum.act.p99_ms,
        sum.update.mean_ms,
        sum.env_steps_per_s,
        out.join("curve.svg").display()
    );
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::{Choice, choose};

    #[test]
    fn the_selection_rule_takes_il_only_when_it_beat_every_evaluation() {
        // π_IL 1.0, the best evaluation during training 0.9: π_IL.
        assert_eq!(choose("best", Some(1.0), Some(0.9)), Choice::Il);
        // An evaluation that equals π_IL keeps the agent (IBRL of equals).
        assert_eq!(choose("best", Some(1.0), Some(1.0)), Choice::Best);
        assert_eq!(choose("best", Some(0.5), Some(0.9)), Choice::Best);
        // best-rl never takes π_IL; last always the end.
        assert_eq!(choose("best-rl", Some(1.0), Some(0.0)), Choice::Best);
        assert_eq!(choose("last", Some(1.0), Some(0.0)), Choice::End);
        // No evaluation during training: the end, whatever π_IL did.
        assert_eq!(choose("best", Some(1.0), None), Choice::End);
        // No BC baseline: the best evaluation.
        assert_eq!(choose("best", None, Some(0.0)), Choice::Best);
    }
}
