//! The tick loop against a FAKE robot and an in-process FAKE learner
//! (`s2s_controller::fake`): hold, fault latching and clearing, episodes,
//! overrun skipping. Behaviour only, on a fake clock.
use s2s_controller::clock::FakeClock;
use s2s_controller::config::Config;
use s2s_controller::core::{CoreParams, HOME_LIFT_BELOW, HOME_LIFT_CLEAR};
use s2s_controller::fake::{FakeBus, FakeRobot};
use s2s_controller::operator::{self, OperatorPeer};
use s2s_controller::runner::{Runner, RunnerParams};
use s2s_rtde::servo_contract::{Mode, ProgramState};
use s2s_shm::{
    Action, Command, CommandKind, CommandRefusal, CommandSource, ControllerState, FaultFlags,
    LimitFlags, StatusFlags,
};

const START: [f64; 6] = [0.0, -0.25, 0.2, 0.0, std::f64::consts::PI, 0.0];

type R = Runner<FakeRobot, FakeBus, FakeClock>;

fn cfg() -> Config {
    let mut c = Config::default();
    c.episode.max_steps = 0;
    c
}

fn runner_with(c: &Config, bus: FakeBus) -> R {
    let clock = FakeClock::new(1_000_000_000);
    let mut robot = FakeRobot::new(START);
    robot.clock = Some(clock.clone());
    Runner::new(
        CoreParams::from_config(c),
        RunnerParams::from_config(c),
        robot,
        bus,
        clock,
    )
}

/// Attaches an operator channel (what the operator socket feeds).
fn with_operator(r: &mut R) -> OperatorPeer {
    let (link, peer) = operator::channel();
    r.set_operator(link);
    peer
}

/// An operator clear-fault through the operator channel.
fn operator_clear(r: &mut R) -> OperatorPeer {
    let op = with_operator(r);
    assert!(op.submit(1, cmd(CommandKind::ClearFault, CommandSource::Operator)));
    op
}

fn push_x(step: f64) -> FakeBus {
    FakeBus::with_policy(move |o| {
        Some(Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: [step, 0.0, 0.0],
            gripper: 0.02,
        })
    })
}

fn ticks(r: &mut R, n: usize) -> s2s_controller::runner::TickReport {
    let mut last = Default::default();
    for _ in 0..n {
        last = r.tick();
    }
    last
}

fn cmd(kind: CommandKind, source: CommandSource) -> Command {
    Command::new(1, kind, source)
}

#[test]
fn starts_in_hold_then_servos_toward_commanded_point() {
    let mut r = runner_with(&cfg(), push_x(0.005));
    let first = r.tick();
    assert_eq!(first.observation.state, ControllerState::Starting as u8);
    let rep = ticks(&mut r, 20);
    assert_eq!(r.core.state(), ControllerState::Servo);
    assert_eq!(rep.command.mode, Mode::Servo);
    // 20 servo steps of 5 mm each from x = 0 (the first tick waits for the heartbeat).
    let x = rep.command.target_pose[0];
    assert!(x > 0.09 && x < 0.1 + 1e-9, "x = {x}");
    // The fake robot applies a command on its next read: one step behind.
    assert!((r.robot.state.tcp_pose[0] - x).abs() < 0.005 + 1e-9);
    // The orientation stays the measured one.
    assert_eq!(&rep.command.target_pose[3..], &START[3..]);
}

#[test]
fn killed_learner_holds_and_restarted_learner_takes_over_without_a_jump() {
    let mut r = runner_with(&cfg(), push_x(0.005));
    ticks(&mut r, 10);
    let policy = r.bus.policy.take();
    let rep = ticks(&mut r, 5);
    assert_eq!(r.core.state(), ControllerState::Hold);
    assert_eq!(rep.command.mode, Mode::Hold);
    assert!(rep.record.limits().contains(LimitFlags::HOLD));
    let holds = r.core.counters().holds;
    assert_eq!(holds, 5);
    let held_at = r.robot.state.tcp_pose[0];
    // The arm moves a bit while holding (the fake drifts it); on resume the
    // target is re-seeded from the measured pose, not the old target.
    r.robot.state.tcp_pose[0] += 0.003;
    r.bus.policy = policy;
    let rep = r.tick();
    assert!(rep.record.limits().contains(LimitFlags::RESEEDED));
    assert!((rep.command.target_pose[0] - (held_at + 0.003 + 0.005)).abs() < 1e-9);
    assert_eq!(r.core.state(), ControllerState::Servo);
}

#[test]
fn stale_actions_hold_and_are_flagged() {
    let mut bus = push_x(0.005);
    bus.answer_old = true;
    let mut r = runner_with(&cfg(), bus);
    let rep = ticks(&mut r, 5);
    assert_eq!(r.core.state(), ControllerState::Hold);
    assert!(
        rep.record
            .limits()
            .contains(LimitFlags::STALE_ACTION | LimitFlags::HOLD)
    );
    assert!(r.core.counters().stale_actions >= 3);
}

#[test]
fn protective_stop_faults_and_never_auto_resumes() {
    let mut c = cfg();
    c.allow_learner_clear = false;
    let mut r = runner_with(&c, push_x(0.005));
    ticks(&mut r, 5);
    r.robot.protective_stop();
    let rep = r.tick();
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert!(r.core.fault().contains(FaultFlags::SAFETY_MODE));
    assert_eq!(rep.command.mode, Mode::Hold);
    assert!(rep.record.limits().contains(LimitFlags::FAULT));
    // The cause goes away on its own: still no motion.
    r.robot.state.safety_mode = 1;
    r.robot.state.runtime_state = 2;
    let rep = ticks(&mut r, 5);
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert_eq!(rep.command.mode, Mode::Hold);
    // A learner may not clear here.
    r.robot.protective_stop();
    r.bus
        .push_command(cmd(CommandKind::ClearFault, CommandSource::Learner))
        .unwrap();
    r.tick();
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert_eq!(r.core.counters().commands_refused, 1);
    // The operator can: unlock + replay, then hold, then servo again.
    let _op = operator_clear(&mut r);
    r.tick();
    assert_eq!(r.robot.unlocks, 1);
    assert_eq!(r.robot.uploads, 1);
    let rep = ticks(&mut r, 4);
    assert_eq!(
        r.core.state(),
        ControllerState::Servo,
        "{:?}",
        r.core.fault()
    );
    assert_eq!(rep.command.mode, Mode::Servo);
}

#[test]
fn learner_may_clear_when_allowed() {
    let mut c = cfg();
    c.allow_learner_clear = true;
    let mut r = runner_with(&c, push_x(0.001));
    ticks(&mut r, 3);
    r.robot.protective_stop();
    r.tick();
    assert_eq!(r.core.state(), ControllerState::Fault);
    r.bus
        .push_command(cmd(CommandKind::ClearFault, CommandSource::Learner))
        .unwrap();
    ticks(&mut r, 5);
    assert_eq!(r.core.state(), ControllerState::Servo);
}

#[test]
fn emergency_stop_cannot_be_cleared() {
    let mut r = runner_with(&cfg(), push_x(0.001));
    ticks(&mut r, 3);
    r.robot.state.safety_mode = 7;
    r.tick();
    let _op = operator_clear(&mut r);
    ticks(&mut r, 3);
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert_eq!(r.robot.unlocks, 0);
}

#[test]
fn reset_goes_home_resets_the_scene_and_starts_a_new_episode() {
    let mut r = runner_with(&cfg(), push_x(0.002));
    ticks(&mut r, 6);
    let (ep, _) = r.core.episode();
    r.bus
        .push_command(cmd(CommandKind::ResetEpisode, CommandSource::Learner))
        .unwrap();
    let rep = r.tick();
    assert_eq!(r.core.state(), ControllerState::Homing);
    assert_eq!(rep.command.mode, Mode::MoveHome);
    assert!(rep.record.limits().contains(LimitFlags::RESETTING));
    let mut saw_scene = false;
    for _ in 0..20 {
        r.tick();
        saw_scene |= r.core.state() == ControllerState::SceneReset;
        if r.core.episode().0 != ep {
            break;
        }
    }
    assert!(saw_scene);
    assert_eq!(r.robot.scene_resets, 1);
    assert_eq!(r.core.episode().0, ep + 1);
    let rep = ticks(&mut r, 2);
    assert_eq!(rep.observation.episode_step, 2);
    assert_eq!(r.core.state(), ControllerState::Servo);
    // It started from home.
    assert!((rep.command.target_pose[1] - r.robot.home_pose[1]).abs() < 0.01);
}

#[test]
fn step_limit_truncates_and_di0_terminates() {
    let mut c = cfg();
    c.episode.max_steps = 5;
    let mut r = runner_with(&c, push_x(0.001));
    let mut truncated_at = None;
    for i in 0..10 {
        let rep = r.tick();
        if rep.observation.truncated == 1 && truncated_at.is_none() {
            truncated_at = Some(i);
            assert_eq!(rep.observation.episode_step, 5);
            assert_eq!(
                rep.command.mode,
                Mode::Hold,
                "no motion after the episode ended"
            );
            assert!(rep.record.limits().contains(LimitFlags::EPISODE_ENDED));
        }
    }
    assert!(truncated_at.is_some());

    let mut r = runner_with(&cfg(), push_x(0.001));
    ticks(&mut r, 3);
    r.robot.state.digital_inputs |= 1;
    let rep = r.tick();
    assert_eq!(rep.observation.terminal, 1);
    assert_eq!(rep.observation.reward, 1.0);
    r.robot.state.digital_inputs = 0;
    let rep = r.tick();
    assert_eq!(
        rep.observation.terminal, 1,
        "success is latched until reset"
    );
}

#[test]
fn frozen_heartbeat_stale_state_and_write_failure_fault() {
    let mut r = runner_with(&cfg(), push_x(0.001));
    ticks(&mut r, 3);
    r.robot.freeze_heartbeat = true;
    ticks(&mut r, 2);
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert!(r.core.fault().contains(FaultFlags::HEARTBEAT_LOST));

    let mut r = runner_with(&cfg(), push_x(0.001));
    ticks(&mut r, 3);
    r.robot.age_ns = 1_000_000_000;
    let rep = r.tick();
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert!(r.core.fault().contains(FaultFlags::STATE_STALE));
    assert!(
        rep.observation
            .status()
            .contains(s2s_shm::StatusFlags::STATE_STALE)
    );

    let mut r = runner_with(&cfg(), push_x(0.001));
    ticks(&mut r, 3);
    r.robot.fail_writes = true;
    ticks(&mut r, 2);
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert!(r.core.fault().contains(FaultFlags::RTDE_WRITE));
}

#[test]
fn stop_stops_the_program_until_clear() {
    let mut r = runner_with(&cfg(), push_x(0.001));
    ticks(&mut r, 3);
    r.bus
        .push_command(cmd(CommandKind::Stop, CommandSource::Learner))
        .unwrap();
    let rep = ticks(&mut r, 3);
    assert_eq!(r.core.state(), ControllerState::Stopped);
    assert_eq!(rep.command.mode, Mode::StopProgram);
    let _op = operator_clear(&mut r);
    ticks(&mut r, 4);
    assert_eq!(r.robot.uploads, 1);
    assert_eq!(r.core.state(), ControllerState::Servo);
}

#[test]
fn overrun_skips_whole_periods_and_counts_them() {
    let c = cfg();
    let period = c.period_ns();
    let mut r = runner_with(&c, push_x(0.001));
    ticks(&mut r, 3);
    let d0 = r.tick().record.deadline_ns;
    // Every wake-up 2.5 periods late: two deadlines are skipped each tick.
    r.clock.late_ns.set(period * 5 / 2);
    let a = r.tick();
    let b = r.tick();
    assert_eq!(a.record.deadline_ns, d0 + period);
    assert_eq!(b.record.deadline_ns, d0 + 4 * period, "skipped 2, no burst");
    assert_eq!(
        (b.record.deadline_ns - d0) % period,
        0,
        "no drift off the grid"
    );
    assert_eq!(r.core.counters().missed_periods, 4);
    // The published record says so (it used to be set after publishing).
    let published = r.bus.last_step;
    assert_eq!(published.skipped_periods, 2);
    assert_eq!(published, b.record);
}

#[test]
fn the_status_publishes_the_configs_limits_once_each() {
    // The config's [limits] table is the filter's own Limits type; the
    // status carries exactly those values (what the learner reads).
    let c = Config::from_toml(
        "[robot]\ntcp_length = 0.12\n[limits]\nstep_max_norm = 0.011\nstep_mode = \"reject\"\nz_min = 0.03\nreach_max = 0.42\nwatch_margin = 0.004\n",
    )
    .unwrap();
    assert_eq!(c.limits.step_mode, s2s_shm::StepMode::Reject);
    assert_eq!(c.limits.tcp_length, 0.12, "set from robot.tcp_length");
    let mut r = runner_with(&c, push_x(0.001));
    ticks(&mut r, 2);
    let st = r.bus.last_status;
    let l = c.limits;
    assert_eq!(st.step_max_axis, l.step_max_axis);
    assert_eq!(
        (
            st.step_max_norm,
            st.z_min,
            st.reach_max,
            st.watch_margin,
            st.tcp_length
        ),
        (0.011, 0.03, 0.42, 0.004, 0.12)
    );
    assert_eq!(st.step_mode, s2s_shm::StepMode::Reject as u32);
    assert_eq!((st.box_min, st.box_max), (l.box_min, l.box_max));
    assert_eq!(
        (
            st.gripper_min,
            st.gripper_max,
            st.gripper_step_max,
            st.reach_min_radius
        ),
        (
            l.gripper_min,
            l.gripper_max,
            l.gripper_step_max,
            l.reach_min_radius
        )
    );
    let e = Config::from_toml("[limits]\nstep_mode = \"slide\"\n").unwrap_err();
    assert!(
        e.to_string().contains("slide") && e.to_string().contains("clamp"),
        "{e}"
    );
}

#[test]
fn a_non_finite_command_is_never_written_the_loop_holds_and_faults() {
    // CoreParams straight from a valid config, then a NaN track_max (what
    // the config's validation refuses): every command the tick builds is
    // non-finite.
    let c = cfg();
    let mut p = CoreParams::from_config(&c);
    p.track_max = f64::NAN;
    let clock = FakeClock::new(1_000_000_000);
    let mut robot = FakeRobot::new(START);
    robot.clock = Some(clock.clone());
    let mut r = Runner::new(
        p,
        RunnerParams::from_config(&c),
        robot,
        push_x(0.005),
        clock,
    );
    let rep = r.tick();
    assert!(rep.command.is_finite(), "{:?}", rep.command);
    assert_eq!(r.robot.last_cmd, rep.command, "what was written");
    assert_eq!(rep.command.mode, Mode::Hold);
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert!(r.core.fault().contains(FaultFlags::NON_FINITE_COMMAND));
    assert!(
        rep.record
            .limits()
            .contains(LimitFlags::NON_FINITE | LimitFlags::FAULT)
    );
    let published = r.bus.last_step;
    assert_eq!(published.state, ControllerState::Fault as u8);
    for _ in 0..5 {
        assert!(r.tick().command.is_finite());
    }
}

#[test]
fn stop_commands_hold_at_the_measured_pose() {
    let mut r = runner_with(&cfg(), push_x(0.005));
    let rep = ticks(&mut r, 10);
    assert_eq!(rep.command.mode, Mode::Servo);
    let written = r.stop().unwrap();
    assert_eq!(written.mode, Mode::Hold);
    assert_ne!(
        written.cmd_seq, rep.command.cmd_seq,
        "a new mode needs a new seq"
    );
    assert_eq!(r.robot.last_cmd, written);
    assert_eq!(written.target_pose, r.robot.state.tcp_pose);
    assert_eq!(written.home_q, rep.command.home_q);
}

#[test]
fn nan_actions_never_move_the_arm() {
    let bus = FakeBus::with_policy(|o| {
        Some(Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: [f64::NAN, 0.0, f64::INFINITY],
            gripper: 0.02,
        })
    });
    let mut r = runner_with(&cfg(), bus);
    let rep = ticks(&mut r, 6);
    assert!(rep.record.limits().contains(LimitFlags::NON_FINITE));
    assert!((rep.command.target_pose[0] - START[0]).abs() < 1e-12);
    assert!((rep.command.target_pose[2] - START[2]).abs() < 1e-12);
}

#[test]
fn refused_unlock_is_retried_on_later_ticks() {
    let mut r = runner_with(&cfg(), push_x(0.001));
    ticks(&mut r, 3);
    r.robot.protective_stop();
    r.tick();
    r.robot.refuse_unlocks = 3;
    let _op = operator_clear(&mut r);
    r.tick();
    assert_eq!(r.core.state(), ControllerState::Recovering);
    ticks(&mut r, 3);
    assert_eq!(r.robot.unlocks, 4);
    assert_eq!(r.robot.uploads, 1);
    ticks(&mut r, 3);
    assert_eq!(r.core.state(), ControllerState::Servo);
}

#[test]
fn new_episode_does_not_start_terminal_on_a_stale_success_input() {
    // Regression: after the dashboard scene reset, the first robot snapshot
    // can predate it and still show the previous episode's latched DI 0; the
    // new episode then began terminal at step 0 and never moved.
    use s2s_controller::core::codes::DI_SUCCESS;
    let mut r = runner_with(&cfg(), push_x(0.002));
    ticks(&mut r, 4);
    let (ep, _) = r.core.episode();
    r.bus
        .push_command(cmd(CommandKind::ResetEpisode, CommandSource::Learner))
        .unwrap();
    let mut stale_ticks = 0;
    for _ in 0..40 {
        if r.robot.scene_resets == 1 && stale_ticks < 3 {
            // the fake clears DI 0 on reset; put back the stale reading
            r.robot.state.digital_inputs |= DI_SUCCESS;
            stale_ticks += 1;
        } else {
            r.robot.state.digital_inputs &= !DI_SUCCESS;
        }
        let rep = r.tick();
        if r.core.episode().0 != ep {
            assert!(stale_ticks >= 3, "episode began while DI 0 still read set");
            assert_eq!(rep.observation.terminal, 0, "new episode began terminal");
            return;
        }
    }
    panic!("no new episode after the stale DI 0 cleared");
}

#[test]
fn a_learner_claiming_operator_cannot_clear_a_fault() {
    // Issue 12: `Command.source` is a claim; a learner that writes Operator
    // on the learner channel gets no operator authority.
    for allow in [false, true] {
        let mut c = cfg();
        c.allow_learner_clear = allow;
        let mut r = runner_with(&c, push_x(0.001));
        ticks(&mut r, 3);
        r.robot.protective_stop();
        r.tick();
        assert_eq!(r.core.state(), ControllerState::Fault);
        r.bus
            .push_command(Command::new(
                77,
                CommandKind::ClearFault,
                CommandSource::Operator,
            ))
            .unwrap();
        ticks(&mut r, 3);
        assert_eq!(
            r.core.state(),
            ControllerState::Fault,
            "allow_learner_clear = {allow}"
        );
        assert_eq!(r.robot.unlocks, 0);
        let res = r
            .bus
            .results
            .iter()
            .find(|x| x.seq == 77)
            .expect("answered");
        assert_eq!(res.accepted, 0);
        assert_eq!(res.reason, CommandRefusal::OperatorChannelOnly as u32);
        assert_eq!(res.source, CommandSource::Learner as u32);
    }
}

#[test]
fn every_command_gets_a_result_with_its_seq() {
    let mut c = cfg();
    c.allow_learner_clear = false;
    let mut r = runner_with(&c, push_x(0.001));
    ticks(&mut r, 3);
    // 20 commands at once (more than a tick takes off the channel at a time
    // in the old loop): each answered once, in order.
    for k in 0..20u64 {
        let kind = if k % 2 == 0 {
            CommandKind::ClearFault
        } else {
            CommandKind::Home
        };
        r.bus
            .push_command(Command::new(1000 + k, kind, CommandSource::Learner))
            .unwrap_or_else(|_| panic!("fake queue full at {k}"));
        if r.bus.commands.is_full() {
            r.tick();
        }
    }
    ticks(&mut r, 3);
    let seqs: Vec<u64> = r.bus.results.iter().map(|x| x.seq).collect();
    assert_eq!(seqs, (1000..1020).collect::<Vec<_>>());
    let clear = r.bus.results.iter().find(|x| x.seq == 1000).unwrap();
    assert_eq!(clear.reason, CommandRefusal::LearnerClearNotAllowed as u32);
    let home = r.bus.results.iter().find(|x| x.seq == 1001).unwrap();
    assert_eq!(home.accepted, 1);
    // The operator channel gets its own answer back.
    let op = with_operator(&mut r);
    assert!(op.submit(
        9,
        Command::new(5, CommandKind::ClearFault, CommandSource::Operator)
    ));
    r.tick();
    let (id, res) = op.try_answer().expect("an answer");
    assert_eq!(
        (id, res.seq, res.source),
        (9, 5, CommandSource::Operator as u32)
    );
    assert_eq!(res.reason, CommandRefusal::NotInFault as u32);
}

#[test]
fn a_measured_pose_outside_the_box_faults_and_needs_the_operator() {
    let mut c = cfg();
    c.allow_learner_clear = true;
    let mut r = runner_with(&c, push_x(0.0));
    ticks(&mut r, 3);
    assert_eq!(r.core.state(), ControllerState::Servo);
    // The arm sinks below the floor (z_min 0.02) by more than the margin.
    r.robot.speed_per_read = 0.0;
    r.robot.state.tcp_pose[2] = c.limits.z_min - 2.0 * c.limits.watch_margin;
    let rep = r.tick();
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert!(r.core.fault().contains(FaultFlags::POSE_LIMIT));
    assert_eq!(rep.command.mode, Mode::Hold);
    assert!(
        rep.observation
            .status()
            .contains(StatusFlags::OPERATOR_REQUIRED)
    );
    // The learner may clear other faults here, not this one.
    r.bus
        .push_command(Command::new(
            3,
            CommandKind::ClearFault,
            CommandSource::Learner,
        ))
        .unwrap();
    ticks(&mut r, 2);
    assert_eq!(r.core.state(), ControllerState::Fault);
    let res = r.bus.results.iter().find(|x| x.seq == 3).unwrap();
    assert_eq!(res.reason, CommandRefusal::OperatorRequired as u32);
    // The operator clears; the filter then brings the target back inside.
    r.robot.speed_per_read = 0.05;
    let _op = operator_clear(&mut r);
    let rep = ticks(&mut r, 4);
    assert_eq!(
        r.core.state(),
        ControllerState::Servo,
        "{:?}",
        r.core.fault()
    );
    assert!(rep.command.target_pose[2] >= c.limits.z_min - 1e-9);
    assert_eq!(
        rep.command.pose_ack, 0,
        "no robot-side violation to acknowledge"
    );
}

#[test]
fn in_simulation_the_learner_may_be_allowed_to_clear_a_pose_limit_fault() {
    let mut c = cfg();
    c.allow_learner_clear = true;
    c.allow_learner_clear_pose_limit = true;
    let mut r = runner_with(&c, push_x(0.0));
    ticks(&mut r, 3);
    r.robot.speed_per_read = 0.0;
    r.robot.state.tcp_pose[2] = c.limits.z_min - 2.0 * c.limits.watch_margin;
    // The robot side's pose watch saw it too (and holds every write until
    // a clear acknowledges it).
    r.robot.state.pose_violations = 1;
    let rep = r.tick();
    assert!(r.core.fault().contains(FaultFlags::POSE_LIMIT));
    assert!(
        !rep.observation
            .status()
            .contains(StatusFlags::OPERATOR_REQUIRED)
    );
    r.robot.state.tcp_pose[2] = c.limits.z_min + 0.01;
    r.robot.speed_per_read = 0.05;
    r.bus
        .push_command(Command::new(
            4,
            CommandKind::ClearFault,
            CommandSource::Learner,
        ))
        .unwrap();
    ticks(&mut r, 4);
    let res = r.bus.results.iter().find(|x| x.seq == 4).unwrap();
    assert_eq!(res.accepted, 1, "refused: {}", res.reason);
    assert_ne!(r.core.state(), ControllerState::Fault);
    assert_eq!(
        r.robot.last_cmd.pose_ack, 1,
        "the learner's clear left the robot side holding every write"
    );
}

#[test]
fn homing_from_a_low_far_corner_does_not_creep_along_the_reach() {
    // From low down near the far wall, straight up to the home height is
    // out of the arm's reach: the planned via points are moved into the
    // region, and homing finishes (it used to creep along the reach bound
    // until RESET_TIMEOUT).
    let mut c = Config::from_toml(include_str!("../config/sim.toml")).unwrap();
    c.episode.max_steps = 0;
    let region = c.region();
    let mut r = runner_with(&c, push_x(0.0));
    // the fake starts outside this box: start it at home instead
    let h = CoreParams::from_config(&c).home_xyz;
    r.robot.state.tcp_pose[..3].copy_from_slice(&h);
    r.robot.home_pose[..3].copy_from_slice(&h);
    ticks(&mut r, 3);
    let home = c.robot.home_q;
    let mut q = home;
    q[1] += 0.6;
    r.robot.state.q = q;
    r.robot.state.tcp_pose[0] = -0.428;
    r.robot.state.tcp_pose[1] = 0.10;
    r.robot.state.tcp_pose[2] = 0.09;
    assert!(
        !region.contains([-0.428, 0.10, 0.25], 0.0),
        "the test needs an unreachable corner"
    );
    r.bus
        .push_command(Command::new(1, CommandKind::Home, CommandSource::Learner))
        .unwrap();
    let mut done = false;
    for _ in 0..400 {
        let rep = r.tick();
        if rep.command.mode == Mode::Servo && rep.record.state == ControllerState::Homing as u8 {
            let t = &rep.command.target_pose;
            assert!(region.contains([t[0], t[1], t[2]], 1e-9), "{t:?} outside");
        }
        let p = r.robot.state.tcp_pose;
        if (0..3).all(|i| (p[i] - h[i]).abs() < 1e-3) {
            r.robot.state.q = home;
        }
        if matches!(
            r.core.state(),
            ControllerState::Hold | ControllerState::Servo
        ) {
            done = true;
            break;
        }
    }
    assert!(done, "{:?} {:?}", r.core.state(), r.core.fault());
}

#[test]
fn homing_from_a_pressed_button_lifts_straight_up_before_any_joint_move() {
    // The joint move home from a contact pose (the TCP low on a pressed
    // button) would drag the tool sideways through the object: even where
    // it stays inside the box, homing from well below the home height
    // lifts straight up first.
    let c = cfg();
    let h = CoreParams::from_config(&c).home_xyz;
    let mut r = runner_with(&c, push_x(0.0));
    ticks(&mut r, 3);
    // The joints of home (so the joint move itself would be allowed), the
    // TCP down on the button.
    r.robot.state.q = c.robot.home_q;
    let start = [h[0] + 0.02, h[1] - 0.03, h[2] - HOME_LIFT_BELOW - 0.03];
    r.robot.state.tcp_pose[..3].copy_from_slice(&start);
    // The fake servos toward its last target on every read: make that the
    // pose it is at (the arm came down here).
    r.robot.last_cmd.target_pose[..3].copy_from_slice(&start);
    r.bus
        .push_command(Command::new(1, CommandKind::Home, CommandSource::Learner))
        .unwrap();
    let mut last_z = start[2];
    for k in 0..3 {
        let rep = r.tick();
        assert_eq!(
            r.core.state(),
            ControllerState::Homing,
            "tick {k}: {:?} from {start:?}, home {h:?}",
            r.core.fault()
        );
        assert_eq!(
            rep.command.mode,
            Mode::Servo,
            "tick {k}: no joint move from down here"
        );
        assert!(rep.record.limits().contains(LimitFlags::HOME_PATH));
        let t = &rep.command.target_pose;
        assert!(
            (t[0] - start[0]).abs() < 1e-6 && (t[1] - start[1]).abs() < 1e-6,
            "tick {k}: the lift moved sideways: {t:?} from {start:?}"
        );
        assert!(
            t[2] > last_z,
            "tick {k}: not rising ({} after {last_z})",
            t[2]
        );
        last_z = t[2];
    }
    // Lifted clear (HOME_LIFT_CLEAR above the joint move's height), the
    // rest of the way is the joint move: no ride across at the path's step.
    let mut handed_over_at = None;
    for _ in 0..40 {
        let z = r.robot.state.tcp_pose[2];
        let rep = r.tick();
        if rep.command.mode == Mode::MoveHome {
            handed_over_at = Some(z);
            break;
        }
        let t = &rep.command.target_pose;
        assert!(
            (t[0] - start[0]).abs() < 1e-6 && (t[1] - start[1]).abs() < 1e-6,
            "the path went across before the hand-over: {t:?}"
        );
    }
    let z = handed_over_at.expect("the joint move took over after the lift");
    assert!(
        z >= h[2] - HOME_LIFT_BELOW + HOME_LIFT_CLEAR - 1e-9 && z < h[2] - 0.02,
        "handed over at z {z} (home {})",
        h[2]
    );
    // From the home height itself the joint move goes at once.
    let mut r = runner_with(&c, push_x(0.0));
    ticks(&mut r, 3);
    r.robot.state.q = c.robot.home_q;
    let near = [h[0] + 0.02, h[1], h[2] - 0.01];
    r.robot.state.tcp_pose[..3].copy_from_slice(&near);
    r.robot.last_cmd.target_pose[..3].copy_from_slice(&near);
    r.bus
        .push_command(Command::new(2, CommandKind::Home, CommandSource::Learner))
        .unwrap();
    assert_eq!(r.tick().command.mode, Mode::MoveHome);
}

#[test]
fn homing_from_the_floor_takes_the_planned_path_inside_the_box() {
    // Issue 12: the joint move home from a wall or the floor swept the
    // TCP out of the box. From a configuration whose joint move would
    // leave it, the controller servos up, across and down first (every
    // target inside the region: `planned_path_steps` checks each).
    let h = planned_path_steps(&cfg());
    assert!(h.path_ticks > 5, "{}", h.path_ticks);
    assert!(
        h.saw_joint_move,
        "the final joint move, checked, once at home"
    );
}

/// What homing from the floor did.
struct FloorHoming {
    /// Servo ticks of the planned path.
    path_ticks: usize,
    /// Largest per-axis target step on the path, m.
    axis: f64,
    /// Largest target step norm on the path, m.
    norm: f64,
    /// The joint move ran at the end.
    saw_joint_move: bool,
}

/// Homes from the floor, where the joint move would leave the box (the
/// planned path); checks that every path target lies inside the region and
/// is flagged HOME_PATH, and that homing ends in Hold or Servo.
fn planned_path_steps(c: &Config) -> FloorHoming {
    let region = c.region();
    let mut r = runner_with(c, push_x(0.0));
    ticks(&mut r, 3);
    // Joints with the shoulder far down: the joint move starts below the floor.
    let home = c.robot.home_q;
    let mut q = home;
    q[1] += 0.6;
    r.robot.state.q = q;
    r.robot.state.tcp_pose[2] = 0.03;
    r.bus
        .push_command(Command::new(1, CommandKind::Home, CommandSource::Learner))
        .unwrap();
    let h = CoreParams::from_config(c).home_xyz;
    let mut out = FloorHoming {
        path_ticks: 0,
        axis: 0.0,
        norm: 0.0,
        saw_joint_move: false,
    };
    let mut prev: Option<[f64; 3]> = None;
    for _ in 0..400 {
        let rep = r.tick();
        let t = [
            rep.command.target_pose[0],
            rep.command.target_pose[1],
            rep.command.target_pose[2],
        ];
        if rep.command.mode == Mode::Servo && rep.record.state == ControllerState::Homing as u8 {
            assert!(rep.record.limits().contains(LimitFlags::HOME_PATH));
            assert!(region.contains(t, 1e-9), "{t:?} outside");
            if let Some(p) = prev {
                let d = [t[0] - p[0], t[1] - p[1], t[2] - p[2]];
                out.axis = out.axis.max(d.iter().fold(0.0, |m, x| m.max(x.abs())));
                out.norm = out
                    .norm
                    .max((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
            }
            prev = Some(t);
            out.path_ticks += 1;
        }
        out.saw_joint_move |= rep.command.mode == Mode::MoveHome;
        // The fake has no joints: at the home TCP, report the joints of a
        // real arm there.
        let p = r.robot.state.tcp_pose;
        if (0..3).all(|i| (p[i] - h[i]).abs() < 1e-3) {
            r.robot.state.q = home;
        }
        if matches!(
            r.core.state(),
            ControllerState::Hold | ControllerState::Servo
        ) {
            break;
        }
    }
    assert!(
        matches!(
            r.core.state(),
            ControllerState::Hold | ControllerState::Servo
        ),
        "homed: {:?} {:?}",
        r.core.state(),
        r.core.fault()
    );
    out
}

#[test]
fn the_planned_home_path_steps_at_home_path_step_and_never_more() {
    // Issue 28: resets took 40 % of a real-time run, the path stepping at
    // the learner's 1 cm per axis. `robot.home_path_step` sets its own step.
    let c = cfg();
    let FloorHoming {
        path_ticks: slow_n,
        axis: slow_axis,
        norm: slow_norm,
        ..
    } = planned_path_steps(&c);
    assert!(slow_axis <= c.limits.step_max_axis[2] + 1e-9, "{slow_axis}");
    assert!(slow_norm <= c.limits.step_max_norm + 1e-9, "{slow_norm}");
    let mut fast = cfg();
    fast.robot.home_path_step = 0.02;
    fast.validate().expect("a valid home_path_step");
    let FloorHoming {
        path_ticks: fast_n,
        axis: fast_axis,
        norm: fast_norm,
        ..
    } = planned_path_steps(&fast);
    assert!(
        fast_axis <= 0.02 + 1e-9 && fast_norm <= 0.02 + 1e-9,
        "{fast_axis} {fast_norm}"
    );
    assert!(
        fast_axis > c.limits.step_max_axis[2] + 1e-6,
        "it used the larger step: {fast_axis}"
    );
    assert!(
        fast_n < slow_n,
        "{fast_n} path ticks, {slow_n} at the learner's step"
    );
    // More than the program's tracking bound is refused, naming the key.
    let mut bad = cfg();
    bad.robot.home_path_step = bad.robot.track_max * 1.5;
    let e = bad.validate().expect_err("over track_max").to_string();
    assert!(e.contains("robot.home_path_step"), "{e}");
}

#[test]
fn a_joint_move_home_that_would_still_leave_the_box_is_refused() {
    // At the end of the planned path the joints still say the joint move
    // home would go through the floor: homing is refused (HOME_UNSAFE), the
    // arm holds at the home position it reached inside the box.
    let c = cfg();
    let region = c.region();
    let mut r = runner_with(&c, push_x(0.0));
    ticks(&mut r, 3);
    let mut q = c.robot.home_q;
    q[1] += 0.6;
    r.robot.state.q = q;
    r.bus
        .push_command(Command::new(1, CommandKind::Home, CommandSource::Learner))
        .unwrap();
    let mut last = Default::default();
    for _ in 0..400 {
        last = r.tick();
        assert!(
            last.command.mode != Mode::MoveHome,
            "the unsafe joint move was commanded"
        );
        if r.core.state() != ControllerState::Homing {
            break;
        }
    }
    assert_eq!(r.core.state(), ControllerState::Fault);
    assert!(r.core.fault().contains(FaultFlags::HOME_UNSAFE));
    let t = last.record.target_xyz;
    assert!(region.contains(t, 1e-6), "{t:?}");
}

/// A learner that pushes `step` on every observation while `on` is set.
fn switchable(step: [f64; 3]) -> (FakeBus, std::rc::Rc<std::cell::Cell<bool>>) {
    let on = std::rc::Rc::new(std::cell::Cell::new(true));
    let o2 = on.clone();
    let bus = FakeBus::with_policy(move |o| {
        o2.get().then_some(Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: step,
            gripper: 0.02,
        })
    });
    (bus, on)
}

#[test]
fn the_first_servo_tick_after_a_planned_path_homing_and_scene_reset_is_reseeded() {
    // Issue 28: the planned path seeds the filter; the joint move home and
    // the scene reset after it are not servo ticks, so the first step of
    // the new episode must step from the arm as measured then, not from
    // the target the last non-servo tick left.
    let c = cfg();
    let h = CoreParams::from_config(&c).home_xyz;
    let (bus, _on) = switchable([0.0, 0.0, -0.008]);
    let mut r = runner_with(&c, bus);
    // Start at home, then press down well below the lift height.
    r.robot.state.tcp_pose[..3].copy_from_slice(&h);
    ticks(&mut r, 3 + ((HOME_LIFT_BELOW + 0.03) / 0.008) as usize);
    assert!(
        r.robot.state.tcp_pose[2] < h[2] - HOME_LIFT_BELOW,
        "{:?}",
        r.robot.state.tcp_pose
    );
    r.bus
        .push_command(cmd(CommandKind::ResetEpisode, CommandSource::Learner))
        .unwrap();
    let (ep, _) = r.core.episode();
    let mut saw_path = false;
    let mut prev_mode = Mode::Servo;
    let mut first = None;
    for _ in 0..200 {
        // The arm creeps a little while the controller is not servoing (a
        // real arm still settling after the joint move).
        if prev_mode != Mode::Servo {
            r.robot.state.tcp_pose[0] += 0.004;
        }
        let rep = r.tick();
        saw_path |= rep.record.limits().contains(LimitFlags::HOME_PATH);
        if r.core.episode().0 != ep && rep.command.mode == Mode::Servo {
            first = Some(rep);
            break;
        }
        prev_mode = rep.command.mode;
    }
    assert!(saw_path, "the reset took the planned path");
    let first = first.expect("the new episode servoed");
    assert!(
        first.record.limits().contains(LimitFlags::RESEEDED),
        "{:?}",
        first.record.limits()
    );
    for i in 0..3 {
        let gap = (first.record.target_xyz[i] - first.record.measured_xyz[i]).abs();
        assert!(
            gap <= c.limits.step_max_axis[i] + 1e-9,
            "axis {i}: first target {:?} is {gap} m from the measured arm {:?}",
            first.record.target_xyz,
            first.record.measured_xyz
        );
    }
    // Exactly the learner's step from the measured pose.
    assert!((first.record.target_xyz[2] - (first.record.measured_xyz[2] - 0.008)).abs() < 1e-9);
}

#[test]
fn at_home_waits_for_the_arm_to_arrive_and_stop() {
    // The program reports AtHome once its target joints are home; the
    // controller starts the next episode only when the measured arm is
    // home and still.
    let c = cfg();
    let mut r = runner_with(&c, push_x(0.0));
    ticks(&mut r, 3);
    r.bus
        .push_command(cmd(CommandKind::Home, CommandSource::Learner))
        .unwrap();
    r.robot.home_reads = 1;
    let h = r.robot.home_pose;
    // A moving arm at home: stays Homing.
    r.robot.state.tcp_speed = [0.0, 0.0, -0.03, 0.0, 0.0, 0.0];
    r.tick();
    assert_eq!(r.core.state(), ControllerState::Homing);
    for _ in 0..5 {
        r.tick();
        assert_eq!(r.robot.state.program_state, ProgramState::AtHome as i32);
        assert_eq!(
            r.core.state(),
            ControllerState::Homing,
            "moving at {:?}",
            r.robot.state.tcp_pose
        );
    }
    // Still, but 2 cm off home (the program's target is home, the arm
    // lags): stays Homing.
    r.robot.state.tcp_speed = [0.0; 6];
    r.robot.home_pose[2] = h[2] + 0.02;
    r.robot.state.tcp_pose = r.robot.home_pose;
    for _ in 0..3 {
        r.tick();
        r.robot.state.tcp_pose = r.robot.home_pose;
        assert_eq!(r.core.state(), ControllerState::Homing);
    }
    // Home and still: done.
    r.robot.state.tcp_pose = h;
    r.robot.home_pose = h;
    r.tick();
    assert!(
        matches!(
            r.core.state(),
            ControllerState::Hold | ControllerState::Servo
        ),
        "{:?}",
        r.core.state()
    );
}

#[test]
fn a_learner_cleared_pose_limit_fault_with_the_arm_still_outside_recovers_through_a_reset() {
    // Issue 28: a pose-limit fault the config lets the learner clear must
    // lead back to a running episode even though the arm is still outside
    // box ∩ reach when the clear comes: the clear holds there, the reset
    // servos the planned path back in and home.
    let mut c = cfg();
    c.allow_learner_clear = true;
    c.allow_learner_clear_pose_limit = true;
    let region = c.region();
    let mut r = runner_with(&c, push_x(0.0));
    ticks(&mut r, 3);
    // Out through the top by more than the watch margin, on both watches.
    r.robot.speed_per_read = 0.0;
    r.robot.state.tcp_pose[2] = c.limits.box_max[2] + 2.0 * c.limits.watch_margin;
    r.robot.state.pose_violations = 1;
    r.tick();
    assert!(r.core.fault().contains(FaultFlags::POSE_LIMIT));
    r.bus
        .push_command(cmd(CommandKind::ClearFault, CommandSource::Learner))
        .unwrap();
    ticks(&mut r, 3);
    assert!(
        matches!(
            r.core.state(),
            ControllerState::Hold | ControllerState::Servo
        ),
        "{:?} {:?}",
        r.core.state(),
        r.core.fault()
    );
    assert!(!region.contains(
        [
            r.robot.state.tcp_pose[0],
            r.robot.state.tcp_pose[1],
            r.robot.state.tcp_pose[2]
        ],
        c.limits.watch_margin
    ));
    // The reset takes it back in and home; no new pose fault on the way.
    r.robot.speed_per_read = 0.05;
    let (ep, _) = r.core.episode();
    r.bus
        .push_command(Command::new(
            2,
            CommandKind::ResetEpisode,
            CommandSource::Learner,
        ))
        .unwrap();
    let faults = r.core.counters().faults;
    for _ in 0..400 {
        let rep = r.tick();
        if rep.command.mode == Mode::Servo {
            let t = rep.command.target_pose;
            assert!(
                region.excess([t[0], t[1], t[2]]) <= 2.0 * c.limits.watch_margin + 1e-9,
                "{t:?}"
            );
        }
        if r.core.episode().0 != ep {
            break;
        }
    }
    assert_ne!(
        r.core.episode().0,
        ep,
        "no new episode: {:?} {:?}",
        r.core.state(),
        r.core.fault()
    );
    assert_eq!(
        r.core.counters().faults,
        faults,
        "faulted again on the way home"
    );
}
