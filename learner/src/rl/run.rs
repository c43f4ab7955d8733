//! The `bc` and `rl` subcommands. `rl run` sets up (or resumes) a run
//! folder and runs the online session ([`super::session`]) with the agent
//! `--agent` names: episodes through the controller, updates on the
//! learner thread (one every `update_every` env steps), every transition
//! appended to `replay.bin`, a checkpoint every `--ckpt-every` env steps,
//! and `--resume` after a crash or kill from the latest checkpoint plus the
//! replay file.
use super::RlError;
use super::agent::{Agent, AgentKind, BcOnly, UpdateStats};
use super::bc::{self, BcConfig, EvalEpisode, PolicyFile};
use super::curve::{self, EpisodeLog};
use super::env::{Env, EpisodeEnd};
use super::features::{ACT_DIM, OBS_DIM};
use super::ibrl::{Ibrl, IbrlConfig, SelectMode};
use super::nets::PolicyConfig;
use super::replay::{Replay, ReplayFile, Transition};
pub use super::session::{CheckpointState, Latest, Pace, RUN_FORMAT_VERSION};
use super::session::{SessionConfig, SessionStart, checkpoint_now, latest_path, run_session};
use crate::args::parse_xyz;
use crate::support::error::{read_json, write_json};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

// ---------------------------------------------------------------- CLI

/// `s2s-learner bc …`.
#[derive(Debug, clap::Args)]
pub struct BcArgs {
    /// What to do.
    #[command(subcommand)]
    pub cmd: BcCmd,
}

/// The bc subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum BcCmd {
    /// Train π_IL by MSE on demo files.
    Train(BcTrainArgs),
    /// Roll a policy folder out through the controller; success rate.
    Eval(BcEvalArgs),
}

/// `bc train`.
#[derive(Debug, Clone, clap::Args)]
pub struct BcTrainArgs {
    /// Folder of demo files (`collect run --out`).
    #[arg(long)]
    pub demos: PathBuf,
    /// Output policy folder (policy.json, policy.safetensors, bc.json, bc.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Task info g, `x,y,z` m (default: mean end point of the demos' trajectories).
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    pub goal: Option<[f64; 3]>,
    /// Optimiser steps.
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Batch size.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Dropout (paper's actor: 0.5).
    #[arg(long, default_value_t = 0.5)]
    pub dropout: f64,
    /// Hidden widths.
    #[arg(long, value_delimiter = ',', default_value = "256,256")]
    pub hidden: Vec<i64>,
    /// Held-out fraction.
    #[arg(long, default_value_t = 0.2)]
    pub val_frac: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Where the controller is and how long to wait for it.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    /// Controller namespace.
    #[arg(long)]
    pub namespace: String,
    /// Wall seconds to wait for a status or the next observation.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Wall seconds an episode reset may take.
    #[arg(long, default_value_t = 120.0)]
    pub reset_timeout: f64,
    /// Learner-side episode step limit (0: only the controller's).
    #[arg(long, default_value_t = 0)]
    pub max_steps: u32,
}

/// `bc eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct BcEvalArgs {
    /// Policy folder (`bc train --out`, or `rl run`'s `actor/`).
    #[arg(long)]
    pub policy: PathBuf,
    /// The controller.
    #[command(flatten)]
    pub ctl: ControllerArgs,
    /// Episodes.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Write the result JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `s2s-learner rl …`.
#[derive(Debug, clap::Args)]
pub struct RlArgs {
    /// What to do.
    #[command(subcommand)]
    pub cmd: RlCmd,
}

/// The rl subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum RlCmd {
    /// IBRL online against the controller (or --resume a killed run).
    Run(Box<RlRunArgs>),
    /// Plot learning curves of runs into one SVG.
    Plot(PlotArgs),
    /// Time act and update on a synthetic replay (fake data; no controller).
    BenchUpdate(BenchArgs),
}

/// `rl bench-update`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Critic heads E.
    #[arg(long, default_value_t = 2)]
    pub critic_heads: usize,
    /// Batch size.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Updates to time (after 5 untimed).
    #[arg(long, default_value_t = 50)]
    pub updates: usize,
    /// Also write the numbers as JSON here (the schema
    /// `learner/bench/ibrl_update.py` writes, for the side-by-side table).
    #[arg(long)]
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

/// `rl run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RlRunArgs {
    /// The controller.
    #[command(flatten)]
    pub ctl: ControllerArgs,
    /// Run folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Demo folder (the replay is initialised with them; discriminator positives).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// π_IL policy folder (`bc train --out`).
    #[arg(long)]
    pub bc: Option<PathBuf>,
    /// Continue the run in --out from its latest checkpoint and replay file.
    #[arg(long)]
    pub resume: bool,
    /// Online env-step budget of the whole run (all sessions); the last
    /// episode finishes.
    #[arg(long, default_value_t = 2000)]
    pub env_steps: u64,
    /// Checkpoint every this many env steps.
    #[arg(long, default_value_t = 500)]
    pub ckpt_every: u64,
    /// The agent (new runs only; a resume uses the run's): IBRL, TD3
    /// alone, or π_IL alone (no updates).
    #[arg(long, value_enum, default_value = "ibrl")]
    pub agent: AgentKind,
    /// How acting waits for updates: `lockstep` (the action at env step t
    /// uses every update requested up to t − L: reproducible, for lockstep
    /// simulators), `realtime` (never waits: the real robot) or `inline`
    /// (every update before the next action: the benchmarks' baseline).
    #[arg(long, value_enum, default_value = "lockstep")]
    pub pace: Pace,
    /// L of `--pace lockstep`, env steps (default: U, one update interval).
    /// A lag of about an episode lets the updates of one episode run during
    /// the next reset; the update count per env step stays U.
    #[arg(long)]
    pub lockstep_lag: Option<u64>,
    /// Pin the acting thread to this CPU (with `--update-cpu`: acting and
    /// the simulator's physics on one core, updates on the other).
    #[arg(long)]
    pub actor_cpu: Option<usize>,
    /// Pin the update thread to this CPU. Needs `--threads 1` (an intra-op
    /// team would share the pinned core); not with `--pace inline`, which
    /// updates on the acting thread.
    #[arg(long)]
    pub update_cpu: Option<usize>,
    /// Selection rule.
    #[arg(long, value_enum, default_value = "ibrl")]
    pub mode: SelectMode,
    /// λ of r̂ = r + λ·log D (0: no discriminator, the ablation).
    #[arg(long, default_value_t = 0.1)]
    pub disc_weight: f64,
    /// Discriminator negatives: the newest this many online transitions.
    #[arg(long, default_value_t = 5000)]
    pub disc_recent: usize,
    /// Critic heads E (paper: 2; IBRL state-based: 10).
    #[arg(long, default_value_t = 2)]
    pub critic_heads: usize,
    /// TD target: min over a random subset of this many heads.
    #[arg(long, default_value_t = 2)]
    pub critic_subset: usize,
    /// Actor dropout (paper: 0.5).
    #[arg(long, default_value_t = 0.5)]
    pub actor_dropout: f64,
    /// Warm-up episodes acted by π_IL + noise before updates (IBRL: 40–50).
    #[arg(long, default_value_t = 2)]
    pub warmup_episodes: u32,
    /// Batch size.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// n-step return.
    #[arg(long, default_value_t = 3)]
    pub n_step: usize,
    /// One update every this many env steps.
    #[arg(long, default_value_t = 2)]
    pub update_every: u64,
    /// Exploration noise σ.
    #[arg(long, default_value_t = 0.1)]
    pub sigma: f64,
    /// Greedy evaluation episodes at the end (IBRL selection, no noise),
    /// of the policy `--select` chose.
    #[arg(long, default_value_t = 0)]
    pub eval_episodes: usize,
    /// Evaluate greedily every this many env steps during training (0:
    /// only at the end); each evaluation is a candidate for `--select`.
    #[arg(long, default_value_t = 0)]
    pub eval_every: u64,
    /// Greedy episodes of each evaluation during training.
    #[arg(long, default_value_t = 10)]
    pub eval_during: usize,
    /// Which policy the final evaluation takes: `best` (the highest greedy
    /// success rate among the evaluations during training and π_IL alone
    /// before RL, `--bc-eval-episodes`; π_IL only when it beat every one of
    /// them, else the latest of the best agents), `best-rl` (the same
    /// without π_IL) or `last` (the agent at the end). `actor/` is the RL
    /// actor of the agent taken (of the best one when π_IL was taken).
    #[arg(long, default_value = "best", value_parser = ["best", "best-rl", "last"])]
    pub select: String,
    /// Episodes of π_IL alone before RL starts (the BC baseline; new runs only).
    #[arg(long, default_value_t = 0)]
    pub bc_eval_episodes: usize,
    /// π_IL's evaluation made before this run (a `bc eval --out` file of the
    /// same policy), taken as the BC baseline instead of
    /// `--bc-eval-episodes` (copied into the run as `bc_eval.json`).
    #[arg(long, conflicts_with = "bc_eval_episodes")]
    pub bc_eval: Option<PathBuf>,
    /// Rolling window of the success-rate curve, episodes.
    #[arg(long, default_value_t = 10)]
    pub window: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `rl plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// `label=run-folder` (repeatable).
    #[arg(long, required = true)]
    pub run: Vec<String>,
    /// `label=eval.json` of a `bc eval --out` or a run's `bc_eval.json` (repeatable).
    #[arg(long)]
    pub bc: Vec<String>,
    /// Output SVG.
    #[arg(long)]
    pub out: PathBuf,
    /// Rolling window, episodes.
    #[arg(long, default_value_t = 10)]
    pub window: usize,
}

// ---------------------------------------------------------------- bc

/// The result of a policy evaluation (`bc eval --out`, `bc_eval.json`, `eval.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalReport {
    /// What was evaluated.
    pub policy: String,
    /// Success rate.
    pub success_rate: f64,
    /// Episodes.
    pub episodes: Vec<EvalEpisode>,
}

fn eval_report(policy: String, episodes: Vec<EvalEpisode>) -> EvalReport {
    EvalReport {
        policy,
        success_rate: bc::success_rate(&episodes),
        episodes,
    }
}

fn print_eval(r: &EvalReport) {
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

/// Runs a `bc` subcommand.
pub fn bc_main(a: BcArgs) -> Result<(), RlError> {
    match a.cmd {
        BcCmd::Train(a) => {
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
            println!(
                "BC on {} demos ({} successful), {} pairs ({} held out), goal g = ({:.4}, {:.4}, {:.4}) m",
                demos.files.len(),
                demos.successes,
                rep.train_pairs + rep.val_pairs,
                rep.val_pairs,
                demos.goal[0],
                demos.goal[1],
                demos.goal[2]
            );
            println!(
                "train MSE {:.5} (start {:.5}), val MSE {:.5}, {:.1} s; wrote {}",
                rep.train_loss,
                rep.train_loss_start,
                rep.val_loss,
                rep.seconds,
                a.out.display()
            );
            Ok(())
        }
        BcCmd::Eval(a) => {
            let (p, meta) = bc::load_policy(&a.policy)?;
            let mut env = connect(&a.ctl)?;
            check_spaces(&env, &meta, &a.policy)?;
            let eps = bc::rollout(&mut env, &meta.goal, a.episodes, |o| p.act(o), "policy", 1)?;
            let r = eval_report(a.policy.display().to_string(), eps);
            print_eval(&r);
            if let Some(o) = &a.out {
                write_json(o, &r)?;
            }
            Ok(())
        }
    }
}

fn connect(c: &ControllerArgs) -> Result<Env, RlError> {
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

/// `run.json`: what a run was started with (a resume uses these).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunFile {
    /// [`RUN_FORMAT_VERSION`].
    pub version: u32,
    /// The agent (absent: IBRL).
    #[serde(default)]
    pub agent: AgentKind,
    /// Hyper-parameters.
    pub ibrl: IbrlConfig,
    /// π_IL folder.
    pub bc: PathBuf,
    /// Demo folder.
    pub demos: PathBuf,
    /// Task info g.
    pub goal: [f64; 3],
    /// Seed.
    pub seed: u64,
}

/// Latency statistics, ms.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Timing {
    /// Samples.
    pub n: usize,
    /// Mean.
    pub mean_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
}

fn timing(v: &[f64]) -> Timing {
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

/// One greedy evaluation during training (a line of `evals.jsonl`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainEval {
    /// Online env steps when it ran.
    pub env_steps: u64,
    /// Updates when it ran.
    pub updates: u64,
    /// Greedy success rate.
    pub success_rate: f64,
    /// Episodes it ran.
    pub episodes: usize,
}

/// The agent the final evaluation took (`--select`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Selected {
    /// The rule (`best`, `best-rl`, `last`).
    pub rule: String,
    /// Env steps of the agent taken (0 with `il`).
    pub env_steps: u64,
    /// Its greedy success rate during training (None: not evaluated then);
    /// with `il`, π_IL's rate before RL.
    pub during_rate: Option<f64>,
    /// What acts: `ibrl` (the agent's greedy IBRL selection) or `il` (π_IL
    /// alone: no evaluation during training reached its rate).
    #[serde(default = "policy_ibrl")]
    pub policy: String,
}

fn policy_ibrl() -> String {
    "ibrl".into()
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

/// `summary.json` of a run session.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// Online env steps (all sessions).
    pub env_steps: u64,
    /// Updates (all sessions).
    pub updates: u64,
    /// Episodes logged (all sessions).
    pub episodes: usize,
    /// Successful training episodes.
    pub successes: usize,
    /// Success rate of the last `window` training episodes.
    pub final_success_rate: f64,
    /// Answer latency this session: observation received → action sent
    /// (snapshot refresh, policy + critics + selection, send).
    pub act: Timing,
    /// Update time this session (learner thread, incl. sampling and the
    /// snapshot copy).
    pub update: Timing,
    /// Wall seconds this session.
    pub wall_s: f64,
    /// Online env steps per wall second of the training episodes this session.
    #[serde(default)]
    pub env_steps_per_s: f64,
    /// Seconds the actor waited for updates (lockstep pace) this session.
    #[serde(default)]
    pub waited_s: f64,
    /// Seconds in episode starts (home + scene reset) this session.
    #[serde(default)]
    pub reset_s: f64,
    /// Seconds waiting for the next observation after an action (the
    /// controller's tick, the simulator's physics) this session.
    #[serde(default)]
    pub env_wait_s: f64,
    /// Ticks the controller held in the middle of an episode this session
    /// (an answer missed its deadline; the held last observation of a
    /// finished episode is not counted).
    pub holds: u64,
    /// Resumed from a checkpoint.
    pub resumed_from: Option<u64>,
    /// Last update's losses.
    pub last_update: Option<UpdateStats>,
    /// Greedy evaluation at the end (of the selected agent).
    pub eval: Option<EvalReport>,
    /// The greedy evaluations during training (`evals.jsonl`).
    #[serde(default)]
    pub evals: Vec<TrainEval>,
    /// Which agent the final evaluation took, and why.
    #[serde(default)]
    pub selected: Option<Selected>,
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

/// `rl run`.
pub fn rl_run(a: &RlRunArgs) -> Result<RunSummary, RlError> {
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

/// `rl run` with its agent: resume state, the BC baseline, the session,
/// the greedy evaluation, curves and the summary.
fn rl_run_with<A: Agent>(
    a: &RlRunArgs,
    run: &RunFile,
    meta: &PolicyFile,
    mut agent: A,
    t_start: Instant,
) -> Result<RunSummary, RlError> {
    let out = &a.out;
    let latest = latest_path(out);
    let demos = bc::load_demos(&run.demos, Some(run.goal))?;
    let mut env = connect(&a.ctl)?;
    check_spaces(&env, meta, &run.bc)?;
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
    let (mut file, online, torn) = match &ckpt {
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
    // The BC baseline, once per run.
    let bc_eval_path = out.join("bc_eval.json");
    let mut bc_rate = read_json::<EvalReport>(&bc_eval_path)
        .ok()
        .map(|r| r.success_rate);
    let start = SessionStart {
        env_steps,
        updates,
        next_episode,
        last_ckpt: resumed_from_ckpt,
    };
    let holds_before = env.holds;
    let _ = env.take_answer_ms();
    if let (false, Some(given)) = (bc_eval_path.exists(), &a.bc_eval) {
        let r: EvalReport = read_json(given)?;
        write_json(&bc_eval_path, &r)?;
        bc_rate = Some(r.success_rate);
    }
    if !bc_eval_path.exists() && a.bc_eval_episodes > 0 {
        let (bcp, _) = bc::load_policy(&run.bc)?;
        let eps = bc::rollout(
            &mut env,
            &run.goal,
            a.bc_eval_episodes,
            |o| bcp.act(o),
            "BC policy",
            1,
        )?;
        let r = eval_report("BC alone (π_IL)".into(), eps);
        print_eval(&r);
        write_json(&bc_eval_path, &r)?;
        bc_rate = Some(r.success_rate);
        let _ = env.take_answer_ms();
    }
    let t_train = Instant::now();
    let (reset_before, wait_before) = (env.reset_s, env.wait_s);
    let steps_before = env_steps;
    // Training in segments of `eval_every` env steps, a greedy evaluation
    // after each (not recorded in the replay); the best agent so far is
    // kept in `best/` (crash-safe: written to a fresh folder, then renamed).
    let evals_path = out.join("evals.jsonl");
    let mut evals: Vec<TrainEval> = curve::read_jsonl(&evals_path)?;
    let best_dir = out.join("best");
    let mut best: Option<BestFile> = read_json(&best_dir.join("best.json")).ok();
    let (mut agent, mut replay, mut start) = (agent, replay, start);
    let (mut update_ms, mut waited_s, mut last) = (Vec::new(), 0.0, None);
    let mut eval_rng = rand_chacha::ChaCha8Rng::seed_from_u64(run.seed ^ 0xe7a1 ^ 0x5e9);
    let s = loop {
        let target = if a.eval_every > 0 {
            ((start.env_steps / a.eval_every + 1) * a.eval_every).min(a.env_steps)
        } else {
            a.env_steps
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
            && !evals.iter().any(|e| e.env_steps == s.env_steps);
        if evaluate {
            let eps = bc::rollout(
                &mut env,
                &run.goal,
                a.eval_during,
                |o| s.agent.act(o, false, false, &mut eval_rng).action,
                "IBRL greedy (during training)",
                s.updates + 1,
            )?;
            let e = TrainEval {
                env_steps: s.env_steps,
                updates: s.updates,
                success_rate: bc::success_rate(&eps),
                episodes: eps.len(),
            };
            println!(
                "greedy evaluation at {} env steps: success rate {:.2} over {} episodes",
                e.env_steps, e.success_rate, e.episodes
            );
            curve::append_jsonl(&evals_path, &e)?;
            if best
                .as_ref()
                .is_none_or(|b| e.success_rate >= b.eval.success_rate)
            {
                let tmp = out.join("best.tmp");
                let _ = std::fs::remove_dir_all(&tmp);
                std::fs::create_dir_all(&tmp).map_err(|err| RlError::io(&tmp, err))?;
                let adam = s.agent.save(&tmp)?;
                let b = BestFile {
                    eval: e.clone(),
                    adam,
                };
                write_json(&tmp.join("best.json"), &b)?;
                let _ = std::fs::remove_dir_all(&best_dir);
                std::fs::rename(&tmp, &best_dir).map_err(|err| RlError::io(&best_dir, err))?;
                best = Some(b);
            }
            evals.push(e);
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
            |o| agent.act(o, false, il_only, &mut rng).action,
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

/// Runs an `rl` subcommand.
pub fn rl_main(a: RlArgs) -> Result<(), RlError> {
    match a.cmd {
        RlCmd::Run(r) => rl_run(&r).map(|_| ()),
        RlCmd::Plot(p) => {
            let split = |s: &str| -> Result<(String, PathBuf), RlError> {
                s.split_once('=')
                    .map(|(l, p)| (l.to_string(), PathBuf::from(p)))
                    .ok_or_else(|| RlError::Invalid(format!("{s:?}: need label=path")))
            };
            let mut runs = Vec::new();
            for r in &p.run {
                let (l, dir) = split(r)?;
                let eps = curve::read_episodes(&dir.join("episodes.jsonl"))?;
                if eps.is_empty() {
                    return Err(RlError::Invalid(format!(
                        "{}: no episodes.jsonl lines",
                        dir.display()
                    )));
                }
                runs.push((l, curve::curve(&eps, p.window)));
            }
            let mut bcs = Vec::new();
            for b in &p.bc {
                let (l, f) = split(b)?;
                let r: EvalReport = read_json(&f)?;
                bcs.push((l, r.success_rate));
            }
            curve::plot(&p.out, &runs, &bcs)?;
            println!("wrote {}", p.out.display());
            Ok(())
        }
        RlCmd::BenchUpdate(b) => bench_update(&b),
    }
}

/// Times `Agent::act` and `Agent::update` on a synthetic replay (fake
/// transitions on a line towards a goal, not robot data).
fn bench_update(b: &BenchArgs) -> Result<(), RlError> {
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
        let _ = agent.act(&o, true, false, &mut rng);
        let a_ms = ms(t0);
        let t1 = Instant::now();
        let batch = replay
            .sample(&sp, &cfg.sample_config(), &mut rng)
            .ok_or_else(|| RlError::Invalid("empty replay".into()))?;
        let s_ms = ms(t1);
        let t2 = Instant::now();
        let _ = agent.update_batch(&batch, &mut rng);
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
