//! Dashboard calls run on the runner's worker thread: while one is
//! outstanding (a dashboard that takes its time to answer), the loop keeps
//! ticking and its status names the pending request.
//!
//! The real [`RtdeRobot`] against an in-process RTDE server with a robot
//! emulation, a fake dashboard that holds its reply to `sim reset` until
//! the test releases it, and the fake learner bus. The test releases the
//! dashboard only after it has counted 20 ticks during which the status
//! showed the scene reset pending — had the call run inline on the loop
//! thread, no tick could run until the dashboard's 3 s read timeout, and
//! the reset would end in a fault. Behaviour only, no timing assertions.
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use s2s_controller::clock::MonotonicClock;
use s2s_controller::core::CoreParams;
use s2s_controller::fake::FakeBus;
use s2s_controller::rtde_io::RtdeRobot;
use s2s_controller::runner::{Runner, RunnerParams};
use s2s_shm::{
    Action, Command, CommandKind, CommandSource, ControllerState, PendingRequest, StatusFlags,
};

mod common;

/// A dashboard server that answers every line, but holds the reply to
/// lines starting with `hold_prefix` until `release` is set.
fn slow_dashboard(
    hold_prefix: &'static str,
    release: Arc<AtomicBool>,
    lines: Arc<Mutex<Vec<String>>>,
) -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for conn in l.incoming() {
            let Ok(mut s) = conn else { return };
            let _ = s.write_all(b"Connected: Universal Robots Dashboard Server\n");
            let mut r = BufReader::new(s.try_clone().unwrap());
            let mut line = String::new();
            if r.read_line(&mut line).is_err() {
                continue;
            }
            let line = line.trim_end().to_string();
            lines.lock().unwrap().push(line.clone());
            if line.starts_with(hold_prefix) {
                while !release.load(Ordering::SeqCst) {
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
            let _ = s.write_all(format!("{line}: done\n").as_bytes());
        }
    });
    port
}

#[test]
fn a_slow_scene_reset_does_not_stop_the_ticks() {
    let server = common::server();
    let stop = Arc::new(AtomicBool::new(false));
    let emu = {
        let (s, st) = (server.clone(), stop.clone());
        std::thread::spawn(move || common::robot_emulation(s, st))
    };
    let release = Arc::new(AtomicBool::new(false));
    let lines = Arc::new(Mutex::new(Vec::new()));
    let dash_port = slow_dashboard("sim reset", release.clone(), lines.clone());

    let c = common::fast_config(&server, |c| {
        c.robot.dashboard_port = dash_port;
        c.episode.scene_reset_command = "sim reset".into();
    });

    let bus = FakeBus::with_policy(|o| {
        Some(Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: [0.0; 3],
            gripper: 0.02,
        })
    });
    let robot = RtdeRobot::connect(&c).unwrap();
    let mut r = Runner::new(
        CoreParams::from_config(&c),
        RunnerParams::from_config(&c),
        robot,
        bus,
        MonotonicClock { spin_ns: 0 },
    );

    // Up and servoing.
    let watchdog = Instant::now() + Duration::from_secs(60);
    while r.core.state() != ControllerState::Servo && Instant::now() < watchdog {
        r.tick();
    }
    assert_eq!(
        r.core.state(),
        ControllerState::Servo,
        "fault {:?}",
        r.core.fault()
    );
    let episode0 = r.bus.last_status.episode_id;

    r.bus
        .push_command(Command::new(
            1,
            CommandKind::ResetEpisode,
            CommandSource::Learner,
        ))
        .unwrap();
    let mut pending_ticks = 0u32;
    let mut ticks_after_release = 0u32;
    let mut seen_flag_in_obs = false;
    loop {
        r.tick();
        let st = r.bus.last_status;
        let outstanding = st.pending() == Some(PendingRequest::SceneReset)
            && st.status().contains(StatusFlags::REQUEST_PENDING);
        if outstanding && !release.load(Ordering::SeqCst) {
            pending_ticks += 1;
            assert_eq!(st.state, ControllerState::SceneReset as u32);
            if r.bus.last_obs.status_flags & StatusFlags::REQUEST_PENDING.0 != 0 {
                seen_flag_in_obs = true;
            }
            if pending_ticks >= 20 {
                release.store(true, Ordering::SeqCst);
            }
        }
        if release.load(Ordering::SeqCst) {
            ticks_after_release += 1;
        }
        let back = matches!(
            r.core.state(),
            ControllerState::Hold | ControllerState::Servo
        ) && r.bus.last_status.episode_id > episode0;
        if back || r.core.state() == ControllerState::Fault || Instant::now() > watchdog {
            break;
        }
    }
    release.store(true, Ordering::SeqCst);
    stop.store(true, Ordering::SeqCst);
    let _ = emu.join();

    assert_eq!(
        pending_ticks,
        20,
        "ticks while the dashboard held its reply (state {:?}, fault {:?})",
        r.core.state(),
        r.core.fault()
    );
    assert!(
        seen_flag_in_obs,
        "observations did not carry REQUEST_PENDING"
    );
    assert!(
        lines.lock().unwrap().iter().any(|l| l == "sim reset"),
        "the dashboard never got the scene reset"
    );
    assert!(
        matches!(
            r.core.state(),
            ControllerState::Hold | ControllerState::Servo
        ),
        "after the reply: state {:?}, fault {:?}",
        r.core.state(),
        r.core.fault()
    );
    assert_eq!(r.bus.last_status.episode_id, episode0 + 1, "no new episode");
    assert!(ticks_after_release > 0);
    assert_eq!(
        r.pending_request(),
        None,
        "the worker still reports a request"
    );
    assert_eq!(
        r.bus.last_status.pending_request,
        PendingRequest::None as u32
    );
}
