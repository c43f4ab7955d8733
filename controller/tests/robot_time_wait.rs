//! `RtdeRobot::wait_robot_time` against a real RTDE server whose clock the
//! test sets (as a lockstep simulator's): a package that already reached the
//! time counts, though it arrived before the wait began; the wait does not
//! hold out for a newer one. (Waiting only for newer packages stalled a
//! lockstep tick the whole `robot_clock_timeout`, 2 s: the simulator sends
//! nothing more until the controller's next tick.)

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use s2s_controller::io::{RobotIo, RobotSnapshot};
use s2s_controller::rtde_io::RtdeRobot;
use s2s_rtde::server::{ManualClock, Server, ServerConfig};

#[test]
fn a_package_already_at_the_time_ends_the_wait_though_none_follows() {
    let clock = Arc::new(ManualClock::new(0));
    let server = Server::bind(
        ServerConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            ..Default::default()
        },
        clock.clone(),
    )
    .unwrap();
    let c = common::fast_config(&server, |_| {});
    let mut robot = RtdeRobot::connect(&c).unwrap();
    // One package at robot time 1.0 s, then the clock stands still.
    server.update(|s| {
        s.timestamp = 1.0;
        s.robot_mode = 7;
    });
    clock.set_ns(1_000_000_000);
    let mut snap = RobotSnapshot::default();
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        robot.read(&mut snap);
        if snap.valid && snap.timestamp >= 1.0 {
            break;
        }
        assert!(Instant::now() < until, "no package at 1.0 s arrived");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Until the server has sent everything due (a catch-up burst after the
    // clock's jump): no package follows from here on.
    let mut count = robot.packets();
    let mut still_since = Instant::now();
    while still_since.elapsed() < Duration::from_millis(300) {
        std::thread::sleep(Duration::from_millis(20));
        let n = robot.packets();
        if n != count {
            (count, still_since) = (n, Instant::now());
        }
        assert!(Instant::now() < until, "the server kept sending");
    }
    robot.read(&mut snap);
    assert!(snap.timestamp >= 1.0);
    // It is there already: the wait succeeds on it, not on a newer one.
    let before = robot.packets();
    let reached = robot.wait_robot_time(1.0, 3_000_000_000);
    let after = robot.packets();
    assert!(reached, "the package at 1.0 s did not count");
    assert_eq!(
        after, before,
        "the wait returned only once a newer package had come"
    );
    // A time not reached yet still times out (nothing more is sent).
    assert!(!robot.wait_robot_time(1.5, 200_000_000));
}
