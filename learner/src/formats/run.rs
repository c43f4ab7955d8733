//! The RL run folder (`rl run --out RUN`, `learner/FORMATS.md` "RL run
//! folder"; `run.json` with the agent and its hyper-parameters) and the
//! evaluation files (`bc eval --out`, `RUN/bc_eval.json`,
//! `RUN/eval.json`): one type per file, and the typed readers other layers
//! read them with ([`read_eval`], [`read_episodes`], [`read_evals`],
//! [`read_summary`], and the projections [`read_eval_ends`],
//! [`read_episode_ends`], [`read_summary_selection`]).
use super::policy::PolicyConfig;
use super::{EpisodeEnd, json_err};
use crate::support::error::{LearnerError, Result, io_err, read_json};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// Version of `run.json` / checkpoint `state.json` and the checkpoint's
/// tensors. 2: the critic ensemble is stacked (`q.l{i}.w [E, in, out]`),
/// no longer one `q{e}` MLP per head; a version-1 run is refused by name.
pub const RUN_FORMAT_VERSION: u32 = 2;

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

/// Which agent a run uses (`rl run --agent`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentKind {
    /// IBRL: the RL actor and π_IL, chosen between by the target critic.
    #[default]
    Ibrl,
    /// TD3 alone: π_IL acts only during the warm-up.
    Td3,
    /// π_IL alone (+ noise), no updates.
    Bc,
}

/// How the IL and RL proposals are chosen between.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectMode {
    /// argmax over the two target-critic values (`ibrl`).
    Ibrl,
    /// sample from softmax(β·Q) (`ibrl_soft`).
    IbrlSoft,
}

/// IBRL hyper-parameters (defaults: the paper's, except where noted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IbrlConfig {
    /// Selection rule.
    pub mode: SelectMode,
    /// Soft-selection temperature β.
    pub beta: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Exploration noise σ (normalised action units).
    pub sigma: f64,
    /// Target-policy noise clip c.
    pub noise_clip: f64,
    /// Target EMA rate τ.
    pub tau: f64,
    /// Adam learning rate (actor, critic, discriminator).
    pub lr: f64,
    /// Batch size.
    pub batch: usize,
    /// n of the n-step return.
    pub n_step: usize,
    /// One update every this many env steps.
    pub update_every: u64,
    /// Episodes acted by π_IL + noise before any update.
    pub warmup_episodes: u32,
    /// Critic heads E.
    pub critic_heads: usize,
    /// Heads the TD target takes the min over (random subset).
    pub critic_subset: usize,
    /// Critic hidden widths.
    pub critic_hidden: Vec<i64>,
    /// Actor shape.
    pub actor: PolicyConfig,
    /// λ of r̂ = r + λ·log D; 0 switches the discriminator off.
    pub disc_weight: f64,
    /// The discriminator's negatives come from the newest this many online
    /// transitions ("the current policy's data"; not the whole replay).
    #[serde(default = "default_disc_recent")]
    pub disc_recent: usize,
}

fn default_disc_recent() -> usize {
    5000
}

impl Default for IbrlConfig {
    fn default() -> Self {
        Self {
            mode: SelectMode::Ibrl,
            beta: 10.0,
            gamma: 0.99,
            sigma: 0.1,
            noise_clip: 0.3,
            tau: 0.01,
            lr: 1e-4,
            batch: 256,
            n_step: 3,
            update_every: 2,
            warmup_episodes: 2,
            critic_heads: 2,
            critic_subset: 2,
            critic_hidden: vec![256, 256],
            actor: PolicyConfig::default(),
            disc_weight: 0.1,
            disc_recent: default_disc_recent(),
        }
    }
}

/// `state.json` of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointState {
    /// [`RUN_FORMAT_VERSION`].
    pub version: u32,
    /// Online env steps (= replay records fsynced) at the checkpoint.
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Next learner episode index.
    pub next_episode: u32,
    /// Adam step counters.
    pub adam: AdamSteps,
}

/// Adam step counters (bias correction) of a checkpoint; zero for agents
/// without optimisers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AdamSteps {
    /// Actor.
    pub actor: i64,
    /// Critic.
    pub critic: i64,
    /// Discriminator.
    pub disc: i64,
}

/// `latest.json`: the checkpoint to resume from.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Latest {
    /// Folder name inside the run folder.
    pub dir: String,
    /// Its env steps.
    pub env_steps: u64,
}

/// The name of a run folder's `latest.json`.
pub const LATEST: &str = "latest.json";
/// Its temporary name while it is replaced.
pub const LATEST_TMP: &str = "latest.json.part";

/// The `latest.json` of a run folder.
pub fn latest_path(out: &Path) -> PathBuf {
    out.join(LATEST)
}

/// One line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    /// Learner episode index.
    pub episode: u32,
    /// Online env steps when the episode ended (all sessions).
    pub env_steps: u64,
    /// Steps of this episode.
    pub steps: u32,
    /// Sum of the environment rewards.
    pub env_return: f64,
    /// How it ended.
    pub end: EpisodeEnd,
    /// Fraction of steps that took π_IL's proposal.
    pub il_frac: f64,
    /// Updates done so far.
    pub updates: u64,
    /// A warm-up episode (π_IL + noise, no updates).
    pub warmup: bool,
    /// Final TCP to the goal, m.
    pub final_goal_dist: f64,
}

/// Appends one line of `episodes.jsonl` ([`append_jsonl`]).
pub fn append_episode(path: &Path, e: &EpisodeLog) -> Result<()> {
    append_jsonl(path, e)
}

/// Appends one JSON line and flushes it. A torn last line (a crash
/// mid-write) is cut off first, with a warning, so the new line starts on a
/// line of its own.
pub fn append_jsonl<T: Serialize>(path: &Path, e: &T) -> Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(path)
        .map_err(io_err(path))?;
    let mut old = Vec::new();
    f.read_to_end(&mut old).map_err(io_err(path))?;
    if old.last().is_some_and(|&b| b != b'\n') {
        let keep = old.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        tracing::warn!(
            file = %path.display(),
            offset = keep,
            bytes = old.len() - keep,
            "cutting a torn last line before appending"
        );
        f.set_len(keep as u64).map_err(io_err(path))?;
    }
    f.seek(SeekFrom::End(0)).map_err(io_err(path))?;
    let mut s = serde_json::to_string(e).map_err(json_err(path))?;
    s.push('\n');
    f.write_all(s.as_bytes()).map_err(io_err(path))
}

/// Reads `episodes.jsonl` ([`read_jsonl`]).
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeLog>> {
    read_jsonl(path)
}

/// Reads `evals.jsonl`, the greedy evaluations during training ([`read_jsonl`]).
pub fn read_evals(path: &Path) -> Result<Vec<TrainEval>> {
    read_jsonl(path)
}

/// Reads a JSON-lines file (none: empty); a torn last line (crash) is
/// dropped with a warning, a bad line elsewhere is an error naming the line.
pub fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let f = std::fs::File::open(path).map_err(io_err(path))?;
    let lines: Vec<String> = std::io::BufReader::new(f)
        .lines()
        .collect::<std::result::Result<_, _>>()
        .map_err(io_err(path))?;
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(l) {
            Ok(e) => out.push(e),
            Err(_) if i + 1 == lines.len() => {
                tracing::warn!(file = %path.display(), line = i + 1, "dropping a torn last line");
            }
            Err(e) => {
                return Err(LearnerError::Format(format!(
                    "{} line {}: {e}",
                    path.display(),
                    i + 1
                )));
            }
        }
    }
    Ok(out)
}

/// One evaluated episode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalEpisode {
    /// How it ended.
    pub end: EpisodeEnd,
    /// Steps.
    pub steps: u32,
    /// Sum of the environment rewards.
    pub env_return: f64,
    /// Final TCP to the goal, m.
    pub final_goal_dist: f64,
}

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

/// Reads an evaluation file (`bc eval --out`, `bc_eval.json`, `eval.json`).
pub fn read_eval(path: &Path) -> Result<EvalReport> {
    read_json(path)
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

/// Losses of one update.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Critic loss (sum over heads of the MSE).
    pub critic_loss: f64,
    /// Actor loss (−min_e Q).
    pub actor_loss: f64,
    /// Discriminator BCE (NaN when not trained).
    pub disc_loss: f64,
    /// Mean λ·Σγ^k log D over the batch.
    pub disc_reward: f64,
    /// Fraction of TD targets that bootstrapped from the IL action.
    pub il_target_frac: f64,
}

/// One greedy evaluation during training (a line of `evals.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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

pub(crate) fn policy_ibrl() -> String {
    "ibrl".into()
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

/// Reads a run's `summary.json`.
pub fn read_summary(path: &Path) -> Result<RunSummary> {
    read_json(path)
}

/// How one episode ended: the `end` of an `episodes.jsonl` line or of an
/// evaluation's episode, read without the rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct EndOnly {
    /// How it ended.
    pub end: EpisodeEnd,
}

/// How the episodes of `episodes.jsonl` ended, in order ([`read_jsonl`]:
/// a torn last line is dropped).
pub fn read_episode_ends(path: &Path) -> Result<Vec<EpisodeEnd>> {
    Ok(read_jsonl::<EndOnly>(path)?
        .into_iter()
        .map(|e| e.end)
        .collect())
}

#[derive(Deserialize)]
struct EvalEnds {
    episodes: Vec<EndOnly>,
}

/// How the episodes of an evaluation file ended (its `episodes`' `end`s).
pub fn read_eval_ends(path: &Path) -> Result<Vec<EpisodeEnd>> {
    let e: EvalEnds = read_json(path)?;
    Ok(e.episodes.into_iter().map(|e| e.end).collect())
}

/// What `summary.json` says about the selection: its greedy evaluations
/// during training and the agent the final evaluation took (each absent
/// when the file does not have it).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SummarySelection {
    /// `evals`.
    pub evals: Option<Vec<TrainEval>>,
    /// `selected`.
    pub selected: Option<Selected>,
}

/// Reads the selection part of a run's `summary.json`.
pub fn read_summary_selection(path: &Path) -> Result<SummarySelection> {
    read_json(path)
}
