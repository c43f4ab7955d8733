//! The online session, generic over the [`Agent`]: the actor (this
//! thread) answers every observation from the newest published snapshot
//! of the agent's acting weights and records every transition; the
//! learner thread owns the agent and the in-memory replay, runs the
//! updates and the checkpoints, and publishes versioned snapshots between
//! ticks (`policy_version` = updates in the snapshot + 1).
//!
//! Schedule: an update is requested every `update_every` (U) env steps
//! (none during the warm-up), over exactly the transitions recorded before
//! the request, so the update/step ratio is fixed. In lockstep
//! ([`Pace::Lockstep`]) the action at env step t uses the snapshot with
//! every update requested at or before step t − U, waiting for it if
//! needed: the same inputs give the same run, and each update has U ticks
//! of simulator time to run in. In real time ([`Pace::Realtime`]) the
//! actor never waits: it takes the newest snapshot there is.
//!
//! Crash safety: every transition is written (one `write`, CRC'd) before
//! the next action; a checkpoint fsyncs the replay file first, then writes
//! `ckpt-N/` (agent state + `state.json`) to a temporary folder, renames
//! it, and replaces `latest.json` atomically.
use super::RlError;
use super::agent::{Acting, Agent, UpdateStats};
use super::curve::{self, EpisodeLog};
use super::env::{Actor, Environment, EpisodeEnd, Proposal, Step};
use super::features::{OBS_DIM, Spaces};
use super::replay::{Replay, ReplayFile, ReplaySync, Transition};
pub use crate::formats::run::{
    CheckpointState, LATEST, LATEST_TMP, Latest, RUN_FORMAT_VERSION, latest_path,
};
use crate::support::checkpoint::{self, Checkpoint};
use crate::support::error::write_json;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// How acting waits for updates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pace {
    /// The action at env step t uses every update requested up to t − U
    /// (waits for it): reproducible; for lockstep simulators.
    #[default]
    Lockstep,
    /// The actor never waits for an update (the real robot, real-time simulators).
    Realtime,
    /// The update requested at env step t finishes before the action at
    /// t + 1 is answered: the inline loop (update between the action and
    /// the next observation) on the learner thread. A baseline for the
    /// benchmarks, not for the robot.
    Inline,
}

/// Writes checkpoints of a run folder.
struct Checkpointer {
    out: PathBuf,
    replay: ReplaySync,
    /// Env steps of the checkpoint `latest.json` names.
    last: Option<u64>,
}

impl Checkpointer {
    fn write(
        &mut self,
        agent: &impl Agent,
        env_steps: u64,
        updates: u64,
        next_episode: u32,
    ) -> Result<(), RlError> {
        self.replay.sync()?;
        // Same env steps, same state: the checkpoint `latest.json` names is
        // never removed to be rewritten (a crash in between would leave it
        // naming nothing).
        if self.last == Some(env_steps) {
            return Ok(());
        }
        let name = format!("ckpt-{env_steps:08}");
        let text = serde_json::to_string_pretty(&Latest {
            dir: name.clone(),
            env_steps,
        })
        .map_err(|e| RlError::Invalid(e.to_string()))?;
        let c = Checkpoint {
            out: &self.out,
            name: &name,
            tmp: &format!("{name}.part"),
            latest: LATEST,
            latest_tmp: LATEST_TMP,
            latest_text: &text,
            // Older checkpoints go once the new one is the latest.
            keep: 1,
        };
        checkpoint::write(&c, |tmp| -> Result<(), RlError> {
            let adam = agent.save(tmp)?;
            write_json(
                &tmp.join("state.json"),
                &CheckpointState {
                    version: RUN_FORMAT_VERSION,
                    env_steps,
                    updates,
                    next_episode,
                    adam,
                },
            )?;
            Ok(())
        })?;
        self.last = Some(env_steps);
        tracing::info!(env_steps, updates, "checkpoint {name}");
        Ok(())
    }
}

/// Writes a checkpoint of `agent` at once (this thread): `rl run` writes
/// checkpoint 0 of a new run before anything else, so a crash from then on
/// leaves a run that `--resume` continues.
pub fn checkpoint_now(
    out: &Path,
    file: &ReplayFile,
    agent: &impl Agent,
    env_steps: u64,
    updates: u64,
    next_episode: u32,
) -> Result<(), RlError> {
    Checkpointer {
        out: out.to_path_buf(),
        replay: file.sync_handle()?,
        last: None,
    }
    .write(agent, env_steps, updates, next_episode)
}

/// What the actor asks the learner thread for, in order.
enum Cmd {
    /// A recorded online transition.
    Push(Transition),
    /// One update over the demos and the first `online` online transitions.
    Update { online: usize },
    /// A checkpoint at `env_steps`; the reply, if asked for, when written.
    Checkpoint {
        env_steps: u64,
        next_episode: u32,
        done: Option<mpsc::Sender<()>>,
    },
}

/// What the learner thread publishes.
struct Published<S> {
    /// Updates done.
    updates: u64,
    /// Snapshots after each update, by updates done (taken by the actor).
    snapshots: BTreeMap<u64, S>,
    last: Option<UpdateStats>,
    update_ms: Vec<f64>,
    error: Option<RlError>,
    /// The learner thread has ended.
    gone: bool,
}

struct Shared<S> {
    state: Mutex<Published<S>>,
    cv: Condvar,
}

impl<S> Shared<S> {
    fn lock(&self) -> std::sync::MutexGuard<'_, Published<S>> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Marks the learner gone when its thread ends (also by a panic).
struct GoneGuard<'a, S>(&'a Shared<S>);

impl<S> Drop for GoneGuard<'_, S> {
    fn drop(&mut self) {
        self.0.lock().gone = true;
        self.0.cv.notify_all();
    }
}

struct Learner<A: Agent> {
    agent: A,
    replay: Replay,
    spaces: Spaces,
    rng: rand_chacha::ChaCha8Rng,
    ckpt: Checkpointer,
    updates: u64,
}

impl<A: Agent> Learner<A> {
    fn run(&mut self, rx: &mpsc::Receiver<Cmd>, shared: &Shared<A::Snapshot>) {
        let _gone = GoneGuard(shared);
        for cmd in rx {
            if let Err(e) = self.handle(cmd, shared) {
                let mut g = shared.lock();
                g.error = Some(e);
                shared.cv.notify_all();
                return;
            }
        }
    }

    fn handle(&mut self, cmd: Cmd, shared: &Shared<A::Snapshot>) -> Result<(), RlError> {
        match cmd {
            Cmd::Push(t) => self.replay.online.push(t),
            Cmd::Update { online } => {
                let t0 = Instant::now();
                let Some(s) =
                    self.agent
                        .update(&self.replay, online, &self.spaces, &mut self.rng)?
                else {
                    return Err(RlError::Invalid(
                        "update requested with nothing to sample (no demo transitions)".into(),
                    ));
                };
                if !(s.critic_loss.is_finite() && s.actor_loss.is_finite()) {
                    return Err(RlError::NonFinite(format!(
                        "update {}: critic loss {}, actor loss {}",
                        self.updates, s.critic_loss, s.actor_loss
                    )));
                }
                self.updates += 1;
                let snap = self.agent.snapshot();
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let mut g = shared.lock();
                g.updates = self.updates;
                g.snapshots.insert(self.updates, snap);
                g.last = Some(s);
                g.update_ms.push(ms);
                shared.cv.notify_all();
            }
            Cmd::Checkpoint {
                env_steps,
                next_episode,
                done,
            } => {
                self.ckpt
                    .write(&self.agent, env_steps, self.updates, next_episode)?;
                if let Some(d) = done {
                    let _ = d.send(());
                }
            }
        }
        Ok(())
    }
}

/// What a session is started with.
pub struct SessionConfig {
    /// Run folder.
    pub out: PathBuf,
    /// Task info g.
    pub goal: [f64; 3],
    /// Checkpoint every this many env steps.
    pub ckpt_every: u64,
    /// How acting waits for updates.
    pub pace: Pace,
    /// Lockstep: the action at env step t uses the updates requested up to
    /// t − this (None: U).
    pub lockstep_lag: Option<u64>,
    /// Seed of the acting and learning random streams.
    pub seed: u64,
    /// Pin the acting thread (this one) to this CPU.
    pub actor_cpu: Option<usize>,
    /// Pin the update thread to this CPU (acting and physics on one core,
    /// updates on the other; with one intra-op thread, see `rl run
    /// --update-cpu`).
    pub update_cpu: Option<usize>,
}

/// Checks that this process may run on `cpu` (its affinity mask, e.g. under
/// `taskset`), naming the CPUs it may use when not.
pub fn check_cpu(cpu: usize, what: &str) -> Result<(), RlError> {
    // SAFETY: a zeroed cpu_set_t is valid; sched_getaffinity fills it and
    // CPU_ISSET reads within it (cpu checked against the set size).
    let allowed: Vec<usize> = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(RlError::Invalid(format!(
                "{what} {cpu}: cannot read this process's CPUs ({})",
                std::io::Error::last_os_error()
            )));
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    };
    if allowed.contains(&cpu) {
        Ok(())
    } else {
        Err(RlError::Invalid(format!(
            "{what} {cpu}: this process may only run on CPUs {allowed:?}"
        )))
    }
}

/// Pins the calling thread to one CPU (`s2s-rt`, the set-up the controller
/// and the simulator use); the error names the CPU and why.
pub fn pin_thread(cpu: usize) -> Result<(), RlError> {
    s2s_rt::pin_thread(cpu).map_err(|e| RlError::Invalid(format!("cannot pin a thread: {e}")))
}

/// Where a session starts (a new run or a checkpoint).
pub struct SessionStart {
    /// Online env steps recorded (the replay file's records).
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Next learner episode index.
    pub next_episode: u32,
    /// Env steps of the checkpoint `latest.json` names (None: a new run).
    pub last_ckpt: Option<u64>,
}

/// What a session did.
pub struct SessionOut<A> {
    /// The agent, back from the learner thread.
    pub agent: A,
    /// The replay (demos and online transitions), back with it: the next
    /// session of the same run goes on from it.
    pub replay: Replay,
    /// Online env steps (all sessions).
    pub env_steps: u64,
    /// Updates (all sessions).
    pub updates: u64,
    /// Next learner episode index.
    pub next_episode: u32,
    /// Update times this session, ms.
    pub update_ms: Vec<f64>,
    /// The last update's losses.
    pub last: Option<UpdateStats>,
    /// The actor waited this long for updates (lockstep), s.
    pub waited_s: f64,
    /// The error that ended the session, if any (a checkpoint was written
    /// where it could be).
    pub error: Option<RlError>,
}

/// The actor's side of a session.
struct ActorSide<'a, A: Agent> {
    cfg: &'a SessionConfig,
    tx: mpsc::Sender<Cmd>,
    shared: &'a Shared<A::Snapshot>,
    file: &'a mut ReplayFile,
    snapshot: A::Snapshot,
    /// Updates in `snapshot`.
    version: u64,
    /// Updates requested so far (all sessions) and at which env step each.
    requested: u64,
    pending: VecDeque<(u64, u64)>,
    last_request_at: Option<u64>,
    learns: bool,
    update_every: u64,
    warmup_episodes: u32,
    rng: rand_chacha::ChaCha8Rng,
    env_steps: u64,
    next_episode: u32,
    waited: Duration,
    // the current episode
    episode: u32,
    warmup: bool,
    steps: u32,
    ret: f64,
    il: u32,
    prop: Option<[f64; 4]>,
}

impl<A: Agent> ActorSide<'_, A> {
    fn send(&self, c: Cmd) -> Result<(), RlError> {
        self.tx.send(c).map_err(|_| self.learner_gone())
    }

    fn learner_gone(&self) -> RlError {
        self.shared
            .lock()
            .error
            .take()
            .unwrap_or_else(|| RlError::Invalid("the learner thread ended".into()))
    }

    /// Takes the snapshot acting at this env step uses.
    fn refresh(&mut self) -> Result<(), RlError> {
        // Lockstep: every update requested at or before env_steps − L.
        let lag = self.cfg.lockstep_lag.unwrap_or(self.update_every);
        let mut need = self.version;
        while let Some(&(at, n)) = self.pending.front() {
            if at + lag <= self.env_steps {
                need = need.max(n);
                self.pending.pop_front();
            } else {
                break;
            }
        }
        if self.cfg.pace == Pace::Inline {
            self.pending.clear();
            need = self.requested;
        }
        let mut g = self.shared.lock();
        if let Some(e) = g.error.take() {
            return Err(e);
        }
        match self.cfg.pace {
            Pace::Realtime => {
                if let Some((&v, _)) = g.snapshots.last_key_value()
                    && v > self.version
                {
                    let s = g
                        .snapshots
                        .remove(&v)
                        .ok_or_else(|| RlError::Invalid("snapshot".into()))?;
                    g.snapshots.clear();
                    self.snapshot = s;
                    self.version = v;
                }
            }
            Pace::Lockstep | Pace::Inline => {
                if need > self.version {
                    let t0 = Instant::now();
                    while g.updates < need {
                        if let Some(e) = g.error.take() {
                            return Err(e);
                        }
                        if g.gone {
                            drop(g);
                            return Err(self.learner_gone());
                        }
                        g = self
                            .shared
                            .cv
                            .wait_timeout(g, Duration::from_secs(1))
                            .unwrap_or_else(|e| e.into_inner())
                            .0;
                    }
                    self.waited += t0.elapsed();
                    let s = g.snapshots.remove(&need);
                    g.snapshots.retain(|k, _| *k > need);
                    if let Some(s) = s {
                        self.snapshot = s;
                        self.version = need;
                    }
                }
            }
        }
        Ok(())
    }
}

impl<A: Agent> Actor for ActorSide<'_, A> {
    fn propose(&mut self, obs: &[f32; OBS_DIM]) -> Result<Proposal, RlError> {
        self.refresh()?;
        let d = self.snapshot.act(obs, true, self.warmup, &mut self.rng)?;
        self.il += u32::from(d.il);
        // One update every U env steps, over what is recorded so far.
        if self.learns
            && !self.warmup
            && self.env_steps.is_multiple_of(self.update_every)
            && self.last_request_at != Some(self.env_steps)
        {
            self.send(Cmd::Update {
                online: self.env_steps as usize,
            })?;
            self.requested += 1;
            self.pending.push_back((self.env_steps, self.requested));
            self.last_request_at = Some(self.env_steps);
        }
        Ok(Proposal {
            action: d.action,
            who: if d.il { "BC policy" } else { "RL actor" },
            version: self.version + 1,
        })
    }

    fn record(&mut self, s: Step) -> Result<(), RlError> {
        // Reset or homed by someone else: the next observation belongs to
        // another episode or to the homing motion, not to this action.
        // Nothing is recorded; the episode's last recorded transition
        // bootstraps like a run cut mid-episode.
        if s.end == Some(EpisodeEnd::Aborted) {
            return Ok(());
        }
        let t = Transition {
            episode: self.episode,
            step: self.steps,
            prop: s.prop,
            goal: self.cfg.goal,
            action: s.action,
            reward: s.reward as f32,
            next_prop: s.next_prop,
            terminal: s.end.is_some_and(EpisodeEnd::terminal),
            last: s.end.is_some(),
        };
        self.file.append(&t)?;
        self.send(Cmd::Push(t))?;
        self.env_steps += 1;
        self.steps += 1;
        self.ret += s.reward;
        self.prop = Some(s.next_prop);
        if s.end.is_some() {
            self.next_episode += 1;
        }
        if self.env_steps.is_multiple_of(self.cfg.ckpt_every) {
            self.send(Cmd::Checkpoint {
                env_steps: self.env_steps,
                next_episode: self.next_episode,
                done: None,
            })?;
        }
        Ok(())
    }
}

/// Runs the online session: training episodes until `env_steps` online
/// steps are recorded (the last episode finishes), then a final checkpoint.
/// A new run (`start.last_ckpt` None) writes checkpoint 0 first. The agent
/// comes back in [`SessionOut`] whatever happened.
#[allow(clippy::too_many_arguments)]
pub fn run_session<A: Agent, E: Environment>(
    cfg: &SessionConfig,
    agent: A,
    replay: Replay,
    file: &mut ReplayFile,
    env: &mut E,
    start: SessionStart,
    env_steps: u64,
    mut on_episode: impl FnMut(&EpisodeLog),
) -> Result<SessionOut<A>, RlError> {
    use rand::SeedableRng;
    let shared = Shared {
        state: Mutex::new(Published {
            updates: start.updates,
            snapshots: BTreeMap::new(),
            last: None,
            update_ms: Vec::new(),
            error: None,
            gone: false,
        }),
        cv: Condvar::new(),
    };
    let snapshot = agent.snapshot();
    let (learns, update_every, warmup_episodes) = (
        agent.learns(),
        agent.update_every().max(1),
        agent.warmup_episodes(),
    );
    let mut learner = Learner {
        agent,
        replay,
        spaces: env.spaces().clone(),
        rng: rand_chacha::ChaCha8Rng::seed_from_u64(
            cfg.seed ^ 0x4c45_4152_4e45_5200 ^ (start.env_steps << 20),
        ),
        ckpt: Checkpointer {
            out: cfg.out.clone(),
            replay: file.sync_handle()?,
            last: start.last_ckpt,
        },
        updates: start.updates,
    };
    if let Some(cpu) = cfg.actor_cpu {
        pin_thread(cpu)?;
    }
    let (tx, rx) = mpsc::channel::<Cmd>();
    let shared = Arc::new(shared);
    let out = std::thread::scope(|sc| {
        let sh = shared.clone();
        let update_cpu = cfg.update_cpu;
        let h = sc.spawn(move || {
            match update_cpu.map(pin_thread) {
                Some(Err(e)) => {
                    let mut g = sh.lock();
                    g.error = Some(e);
                    g.gone = true;
                    sh.cv.notify_all();
                }
                _ => learner.run(&rx, &sh),
            }
            learner
        });
        let mut a = ActorSide::<A> {
            cfg,
            tx,
            shared: &shared,
            file,
            snapshot,
            version: start.updates,
            requested: start.updates,
            pending: VecDeque::new(),
            last_request_at: None,
            learns,
            update_every,
            warmup_episodes,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed ^ (start.env_steps << 20)),
            env_steps: start.env_steps,
            next_episode: start.next_episode,
            waited: Duration::ZERO,
            episode: 0,
            warmup: false,
            steps: 0,
            ret: 0.0,
            il: 0,
            prop: None,
        };
        let checkpoint = |a: &ActorSide<A>| -> Result<(), RlError> {
            let (dtx, drx) = mpsc::channel();
            a.send(Cmd::Checkpoint {
                env_steps: a.env_steps,
                next_episode: a.next_episode,
                done: Some(dtx),
            })?;
            drx.recv().map_err(|_| a.learner_gone())
        };
        let result = (|| -> Result<(), RlError> {
            if start.last_ckpt.is_none() {
                checkpoint(&a)?;
            }
            while a.env_steps < env_steps {
                a.episode = a.next_episode;
                a.warmup = a.next_episode < a.warmup_episodes;
                a.steps = 0;
                a.ret = 0.0;
                a.il = 0;
                a.prop = None;
                let goal = cfg.goal;
                let st = env.episode(&goal, &mut a)?;
                if a.next_episode == a.episode {
                    // Ended without a recorded last step (aborted, or a
                    // fault before the first action): the index is used.
                    a.next_episode += 1;
                }
                let p = a.prop.unwrap_or([
                    st.last.tcp_pose[0],
                    st.last.tcp_pose[1],
                    st.last.tcp_pose[2],
                    st.last.gripper_opening,
                ]);
                let g = &cfg.goal;
                let dist =
                    ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2) + (p[2] - g[2]).powi(2)).sqrt();
                let e = EpisodeLog {
                    episode: a.episode,
                    env_steps: a.env_steps,
                    steps: a.steps,
                    env_return: a.ret,
                    end: st.end,
                    il_frac: f64::from(a.il) / f64::from(st.steps.max(1)),
                    updates: shared.lock().updates,
                    warmup: a.warmup,
                    final_goal_dist: dist,
                };
                curve::append_episode(&cfg.out.join("episodes.jsonl"), &e)?;
                on_episode(&e);
            }
            Ok(())
        })();
        // Keep what was learned (also after SIGINT/SIGTERM); an error of
        // the learner thread itself leaves the last good checkpoint.
        let result = match result {
            Ok(()) => checkpoint(&a),
            Err(e) => {
                if matches!(e, RlError::Client(crate::client::ClientError::Interrupted)) {
                    let _ = checkpoint(&a);
                }
                Err(e)
            }
        };
        let ActorSide {
            tx,
            env_steps,
            next_episode,
            waited,
            ..
        } = a;
        drop(tx);
        let learner = h.join();
        (result, learner, env_steps, next_episode, waited)
    });
    let (result, learner, env_steps, next_episode, waited) = out;
    let learner = learner.map_err(|_| RlError::Invalid("the learner thread panicked".into()))?;
    let mut g = shared.lock();
    let error = match result {
        Err(e) => Some(e),
        Ok(()) => g.error.take(),
    };
    Ok(SessionOut {
        agent: learner.agent,
        replay: learner.replay,
        env_steps,
        updates: learner.updates,
        next_episode,
        update_ms: std::mem::take(&mut g.update_ms),
        last: g.last,
        waited_s: waited.as_secs_f64(),
        error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::client::EpisodeStats;
    use crate::rl::agent::AgentKind;
    use crate::rl::features::test_spaces;
    use crate::rl::ibrl::{Ibrl, IbrlConfig};
    use crate::rl::nets::{Policy, PolicyConfig};
    use s2s_shm::Observation;

    #[test]
    fn pinning_names_the_cpu_it_cannot_use_and_pins_one_it_can() {
        let e = check_cpu(1000, "--update-cpu").unwrap_err().to_string();
        assert!(
            e.contains("--update-cpu 1000") && e.contains("may only run on CPUs"),
            "{e}"
        );
        // The first CPU this process may use: pinning a fresh thread to it
        // works, and the thread then runs there only.
        let first = (0..1024).find(|&c| check_cpu(c, "cpu").is_ok()).unwrap();
        let on = std::thread::spawn(move || {
            pin_thread(first).unwrap();
            // SAFETY: plain syscall.
            unsafe { libc::sched_getcpu() }
        })
        .join()
        .unwrap();
        assert_eq!(on, first as i32);
    }

    /// A fake environment (not the robot): a point that moves by the
    /// commanded step, 12 steps an episode, reward 1 within 2 cm of g. Each
    /// step sleeps a varying 0–3 ms so that the learner thread's progress
    /// relative to the actor differs from run to run.
    struct PointEnv {
        spaces: Spaces,
        episodes: u64,
    }

    impl Environment for PointEnv {
        fn spaces(&self) -> &Spaces {
            &self.spaces
        }

        fn episode<A: Actor>(
            &mut self,
            goal: &[f64; 3],
            actor: &mut A,
        ) -> Result<EpisodeStats, RlError> {
            self.episodes += 1;
            let mut p = [-0.3, -0.13, 0.15, 0.0];
            let mut end = EpisodeEnd::Truncated;
            let mut steps = 0;
            for s in 0..12u32 {
                let pr = actor.propose(&self.spaces.obs(&p, goal))?;
                let (d, g) = self.spaces.to_robot(&pr.action, pr.who)?;
                let next = [p[0] + d[0], p[1] + d[1], p[2] + d[2], g];
                let dist = (0..3)
                    .map(|i| (next[i] - goal[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let done = if dist < 0.02 {
                    Some(EpisodeEnd::Success)
                } else if s == 11 {
                    Some(EpisodeEnd::Truncated)
                } else {
                    None
                };
                let jitter = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .unwrap_or_default()
                    .subsec_nanos()
                    % 3_000_000;
                std::thread::sleep(Duration::from_nanos(u64::from(jitter)));
                actor.record(Step {
                    prop: p,
                    action: pr.action,
                    reward: f64::from(u8::from(dist < 0.02)),
                    next_prop: next,
                    end: done,
                })?;
                p = next;
                steps += 1;
                if let Some(e) = done {
                    end = e;
                    break;
                }
            }
            let mut last = Observation::default();
            last.tcp_pose[..3].copy_from_slice(&p[..3]);
            last.gripper_opening = p[3];
            Ok(EpisodeStats {
                episode: self.episodes,
                end,
                steps,
                holds: 0,
                last,
                reset_s: 0.0,
                wait_s: 0.0,
            })
        }
    }

    fn demo(e: u32) -> Vec<Transition> {
        (0..10)
            .map(|s| {
                let z = 0.15 - 0.01 * f64::from(s);
                Transition {
                    episode: e,
                    step: s,
                    prop: [-0.3, -0.13, z, 0.0],
                    goal: [-0.3, -0.13, 0.05],
                    action: [0.0, 0.0, -0.5, -1.0],
                    reward: f32::from(u8::from(s == 9)),
                    next_prop: [-0.3, -0.13, z - 0.01, 0.0],
                    terminal: s == 9,
                    last: s == 9,
                }
            })
            .collect()
    }

    /// One fresh session of 60 env steps; the replay file's bytes and the
    /// updates done.
    fn session(dir: &Path, pace: Pace, kind: AgentKind, lag: Option<u64>) -> (Vec<u8>, u64) {
        std::fs::create_dir_all(dir).unwrap();
        tch::manual_seed(11);
        let cfg = IbrlConfig {
            batch: 16,
            critic_heads: 3,
            critic_hidden: vec![32],
            actor: PolicyConfig {
                hidden: vec![32],
                dropout: 0.1,
            },
            warmup_episodes: 1,
            ..Default::default()
        };
        let bc = Policy::new(&cfg.actor);
        let agent = Ibrl::new(cfg, bc, kind);
        let replay = Replay {
            demos: (0..2).flat_map(demo).collect(),
            online: Vec::new(),
        };
        let (mut file, _, _) = ReplayFile::open(&dir.join("replay.bin")).unwrap();
        let mut env = PointEnv {
            spaces: test_spaces(),
            episodes: 0,
        };
        let scfg = SessionConfig {
            out: dir.to_path_buf(),
            goal: [-0.3, -0.13, 0.05],
            ckpt_every: 1000,
            pace,
            lockstep_lag: lag,
            seed: 3,
            actor_cpu: None,
            update_cpu: None,
        };
        let start = SessionStart {
            env_steps: 0,
            updates: 0,
            next_episode: 0,
            last_ckpt: None,
        };
        let out =
            run_session(&scfg, agent, replay, &mut file, &mut env, start, 60, |_| {}).unwrap();
        assert!(out.error.is_none(), "{:?}", out.error);
        drop(file);
        (std::fs::read(dir.join("replay.bin")).unwrap(), out.updates)
    }

    /// In lockstep the action at env step t uses exactly the updates
    /// requested up to t − U, however the learner thread's timing falls:
    /// two runs with the same seeds write the same replay, byte for byte
    /// (IBRL, and TD3 whose every action comes from the changing actor).
    /// Inline (every update before the next action) is reproducible too,
    /// and acts on fresher weights, so its data differs from lockstep's; so
    /// is a longer lockstep lag L, with the same update count.
    #[test]
    fn lockstep_sessions_are_reproducible_whatever_the_thread_timing() {
        let _g = crate::torch_rng_lock();
        let base = std::env::temp_dir().join(format!("s2s-session-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let run = |name: &str, pace, kind| session(&base.join(name), pace, kind, None);
        let (a, ua) = run("a", Pace::Lockstep, AgentKind::Ibrl);
        let (b, ub) = run("b", Pace::Lockstep, AgentKind::Ibrl);
        assert!(ua > 10, "{ua} updates");
        assert_eq!(ua, ub);
        assert!(a.len() > 16 + 50 * 122, "{} bytes", a.len());
        assert!(a == b, "IBRL lockstep runs differ");
        let (t1, _) = run("t1", Pace::Lockstep, AgentKind::Td3);
        let (t2, _) = run("t2", Pace::Lockstep, AgentKind::Td3);
        assert!(t1 == t2, "TD3 lockstep runs differ");
        let (i1, _) = run("i1", Pace::Inline, AgentKind::Td3);
        let (i2, _) = run("i2", Pace::Inline, AgentKind::Td3);
        assert!(i1 == i2, "TD3 inline runs differ");
        assert!(i1 != t1, "inline acted like lockstep");
        // A longer lag (updates of one episode done during the next) is
        // just as reproducible, and acts on staler weights than L = U.
        let (l1, u1) = session(&base.join("l1"), Pace::Lockstep, AgentKind::Td3, Some(12));
        let (l2, _) = session(&base.join("l2"), Pace::Lockstep, AgentKind::Td3, Some(12));
        assert!(l1 == l2, "TD3 lockstep runs with L = 12 differ");
        assert!(l1 != t1, "L = 12 acted like L = U");
        assert_eq!(u1, ua, "the lag changed the update count");
        let _ = std::fs::remove_dir_all(&base);
    }
}
