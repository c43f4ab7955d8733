//! Model and behaviour tests of the simulated UR3e (no network).

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use s2s_hil_sim::kin;
use s2s_hil_sim::model::Task;
use s2s_hil_sim::program::{ProgramState, ServoProgram, reg};
use s2s_hil_sim::sim::{Sim, SimConfig, StopCause};
use s2s_hil_sim::state::{Registers, RuntimeState, SafetyMode};

fn sim(task: Task) -> Sim {
    Sim::new(SimConfig {
        task,
        ..SimConfig::default()
    })
    .expect("model loads")
}

const PROGRAM: &str = s2s_rtde::servo_contract::SCRIPT;

/// A PC stand-in: heartbeat, mode, sequence, target.
struct Pc {
    regs: Registers,
}

impl Pc {
    fn new(sim: &Sim) -> Self {
        let mut regs = Registers::default();
        let tcp = kin::to_ur_pose(&sim.tcp_pose());
        regs.double[reg::IN_TARGET..reg::IN_TARGET + 6].copy_from_slice(&tcp);
        regs.double[reg::IN_TRACK_MAX] = 0.02;
        regs.double[reg::IN_GRIPPER] = 0.05;
        regs.double[reg::IN_HOME..reg::IN_HOME + 6].copy_from_slice(&sim.home());
        Self { regs }
    }

    fn set_mode(&mut self, mode: i32) {
        self.regs.int[reg::IN_MODE] = mode;
        self.regs.int[reg::IN_SEQ] += 1;
    }

    fn set_target(&mut self, xyz: [f64; 3]) {
        self.regs.double[reg::IN_TARGET..reg::IN_TARGET + 3].copy_from_slice(&xyz);
    }

    fn run(&mut self, sim: &mut Sim, seconds: f64) {
        let n = (seconds / 0.002).round() as usize;
        for _ in 0..n {
            self.regs.int[reg::IN_HEARTBEAT] = self.regs.int[reg::IN_HEARTBEAT].wrapping_add(1);
            sim.set_inputs(&self.regs);
            sim.step();
        }
    }
}

fn start(sim: &mut Sim) -> Pc {
    let pc = Pc::new(sim);
    sim.set_inputs(&pc.regs);
    sim.start_program(ServoProgram::parse(PROGRAM).unwrap())
        .expect("starts");
    pc
}

#[test]
fn flange_at_zero_matches_published_position() {
    let mut s = sim(Task::Empty);
    let mut q0 = [0.0; 6];
    // Bypass the servo: set qpos directly and run forward kinematics.
    s_set_q(&mut s, &q0);
    let p = s.flange_pose().translation.vector;
    assert!(
        (p - Vector3::new(-0.45675, -0.22315, 0.0665)).norm() < 1e-12,
        "{p}"
    );
    q0[0] = 0.0;
    let _ = q0;
}

fn s_set_q(s: &mut Sim, q: &[f64; 6]) {
    // Test hook: teleport the arm.
    s.teleport(q);
}

#[test]
fn mujoco_kinematics_equal_dh_over_random_configurations() {
    let mut s = sim(Task::Empty);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut worst_p: f64 = 0.0;
    let mut worst_r: f64 = 0.0;
    for _ in 0..500 {
        let mut q = [0.0; 6];
        for (i, v) in q.iter_mut().enumerate() {
            let lim = kin::Q_LIMIT[i];
            *v = rng.random_range(-lim..lim);
        }
        s_set_q(&mut s, &q);
        let mj = s.flange_pose();
        let dh = kin::fk_flange(&q);
        worst_p = worst_p.max((mj.translation.vector - dh.translation.vector).norm());
        worst_r = worst_r.max(mj.rotation.angle_to(&dh.rotation));
    }
    assert!(worst_p < 1e-9, "position error {worst_p:e}");
    assert!(worst_r < 1e-9, "rotation error {worst_r:e}");
}

#[test]
fn home_points_the_tool_down() {
    let s = sim(Task::Empty);
    let tcp = s.tcp_pose();
    let z = tcp.rotation * Vector3::z();
    assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6, "{z}");
    assert!((tcp.translation.vector - Vector3::new(-0.30, -0.10, 0.25)).norm() < 1e-6);
}

#[test]
fn trapezoid_is_reachable_with_the_tool_down() {
    let s = sim(Task::Empty);
    let down = UnitQuaternion::from_scaled_axis(Vector3::new(std::f64::consts::PI, 0.0, 0.0));
    for (x, y) in [
        (-0.20, -0.20),
        (-0.20, 0.0),
        (-0.40, -0.225),
        (-0.40, 0.025),
    ] {
        let t = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(x, y, 0.03), down);
        kin::ik(&t, &s.home(), 0.15).unwrap_or_else(|e| panic!("({x}, {y}): {e}"));
    }
}

#[test]
fn arm_holds_home_against_gravity() {
    let mut s = sim(Task::Empty);
    let p0 = s.tcp_pose().translation.vector;
    for _ in 0..1000 {
        s.step();
    }
    let p1 = s.tcp_pose().translation.vector;
    assert!((p1 - p0).norm() < 1e-3, "drifted {}", (p1 - p0).norm());
    assert_eq!(s.safety_mode(), SafetyMode::Normal);
}

#[test]
fn servo_tracks_targets_in_free_space() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.set_mode(1);
    pc.set_target([-0.25, -0.05, 0.20]);
    pc.run(&mut s, 3.0);
    let p = s.tcp_pose().translation.vector;
    let err = (p - Vector3::new(-0.25, -0.05, 0.20)).norm();
    assert!(err < 0.003, "tracking error {err}");
    assert_eq!(
        s.outputs().int[reg::OUT_STATE],
        ProgramState::Servoing as i32
    );
    assert_eq!(s.outputs().int[reg::OUT_SEQ], pc.regs.int[reg::IN_SEQ]);
    assert!(s.outputs().int[reg::OUT_HEARTBEAT] > 1000);
    assert_eq!(s.safety_mode(), SafetyMode::Normal);
}

#[test]
fn track_max_bounds_the_step() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.regs.double[reg::IN_TRACK_MAX] = 0.005;
    pc.set_mode(1);
    pc.set_target([-0.30, -0.10, 0.10]);
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        pc.run(&mut s, 0.002);
        let st = s.state(0.0);
        let d = (st.target_tcp_pose[2] - st.actual_tcp_pose[2]).abs();
        worst = worst.max(d);
    }
    assert!(worst < 0.0055, "target ran {worst} m ahead");
}

#[test]
fn pressing_the_button_latches_di0_until_reset() {
    let mut s = sim(Task::ButtonPress);
    let [bx, by] = s.scene().main_xy;
    let mut pc = start(&mut s);
    pc.regs.double[reg::IN_GRIPPER] = 0.0;
    pc.set_mode(1);
    pc.set_target([bx, by, 0.10]);
    pc.run(&mut s, 2.5);
    assert!(!s.success());
    // Cap top at 0.03 m; TCP is 1 cm above the finger tips.
    pc.set_target([bx, by, 0.025]);
    pc.run(&mut s, 2.0);
    assert!(s.success(), "depth {}", s.scene().press_depth(s.data()));
    assert_eq!(s.state(0.0).digital_inputs & 1, 1);
    assert_eq!(s.safety_mode(), SafetyMode::Normal, "{:?}", s.stop_cause());
    pc.set_target([bx, by, 0.10]);
    pc.run(&mut s, 1.0);
    assert!(s.success(), "latched after release");
    s.reset_scene(Some(3));
    assert!(!s.success());
}

#[test]
fn pushing_into_the_table_raises_a_protective_stop() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.regs.double[reg::IN_TRACK_MAX] = 0.2;
    pc.set_mode(1);
    pc.set_target([-0.30, -0.10, -0.10]);
    let mut max_fz: f64 = 0.0;
    for _ in 0..2000 {
        pc.run(&mut s, 0.002);
        max_fz = max_fz.max(s.state(0.0).actual_tcp_force[2]);
    }
    // The table pushes the robot up: the external wrench on the TCP is +z.
    assert!(max_fz > 150.0, "max external Fz {max_fz}");
    assert_eq!(s.safety_mode(), SafetyMode::ProtectiveStop);
    assert!(
        matches!(s.stop_cause(), Some(StopCause::Force(_))),
        "{:?}",
        s.stop_cause()
    );
    assert_eq!(s.runtime_state(), RuntimeState::Stopped);
    assert_eq!(s.outputs().int[reg::OUT_STATE], ProgramState::Fault as i32);
}

#[test]
fn injected_protective_stop_halts_and_unlock_waits_5_s() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.set_mode(1);
    pc.set_target([-0.20, 0.0, 0.25]);
    pc.run(&mut s, 0.3);
    s.protective_stop(StopCause::Injected);
    pc.run(&mut s, 0.3);
    let p0 = s.tcp_pose().translation.vector;
    pc.run(&mut s, 1.0);
    let p1 = s.tcp_pose().translation.vector;
    assert!(
        (p1 - p0).norm() < 1e-3,
        "moved {} after the stop",
        (p1 - p0).norm()
    );
    assert_eq!(s.state(0.0).safety_mode as i32, 3);
    assert!(s.unlock_protective_stop().is_err());
    pc.run(&mut s, 4.0);
    s.unlock_protective_stop().expect("after 5 s");
    s.play().expect("replays");
    assert_eq!(s.runtime_state(), RuntimeState::Playing);
}

#[test]
fn watchdog_stops_the_arm_when_the_pc_goes_silent() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.set_mode(1);
    pc.set_target([-0.20, 0.0, 0.25]);
    pc.run(&mut s, 0.2);
    // Silence: inputs stay as they are.
    for _ in 0..100 {
        s.step();
    }
    assert_eq!(s.runtime_state(), RuntimeState::Stopped);
    let p0 = s.tcp_pose().translation.vector;
    for _ in 0..500 {
        s.step();
    }
    assert!((s.tcp_pose().translation.vector - p0).norm() < 2e-3);
}

#[test]
fn nan_target_is_ignored_and_raises_a_protective_stop() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.set_mode(1);
    pc.set_target([f64::NAN, 0.0, 0.2]);
    pc.run(&mut s, 0.1);
    assert_eq!(s.safety_mode(), SafetyMode::ProtectiveStop);
    assert_eq!(s.stop_cause(), Some(StopCause::BadTarget));
}

/// Distance the TCP travels in `seconds` towards a target 10 cm away.
fn travel_with_slider(slider: f64, seconds: f64) -> (f64, f64) {
    let mut s = sim(Task::Empty);
    s.set_speed_slider(slider);
    let mut pc = start(&mut s);
    let p0 = s.tcp_pose().translation.vector;
    pc.set_mode(1);
    pc.set_target([p0.x + 0.10, p0.y, p0.z]);
    pc.run(&mut s, seconds);
    let d = (s.tcp_pose().translation.vector - p0).norm();
    (d, s.state(0.0).speed_scaling)
}

#[test]
fn speed_slider_scales_servo_speed_and_shows_as_speed_scaling() {
    let (full, k1) = travel_with_slider(1.0, 0.2);
    let (half, k05) = travel_with_slider(0.5, 0.2);
    let (none, k0) = travel_with_slider(0.0, 0.2);
    assert_eq!((k1, k05, k0), (1.0, 0.5, 0.0));
    assert!(full > 0.01, "moved {full} m at full speed");
    let ratio = half / full;
    assert!(
        (0.4..0.6).contains(&ratio),
        "half speed moved {ratio} of full"
    );
    assert!(none < 5e-4, "moved {none} m with the slider at 0");
    // Slower, not stopped short: at half speed it still gets there.
    let (late, _) = travel_with_slider(0.5, 3.0);
    assert!((late - 0.10).abs() < 0.003, "reached {late} m of 0.10");
}

#[test]
fn speed_slider_slows_the_home_move_like_slower_time() {
    // On a UR the slider scales program time: at 0.5 the arm is after
    // 0.4 s where it is after 0.2 s at full speed, and still gets home.
    let run = |slider: f64, seconds: f64| {
        let mut s = sim(Task::Empty);
        let mut pc = start(&mut s);
        pc.set_mode(1);
        pc.set_target([-0.22, -0.02, 0.22]);
        pc.run(&mut s, 2.0);
        s.set_speed_slider(slider);
        let q0 = s.q();
        pc.set_mode(2);
        pc.run(&mut s, seconds);
        let moved = s
            .q()
            .iter()
            .zip(q0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        pc.run(&mut s, 8.0);
        (moved, s.outputs().int[reg::OUT_STATE])
    };
    let (full, st1) = run(1.0, 0.2);
    let (half, st05) = run(0.5, 0.4);
    assert_eq!(st1, ProgramState::AtHome as i32);
    assert_eq!(st05, ProgramState::AtHome as i32);
    assert!(full > 0.01, "moved {full} rad at full speed");
    assert!(
        (half - full).abs() < 0.1 * full,
        "0.4 s at half speed: {half} rad; 0.2 s at full: {full} rad"
    );
}

#[test]
fn dashboard_pause_stops_the_program_and_play_resumes_it() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    let p0 = s.tcp_pose().translation.vector;
    let goal = Vector3::new(p0.x + 0.10, p0.y, p0.z);
    pc.set_mode(1);
    pc.set_target([goal.x, goal.y, goal.z]);
    pc.run(&mut s, 0.3);
    assert_eq!(s.runtime_state(), RuntimeState::Playing);
    assert!(s.pause_program());
    assert!(!s.pause_program(), "pausing twice");
    assert_eq!(s.runtime_state(), RuntimeState::Pausing);
    pc.run(&mut s, 1.0);
    assert_eq!(s.runtime_state(), RuntimeState::Paused);
    // Suspended: no program heartbeat, the arm still short of the goal.
    let hb = s.outputs().int[reg::OUT_HEARTBEAT];
    let held = s.tcp_pose().translation.vector;
    pc.run(&mut s, 0.5);
    assert_eq!(s.outputs().int[reg::OUT_HEARTBEAT], hb);
    assert!((s.tcp_pose().translation.vector - held).norm() < 5e-4);
    assert!((held - goal).norm() > 0.01);
    // A PC that stopped its heartbeat during the pause: the watchdog,
    // suspended with the program, counts from the resume.
    let n = (1.0 / 0.002) as usize;
    for _ in 0..n {
        s.set_inputs(&pc.regs);
        s.step();
    }
    // play resumes where it was and gets there.
    s.play().unwrap();
    assert_eq!(s.runtime_state(), RuntimeState::Playing);
    pc.run(&mut s, 3.0);
    assert!(s.outputs().int[reg::OUT_HEARTBEAT] > hb);
    assert!((s.tcp_pose().translation.vector - goal).norm() < 0.003);
    // stop ends a paused program.
    assert!(s.pause_program());
    assert!(s.stop_program());
    assert_eq!(s.runtime_state(), RuntimeState::Stopped);
    assert!(!s.pause_program(), "nothing to pause");
}

#[test]
fn home_move_reaches_home() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.set_mode(1);
    pc.set_target([-0.22, -0.02, 0.22]);
    pc.run(&mut s, 2.0);
    pc.set_mode(2);
    pc.run(&mut s, 4.0);
    assert_eq!(s.outputs().int[reg::OUT_STATE], ProgramState::AtHome as i32);
    for (q, h) in s.q().iter().zip(s.home()) {
        assert!((q - h).abs() < 2e-3);
    }
}

#[test]
fn gripper_moves_at_finite_speed() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.regs.double[reg::IN_GRIPPER] = 0.0;
    pc.set_mode(1);
    pc.run(&mut s, 0.1);
    let o = s.gripper_opening();
    assert!(o > 0.05 - 0.15 * 0.1 - 0.002, "closed too fast: {o}");
    pc.run(&mut s, 1.0);
    assert!(s.gripper_opening() < 0.002, "{}", s.gripper_opening());
    assert!((s.outputs().double[reg::OUT_GRIPPER] - s.gripper_opening()).abs() < 1e-3);
}

#[test]
fn same_seed_and_commands_give_the_same_trajectory() {
    let run = || {
        let mut s = sim(Task::ButtonPress);
        let mut pc = start(&mut s);
        pc.set_mode(1);
        pc.set_target([-0.25, -0.05, 0.15]);
        pc.run(&mut s, 1.0);
        (s.q(), s.scene().main_xy)
    };
    assert_eq!(run(), run());
}

#[test]
fn scene_randomisation_is_seeded_and_inside_the_trapezoid() {
    let mut s = sim(Task::ButtonPress);
    let mut seen = Vec::new();
    for seed in 0..200 {
        s.reset_scene(Some(seed));
        let [x, y] = s.scene().main_xy;
        let u = (-0.20 - x) / 0.20;
        assert!((0.0..=1.0).contains(&u), "x {x}");
        assert!((y + 0.10).abs() <= (0.20 + 0.05 * u) / 2.0 + 1e-12, "y {y}");
        seen.push((x, y));
    }
    s.reset_scene(Some(17));
    assert_eq!(s.scene().main_xy, [seen[17].0, seen[17].1]);
}

#[test]
fn every_task_scene_loads_and_settles() {
    for task in [Task::ToastPress, Task::PickPlace] {
        let mut s = sim(task);
        for _ in 0..500 {
            s.step();
        }
        assert_eq!(s.safety_mode(), SafetyMode::Normal, "{task:?}");
        assert!(!s.success(), "{task:?}");
    }
}

#[test]
fn pushing_the_toaster_lever_latches_di0() {
    let mut s = sim(Task::ToastPress);
    let [mx, my] = s.scene().main_xy;
    let mut pc = start(&mut s);
    pc.regs.double[reg::IN_GRIPPER] = 0.0;
    pc.set_mode(1);
    // Lever knob top at z = 0.108, x from mx + 0.065 to mx + 0.105.
    let x = mx + 0.09;
    pc.set_target([x, my, 0.20]);
    pc.run(&mut s, 3.0);
    pc.set_target([x, my, 0.125]);
    pc.run(&mut s, 2.0);
    assert!(!s.success(), "pressed before pushing");
    pc.set_target([x, my, 0.075]);
    pc.run(&mut s, 3.0);
    assert!(
        s.success(),
        "lever travel {}",
        s.scene().press_depth(s.data())
    );
    assert_eq!(s.safety_mode(), SafetyMode::Normal, "{:?}", s.stop_cause());
}

#[test]
fn moving_the_bread_onto_the_plate_latches_di0() {
    let mut s = sim(Task::PickPlace);
    let [bx, by] = s.scene().main_xy;
    let [px, py] = s.scene().plate_xy;
    let mut pc = start(&mut s);
    pc.regs.double[reg::IN_GRIPPER] = 0.05;
    pc.set_mode(1);
    let go = |pc: &mut Pc, s: &mut Sim, xyz: [f64; 3], secs: f64| {
        pc.set_target(xyz);
        pc.run(s, secs);
        assert_eq!(
            s.safety_mode(),
            SafetyMode::Normal,
            "{:?} at {xyz:?}",
            s.stop_cause()
        );
    };
    go(&mut pc, &mut s, [bx, by, 0.22], 3.0);
    go(&mut pc, &mut s, [bx, by, 0.14], 3.0);
    pc.regs.double[reg::IN_GRIPPER] = 0.0;
    pc.run(&mut s, 1.0);
    assert!(
        s.gripper_opening() > 0.008,
        "closed on the bread: {}",
        s.gripper_opening()
    );
    go(&mut pc, &mut s, [bx, by, 0.22], 3.0);
    go(&mut pc, &mut s, [px, py, 0.22], 3.0);
    assert!(!s.success());
    go(&mut pc, &mut s, [px, py, 0.105], 3.0);
    pc.regs.double[reg::IN_GRIPPER] = 0.05;
    pc.run(&mut s, 1.0);
    go(&mut pc, &mut s, [px, py, 0.22], 3.0);
    pc.run(&mut s, 1.0);
    assert!(s.success(), "bread not on the plate");
}

#[test]
fn a_joint_at_its_limit_raises_a_protective_stop() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    let mut home = s.q();
    home[5] = 6.4;
    pc.regs.double[reg::IN_HOME..reg::IN_HOME + 6].copy_from_slice(&home);
    pc.set_mode(2);
    pc.run(&mut s, 16.0);
    assert_eq!(s.safety_mode(), SafetyMode::ProtectiveStop);
    assert_eq!(s.stop_cause(), Some(StopCause::JointLimit(5)));
}

#[test]
fn a_command_counts_only_when_its_sequence_number_changes() {
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.regs.int[reg::IN_MODE] = 1;
    pc.run(&mut s, 0.1);
    assert_eq!(s.outputs().int[reg::OUT_STATE], ProgramState::Idle as i32);
    pc.regs.int[reg::IN_SEQ] = 7;
    pc.run(&mut s, 0.01);
    assert_eq!(
        s.outputs().int[reg::OUT_STATE],
        ProgramState::Servoing as i32
    );
    assert_eq!(s.outputs().int[reg::OUT_SEQ], 7);
    // Mode 3 ends the program.
    pc.set_mode(3);
    pc.run(&mut s, 0.01);
    assert_eq!(s.runtime_state(), RuntimeState::Stopped);
    assert_eq!(s.outputs().int[reg::OUT_STATE], ProgramState::Idle as i32);
}

#[test]
fn emergency_stop_powers_off_until_released_and_powered_on() {
    use s2s_hil_sim::state::RobotMode;
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.set_mode(1);
    pc.run(&mut s, 0.1);
    s.emergency_stop();
    assert_eq!(s.robot_mode(), RobotMode::PowerOff);
    assert_eq!(s.state(0.0).safety_mode as i32, 7);
    assert_eq!(s.runtime_state(), RuntimeState::Stopped);
    assert!(!s.power_on(), "power on refused during an e-stop");
    assert!(s.release_emergency_stop());
    assert!(!s.brake_release(), "still powered off");
    assert!(s.power_on());
    assert!(s.brake_release());
    assert_eq!(s.robot_mode(), RobotMode::Running);
    s.play().expect("plays again");
    pc.run(&mut s, 0.1);
    assert_eq!(s.runtime_state(), RuntimeState::Playing);
}

#[test]
fn a_protective_stop_brakes_the_arm_where_it_is() {
    // Issue 12: in a protective stop the arm sank below its held target and
    // stayed there. The brakes now hold every joint exactly still.
    let mut s = sim(Task::Empty);
    let mut pc = start(&mut s);
    pc.regs.double[reg::IN_TRACK_MAX] = 0.05;
    pc.set_mode(1);
    pc.set_target([-0.30, -0.10, 0.05]);
    pc.run(&mut s, 0.3);
    assert!(s.qd().iter().any(|v| v.abs() > 0.05), "moving at the stop");
    s.protective_stop(StopCause::Injected);
    assert!(s.braked());
    let q0 = s.q();
    let p0 = s.tcp_pose().translation.vector;
    pc.run(&mut s, 2.0);
    assert_eq!(s.q(), q0, "joints moved under the brakes");
    assert!((s.tcp_pose().translation.vector - p0).norm() < 1e-12);
    assert!(s.qd().iter().all(|v| *v == 0.0));
    pc.run(&mut s, 3.5);
    s.unlock_protective_stop().expect("after 5 s");
    assert!(!s.braked(), "unlocked: brakes released");
}

/// From 10 cm above, moves the target down onto `target` at the
/// controller's top speed and holds it there, `seconds` in all, with
/// `force_limit` (N; 0 off) and `track_max` 0.02 m: (max contact force,
/// protective stop raised, force-limited cycles counted by the program, the PC).
fn push_with_force_limit(
    s: &mut Sim,
    target: [f64; 3],
    force_limit: f64,
    seconds: f64,
) -> (f64, bool, i32, Pc) {
    let mut pc = start(s);
    pc.regs.double[reg::IN_GRIPPER] = 0.0;
    pc.regs.double[reg::IN_FORCE_LIMIT] = force_limit;
    pc.set_mode(1);
    let above = [target[0], target[1], 0.10];
    pc.set_target(above);
    pc.run(s, 2.0);
    // The target moves down at the fastest the controller commands: 15 mm
    // (its step_max_norm) per 7.5 Hz tick.
    let v = 0.015 * 7.5;
    let mut z = above[2];
    let mut max_f: f64 = 0.0;
    for _ in 0..(seconds / 0.002) as usize {
        z = (z - v * 0.002).max(target[2]);
        pc.set_target([target[0], target[1], z]);
        pc.run(s, 0.002);
        max_f = max_f.max(s.contact_force());
        if s.safety_mode() != SafetyMode::Normal {
            break;
        }
    }
    (
        max_f,
        s.safety_mode() == SafetyMode::ProtectiveStop,
        s.outputs().int[reg::OUT_FORCE_LIMITED],
        pc,
    )
}

#[test]
fn the_force_limit_keeps_a_push_into_the_table_under_the_protective_stop() {
    // Without the limit, track_max alone (2 cm of spring) pushes the tool
    // through 150 N into the table: a protective stop.
    let table = [-0.30, -0.10, -0.05];
    let mut s = sim(Task::Empty);
    let (f_off, stopped, n, _) = push_with_force_limit(&mut s, table, 0.0, 3.0);
    assert!(
        stopped && f_off > 150.0,
        "no limit: {f_off:.1} N, stop {stopped}"
    );
    assert_eq!(n, 0);
    // With a 100 N limit the same push holds below it (plus the servo's
    // lag) and never stops; the program counts the cycles it acted.
    let mut s = sim(Task::Empty);
    let (f_on, stopped, n, mut pc) = push_with_force_limit(&mut s, table, 100.0, 3.0);
    assert!(
        !stopped,
        "protective stop at {f_on:.1} N: {:?}",
        s.stop_cause()
    );
    assert!(
        f_on < 115.0,
        "max contact force {f_on:.1} N with a 100 N limit"
    );
    assert!(f_on > 20.0, "it did press: {f_on:.1} N");
    assert!(n > 0, "the program counted no force-limited cycle");
    // Away from the contact it moves freely again.
    pc.set_target([-0.30, -0.10, 0.10]);
    pc.run(&mut s, 2.0);
    let z = s.state(0.0).actual_tcp_pose[2];
    assert!((z - 0.10).abs() < 0.005, "did not lift off: z {z}");
    assert!(s.contact_force() < 1.0);
}

#[test]
fn the_force_limit_still_presses_the_button_at_full_push() {
    // The press that ended main-job runs in a protective stop (151 N): the
    // target 5 cm under the cap, the spring at track_max.
    let mut s = sim(Task::ButtonPress);
    let [bx, by] = s.scene().main_xy;
    let (f, stopped, n, _) = push_with_force_limit(&mut s, [bx, by, -0.02], 100.0, 3.0);
    assert!(
        !stopped,
        "protective stop at {f:.1} N: {:?}",
        s.stop_cause()
    );
    assert!(s.success(), "depth {}", s.scene().press_depth(s.data()));
    assert!(f < 115.0, "max contact force {f:.1} N");
    assert!(n > 0);
}
