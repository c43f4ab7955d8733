//! The Python learner on the real bus: `python/s2s_bus` (ctypes messages,
//! services, the Gymnasium `S2SEnv`) against the real simulator
//! (`s2s-hil-sim --lockstep`) and the real controller binary over iceoryx2
//! shared memory, run with `./dev python` (the pinned iceoryx2 and
//! Gymnasium of `./dev setup`). Plus the layout drift check between the
//! Rust definitions (`s2s-shm-layout`) and the Python structures.
//!
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

use s2s_shm::{ControllerState, ControllerStatus, LimitFlags, StepRecord};
use s2s_tests::{ChildGuard, Seen, Sim, Watch, bin, free_port, unique_namespace};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// `./dev python ARGS…`: the pinned Python with `python/` importable.
fn python() -> Command {
    let mut c = Command::new(root().join("dev"));
    c.arg("python");
    c
}

fn rust_layout() -> serde_json::Value {
    let out = Command::new(bin("s2s-shm-layout"))
        .output()
        .expect("run s2s-shm-layout");
    assert!(out.status.success(), "s2s-shm-layout failed");
    serde_json::from_slice(&out.stdout).expect("s2s-shm-layout prints JSON")
}

/// Runs the Python drift check against `layout`: (passed, its output).
fn python_check(layout: &serde_json::Value) -> (bool, String) {
    let mut child = python()
        .args(["-m", "s2s_bus.layout", "check", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn ./dev python");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(layout.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn message<'a>(l: &'a mut serde_json::Value, name: &str) -> &'a mut serde_json::Value {
    l["messages"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|m| m["name"] == name)
        .unwrap_or_else(|| panic!("no message {name}"))
}

/// A change to the Rust side's layout description.
type Drift = Box<dyn Fn(&mut serde_json::Value)>;

#[test]
fn python_message_layout_matches_rust_and_any_drift_fails_naming_the_field() {
    let rust = rust_layout();
    let (ok, out) = python_check(&rust);
    assert!(ok, "python/s2s_bus differs from shm/src:\n{out}");
    assert!(out.contains("layout matches Rust: 7 messages"), "{out}");

    // The check must fail on each kind of drift, naming what drifted.
    let drifts: Vec<(&str, Drift, &str)> = vec![
        (
            "a field moved",
            Box::new(|l| {
                message(l, "Observation")["fields"][8]["offset"] = 100.into();
            }),
            "Observation.tcp_speed: offset is 100 in Rust, 96 in Python",
        ),
        (
            "a version bumped in Rust only",
            Box::new(|l| {
                message(l, "ControllerStatus")["type_name"] = "s2s::ControllerStatus/v5".into();
            }),
            "ControllerStatus: iceoryx2 type name is 's2s::ControllerStatus/v5' in Rust, 's2s::ControllerStatus/v4' in Python",
        ),
        (
            "a field added in Rust only",
            Box::new(|l| {
                let m = message(l, "StepRecord");
                m["fields"].as_array_mut().unwrap().push(serde_json::json!(
                    {"name": "new_field", "type": "f64", "offset": 200, "size": 8}
                ));
                m["size"] = 208.into();
            }),
            "StepRecord.new_field: only in Rust",
        ),
        (
            "a field's type changed",
            Box::new(|l| {
                message(l, "Action")["fields"][3]["type"] = "f32".into();
            }),
            "Action.gripper: type is 'f32' in Rust, 'f64' in Python",
        ),
        (
            "a flag bit moved",
            Box::new(|l| {
                l["flags"]["LimitFlags"]["REACH"] = (1u32 << 20).into();
            }),
            "bit set LimitFlags: REACH is 1048576 in Rust, 4096 in Python",
        ),
        (
            "an enum value added",
            Box::new(|l| {
                l["enums"]["CommandKind"]["Teleport"] = 5.into();
            }),
            "enum CommandKind: Teleport = 5 is only in Rust",
        ),
    ];
    for (what, drift, want) in drifts {
        let mut l = rust.clone();
        drift(&mut l);
        let (ok, out) = python_check(&l);
        assert!(!ok, "{what}: the drift check passed:\n{out}");
        assert!(out.contains(want), "{what}: want `{want}` in:\n{out}");
    }
}

struct Stack {
    ns: String,
    dir: PathBuf,
    _sim: Sim,
    controller: ChildGuard,
    watch: Watch,
    seen: Seen,
}

fn spawn_stack(test: &str, episode: &str) -> Stack {
    let ns = unique_namespace(test);
    let dir = std::env::temp_dir().join(format!(
        "s2s-py-test-{test}-{}-{}",
        std::process::id(),
        free_port()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let sim = Sim::spawn(&dir, &["--lockstep", "--lockstep-rate", "7.5"]);
    let config = s2s_tests::lockstep_config(false, 0.3, episode);
    let controller = sim.spawn_controller(&dir, &config, &ns);
    let watch = Watch::open(&ns);
    Stack {
        ns,
        dir,
        _sim: sim,
        controller,
        watch,
        seen: Seen::default(),
    }
}

impl Stack {
    fn poll(&mut self) {
        self.watch.poll(&mut self.seen);
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("controller.log")).unwrap_or_default()
    }

    /// Polls until `f` holds ([`Watch::wait_until`]).
    fn wait_until(
        &mut self,
        what: &str,
        secs: f64,
        f: impl FnMut(&ControllerStatus, &StepRecord) -> bool,
    ) -> (ControllerStatus, StepRecord) {
        let log = self.dir.join("controller.log");
        self.watch
            .wait_until(&mut self.seen, &mut self.controller, &log, what, secs, f)
    }

    /// A Python learner (`python/tests/learner.py ARGS…`) whose stdout lines
    /// arrive on the returned channel.
    fn learner(&self, args: &[&str]) -> (ChildGuard, mpsc::Receiver<String>) {
        let script = root().join("python/tests/learner.py");
        let mut cmd = python();
        cmd.arg(script)
            .args(args)
            .args(["--namespace", &self.ns])
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(self.dir.join("learner.err")).unwrap());
        let mut g = ChildGuard::spawn("python learner", &mut cmd).expect("spawn ./dev python");
        let out = g.child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        (g, rx)
    }

    fn learner_err(&self) -> String {
        std::fs::read_to_string(self.dir.join("learner.err")).unwrap_or_default()
    }
}

fn state(s: &ControllerStatus) -> ControllerState {
    ControllerState::from_u8(s.state as u8).unwrap()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn flag_names(f: LimitFlags) -> Vec<String> {
    LimitFlags::ALL
        .iter()
        .filter(|(_, v)| f.contains(*v))
        .map(|(n, _)| n.to_string())
        .collect()
}

#[test]
fn python_learner_runs_two_episodes_through_s2senv_and_its_observations_match_the_step_records() {
    let mut st = spawn_stack("py-episodes", "max_steps = 12");
    st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    let out_file = st.dir.join("observations.jsonl");
    let (mut learner, lines) = st.learner(&[
        "episodes",
        "--check-env",
        "--episodes",
        "2",
        "--out",
        out_file.to_str().unwrap(),
    ]);
    // Collect every step record while the learner runs (a hang watchdog only).
    let until = Instant::now() + Duration::from_secs(600);
    let ok = loop {
        st.poll();
        if let Ok(Some(s)) = learner.child.try_wait() {
            break s.success();
        }
        assert!(st.controller.is_running(), "controller died:\n{}", st.log());
        assert!(Instant::now() < until, "python learner hangs");
        std::thread::sleep(Duration::from_millis(5));
    };
    let stdout: Vec<String> = lines.try_iter().collect();
    assert!(
        ok,
        "python learner failed:\n{}\n{}\ncontroller log:\n{}",
        stdout.join("\n"),
        st.learner_err(),
        st.log()
    );
    assert!(stdout.iter().any(|l| l == "check_env passed"), "{stdout:?}");
    for what in [
        "int dtype",
        "wrong shape",
        "NaN",
        "inf",
        "out of range",
        "stale observation id",
    ] {
        assert!(
            stdout
                .iter()
                .any(|l| l.starts_with(&format!("bad input refused: {what}: "))),
            "no refusal of {what}: {stdout:?}"
        );
    }
    let obs: Vec<serde_json::Value> = std::fs::read_to_string(&out_file)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // The records of the last observations may come a tick later.
    let want: Vec<u64> = obs.iter().map(|o| o["seq"].as_u64().unwrap()).collect();
    st.wait_until("the last step records", 30.0, |_, _| true);
    let until = Instant::now() + Duration::from_secs(30);
    while !want.iter().all(|s| st.seen.records.contains_key(s)) && Instant::now() < until {
        st.poll();
        std::thread::sleep(Duration::from_millis(10));
    }

    let resets: Vec<&serde_json::Value> = obs.iter().filter(|o| o["reset"] == true).collect();
    assert_eq!(resets.len(), 2, "two episodes");
    let e1 = resets[0]["episode_id"].as_u64().unwrap();
    let e2 = resets[1]["episode_id"].as_u64().unwrap();
    assert!(
        e2 > e1,
        "the second reset started a new episode: {e1} → {e2}"
    );
    let mut clamped = 0;
    let mut ends = 0;
    for (i, o) in obs.iter().enumerate() {
        let seq = o["seq"].as_u64().unwrap();
        let rec = st
            .seen
            .records
            .get(&seq)
            .unwrap_or_else(|| panic!("no step record for observation {seq}"));
        // What Python read is what the controller recorded for that tick.
        assert!(
            dist(&f64s(&o["tcp_xyz"]), &rec.measured_xyz) < 1e-12,
            "obs {seq}: tcp {:?} vs the record's measured {:?}",
            o["tcp_xyz"],
            rec.measured_xyz
        );
        assert_eq!(
            o["episode_id"].as_u64().unwrap(),
            rec.episode_id,
            "obs {seq}"
        );
        assert_eq!(
            o["episode_step"].as_u64().unwrap(),
            rec.episode_step as u64,
            "obs {seq}"
        );
        if o["reset"] == true {
            assert_eq!(o["episode_step"], 0, "a reset starts at step 0: {o}");
            continue;
        }
        // A step: its info is the record of the tick that answered the
        // previous observation, and the controller executed that action.
        let prev = obs[i - 1]["seq"].as_u64().unwrap();
        assert_eq!(o["answered_obs_seq"].as_u64(), Some(prev), "{o}");
        let r = &st.seen.records[&prev];
        assert_eq!(
            r.action_obs_seq, prev,
            "the action answering {prev} arrived in time"
        );
        assert!(
            dist(&f64s(&o["proposed"]), &r.proposed) < 1e-12,
            "{o} vs {r:?}"
        );
        assert!(
            dist(&f64s(&o["executed"]), &r.executed) < 1e-12,
            "{o} vs {r:?}"
        );
        let names: Vec<String> = o["limit_flags"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().to_string())
            .collect();
        assert_eq!(names, flag_names(r.limits()), "obs {seq}");
        if r.limits().contains(LimitFlags::STEP_CLAMPED) {
            clamped += 1;
            assert!(
                dist(&r.executed[..3], &[0.0; 3]) < dist(&r.proposed[..3], &[0.0; 3]),
                "a clamped step executes less than proposed: {r:?}"
            );
        }
        if o["terminated"] == true || o["truncated"] == true {
            ends += 1;
        }
    }
    assert!(clamped > 0, "the over-norm steps were reported clamped");
    assert_eq!(
        ends, 2,
        "both episodes ended by the controller (terminal or step limit)"
    );
}

#[test]
fn python_learner_killed_mid_episode_leaves_the_arm_held_and_a_new_one_takes_over_without_a_jump() {
    let mut st = spawn_stack("py-kill", "max_steps = 0");
    let (s0, first) = st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    let step_max = s0.step_max_norm;
    let start = first.measured_xyz;
    let goal = [start[0] + 0.06, start[1] - 0.04, start[2] - 0.02];
    // `--goal=` (the value starts with '-'); 2 mm steps, 20 ms apart: a
    // motion of ~30 ticks, long enough to kill it half-way.
    let goal_arg = format!("--goal={},{},{}", goal[0], goal[1], goal[2]);
    let slow = ["--step", "0.002", "--pace", "0.02"];
    let (mut a, a_lines) = st.learner(&[&["run", goal_arg.as_str()][..], &slow].concat());
    let ready = a_lines
        .recv_timeout(Duration::from_secs(120))
        .unwrap_or_else(|_| panic!("learner A not ready:\n{}", st.learner_err()));
    assert_eq!(ready, "learner ready");
    let (_, moving) = st.wait_until("learner A moving the arm", 120.0, |s, r| {
        state(s) == ControllerState::Servo
            && r.action_obs_seq != 0
            && dist(&r.measured_xyz, &start) > 0.015
    });
    let episode = moving.episode_id;

    // SIGKILL mid-episode (./dev python execs, so this is the Python process).
    a.child.kill().unwrap();
    let _ = a.child.wait();
    let (_, held) = st.wait_until("hold after the learner died", 60.0, |s, r| {
        state(s) == ControllerState::Hold && r.limits().contains(LimitFlags::HOLD)
    });
    let (s1, r1) = st.wait_until("ten held ticks", 60.0, |_, r| r.tick >= held.tick + 10);
    assert_eq!(state(&s1), ControllerState::Hold, "still holding");
    assert!(
        dist(&r1.measured_xyz, &held.measured_xyz) < 0.005,
        "held within a few mm: {:?} vs {:?}",
        r1.measured_xyz,
        held.measured_xyz
    );
    assert!(
        dist(&held.measured_xyz, &goal) > 0.01,
        "killed mid-motion, short of the goal: held at {:?}, goal {goal:?}",
        held.measured_xyz
    );
    let kill_tick = r1.tick;

    // A new Python learner joins the same episode and finishes the motion.
    let (_b, b_lines) =
        st.learner(&[&["run", "--take-over", goal_arg.as_str()][..], &slow].concat());
    let ready = b_lines
        .recv_timeout(Duration::from_secs(120))
        .unwrap_or_else(|_| panic!("learner B not ready:\n{}", st.learner_err()));
    assert_eq!(ready, "learner ready");
    st.wait_until("learner B reaches the goal", 180.0, |_, r| {
        dist(&r.measured_xyz, &goal) < 0.004
    });
    let after: Vec<StepRecord> = st
        .seen
        .records
        .values()
        .filter(|r| r.tick > kill_tick)
        .copied()
        .collect();
    let first_b = after
        .iter()
        .position(|r| r.action_obs_seq != 0)
        .expect("learner B's actions were executed");
    assert!(
        after.iter().all(|r| r.episode_id == episode),
        "learner B took over episode {episode} (no reset)"
    );
    // No jump: B's first target is one step at most from where the arm
    // held, and no target moves more than one step.
    let fb = &after[first_b];
    assert!(
        dist(&fb.target_xyz, &fb.measured_xyz) <= step_max + 1e-9,
        "first target after the take-over {:?} vs held measured {:?}",
        fb.target_xyz,
        fb.measured_xyz
    );
    for w in after[first_b..].windows(2) {
        assert!(
            dist(&w[1].target_xyz, &w[0].target_xyz) <= step_max + 1e-9,
            "target jumped between ticks {} and {}: {:?} → {:?}",
            w[0].tick,
            w[1].tick,
            w[0].target_xyz,
            w[1].target_xyz
        );
        assert!(
            dist(&w[1].executed[..3], &[0.0; 3]) <= step_max + 1e-9,
            "{:?}",
            w[1]
        );
    }
}

#[test]
fn a_fault_ends_the_python_episode_and_s2senv_never_clears_it_when_the_config_forbids() {
    let mut st = spawn_stack("py-fault", "max_steps = 0");
    st.wait_until("controller healthy", 60.0, |s, _| {
        state(s) == ControllerState::Hold
    });
    let (mut learner, lines) = st.learner(&["fault"]);
    let ready = lines
        .recv_timeout(Duration::from_secs(120))
        .unwrap_or_else(|_| panic!("learner not ready:\n{}", st.learner_err()));
    assert_eq!(ready, "learner ready");
    st.wait_until("servoing", 60.0, |s, _| state(s) == ControllerState::Servo);
    // The simulated robot's protective stop (its dashboard's sim command).
    let reply = {
        let s = std::net::TcpStream::connect(st._sim.dashboard).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        let mut greeting = String::new();
        r.read_line(&mut greeting).unwrap();
        (&s).write_all(b"sim protective_stop\n").unwrap();
        let mut reply = String::new();
        r.read_line(&mut reply).unwrap();
        reply
    };
    assert!(reply.contains("Protective stop"), "{reply}");
    let until = Instant::now() + Duration::from_secs(120);
    let ok = loop {
        st.poll();
        if let Ok(Some(s)) = learner.child.try_wait() {
            break s.success();
        }
        assert!(Instant::now() < until, "python learner hangs");
        std::thread::sleep(Duration::from_millis(5));
    };
    let out: Vec<String> = lines.try_iter().collect();
    assert!(
        ok,
        "python learner failed:\n{}\n{}",
        out.join("\n"),
        st.learner_err()
    );
    assert!(
        out.iter()
            .any(|l| l.starts_with("fault ended the episode: ") && l.contains("SAFETY_MODE")),
        "{out:?}"
    );
    assert!(
        out.iter()
            .any(|l| l.starts_with("bad input refused: step after the fault: EpisodeOverError")),
        "{out:?}"
    );
    assert!(
        out.iter()
            .any(|l| l.starts_with("reset refused: ") && l.contains("allow_learner_clear = false")),
        "{out:?}"
    );
    // The environment cleared nothing: the controller is still in fault.
    let (s, _) = st.wait_until("a few more ticks", 60.0, |s, _| s.ticks > 0);
    let (s2, _) = st.wait_until("ten ticks later", 60.0, |x, _| x.ticks >= s.ticks + 10);
    assert_eq!(state(&s2), ControllerState::Fault, "still in fault");
}

#[test]
fn python_reads_a_camera_frame_in_place_and_names_the_camera_of_a_bad_one() {
    use iceoryx2::prelude::*;
    use s2s_shm::{FrameHeader, PixelFormat, services};
    let ns = unique_namespace("pyframe");
    let cfg = services::config(None);
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let (w, h) = (96u32, 64u32);
    let publisher = services::camera(&node, &ns, "wrist")
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len((w * h * 3) as usize)
        .create()
        .unwrap();
    let script = format!(
        r#"
import json, iceoryx2 as iox2
from s2s_bus import services
from s2s_bus.errors import FrameError
node = iox2.NodeBuilder.new().config(services.config()).create(iox2.ServiceType.Ipc)
import sys, time
sub = services.open_camera(node, "{ns}", "wrist").subscriber_builder().create()
print("ready", flush=True)
sys.stdin.readline()
out = []
t0 = time.monotonic()
while len(out) < 2 and time.monotonic() - t0 < 10:
    s = sub.receive()
    if s is None:
        time.sleep(0.01)
        continue
    try:
        hd, px = services.frame_view(s)
        out.append({{"seq": hd.seq, "tick": hd.tick, "robot_time": hd.robot_time,
                     "camera": hd.camera_name(), "shape": list(px.shape),
                     "px": [int(px[3, 5, 1]), int(px[63, 95, 2])], "writeable": bool(px.flags.writeable)}})
        del px
    except FrameError as e:
        out.append({{"error": str(e)}})
    s.delete()
print(json.dumps(out))
"#
    );
    let mut child = python()
        .args(["-c", &script])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("./dev python");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let ready = lines.next().and_then(|l| l.ok()).unwrap_or_default();
    assert_eq!(ready, "ready", "the Python reader did not start");
    // A good frame, then one whose header claims more bytes than it has.
    let mut hd = FrameHeader::new("wrist", 0, w, h, PixelFormat::Rgb8);
    hd.seq = 1;
    hd.tick = 7;
    hd.robot_time = 1.5;
    let mut s = publisher.loan_slice_uninit((w * h * 3) as usize).unwrap();
    *s.user_header_mut() = hd;
    // Pixel (row r, column c, channel k) = (r + 2c + k) mod 256.
    s.write_from_fn(|i| {
        let (r, c, k) = (i / (w as usize * 3), (i / 3) % w as usize, i % 3);
        ((r + 2 * c + k) % 256) as u8
    })
    .send()
    .unwrap();
    hd.seq = 2;
    let mut s = publisher.loan_slice_uninit(10).unwrap();
    *s.user_header_mut() = hd;
    s.write_from_fn(|_| 0).send().unwrap();
    child.stdin.take().unwrap().write_all(b"go\n").unwrap();
    let text: Vec<String> = lines.map_while(Result::ok).collect();
    let o = child.wait_with_output().unwrap();
    let text = text.join("\n");
    assert!(
        o.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let got: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or("")).unwrap();
    let got = got.as_array().expect("a list");
    assert_eq!(got.len(), 2, "{got:?}");
    let f = &got[0];
    assert_eq!(f["seq"], 1);
    assert_eq!(f["tick"], 7);
    assert_eq!(f["robot_time"], 1.5);
    assert_eq!(f["camera"], "wrist");
    assert_eq!(f["shape"], serde_json::json!([64, 96, 3]));
    assert_eq!(
        f["px"],
        // (3 + 2·5 + 1) and (63 + 2·95 + 2) mod 256
        serde_json::json!([14, 255])
    );
    assert_eq!(f["writeable"], false, "a read-only view of shared memory");
    let e = got[1]["error"].as_str().expect("the bad frame is an error");
    assert!(e.contains("camera wrist") && e.contains("frame 2"), "{e}");
    drop(publisher);
}

#[test]
fn s2senv_pairs_each_observation_with_its_wrist_frame_and_names_a_silent_camera() {
    // The simulator renders the wrist camera (lockstep: the state each
    // observation was built from); S2SEnv(cameras=["wrist"]) hands it out
    // with every observation, age 0, and refuses to start an episode when a
    // camera it was told about never publishes — the controller untouched.
    let ns = unique_namespace("pycam");
    let dir = std::env::temp_dir().join(format!(
        "s2s-py-test-pycam-{}-{}",
        std::process::id(),
        free_port()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let sim = Sim::spawn(
        &dir,
        &[
            "--lockstep",
            "--lockstep-rate",
            "7.5",
            "--cameras",
            "wrist",
            "--namespace",
            &ns,
        ],
    );
    let config = s2s_tests::lockstep_config(false, 0.3, "max_steps = 0");
    let mut controller = sim.spawn_controller(&dir, &config, &ns);
    let script = format!(
        r#"
import json, numpy as np
from s2s_bus.env import S2SEnv
from s2s_bus.errors import CameraError
env = S2SEnv("{ns}", cameras=["wrist"])
obs, info = env.reset()
out = {{"shape": list(obs["wrist"].shape), "dtype": str(obs["wrist"].dtype), "ages": [info["frame_age_s"]["wrist"]]}}
frames = [obs["wrist"].astype(np.int64)]
for k in range(12):
    obs, r, term, trunc, info = env.step(np.array([0.004, 0.0, -0.002, 0.02]))
    out["ages"].append(info["frame_age_s"]["wrist"])
    frames.append(obs["wrist"].astype(np.int64))
    assert not trunc, info
out["changed"] = int(sum(int(np.abs(a - b).sum() > 0) for a, b in zip(frames, frames[1:])))
out["in_space"] = bool(env.observation_space.contains(obs))
env.close()
quiet = S2SEnv("{ns}", cameras=["view9"], frame_wait_s=0.5)
try:
    quiet.reset()
    out["silent"] = "no error"
except CameraError as e:
    out["silent"] = str(e)
quiet.close()
print(json.dumps(out))
"#
    );
    let o = python()
        .args(["-c", &script])
        .output()
        .expect("./dev python");
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        o.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let got: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or("")).unwrap();
    assert_eq!(got["shape"], serde_json::json!([96, 96, 3]));
    assert_eq!(got["dtype"], "uint8");
    let ages = got["ages"].as_array().unwrap();
    assert_eq!(ages.len(), 13);
    assert!(
        ages.iter().all(|a| a.as_f64() == Some(0.0)),
        "lockstep frames are of the observation's own state: {ages:?}"
    );
    assert!(
        got["changed"].as_u64().unwrap() >= 10,
        "the view hardly changed as the arm moved: {got}"
    );
    assert_eq!(got["in_space"], true);
    let silent = got["silent"].as_str().unwrap();
    assert!(
        silent.contains("camera view9") && silent.contains("no frame"),
        "{silent}"
    );
    assert!(controller.is_running(), "the controller exited");
}
