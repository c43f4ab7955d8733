//! The contact-force limit end to end (issue 28): the real simulator
//! (`--lockstep`), the real controller (the servo program v2 it uploads,
//! `limits.force_limit` 100 N by default) and a scripted learner that drives
//! the tool down at full step speed onto the button (which ends the episode
//! in success before the limit matters) and onto the toaster's body (a hard
//! contact that never succeeds), and keeps pushing 20 cm past it. Checked
//! from outside: the measured TCP force in every observation stays under the
//! protective stop's 150 N, no fault or protective stop happens, the step
//! records flag `FORCE_LIMITED` on the ticks the program held the target
//! back, the button still counts as pressed, and the status publishes the
//! limit. The bounds on
//! ticks are hang watchdogs, not timing assertions. Build the binaries first:
//! `cargo build --workspace --bins`.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use s2s_shm::{ControllerState, LimitFlags};
use s2s_tests::{ScriptedLearner, Sim, Watch, test_dir, unique_namespace};

/// `sim reset SEED` on the dashboard: the button's (x, y).
fn reset_scene(addr: std::net::SocketAddr, seed: u64) -> [f64; 2] {
    let w = TcpStream::connect(addr).expect("dashboard");
    w.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut r = BufReader::new(w.try_clone().unwrap());
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    (&w).write_all(format!("sim reset {seed}\n").as_bytes())
        .unwrap();
    line.clear();
    r.read_line(&mut line).unwrap();
    // "Scene reset: seed N, object at (x, y)"
    let xy = line
        .split("object at (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .unwrap_or_else(|| panic!("unexpected reply {line:?}"));
    let v: Vec<f64> = xy.split(',').map(|t| t.trim().parse().unwrap()).collect();
    [v[0], v[1]]
}

/// What one push showed.
struct Push {
    max_force: f64,
    terminal: bool,
    flagged: usize,
    states: Vec<u8>,
    final_z: f64,
}

/// From 10 cm above `xy`, 40 ticks of full-speed steps down.
fn push_down(l: &mut ScriptedLearner, o: s2s_shm::Observation, xy: [f64; 2]) -> Push {
    let mut o = l.go_to(o, [xy[0], xy[1], 0.10], 0.01, 80);
    l.records.clear();
    let mut p = Push {
        max_force: 0.0,
        terminal: false,
        flagged: 0,
        states: Vec::new(),
        final_z: 0.0,
    };
    for _ in 0..40 {
        l.act(&o, [0.0, 0.0, -0.01]);
        o = l.next_obs();
        let f = (o.tcp_force[0].powi(2) + o.tcp_force[1].powi(2) + o.tcp_force[2].powi(2)).sqrt();
        p.max_force = p.max_force.max(f);
        p.terminal |= o.terminal == 1;
        p.states.push(o.state);
    }
    p.flagged = l
        .records
        .iter()
        .filter(|r| r.limits().contains(LimitFlags::FORCE_LIMITED))
        .count();
    p.final_z = o.tcp_pose[2];
    p
}

fn run(task: &str, force_limit: Option<f64>, check: impl FnOnce(&Push, f64)) {
    let dir = test_dir("force-limit");
    let ns = unique_namespace("force-limit");
    let sim = Sim::spawn(
        &dir,
        &["--lockstep", "--lockstep-rate", "7.5", "--task", task],
    );
    let mut config = s2s_tests::lockstep_config(true, 2.0, "max_steps = 0");
    if let Some(f) = force_limit {
        config = config.replace(
            "z_min = 0.02\n",
            &format!("z_min = 0.02\nforce_limit = {f:?}\n"),
        );
    }
    let mut controller = sim.spawn_controller(&dir, &config, &ns);
    let log = || std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();
    let watch = Watch::open(&ns);
    let mut l = ScriptedLearner::open(&ns);
    let o = l.reset(600).expect("the first episode");
    let xy = reset_scene(sim.dashboard, 3);
    let p = push_down(&mut l, o, xy);
    assert!(controller.is_running(), "controller exited:\n{}", log());
    let mut status = None;
    while let Ok(Some(s)) = watch.status.receive() {
        status = Some(*s);
    }
    let st = status.expect("a status");
    eprintln!(
        "{task} at ({:.3}, {:.3}), limit {} N: max measured force {:.1} N, {} ticks FORCE_LIMITED, terminal {}, final z {:.4}",
        xy[0], xy[1], st.force_limit, p.max_force, p.flagged, p.terminal, p.final_z
    );
    if st.force_limit > 0.0 {
        assert!(
            p.states
                .iter()
                .all(|s| *s == ControllerState::Servo as u8 || *s == ControllerState::Hold as u8),
            "left Servo/Hold: {:?}\n{}",
            p.states,
            log()
        );
        assert!(
            p.max_force < 150.0,
            "measured {:.1} N: a protective stop",
            p.max_force
        );
    }
    check(&p, st.force_limit);
}

#[test]
fn a_full_speed_press_on_the_button_still_presses_it() {
    run("button-press", None, |p, limit| {
        assert_eq!(limit, 100.0, "the published limit");
        assert!(
            p.terminal,
            "the button was not pressed (z {:.4})",
            p.final_z
        );
    });
}

#[test]
fn a_full_speed_push_onto_the_toaster_is_held_under_the_limit_and_flagged() {
    run("toast-press", None, |p, _| {
        assert!(p.flagged > 0, "no tick flagged FORCE_LIMITED");
        assert!(
            p.max_force > 20.0,
            "it did not touch the toaster: {:.1} N",
            p.max_force
        );
        assert!(
            p.max_force < 120.0,
            "{:.1} N with a 100 N limit",
            p.max_force
        );
        assert!(!p.terminal);
    });
}

#[test]
fn without_the_limit_the_same_push_onto_the_toaster_trips_the_protective_stop() {
    // What the limit is for: track_max alone (2 cm of spring) builds more
    // than 150 N against the toaster.
    run("toast-press", Some(0.0), |p, limit| {
        assert_eq!(limit, 0.0);
        assert_eq!(p.flagged, 0);
        assert!(
            p.states.contains(&(ControllerState::Fault as u8)),
            "no fault without the limit: max {:.1} N, states {:?}",
            p.max_force,
            p.states
        );
    });
}
