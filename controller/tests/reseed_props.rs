//! Property test of the re-seed (issue 28) against a FAKE robot and an
//! in-process FAKE learner (`s2s_controller::fake`): random sequences of
//! full-speed and small steps, silent learners, resets (from low down, so
//! homing takes the planned path too), homes, and an arm that creeps while
//! the controller does not servo. Whatever the sequence, every Servo tick
//! that follows a tick which did not servo is flagged `RESEEDED` and its
//! target lies within the step limit of the arm as measured at that tick.
use proptest::prelude::*;
use s2s_controller::clock::FakeClock;
use s2s_controller::config::Config;
use s2s_controller::core::CoreParams;
use s2s_controller::fake::{FakeBus, FakeRobot};
use s2s_controller::runner::{Runner, RunnerParams};
use s2s_rtde::servo_contract::Mode;
use s2s_shm::{Action, Command, CommandKind, CommandSource, LimitFlags};
use std::cell::Cell;
use std::rc::Rc;

#[derive(Debug, Clone)]
enum Op {
    /// `n` ticks of this step (m) from the learner.
    Push([f64; 3], u8),
    /// `n` ticks without an answer.
    Silent(u8),
    /// A reset (home + scene reset + new episode).
    Reset,
    /// Home, same episode.
    Home,
    /// The arm creeps this much per non-servo tick from now on (m).
    Creep([f64; 3]),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (prop::array::uniform3(-0.02f64..0.02), 1u8..12).prop_map(|(d, n)| Op::Push(d, n)),
        2 => (1u8..6).prop_map(Op::Silent),
        2 => Just(Op::Reset),
        1 => Just(Op::Home),
        1 => prop::array::uniform3(-0.004f64..0.004).prop_map(Op::Creep),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
    #[test]
    fn every_first_servo_tick_after_a_non_servo_tick_is_reseeded(ops in prop::collection::vec(op(), 1..24)) {
        let mut c = Config::default();
        c.episode.max_steps = 0;
        let step = Rc::new(Cell::new(None::<[f64; 3]>));
        let s2 = step.clone();
        let bus = FakeBus::with_policy(move |o| {
            s2.get().map(|d| Action {
                obs_seq: o.seq,
                policy_version: 1,
                delta_xyz: d,
                gripper: 0.02,
            })
        });
        let clock = FakeClock::new(1_000_000_000);
        let mut robot = FakeRobot::new([0.0, -0.25, 0.2, 0.0, std::f64::consts::PI, 0.0]);
        robot.clock = Some(clock.clone());
        let mut r = Runner::new(
            CoreParams::from_config(&c),
            RunnerParams::from_config(&c),
            robot,
            bus,
            clock,
        );
        for _ in 0..3 {
            r.tick();
        }
        let lim = c.limits;
        let (mut creep, mut prev_mode, mut seq, mut checked) = ([0.0; 3], Mode::Hold, 1u64, 0u32);
        let tick = |r: &mut Runner<FakeRobot, FakeBus, FakeClock>, creep: [f64; 3], prev_mode: &mut Mode, checked: &mut u32| -> Result<(), TestCaseError> {
            if *prev_mode != Mode::Servo {
                for (p, c) in r.robot.state.tcp_pose.iter_mut().zip(creep) {
                    *p += c;
                }
            }
            let rep = r.tick();
            if rep.command.mode == Mode::Servo && *prev_mode != Mode::Servo {
                *checked += 1;
                prop_assert!(
                    rep.record.limits().contains(LimitFlags::RESEEDED),
                    "not re-seeded: {:?} after {:?}", rep.record.limits(), prev_mode
                );
                for i in 0..3 {
                    let gap = (rep.record.target_xyz[i] - rep.record.measured_xyz[i]).abs();
                    prop_assert!(
                        gap <= lim.step_max_axis[i] + 1e-9,
                        "axis {i}: target {:?} is {gap} m from the measured {:?}",
                        rep.record.target_xyz, rep.record.measured_xyz
                    );
                }
            }
            *prev_mode = rep.command.mode;
            Ok(())
        };
        for o in ops {
            match o {
                Op::Push(d, n) => {
                    step.set(Some(d));
                    for _ in 0..n {
                        tick(&mut r, creep, &mut prev_mode, &mut checked)?;
                    }
                }
                Op::Silent(n) => {
                    step.set(None);
                    for _ in 0..n {
                        tick(&mut r, creep, &mut prev_mode, &mut checked)?;
                    }
                }
                Op::Reset | Op::Home => {
                    seq += 1;
                    let kind = if matches!(o, Op::Reset) { CommandKind::ResetEpisode } else { CommandKind::Home };
                    let _ = r.bus.push_command(Command::new(seq, kind, CommandSource::Learner));
                    // The learner keeps answering through the reset.
                    step.set(Some([0.0, 0.0, -0.01]));
                    for _ in 0..30 {
                        tick(&mut r, creep, &mut prev_mode, &mut checked)?;
                    }
                }
                Op::Creep(d) => creep = d,
            }
        }
        let _ = checked;
    }
}
