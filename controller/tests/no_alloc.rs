//! A counting global allocator shows that the steady-state tick allocates
//! nothing (fake robot and fake learner; the fakes keep only the latest
//! messages, like the real bus and robot, which copy into preallocated
//! buffers).
use s2s_test_support::alloc::{self, CountingAlloc};

use s2s_controller::clock::FakeClock;
use s2s_controller::config::Config;
use s2s_controller::core::CoreParams;
use s2s_controller::fake::{FakeBus, FakeRobot};
use s2s_controller::runner::{Runner, RunnerParams};
use s2s_shm::{Action, Command, CommandKind, CommandSource};

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

#[test]
fn steady_state_tick_does_not_allocate() {
    let mut c = Config::default();
    c.episode.max_steps = 0;
    let clock = FakeClock::new(1_000_000_000);
    let mut robot = FakeRobot::new([0.0, -0.25, 0.2, 0.0, std::f64::consts::PI, 0.0]);
    robot.clock = Some(clock.clone());
    let mut k = 0u64;
    let bus = FakeBus::with_policy(move |o| {
        k += 1;
        // Every 7th answer is missing and every 11th is NaN: hold and
        // reject paths run too.
        if k.is_multiple_of(7) {
            return None;
        }
        let dx = if k.is_multiple_of(11) {
            f64::NAN
        } else {
            0.004 * ((k % 5) as f64 - 2.0)
        };
        Some(Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: [dx, 0.05, -0.001],
            gripper: 0.03,
        })
    });
    let mut r = Runner::new(
        CoreParams::from_config(&c),
        RunnerParams::from_config(&c),
        robot,
        bus,
        clock,
    );
    let (link, op) = s2s_controller::operator::channel();
    r.set_operator(link);
    for _ in 0..50 {
        r.tick();
    }
    // Count this thread only (the tick runs on it; the test harness's own
    // threads may allocate whenever they like).
    alloc::set_role(1);
    let before = alloc::role_count(1);
    for i in 0..2000 {
        if i == 500 {
            // Commands, a protective stop and its clearing also run alloc-free.
            r.robot.protective_stop();
        }
        if i == 510 {
            // The operator channel (what the operator socket feeds).
            let _ = op.submit(
                1,
                Command::new(1, CommandKind::ClearFault, CommandSource::Operator),
            );
        }
        if i == 800 {
            let _ = r.bus.push_command(Command::new(
                2,
                CommandKind::ResetEpisode,
                CommandSource::Learner,
            ));
        }
        r.tick();
    }
    let after = alloc::role_count(1);
    alloc::set_role(alloc::NO_ROLE);
    assert_eq!(
        after - before,
        0,
        "the steady-state tick allocated {} times",
        after - before
    );
    assert!(r.core.counters().ticks >= 2050);
}
