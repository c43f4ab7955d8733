//! `s2s-learner rl …`: IBRL's command line.
use super::args::{AgentKindArg, PaceArg, SelectModeArg};
use super::bc::ControllerArgs;
use crate::rl::RlError;
use crate::rl::bench::{BenchOptions, bench_update};
use crate::rl::run::{self, RlRunOptions};
use std::path::PathBuf;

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
    pub agent: AgentKindArg,
    /// How acting waits for updates: `lockstep` (the action at env step t
    /// uses every update requested up to t − L: reproducible, for lockstep
    /// simulators), `realtime` (never waits: the real robot) or `inline`
    /// (every update before the next action: the benchmarks' baseline).
    #[arg(long, value_enum, default_value = "lockstep")]
    pub pace: PaceArg,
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
    pub mode: SelectModeArg,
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

/// Runs an `rl` subcommand.
pub fn main(a: RlArgs) -> Result<(), RlError> {
    match a.cmd {
        RlCmd::Run(r) => run::rl_run(&RlRunOptions::from(&*r)).map(|_| ()),
        RlCmd::Plot(p) => {
            run::plot_runs(&p.run, &p.bc, p.window, &p.out)?;
            println!("wrote {}", p.out.display());
            Ok(())
        }
        RlCmd::BenchUpdate(b) => bench_update(&BenchOptions::from(&b)),
    }
}

impl From<&BenchArgs> for BenchOptions {
    fn from(a: &BenchArgs) -> Self {
        Self {
            critic_heads: a.critic_heads,
            batch: a.batch,
            updates: a.updates,
            json: a.json.clone(),
        }
    }
}

impl From<&RlRunArgs> for RlRunOptions {
    fn from(a: &RlRunArgs) -> Self {
        Self {
            ctl: (&a.ctl).into(),
            out: a.out.clone(),
            demos: a.demos.clone(),
            bc: a.bc.clone(),
            resume: a.resume,
            env_steps: a.env_steps,
            ckpt_every: a.ckpt_every,
            agent: a.agent.into(),
            pace: a.pace.into(),
            lockstep_lag: a.lockstep_lag,
            actor_cpu: a.actor_cpu,
            update_cpu: a.update_cpu,
            mode: a.mode.into(),
            disc_weight: a.disc_weight,
            disc_recent: a.disc_recent,
            critic_heads: a.critic_heads,
            critic_subset: a.critic_subset,
            actor_dropout: a.actor_dropout,
            warmup_episodes: a.warmup_episodes,
            batch: a.batch,
            lr: a.lr,
            n_step: a.n_step,
            update_every: a.update_every,
            sigma: a.sigma,
            eval_episodes: a.eval_episodes,
            eval_every: a.eval_every,
            eval_during: a.eval_during,
            select: a.select.clone(),
            bc_eval_episodes: a.bc_eval_episodes,
            bc_eval: a.bc_eval.clone(),
            window: a.window,
            seed: a.seed,
        }
    }
}
