//! Episodes through the controller: the start (reset, clear a fault where
//! allowed, first observation), how an episode ended, and the one episode
//! loop every learner job drives.
//!
//! The loop ([`run_episode`]): start an episode → for each observation ask
//! the [`Driver`] for the action → send it → wait for the next observation
//! → classify it ([`controller_end`], the learner's `max_steps`) → hand the
//! step to the driver → until the episode ends or the driver has no more
//! actions. Demo collection is this loop with a waypoint-following driver
//! (`crate::demo::record`), RL with an agent's policy (`crate::rl::session`).
use super::{Client, ClientError, Result, state_of};
pub use crate::formats::EpisodeEnd;
use s2s_shm::{Action, CommandKind, ControllerState, Observation, StatusFlags};
use std::time::{Duration, Instant};

/// How the controller ended episode `episode`, read off one observation, in
/// the one order every job checks: aborted, fault, success, truncated (a
/// fault outranks a success seen in the same tick).
pub fn controller_end(o: &Observation, episode: u64) -> Option<EpisodeEnd> {
    let state = state_of(o.state);
    if o.episode_id != episode
        || matches!(
            state,
            Some(ControllerState::Homing | ControllerState::SceneReset)
        )
    {
        Some(EpisodeEnd::Aborted)
    } else if matches!(
        state,
        Some(
            ControllerState::Fault
                | ControllerState::Stopped
                | ControllerState::Recovering
                | ControllerState::Starting
        )
    ) {
        Some(EpisodeEnd::Fault)
    } else if o.terminal == 1 {
        Some(EpisodeEnd::Success)
    } else if o.truncated == 1 {
        Some(EpisodeEnd::Truncated)
    } else {
        None
    }
}

fn running(state: u32) -> bool {
    matches!(
        state_of(state as u8),
        Some(ControllerState::Hold | ControllerState::Servo)
    )
}

fn stopped(state: u32) -> bool {
    matches!(
        state_of(state as u8),
        Some(ControllerState::Fault | ControllerState::Stopped)
    )
}

impl Client {
    /// Resets the episode and waits until a new one is running (Hold/Servo).
    fn reset_episode(&mut self) -> Result<u64> {
        let (timeout, reset_timeout) = (self.waits.timeout, self.waits.reset_timeout);
        let mut st = self.wait_status()?;
        if stopped(st.state) {
            let state = state_of(st.state as u8).unwrap_or(ControllerState::Fault);
            let faults = st.faults();
            // A fault only the operator may clear (the controller says so: a
            // pose-limit fault on a real cell, an operator's Stop).
            if st.status().contains(StatusFlags::OPERATOR_REQUIRED) {
                return Err(ClientError::OperatorRequired { state, faults });
            }
            if st.allow_learner_clear != 1 {
                return Err(ClientError::FaultNotClearable { state, faults });
            }
            tracing::warn!(?faults, "controller in fault: sending clear-fault");
            self.command(CommandKind::ClearFault)?;
            let until = Instant::now() + Duration::from_secs_f64(reset_timeout);
            loop {
                self.check_signal()?;
                st = self.poll_status().unwrap_or(st);
                if running(st.state) {
                    break;
                }
                if Instant::now() > until {
                    return Err(ClientError::Timeout {
                        what: "the fault to clear",
                        secs: reset_timeout,
                        state: state_of(st.state as u8),
                    });
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let before = st.episode_id;
        let refused = st.commands_refused;
        self.command(CommandKind::ResetEpisode)?;
        let until = Instant::now() + Duration::from_secs_f64(reset_timeout);
        let mut last_tick = (st.ticks, Instant::now());
        let mut state = state_of(st.state as u8);
        loop {
            self.check_signal()?;
            if let Some(s) = self.poll_status() {
                state = state_of(s.state as u8);
                if s.commands_refused > refused && s.episode_id == before {
                    return Err(ClientError::ResetRefused { state });
                }
                if s.episode_id > before && running(s.state) {
                    return Ok(s.episode_id);
                }
                if stopped(s.state) && s.episode_id == before && s.ticks > st.ticks + 2 {
                    return Err(ClientError::ResetFaulted { faults: s.faults() });
                }
                if s.ticks != last_tick.0 {
                    last_tick = (s.ticks, Instant::now());
                }
            }
            if last_tick.1.elapsed().as_secs_f64() > timeout {
                return Err(ClientError::Timeout {
                    what: "the controller to tick during the episode reset (it went silent)",
                    secs: timeout,
                    state,
                });
            }
            if Instant::now() > until {
                return Err(ClientError::Timeout {
                    what: "the episode reset (home + scene reset)",
                    secs: reset_timeout,
                    state,
                });
            }
            // The new episode's first observation comes before the status
            // that shows it (the status is published at the end of the
            // tick, after the action deadline): watch the observations too,
            // woken by the controller, so that the first one is answered
            // within its tick.
            if let Some(o) = self.peek_obs(Duration::from_millis(10))
                && o.episode_id > before
                && running(u32::from(o.state))
            {
                return Ok(o.episode_id);
            }
        }
    }

    /// After a fault seen in an observation (at `tick`), waits (at most
    /// `timeout`) until the controller's status shows it too, or shows it
    /// has moved on: the status can lag the observation.
    fn await_fault_status(&mut self, tick: u64) {
        let until = Instant::now() + Duration::from_secs_f64(self.waits.timeout);
        while Instant::now() < until {
            if let Some(st) = self.poll_status()
                && (stopped(st.state) || st.ticks > tick + 5)
            {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn start_once(&mut self) -> Result<(u64, Observation)> {
        let mut tries = 0;
        let mut faulted = 0;
        loop {
            let episode = match self.reset_episode() {
                // A fault while homing: the next reset clears it (where the
                // controller allows the learner to; otherwise it says how the
                // operator does) and homes again. Twice at most.
                Err(ClientError::ResetFaulted { faults }) if faulted < 2 => {
                    faulted += 1;
                    tracing::warn!(
                        ?faults,
                        "the arm faulted during the episode reset; resetting again"
                    );
                    std::thread::sleep(Duration::from_millis(200));
                    continue;
                }
                r => r?,
            };
            // First observation of the new episode.
            let mut seq = 0;
            let first = loop {
                let o = self.next_obs(seq)?;
                seq = o.seq;
                if o.episode_id >= episode {
                    break o;
                }
            };
            // Workaround (controller bug): the controller may start the new
            // episode on a robot snapshot from before the scene reset, with
            // the previous episode's latched DI 0, so the episode is
            // "terminal" before any action. Reset again; never hand out an
            // episode that is "successful" before any action.
            if first.episode_id == episode && first.terminal == 1 && first.episode_step == 0 {
                tries += 1;
                tracing::warn!(
                    episode,
                    "new episode starts terminal (stale DI 0 from before the scene reset); resetting again"
                );
                if tries < 3 {
                    continue;
                }
                return Err(ClientError::StartsTerminal { episode, tries });
            }
            return Ok((episode, first));
        }
    }

    /// Resets the episode (home + scene reset) and returns its id and first
    /// observation, clearing a fault first where the controller allows the
    /// learner to. After an episode that ended in a fault it first waits for
    /// the status to show it, and retries a reset refused because the status
    /// lagged the observation once.
    pub fn start_episode(&mut self) -> Result<(u64, Observation)> {
        if let Some(tick) = self.faulted_at.take() {
            self.await_fault_status(tick);
        }
        match self.start_once() {
            Err(e @ ClientError::ResetRefused { .. }) => {
                tracing::warn!("{e}; retrying after the controller's status catches up");
                let tick = self.poll_status().map_or(0, |s| s.ticks);
                self.await_fault_status(tick);
                self.start_once()
            }
            r => r,
        }
    }
}

/// What drives an episode: answers observations, sees every step.
pub trait Driver {
    /// The driver's error (the client's errors convert into it).
    type Error: From<ClientError>;

    /// Episode `episode` started with observation `first`.
    fn begin(
        &mut self,
        client: &mut Client,
        episode: u64,
        first: &Observation,
    ) -> std::result::Result<(), Self::Error> {
        let _ = (client, episode, first);
        Ok(())
    }

    /// The action answering `obs` (its `obs_seq` is set by the loop), or
    /// `None` when the driver has nothing more to do (the episode ends
    /// [`EpisodeEnd::Completed`]).
    fn act(
        &mut self,
        client: &mut Client,
        obs: &Observation,
    ) -> std::result::Result<Option<Action>, Self::Error>;

    /// `next` followed the action `sent` for `obs`; `end` is set when it
    /// ended the episode.
    fn step(
        &mut self,
        client: &mut Client,
        obs: &Observation,
        sent: &Action,
        next: &Observation,
        end: Option<EpisodeEnd>,
    ) -> std::result::Result<(), Self::Error>;
}

/// What one episode did.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeStats {
    /// The controller's episode id.
    pub episode: u64,
    /// How it ended.
    pub end: EpisodeEnd,
    /// Actions answered with a next observation.
    pub steps: u32,
    /// Observations of the running episode in which the controller held
    /// (an answer missed its deadline); the episode's last observation,
    /// which holds by design, is not counted.
    pub holds: u32,
    /// The last observation.
    pub last: Observation,
    /// Wall time the episode's start took (reset: home + scene reset), s.
    pub reset_s: f64,
    /// Wall time spent waiting for the next observation after each action
    /// (the controller's tick and the robot's motion), s.
    pub wait_s: f64,
}

/// Runs one episode: start it, then answer every observation with the
/// driver's action until the episode ends (controller end, the learner's
/// `max_steps` > 0, or the driver has no more actions). On an error the
/// learner stops proposing; the controller holds after its deadline.
pub fn run_episode<D: Driver>(
    client: &mut Client,
    driver: &mut D,
    max_steps: u32,
) -> std::result::Result<EpisodeStats, D::Error> {
    let t_reset = std::time::Instant::now();
    let (episode, first) = client.start_episode()?;
    let reset_s = t_reset.elapsed().as_secs_f64();
    let mut wait = std::time::Duration::ZERO;
    driver.begin(client, episode, &first)?;
    let mut obs = first;
    let mut steps = 0u32;
    let mut holds = 0u32;
    let mut end = controller_end(&obs, episode);
    while end.is_none() {
        let Some(mut a) = driver.act(client, &obs)? else {
            end = Some(EpisodeEnd::Completed);
            break;
        };
        a.obs_seq = obs.seq;
        client.send(a)?;
        let t_wait = std::time::Instant::now();
        let next = client.next_obs(obs.seq)?;
        wait += t_wait.elapsed();
        steps += 1;
        end = controller_end(&next, episode)
            .or((max_steps > 0 && steps >= max_steps).then_some(EpisodeEnd::StepLimit));
        // Held although the episode goes on: the answer missed the tick's
        // deadline. (The last observation of a finished episode holds by
        // design, as terminal and truncated observations want no action.)
        if end.is_none() && state_of(next.state) == Some(ControllerState::Hold) {
            holds += 1;
            tracing::warn!(
                tick = next.tick,
                step = steps,
                "the controller held mid-episode: the answer to observation {} missed its deadline",
                obs.seq
            );
        }
        driver.step(client, &obs, &a, &next, end)?;
        obs = next;
    }
    let end = end.unwrap_or(EpisodeEnd::Completed);
    if end == EpisodeEnd::Fault {
        tracing::warn!(faults = ?client.poll_status().map(|s| s.faults()), "controller fault: episode ends");
        client.faulted_at = Some(obs.tick);
    }
    Ok(EpisodeStats {
        episode,
        end,
        steps,
        holds,
        last: obs,
        reset_s,
        wait_s: wait.as_secs_f64(),
    })
}
