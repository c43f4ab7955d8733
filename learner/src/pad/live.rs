//! The controller's live state for the page: a thread subscribes to
//! `<ns>/status` and `<ns>/step` (read-only: the pad publishes nothing to the
//! controller) and hands the latest [`Live`] to the server through a
//! `tokio::sync::watch` channel.
use super::PadError;
use s2s_shm::{ControllerState, ControllerStatus, FaultFlags, LimitFlags, StatusFlags, services};
use serde::Serialize;
use std::time::Duration;
use tokio::sync::watch;

/// A status older than this (CLOCK_MONOTONIC) means the controller is not running.
pub const STALE_AFTER_S: f64 = 2.0;

/// What the page shows of the controller.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Live {
    /// The namespace watched (`None`: the pad runs without a controller).
    pub namespace: Option<String>,
    /// A fresh status arrived within [`STALE_AFTER_S`].
    pub running: bool,
    /// Why not, or what is wrong, in words.
    pub message: Option<String>,
    /// The state (`Hold`, `Servo`, `Fault`, …).
    pub state: Option<String>,
    /// The episode and its step.
    pub episode_id: u64,
    /// Step within the episode.
    pub episode_step: u32,
    /// Status flag names of the tick.
    pub status_flags: Vec<&'static str>,
    /// Fault flag names (why it is, or last was, in fault).
    pub fault_flags: Vec<&'static str>,
    /// Limit flag names of the latest step record.
    pub limit_flags: Vec<&'static str>,
    /// The operator's way out of a fault or stop (the page cannot clear it).
    pub way_out: Option<String>,
    /// The limits in force (shown, never changed): box min/max, z_min, step max.
    pub box_min: [f64; 3],
    /// Box maximum corner, m.
    pub box_max: [f64; 3],
    /// Floor, m.
    pub z_min: f64,
    /// Step limit per axis, m per tick.
    pub step_max_axis: [f64; 3],
}

fn names<T: Copy>(
    bits: u32,
    all: &[(&'static str, T)],
    raw: impl Fn(T) -> u32,
) -> Vec<&'static str> {
    all.iter()
        .filter(|(_, f)| bits & raw(*f) != 0)
        .map(|(n, _)| *n)
        .collect()
}

/// The live view of one status (and the latest step record's limit flags).
pub fn of_status(ns: &str, s: &ControllerStatus, limit_flags: u32, now_ns: u64) -> Live {
    let age = now_ns.saturating_sub(s.mono_ns) as f64 * 1e-9;
    let state = ControllerState::from_u8(s.state as u8);
    let running = age <= STALE_AFTER_S;
    let way_out = match state {
        Some(ControllerState::Fault | ControllerState::Stopped) => Some(
            "the arm stays stopped until an operator clears it: `s2s-controller ctl clear-fault` \
             (this page cannot clear a fault)"
                .to_string(),
        ),
        _ => None,
    };
    Live {
        namespace: Some(ns.to_string()),
        running,
        message: (!running).then(|| {
            format!(
                "the controller on namespace {ns:?} is not running (its last status is {age:.0} s old)"
            )
        }),
        state: state.map(|s| format!("{s:?}")),
        episode_id: s.episode_id,
        episode_step: s.episode_step,
        status_flags: names(s.status_flags, StatusFlags::ALL, |f| f.0),
        fault_flags: names(s.fault_flags, FaultFlags::ALL, |f| f.0),
        limit_flags: names(limit_flags, LimitFlags::ALL, |f| f.0),
        way_out,
        box_min: s.box_min,
        box_max: s.box_max,
        z_min: s.z_min,
        step_max_axis: s.step_max_axis,
    }
}

/// Starts the watcher: `None` gives a fixed "no controller" state.
pub fn start(namespace: Option<String>) -> Result<watch::Receiver<Live>, PadError> {
    let Some(ns) = namespace else {
        let (_tx, rx) = watch::channel(Live {
            message: Some(
                "no --namespace: the pad draws and previews; recording needs a controller".into(),
            ),
            ..Live::default()
        });
        return Ok(rx);
    };
    let (tx, rx) = watch::channel(Live {
        namespace: Some(ns.clone()),
        message: Some(format!("waiting for the controller on namespace {ns:?}")),
        ..Live::default()
    });
    std::thread::Builder::new()
        .name("pad-live".into())
        .spawn(move || {
            if let Err(e) = watch_loop(&ns, &tx) {
                tx.send_replace(Live {
                    namespace: Some(ns.clone()),
                    message: Some(format!("cannot watch the controller: {e}")),
                    ..Live::default()
                });
            }
        })
        .map_err(PadError::Thread)?;
    Ok(rx)
}

fn watch_loop(ns: &str, tx: &watch::Sender<Live>) -> Result<(), String> {
    use iceoryx2::prelude::*;
    services::validate_namespace(ns).map_err(|e| format!("--namespace {ns:?}: {e}"))?;
    let cfg = services::config(None);
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| format!("iceoryx2 node: {e:?}"))?;
    let status = services::status(&node, ns)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("status subscriber: {e:?}"))?;
    let steps = services::step(&node, ns)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("step subscriber: {e:?}"))?;
    let mut last: Option<ControllerStatus> = None;
    let mut limit_flags = 0u32;
    loop {
        if tx.is_closed() {
            return Ok(());
        }
        while let Ok(Some(s)) = status.receive() {
            last = Some(*s);
        }
        while let Ok(Some(r)) = steps.receive() {
            limit_flags = r.limit_flags;
        }
        let live = match &last {
            Some(s) => of_status(ns, s, limit_flags, s2s_shm::monotonic_ns()),
            None => Live {
                namespace: Some(ns.to_string()),
                message: Some(format!(
                    "the controller on namespace {ns:?} is not running (no status yet)"
                )),
                ..Live::default()
            },
        };
        tx.send_if_modified(|cur| {
            if *cur != live {
                *cur = live;
                true
            } else {
                false
            }
        });
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(state: ControllerState) -> ControllerStatus {
        ControllerStatus {
            mono_ns: 10_000_000_000,
            state: state as u32,
            fault_flags: FaultFlags::POSE_LIMIT.0,
            ..Default::default()
        }
    }

    #[test]
    fn a_fault_shows_the_operator_way_out_and_its_flags() {
        let l = of_status(
            "ns",
            &status(ControllerState::Fault),
            LimitFlags::BOX.0,
            10_500_000_000,
        );
        assert!(l.running);
        assert_eq!(l.state.as_deref(), Some("Fault"));
        assert!(
            l.way_out
                .unwrap()
                .contains("s2s-controller ctl clear-fault")
        );
        assert_eq!(l.fault_flags, ["POSE_LIMIT"]);
        assert_eq!(l.limit_flags, ["BOX"]);
        let l = of_status("ns", &status(ControllerState::Servo), 0, 10_500_000_000);
        assert!(l.way_out.is_none() && l.limit_flags.is_empty());
    }

    #[test]
    fn an_old_status_means_not_running() {
        let l = of_status("ns", &status(ControllerState::Hold), 0, 13_000_000_000);
        assert!(!l.running);
        assert!(l.message.unwrap().contains("not running"));
    }
}
