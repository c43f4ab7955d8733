//! Shared by the tests that run the loop against the real RTDE client: an
//! in-process `s2s_rtde::server::Server` and a small emulation of the robot
//! program and controller box behind it.
#![allow(dead_code)] // each test binary uses a part

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use s2s_controller::config::Config;
use s2s_rtde::RobotState;
use s2s_rtde::server::{Server, ServerConfig, WallClock};
use s2s_rtde::servo_contract as sc;

/// TCP pose the emulation starts at (inside the default box).
pub const START_POSE: [f64; 6] = [0.0, -0.25, 0.2, 0.0, std::f64::consts::PI, 0.0];

/// A validated 100 Hz config against `server`, with lenient health
/// thresholds (a loaded machine must not fault the test) and no step limit;
/// `edit` sets what a test needs on top before validation.
pub fn fast_config(server: &Server, edit: impl FnOnce(&mut Config)) -> Config {
    let mut c = Config::default();
    c.robot.host = "127.0.0.1".into();
    c.robot.rtde_port = server.local_addr().port();
    c.timing.rate_hz = 100.0;
    c.timing.action_deadline = 0.005;
    c.timing.spin = 0.0;
    c.timing.stale_after = 0.5;
    c.timing.heartbeat_timeout = 1.0;
    c.episode.max_steps = 0;
    edit(&mut c);
    c.validate().unwrap();
    c
}

/// An RTDE server on a free loopback port.
pub fn server() -> Arc<Server> {
    let cfg = ServerConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..Default::default()
    };
    Arc::new(Server::bind(cfg, Arc::new(WallClock::default())).unwrap())
}

/// Emulates the robot program at 500 Hz until `stop`: healthy modes, a
/// moving program heartbeat, the TCP following the servo target, "at home"
/// (the TCP at the default `home_q`'s) as soon as mode 2 (home) is commanded.
pub fn robot_emulation(server: Arc<Server>, stop: Arc<AtomicBool>) {
    let mut s = RobotState {
        robot_mode: 7,
        safety_mode: 1,
        runtime_state: 2,
        actual_TCP_pose: START_POSE,
        actual_q: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
        ..Default::default()
    };
    let mut hb = 0i32;
    while !stop.load(Ordering::Relaxed) {
        let io = server.io();
        let mode = sc::MODE.get(&io.inputs);
        let state = if mode == sc::Mode::Servo as i32 {
            for k in 0..6 {
                s.actual_TCP_pose[k] = sc::TARGET_POSE[k].get(&io.inputs);
            }
            sc::ProgramState::Servoing
        } else if mode == sc::Mode::MoveHome as i32 {
            // Home is the default config's home_q (the controller waits
            // for the measured arm there before it calls homing done).
            let h = s2s_controller::kin::tcp_xyz(&Config::default().robot.home_q, 0.15);
            s.actual_TCP_pose = [
                h[0],
                h[1],
                h[2],
                START_POSE[3],
                START_POSE[4],
                START_POSE[5],
            ];
            sc::ProgramState::AtHome
        } else {
            sc::ProgramState::Holding
        };
        hb = hb.wrapping_add(1);
        s.timestamp += 0.002;
        sc::PROGRAM_HEARTBEAT.set(&mut s, hb);
        sc::PROGRAM_STATE.set(&mut s, state as i32);
        sc::ACCEPTED_SEQ.set(&mut s, sc::COMMAND_SEQ.get(&io.inputs));
        sc::GRIPPER_MEASURED.set(&mut s, sc::GRIPPER_TARGET.get(&io.inputs));
        server.update(|st| *st = s);
        std::thread::sleep(Duration::from_millis(2));
    }
}
