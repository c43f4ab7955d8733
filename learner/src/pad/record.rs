//! Recording demos: the page's "record demos" runs `s2s-learner collect run`
//! as a child process on a copy of the previewed trajectories, so the demo
//! files are exactly the ones `collect run` writes (`learner/FORMATS.md`,
//! "Demo files"), and "stop" is what Ctrl-C on that command is: SIGINT, the
//! collector stops proposing, the controller holds the arm.
//!
//! Each recording gets a folder of its own, `<out>/demos-NNN/`, holding the
//! `sketch.json` and `generated.json` it was made from, the demo files,
//! `collect.json` and `collect.log` (the child's output).
use super::PadError;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};

/// Options handed to `collect run` (same names, same defaults).
#[derive(Debug, Clone)]
pub struct CollectOptions {
    /// Gripper opening held during the demo, m (`collect run --gripper`).
    pub gripper: f64,
    /// `collect run --gripper-rule` (`hold` or `pick-place`).
    pub gripper_rule: String,
    /// `collect run --settle-ticks`.
    pub settle_ticks: u32,
    /// `collect run --timeout`, s.
    pub collect_timeout: f64,
    /// `collect run --reset-timeout`, s.
    pub reset_timeout: f64,
}

/// The recording's state, as the page shows it.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordState {
    /// A `collect run` is running.
    pub running: bool,
    /// The folder of the current (or last) recording.
    pub dir: Option<String>,
    /// Demos planned.
    pub planned: usize,
    /// Demo files finished (listed in `collect.json`).
    pub done: usize,
    /// How the last recording ended, in words.
    pub message: Option<String>,
    /// Outcomes so far (`collect.json`).
    pub outcomes: Vec<String>,
}

struct Run {
    child: Child,
    dir: PathBuf,
    stop_requested: bool,
}

/// The one recording at a time.
#[derive(Clone, Default)]
pub struct Recorder {
    inner: Arc<Mutex<(Option<Run>, RecordState)>>,
}

/// The next free `<out>/demos-NNN`.
pub fn next_dir(out: &Path) -> Result<PathBuf, PadError> {
    (1..=u32::MAX)
        .map(|k| out.join(format!("demos-{k:03}")))
        .find(|d| !d.exists())
        .ok_or_else(|| PadError::Invalid(format!("{}: no free demos-NNN name", out.display())))
}

/// The `collect run` command line for one recording folder.
pub fn collect_command(
    exe: &Path,
    namespace: &str,
    dir: &Path,
    o: &CollectOptions,
    threads: i32,
) -> Command {
    let mut c = Command::new(exe);
    c.arg("--threads")
        .arg(threads.to_string())
        .args(["collect", "run", "--namespace", namespace])
        .arg("--trajectories")
        .arg(dir.join("generated.json"))
        .arg("--out")
        .arg(dir)
        .arg("--gripper")
        .arg(o.gripper.to_string())
        .args(["--gripper-rule", &o.gripper_rule])
        .args(["--settle-ticks", &o.settle_ticks.to_string()])
        .args(["--timeout", &o.collect_timeout.to_string()])
        .args(["--reset-timeout", &o.reset_timeout.to_string()]);
    c
}

fn summary(dir: &Path) -> (usize, Vec<String>) {
    let Ok(text) = std::fs::read_to_string(dir.join("collect.json")) else {
        return (0, Vec::new());
    };
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let outcomes: Vec<String> = v["demos"]
        .as_array()
        .map(|d| {
            d.iter()
                .map(|x| x["outcome"].as_str().unwrap_or("?").to_string())
                .collect()
        })
        .unwrap_or_default();
    (outcomes.len(), outcomes)
}

impl Recorder {
    /// The state now (polls the child).
    pub fn state(&self) -> RecordState {
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let (run, st) = &mut *g;
        if let Some(r) = run {
            let (done, outcomes) = summary(&r.dir);
            st.done = done;
            st.outcomes = outcomes;
            match r.child.try_wait() {
                Ok(None) => {}
                Ok(Some(code)) => {
                    let log =
                        std::fs::read_to_string(r.dir.join("collect.log")).unwrap_or_default();
                    let tail: Vec<&str> = log.lines().rev().take(3).collect();
                    st.message = Some(if code.success() {
                        format!("recorded {} demos into {}", st.done, r.dir.display())
                    } else if r.stop_requested {
                        format!(
                            "stopped: {} of {} demos recorded into {}; the controller holds the arm",
                            st.done,
                            st.planned,
                            r.dir.display()
                        )
                    } else {
                        format!(
                            "collect run failed ({code}): {}",
                            tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
                        )
                    });
                    st.running = false;
                    *run = None;
                }
                Err(e) => {
                    st.message = Some(format!("collect run: {e}"));
                    st.running = false;
                    *run = None;
                }
            }
        }
        st.clone()
    }

    /// Starts `collect run` on `generated` (copied with `sketch` into a new
    /// folder under `out`). Refuses while another recording runs.
    pub fn start(
        &self,
        mut cmd_for: impl FnMut(&Path) -> Command,
        out: &Path,
        sketch: &str,
        generated: &str,
        planned: usize,
    ) -> Result<RecordState, PadError> {
        if self.state().running {
            return Err(PadError::Invalid(
                "a recording is already running (stop it first)".into(),
            ));
        }
        let dir = next_dir(out)?;
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |e: std::io::Error| crate::LearnerError::Io { path: p, source: e }
        };
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        std::fs::write(dir.join("sketch.json"), sketch).map_err(io(&dir))?;
        std::fs::write(dir.join("generated.json"), generated).map_err(io(&dir))?;
        let log_path = dir.join("collect.log");
        let log = std::fs::File::create(&log_path).map_err(io(&log_path))?;
        let log2 = log.try_clone().map_err(io(&log_path))?;
        let child = cmd_for(&dir)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2)
            .spawn()
            .map_err(io(&dir))?;
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        g.1 = RecordState {
            running: true,
            dir: Some(dir.display().to_string()),
            planned,
            done: 0,
            message: Some(format!("recording {planned} demos into {}", dir.display())),
            outcomes: Vec::new(),
        };
        g.0 = Some(Run {
            child,
            dir,
            stop_requested: false,
        });
        Ok(g.1.clone())
    }

    /// Stops the running recording (SIGINT to `collect run`, as Ctrl-C).
    pub fn stop(&self) -> Result<RecordState, PadError> {
        {
            let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
            let Some(r) = g.0.as_mut() else {
                return Err(PadError::Invalid("no recording is running".into()));
            };
            r.stop_requested = true;
            // SAFETY: kill(2) on the pid of our own child, which has not been
            // reaped (we hold it in `Run` until try_wait sees it exit).
            unsafe { libc::kill(r.child.id() as libc::pid_t, libc::SIGINT) };
            g.1.message = Some("stopping (SIGINT sent to collect run)".into());
        }
        Ok(self.state())
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            // SAFETY: as in `Recorder::stop`: our own, unreaped child.
            unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGINT) };
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recordings_get_fresh_folders() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(next_dir(d.path()).unwrap(), d.path().join("demos-001"));
        std::fs::create_dir(d.path().join("demos-001")).unwrap();
        assert_eq!(next_dir(d.path()).unwrap(), d.path().join("demos-002"));
    }

    #[test]
    fn the_command_is_collect_run_with_the_options() {
        let o = CollectOptions {
            gripper: 0.02,
            gripper_rule: "pick-place".into(),
            settle_ticks: 8,
            collect_timeout: 30.0,
            reset_timeout: 120.0,
        };
        let c = collect_command(
            Path::new("/bin/s2s-learner"),
            "ns",
            Path::new("/o/d"),
            &o,
            1,
        );
        let args: Vec<String> = c
            .get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        let s = args.join(" ");
        assert!(
            s.contains("collect run --namespace ns --trajectories /o/d/generated.json --out /o/d"),
            "{s}"
        );
        assert!(
            s.contains("--gripper 0.02 --gripper-rule pick-place --settle-ticks 8"),
            "{s}"
        );
    }

    #[test]
    fn stop_without_a_recording_is_refused() {
        let r = Recorder::default();
        assert!(r.stop().unwrap_err().to_string().contains("no recording"));
    }
}
