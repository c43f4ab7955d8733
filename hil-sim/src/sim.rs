//! The simulated robot: MuJoCo physics at 500 Hz, the robot controller's
//! state machine (power, brakes, safety), the emulated servo program and the
//! gripper.
//!
//! One [`Sim::step`] is one 2 ms controller cycle: the servo program reads
//! its input registers, the motion generator produces a joint reference,
//! MuJoCo steps (`step1` → control → `step2`), then safety and the task's
//! success detector look at the new state. Nothing in `step` allocates.

use crate::kin::{self, Q_LIMIT, QD_LIMIT};
use crate::model::{self, GRIPPER_STROKE, Task};
use crate::program::{Command, ProgramState, ServoProgram, reg};
use crate::scene::Scene;
use crate::state::{Registers, RobotMode, RobotState, RuntimeState, SafetyMode};
use mujoco_rs::mujoco_c;
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Translation3, Vector3, Vector6};
use std::sync::Arc;

/// Physics and control period (s): the servo contract's robot cycle.
pub const DT: f64 = s2s_rtde::servo_contract::SERVO_T;
/// Default protective-stop threshold on the external contact force (N).
pub const DEFAULT_FORCE_LIMIT: f64 = 150.0;
/// A protective stop cannot be unlocked within this time (s, robot time).
pub const UNLOCK_DELAY: f64 = 5.0;
/// Joint acceleration limit of the servo reference (rad/s²).
pub const QDD_LIMIT: f64 = 15.0;

/// The default home configuration used at start: TCP about
/// (−0.30, −0.10, 0.25) m, tool pointing down (rotation vector (π, 0, 0)).
pub fn default_home(tcp_length: f64) -> [f64; 6] {
    let seed = [0.0, -1.7, 1.9, -1.77, -std::f64::consts::FRAC_PI_2, 0.0];
    let target = kin::from_ur_pose(&[-0.30, -0.10, 0.25, std::f64::consts::PI, 0.0, 0.0]);
    kin::ik(&target, &seed, tcp_length).unwrap_or(seed)
}

/// Routes MuJoCo's messages to `log`/`tracing` instead of MUJOCO_LOG.TXT.
/// Runs once, before the first model load of the process.
pub fn install_log_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // SAFETY: every use of MuJoCo in this crate goes through Sim::new,
        // which calls this first; the Once makes other threads wait.
        unsafe { mujoco_rs::prelude::install_logging_hook() };
    });
}

/// Configuration of a simulation.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Task scene.
    pub task: Task,
    /// Seed of the first scene randomisation.
    pub seed: u64,
    /// TCP offset before a program sets one (m).
    pub tcp_length: f64,
    /// Protective stop above this external force (N).
    pub force_limit: f64,
    /// Start powered on with brakes released.
    pub powered: bool,
    /// Draw the red calibration marker (camera tests).
    pub marker: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            task: Task::ButtonPress,
            seed: 0,
            tcp_length: model::DEFAULT_TCP_LENGTH,
            force_limit: DEFAULT_FORCE_LIMIT,
            powered: true,
            marker: false,
        }
    }
}

/// Why a simulation could not be created (defined with the model, which
/// the scene and the simulation both build on).
pub use crate::model::SimCreateError;

/// What raised a protective stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopCause {
    /// External force above the limit (N).
    Force(f64),
    /// A joint reached its limit.
    JointLimit(usize),
    /// A servo target that was NaN or could not be reached.
    BadTarget,
    /// Injected through the dashboard.
    Injected,
}

impl std::fmt::Display for StopCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopCause::Force(n) => write!(f, "external force {n:.1} N above the limit"),
            StopCause::JointLimit(j) => write!(f, "joint {j} at its position limit"),
            StopCause::BadTarget => write!(f, "servo target NaN or unreachable"),
            StopCause::Injected => write!(f, "injected"),
        }
    }
}

/// Joint reference generator.
#[derive(Debug, Clone, Copy)]
enum Motion {
    /// Hold a fixed configuration.
    Hold,
    /// servoj-like tracking of a joint command.
    Servo { q_cmd: [f64; 6] },
    /// `stopj(decel)`: decelerate to rest, then hold.
    Stopping { decel: f64 },
}

/// Gripper (Hand-E-like) state.
#[derive(Debug, Clone, Copy)]
pub struct Gripper {
    /// Activated (`SET ACT 1`).
    pub activated: bool,
    /// Go-to enabled (`SET GTO 1`).
    pub go: bool,
    /// Requested position 0 (open) … 255 (closed).
    pub pos_request: u8,
    /// Speed 0…255 → 20…150 mm/s.
    pub speed: u8,
    /// Force 0…255 → 20…185 N.
    pub force: u8,
    /// Reference opening (m), rate-limited towards the request.
    pub opening_ref: f64,
}

impl Gripper {
    fn new() -> Self {
        Self {
            activated: true,
            go: true,
            pos_request: 0,
            speed: 255,
            force: 255,
            opening_ref: GRIPPER_STROKE,
        }
    }

    /// Requested opening (m).
    pub fn requested_opening(&self) -> f64 {
        GRIPPER_STROKE * (1.0 - self.pos_request as f64 / 255.0)
    }

    /// Robotiq position of an opening (m).
    pub fn pos_of_opening(opening: f64) -> u8 {
        let p = (1.0 - opening / GRIPPER_STROKE) * 255.0;
        p.round().clamp(0.0, 255.0) as u8
    }

    fn speed_mps(&self) -> f64 {
        0.02 + 0.13 * self.speed as f64 / 255.0
    }

    fn force_n(&self) -> f64 {
        20.0 + 165.0 * self.force as f64 / 255.0
    }
}

/// The simulated robot.
pub struct Sim {
    cycles: u64,
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    cfg: SimConfig,
    scene: Scene,
    finger_qadr: usize,
    finger_dadr: usize,
    flange_site: usize,
    elbow_body: usize,
    /// First body of the robot (link1); robot bodies are a contiguous range.
    robot_bodies: (usize, usize),
    home: [f64; 6],
    tcp_length: f64,
    robot_mode: RobotMode,
    safety: SafetyMode,
    stop_time: f64,
    stop_cause: Option<StopCause>,
    motion: Motion,
    q_ref: [f64; 6],
    qd_ref: [f64; 6],
    qdd_ref: [f64; 6],
    /// Last servoj command (get_target_joint_positions).
    q_cmd_last: [f64; 6],
    cmd_valid: bool,
    gripper: Gripper,
    program: Option<ServoProgram>,
    inputs: Registers,
    outputs: Registers,
    /// The RTDE speed slider fraction in effect (0…1).
    speed_slider: f64,
    /// The running program is paused (dashboard `pause`).
    paused: bool,
    success: bool,
    contact_force: f64,
    tcp_force: [f64; 6],
    /// Protective stops raised (for logs).
    pub events: std::collections::VecDeque<String>,
    /// Brakes engaged: the arm joints are held exactly at these positions
    /// (protective stop, emergency stop, power off, brakes not released).
    brake: Option<[f64; 6]>,
}

fn jnt_adr(model: &MjModel, name: &'static str) -> Result<(usize, usize), SimCreateError> {
    let id = model
        .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
        .ok_or(SimCreateError::Missing(name))?;
    Ok((
        model.jnt_qposadr()[id] as usize,
        model.jnt_dofadr()[id] as usize,
    ))
}

impl Sim {
    /// Builds the model for `cfg.task` and puts the arm at home.
    pub fn new(cfg: SimConfig) -> Result<Self, SimCreateError> {
        install_log_hook();
        let xml = model::mjcf_with(cfg.task, cfg.marker);
        let model = Arc::new(
            MjModel::from_xml_string(&xml).map_err(|e| SimCreateError::Model(e.to_string()))?,
        );
        for (i, name) in model::joint_names().iter().enumerate() {
            let (q, d) = jnt_adr(&model, name)?;
            if q != i || d != i {
                return Err(SimCreateError::Missing("arm joints at qpos 0..6"));
            }
        }
        let (finger_qadr, finger_dadr) = jnt_adr(&model, "finger_r")?;
        let flange_site = model
            .name_to_id(MjtObjBase::mjOBJ_SITE, "flange")
            .ok_or(SimCreateError::Missing("flange site"))?;
        let link1 = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "link1")
            .ok_or(SimCreateError::Missing("link1"))?;
        let finger_l = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "finger_l")
            .ok_or(SimCreateError::Missing("finger_l"))?;
        let elbow_body = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "link4")
            .ok_or(SimCreateError::Missing("link4"))?;
        let scene = Scene::new(&model, cfg.task, cfg.seed)?;
        let data = MjData::new(model.clone());
        let home = default_home(cfg.tcp_length);
        let mut sim = Self {
            cycles: 0,
            model,
            data,
            scene,
            finger_qadr,
            finger_dadr,
            flange_site,
            elbow_body,
            robot_bodies: (link1, finger_l + 1),
            home,
            tcp_length: cfg.tcp_length,
            robot_mode: if cfg.powered {
                RobotMode::Running
            } else {
                RobotMode::PowerOff
            },
            safety: SafetyMode::Normal,
            stop_time: f64::NEG_INFINITY,
            stop_cause: None,
            motion: Motion::Hold,
            q_ref: home,
            qd_ref: [0.0; 6],
            qdd_ref: [0.0; 6],
            q_cmd_last: home,
            cmd_valid: false,
            gripper: Gripper::new(),
            program: None,
            inputs: Registers::default(),
            outputs: Registers::default(),
            speed_slider: 1.0,
            paused: false,
            success: false,
            contact_force: 0.0,
            tcp_force: [0.0; 6],
            events: Default::default(),
            brake: None,
            cfg,
        };
        sim.reset_robot();
        if sim.robot_mode != RobotMode::Running {
            sim.brake = Some(sim.q());
        }
        let seed = sim.cfg.seed;
        sim.reset_scene(Some(seed));
        Ok(sim)
    }

    /// The MuJoCo model.
    pub fn model(&self) -> &Arc<MjModel> {
        &self.model
    }

    /// The MuJoCo data (read only).
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// Simulated time (s): whole 2 ms cycles since start, exactly
    /// `cycles × 0.002` (MuJoCo's own accumulated `time` drifts by rounding).
    pub fn time(&self) -> f64 {
        self.cycles as f64 * DT
    }

    /// 2 ms cycles run since start.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Configuration this simulation was created with.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The home configuration the arm starts in.
    pub fn home(&self) -> [f64; 6] {
        self.home
    }

    /// Current TCP offset (m).
    pub fn tcp_length(&self) -> f64 {
        self.tcp_length
    }

    /// Measured joint positions.
    pub fn q(&self) -> [f64; 6] {
        let mut q = [0.0; 6];
        q.copy_from_slice(&self.data.qpos()[..6]);
        q
    }

    /// Measured joint velocities.
    pub fn qd(&self) -> [f64; 6] {
        let mut q = [0.0; 6];
        q.copy_from_slice(&self.data.qvel()[..6]);
        q
    }

    /// Flange pose from MuJoCo's kinematics (valid after a step/forward).
    pub fn flange_pose(&self) -> Isometry3<f64> {
        let p = self.data.site_xpos()[self.flange_site];
        let m = self.data.site_xmat()[self.flange_site];
        let r = kin::rot_from_rowmajor(&m);
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            nalgebra::UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    /// Measured TCP pose.
    pub fn tcp_pose(&self) -> Isometry3<f64> {
        self.flange_pose() * Translation3::new(0.0, 0.0, self.tcp_length)
    }

    /// Measured gripper opening (m).
    pub fn gripper_opening(&self) -> f64 {
        2.0 * self.data.qpos()[self.finger_qadr]
    }

    /// Gripper state.
    pub fn gripper(&self) -> &Gripper {
        &self.gripper
    }

    /// Mutable gripper state (the gripper socket).
    pub fn gripper_mut(&mut self) -> &mut Gripper {
        &mut self.gripper
    }

    /// Robotiq `OBJ` status: 0 moving, 1 stopped on an object while opening,
    /// 2 stopped on an object while closing, 3 at the requested position.
    pub fn gripper_object_status(&self) -> u8 {
        let v = self.data.qvel()[self.finger_dadr].abs();
        let req = self.gripper.requested_opening();
        let meas = self.gripper_opening();
        if (self.gripper.opening_ref - req).abs() > 1e-6 || v > 0.002 {
            0
        } else if (meas - req).abs() < 0.002 {
            3
        } else if meas > req {
            2
        } else {
            1
        }
    }

    /// Robot mode.
    pub fn robot_mode(&self) -> RobotMode {
        self.robot_mode
    }

    /// Safety mode.
    pub fn safety_mode(&self) -> SafetyMode {
        self.safety
    }

    /// Why the last protective stop happened.
    pub fn stop_cause(&self) -> Option<StopCause> {
        self.stop_cause
    }

    /// Whether the task's success is latched (DI 0).
    pub fn success(&self) -> bool {
        self.success
    }

    /// The scene (task objects).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The program, if one is loaded.
    pub fn program(&self) -> Option<&ServoProgram> {
        self.program.as_ref()
    }

    /// Runtime state of the program.
    pub fn runtime_state(&self) -> RuntimeState {
        match &self.program {
            Some(p) if p.running() && self.paused => {
                if matches!(self.motion, Motion::Stopping { .. }) {
                    RuntimeState::Pausing
                } else {
                    RuntimeState::Paused
                }
            }
            Some(p) if p.running() => RuntimeState::Playing,
            _ => RuntimeState::Stopped,
        }
    }

    /// The magnitude of the net external contact force on the robot
    /// (N), as the protective stop judges it.
    pub fn contact_force(&self) -> f64 {
        self.contact_force
    }

    /// Output registers.
    pub fn outputs(&self) -> &Registers {
        &self.outputs
    }

    /// Sets the input registers the next cycle reads (RTDE inputs).
    pub fn set_inputs(&mut self, inputs: &Registers) {
        self.inputs = *inputs;
    }

    /// Sets the speed slider fraction (RTDE `speed_slider_fraction` with
    /// mask bit 0): as on a UR it scales the motion speed of the running
    /// program — servoj tracking and the home move — and shows as
    /// `speed_scaling`; stops (stopj, protective stops) and the gripper
    /// are not slowed. Clamped to 0…1; a non-finite value is ignored.
    pub fn set_speed_slider(&mut self, fraction: f64) {
        if fraction.is_finite() {
            self.speed_slider = fraction.clamp(0.0, 1.0);
        }
    }

    /// The speed slider fraction in effect.
    pub fn speed_slider(&self) -> f64 {
        self.speed_slider
    }

    /// Input registers as last set.
    pub fn inputs(&self) -> &Registers {
        &self.inputs
    }

    /// Lockstep: the controller's tick moved on. The watchdog then requires
    /// that input_int 24 changed since the previous tick.
    pub fn feed_tick(&mut self) {
        if self.paused {
            return;
        }
        if let Some(p) = &mut self.program
            && !p.feed_tick(&self.inputs, &mut self.outputs)
        {
            let t = self.time();
            self.push_event(format!(
                "watchdog: input_int_register_24 did not change between ticks (t={t:.3} s), program stopped"
            ));
            self.motion = Motion::Stopping { decel: 10.0 };
        }
    }

    /// Teleports the arm to `q` at rest and holds it there (tests, resets).
    pub fn teleport(&mut self, q: &[f64; 6]) {
        self.data.qpos_mut()[..6].copy_from_slice(q);
        for v in self.data.qvel_mut()[..6].iter_mut() {
            *v = 0.0;
        }
        self.data.forward();
        self.hold_here();
        if self.brake.is_some() {
            self.brake = Some(*q);
        }
    }

    /// True while the brakes hold the arm (a safety stop, powered off, or
    /// brakes not released).
    pub fn braked(&self) -> bool {
        self.brake.is_some()
    }

    /// Puts the arm at home, at rest, gripper open.
    pub fn reset_robot(&mut self) {
        let home = self.home;
        let fq = self.finger_qadr;
        let qpos = self.data.qpos_mut();
        qpos[..6].copy_from_slice(&home);
        qpos[fq] = GRIPPER_STROKE / 2.0;
        qpos[fq + 1] = GRIPPER_STROKE / 2.0;
        for v in self.data.qvel_mut()[..8].iter_mut() {
            *v = 0.0;
        }
        self.q_ref = home;
        self.q_cmd_last = home;
        self.cmd_valid = false;
        self.qd_ref = [0.0; 6];
        self.qdd_ref = [0.0; 6];
        self.motion = Motion::Hold;
        self.gripper.pos_request = 0;
        self.gripper.opening_ref = GRIPPER_STROKE;
        self.data.forward();
        if self.brake.is_some() {
            self.brake = Some(home);
        }
    }

    /// Re-randomises the task objects (seeded) and clears DI 0. `None` uses
    /// the next seed of the scene's sequence. Returns the seed used.
    pub fn reset_scene(&mut self, seed: Option<u64>) -> u64 {
        let seed = self.scene.reset(&mut self.data, seed);
        self.success = false;
        self.data.forward();
        seed
    }

    fn push_event(&mut self, e: String) {
        if self.events.len() >= 64 {
            self.events.pop_front();
        }
        self.events.push_back(e);
    }

    /// Raises a protective stop: the program halts and the brakes hold the
    /// arm still where it is until the stop is unlocked (issue 12: a servo
    /// reference left to settle let the arm sink below its held target).
    pub fn protective_stop(&mut self, cause: StopCause) {
        if self.safety != SafetyMode::Normal {
            return;
        }
        self.safety = SafetyMode::ProtectiveStop;
        self.stop_time = self.time();
        self.stop_cause = Some(cause);
        self.halt_program();
        self.engage_brakes();
        let t = self.time();
        self.push_event(format!("protective stop at t={t:.3} s: {cause}"));
    }

    /// Raises an emergency stop: the arm stops and is powered off.
    pub fn emergency_stop(&mut self) {
        self.safety = SafetyMode::RobotEmergencyStop;
        self.stop_time = self.time();
        self.halt_program();
        self.robot_mode = RobotMode::PowerOff;
        self.engage_brakes();
        let t = self.time();
        self.push_event(format!("emergency stop at t={t:.3} s"));
    }

    fn engage_brakes(&mut self) {
        let q = self.q();
        self.brake = Some(q);
        for v in self.data.qvel_mut()[..6].iter_mut() {
            *v = 0.0;
        }
    }

    /// Brakes come off only when the robot runs and is not in a safety stop.
    fn release_brakes_if_clear(&mut self) {
        if self.robot_mode == RobotMode::Running && self.safety == SafetyMode::Normal {
            self.brake = None;
        }
    }

    /// Releases an emergency stop; the arm stays powered off.
    pub fn release_emergency_stop(&mut self) -> bool {
        if self.safety == SafetyMode::RobotEmergencyStop {
            self.safety = SafetyMode::Normal;
            true
        } else {
            false
        }
    }

    /// Dashboard `unlock protective stop`: refused within 5 s of the stop.
    pub fn unlock_protective_stop(&mut self) -> Result<(), &'static str> {
        if self.safety != SafetyMode::ProtectiveStop {
            return Err("not in protective stop");
        }
        if self.time() - self.stop_time < UNLOCK_DELAY {
            return Err(
                "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking",
            );
        }
        self.safety = SafetyMode::Normal;
        self.hold_here();
        self.release_brakes_if_clear();
        Ok(())
    }

    fn halt_program(&mut self) {
        if let Some(p) = &mut self.program
            && p.running()
        {
            p.stop(ProgramState::Fault, &mut self.outputs);
        }
        self.hold_here();
    }

    fn hold_here(&mut self) {
        self.q_ref = self.q();
        self.q_cmd_last = self.q_ref;
        self.cmd_valid = false;
        self.qd_ref = [0.0; 6];
        self.qdd_ref = [0.0; 6];
        self.motion = Motion::Hold;
    }

    /// Dashboard `power on`.
    pub fn power_on(&mut self) -> bool {
        if self.safety == SafetyMode::RobotEmergencyStop {
            return false;
        }
        if self.robot_mode == RobotMode::PowerOff {
            self.robot_mode = RobotMode::Idle;
            self.hold_here();
        }
        true
    }

    /// Dashboard `power off`.
    pub fn power_off(&mut self) {
        if let Some(p) = &mut self.program {
            p.stop(ProgramState::Idle, &mut self.outputs);
        }
        self.robot_mode = RobotMode::PowerOff;
        self.hold_here();
        self.engage_brakes();
    }

    /// Dashboard `brake release`.
    pub fn brake_release(&mut self) -> bool {
        match self.robot_mode {
            RobotMode::PowerOff => false,
            _ => {
                self.robot_mode = RobotMode::Running;
                self.hold_here();
                self.release_brakes_if_clear();
                true
            }
        }
    }

    /// Loads and starts a program (script port). The caller has parsed it.
    pub fn start_program(&mut self, mut program: ServoProgram) -> Result<(), &'static str> {
        if self.robot_mode != RobotMode::Running {
            self.program = Some(program);
            return Err("robot is not running (power on and brake release first)");
        }
        if self.safety != SafetyMode::Normal {
            self.program = Some(program);
            return Err("robot is in a safety stop");
        }
        program.start(self.time(), &self.inputs, &mut self.outputs);
        self.paused = false;
        self.tcp_length = program.tcp_length;
        // The program's gripper thread: SET ACT 1, GTO 1, SPE 255, FOR 50.
        self.gripper.activated = true;
        self.gripper.go = true;
        self.gripper.speed = 255;
        self.gripper.force = 50;
        self.program = Some(program);
        self.hold_here();
        Ok(())
    }

    /// Dashboard `play`: resumes a paused program, else restarts the last
    /// loaded program.
    pub fn play(&mut self) -> Result<(), &'static str> {
        let Some(p) = self.program.take() else {
            return Err("no program loaded");
        };
        if p.running() {
            let t = self.time();
            let p = self.program.insert(p);
            if self.paused {
                if self.robot_mode != RobotMode::Running || self.safety != SafetyMode::Normal {
                    return Err("robot is not running or in a safety stop");
                }
                // The program goes on where it was: a servo target that
                // moved meanwhile is approached within track_max.
                p.resume(t);
                self.paused = false;
            }
            return Ok(());
        }
        self.start_program(p)
    }

    /// Dashboard `pause`: the running program is suspended (no program
    /// cycles, no heartbeat) and the arm decelerates at the program's hold
    /// deceleration; runtime_state PAUSING, then PAUSED once still.
    /// `false` when no program is playing.
    pub fn pause_program(&mut self) -> bool {
        match &self.program {
            Some(p) if p.running() && !self.paused => {
                self.paused = true;
                self.motion = Motion::Stopping {
                    decel: p.hold_decel,
                };
                true
            }
            _ => false,
        }
    }

    /// Dashboard `stop`.
    pub fn stop_program(&mut self) -> bool {
        self.paused = false;
        match &mut self.program {
            Some(p) if p.running() => {
                p.stop(ProgramState::Idle, &mut self.outputs);
                self.motion = Motion::Stopping { decel: 3.0 };
                true
            }
            _ => false,
        }
    }

    /// One 2 ms controller cycle.
    pub fn step(&mut self) {
        let t = self.time();
        self.program_cycle(t);
        self.update_reference();
        self.update_gripper();

        // SAFETY: the model and data belong together; step1/step2 only read
        // the model and write the data we hold mutably.
        unsafe {
            mujoco_c::mj_step1(self.data.model().ffi(), self.data.ffi_mut());
        }
        {
            let ctrl = self.data.ctrl_mut();
            for i in 0..6 {
                // Position servo with velocity feed-forward: kp (q_ref − q) + kv (qd_ref − qd).
                ctrl[i] = self.q_ref[i] + model::KV[i] / model::KP[i] * self.qd_ref[i];
            }
        }
        let finger_force = self.finger_force();
        self.data.ctrl_mut()[6] = finger_force;
        // SAFETY: as above.
        unsafe {
            mujoco_c::mj_step2(self.data.model().ffi(), self.data.ffi_mut());
        }
        if let Some(b) = self.brake {
            // Brakes: the arm joints do not move at all.
            self.data.qpos_mut()[..6].copy_from_slice(&b);
            for v in self.data.qvel_mut()[..6].iter_mut() {
                *v = 0.0;
            }
        }
        // Bring positions (sites, contacts) up to the new qpos for the
        // checks and the snapshot.
        // SAFETY: as above.
        unsafe {
            mujoco_c::mj_kinematics(self.data.model().ffi(), self.data.ffi_mut());
            mujoco_c::mj_comPos(self.data.model().ffi(), self.data.ffi_mut());
        }
        self.cycles += 1;
        self.check_safety();
        if !self.success && self.scene.success(&self.data, self.robot_bodies) {
            self.success = true;
        }
    }

    fn finger_force(&self) -> f64 {
        let s = self.data.qpos()[self.finger_qadr];
        let sd = self.data.qvel()[self.finger_dadr];
        let target = self.gripper.opening_ref / 2.0;
        let f = 4000.0 * (target - s) - 40.0 * sd;
        let fmax = if self.gripper.activated && self.robot_mode != RobotMode::PowerOff {
            self.gripper.force_n()
        } else {
            0.0
        };
        f.clamp(-fmax, fmax)
    }

    fn update_gripper(&mut self) {
        let g = &mut self.gripper;
        if !(g.activated && g.go) {
            return;
        }
        let req = g.requested_opening();
        let dmax = g.speed_mps() * DT;
        g.opening_ref += (req - g.opening_ref).clamp(-dmax, dmax);
    }

    fn program_cycle(&mut self, t: f64) {
        let Some(p) = &mut self.program else {
            return;
        };
        if !p.running() || self.paused {
            return;
        }
        let decel = p.hold_decel;
        p.set_speed_fraction(self.speed_slider);
        // get_target_joint_positions(): the last servoj command.
        let cmd = p.cycle(t, &self.inputs, &mut self.outputs, &self.q_cmd_last);
        // The program's gripper thread: input_double 30 → SET POS, GET POS →
        // output_double 24 (quantised like the URCap's 0…255).
        let g = self.inputs.double[reg::IN_GRIPPER];
        if g.is_finite() {
            self.gripper.pos_request = Gripper::pos_of_opening(g.clamp(0.0, GRIPPER_STROKE));
        }
        let measured = Gripper::pos_of_opening(self.gripper_opening()) as f64;
        self.outputs.double[reg::OUT_GRIPPER] = GRIPPER_STROKE * (255.0 - measured) / 255.0;
        match cmd {
            Command::None => {}
            Command::WatchdogStop => {
                self.push_event(format!(
                    "watchdog: input_int_register_24 stale at t={t:.3} s, program stopped"
                ));
                self.motion = Motion::Stopping { decel: 10.0 };
            }
            Command::Exit | Command::Stop => self.motion = Motion::Stopping { decel },
            Command::ServoJoints(q) => {
                if q.iter().any(|v| !v.is_finite()) {
                    self.protective_stop(StopCause::BadTarget);
                    return;
                }
                self.motion = Motion::Servo { q_cmd: q };
            }
            Command::Servo {
                pose,
                track_max,
                force_limit,
            } => self.servo_target(&pose, track_max, force_limit),
        }
    }

    fn servo_target(&mut self, pose: &[f64; 6], track_max: f64, force_limit: f64) {
        if pose.iter().any(|v| !v.is_finite()) || !track_max.is_finite() {
            self.protective_stop(StopCause::BadTarget);
            return;
        }
        let measured = self.tcp_pose();
        let mut target = kin::from_ur_pose(pose);
        let d = target.translation.vector - measured.translation.vector;
        let n = d.norm();
        let bound = track_max.max(0.0);
        if n > bound {
            target.translation.vector = measured.translation.vector + d * (bound / n);
        }
        // get_tcp_force(): the external force on the tool from the last
        // cycle's contacts (base frame), as RTDE serves it.
        if let Some(p) = &mut self.program {
            let t = target.translation.vector;
            let m = measured.translation.vector;
            let f = [self.tcp_force[0], self.tcp_force[1], self.tcp_force[2]];
            let l = p.limit_force(
                [t.x, t.y, t.z],
                [m.x, m.y, m.z],
                f,
                bound,
                force_limit,
                &mut self.outputs,
            );
            target.translation.vector = Vector3::new(l[0], l[1], l[2]);
        }
        match kin::ik(&target, &self.q(), self.tcp_length) {
            Ok(q_cmd) => {
                self.motion = Motion::Servo { q_cmd };
            }
            Err(_) => self.protective_stop(StopCause::BadTarget),
        }
    }

    fn update_reference(&mut self) {
        if self.robot_mode != RobotMode::Running || self.safety != SafetyMode::Normal {
            // Brakes / stopped: hold where the stop happened.
            self.qd_ref = [0.0; 6];
            self.qdd_ref = [0.0; 6];
            return;
        }
        match self.motion {
            Motion::Hold => {
                self.qd_ref = [0.0; 6];
                self.qdd_ref = [0.0; 6];
                self.q_cmd_last = self.q_ref;
            }
            Motion::Servo { q_cmd } => {
                // servoj emulation: the reference follows the command as a
                // first-order lag with time constant lookahead_time (the
                // "bounded spring" with track_max: steady speed ≈
                // track_max / lookahead), within the joint speed and
                // acceleration limits. The gain is not modelled beyond that.
                let lookahead = self
                    .program
                    .as_ref()
                    .map(|p| p.lookahead)
                    .unwrap_or(0.1)
                    .max(DT);
                // The speed slider scales the tracking speed and its limit.
                let k = self.speed_slider;
                for i in 0..6 {
                    let v_des = (k * (q_cmd[i] - self.q_ref[i]) / lookahead)
                        .clamp(-k * QD_LIMIT[i], k * QD_LIMIT[i]);
                    let a = ((v_des - self.qd_ref[i]) / DT).clamp(-QDD_LIMIT, QDD_LIMIT);
                    self.qdd_ref[i] = a;
                    self.qd_ref[i] += a * DT;
                    self.q_ref[i] += self.qd_ref[i] * DT;
                }
                self.q_cmd_last = q_cmd;
                self.cmd_valid = true;
            }
            Motion::Stopping { decel } => {
                let mut moving = false;
                for i in 0..6 {
                    let dv = decel * DT;
                    let v = self.qd_ref[i];
                    let nv = if v.abs() <= dv {
                        0.0
                    } else {
                        v - dv * v.signum()
                    };
                    self.qdd_ref[i] = (nv - v) / DT;
                    self.qd_ref[i] = nv;
                    self.q_ref[i] += nv * DT;
                    moving |= nv != 0.0;
                }
                if !moving {
                    self.motion = Motion::Hold;
                }
                self.q_cmd_last = self.q_ref;
            }
        }
    }

    fn check_safety(&mut self) {
        // External wrench on the robot from contacts with anything else.
        let (b0, b1) = self.robot_bodies;
        let model = &self.model;
        let geom_body = model.geom_bodyid();
        let ncon = self.data.ffi().ncon as usize;
        let tcp = self.tcp_pose().translation.vector;
        let mut f_net = Vector3::zeros();
        let mut t_net = Vector3::zeros();
        for i in 0..ncon {
            let c = &self.data.contact()[i];
            let g1 = geom_body[c.geom1 as usize] as usize;
            let g2 = geom_body[c.geom2 as usize] as usize;
            let r1 = (b0..b1).contains(&g1);
            let r2 = (b0..b1).contains(&g2);
            if r1 == r2 {
                continue;
            }
            let mut local = [0.0; 6];
            // SAFETY: i < ncon; the output buffer has 6 entries.
            unsafe {
                mujoco_c::mj_contactForce(model.ffi(), self.data.ffi(), i as i32, &mut local);
            }
            let fr = &c.frame;
            let mut f = Vector3::new(
                local[0] * fr[0] + local[1] * fr[3] + local[2] * fr[6],
                local[0] * fr[1] + local[1] * fr[4] + local[2] * fr[7],
                local[0] * fr[2] + local[1] * fr[5] + local[2] * fr[8],
            );
            // The contact force acts on geom2 along the normal from geom1.
            if r1 {
                f = -f;
            }
            let p = Vector3::new(c.pos[0], c.pos[1], c.pos[2]);
            f_net += f;
            t_net += (p - tcp).cross(&f);
        }
        self.contact_force = f_net.norm();
        self.tcp_force = [f_net.x, f_net.y, f_net.z, t_net.x, t_net.y, t_net.z];
        if self.contact_force > self.cfg.force_limit {
            let f = self.contact_force;
            self.protective_stop(StopCause::Force(f));
        }
        let q = self.q();
        for (i, v) in q.iter().enumerate() {
            if v.abs() > Q_LIMIT[i] - 1e-3 {
                self.protective_stop(StopCause::JointLimit(i));
            }
        }
    }

    /// Snapshot of everything RTDE serves.
    pub fn state(&self, execution_time: f64) -> RobotState {
        let q = self.q();
        let qd = self.qd();
        let tcp = self.tcp_pose();
        let j = kin::jacobian(&q, self.tcp_length);
        let twist = j * Vector6::from_column_slice(&qd);
        let target_twist = j * Vector6::from_column_slice(&self.qd_ref);
        let target_tcp = kin::fk_tcp(&self.q_ref, self.tcp_length);
        let mut torque = [0.0; 6];
        torque.copy_from_slice(&self.data.qfrc_actuator()[..6]);
        let elbow = self.data.xpos()[self.elbow_body];
        let jel = kin::frames(&q);
        // Elbow velocity from the geometric Jacobian of frame 3's origin.
        let mut elbow_v = Vector3::zeros();
        let o3 = jel[3].translation.vector;
        for i in 0..3 {
            let z = jel[i].rotation * Vector3::z();
            elbow_v += z.cross(&(o3 - jel[i].translation.vector)) * qd[i];
        }
        let inputs = self.inputs;
        RobotState {
            timestamp: self.time(),
            target_q: self.q_ref,
            target_qd: self.qd_ref,
            target_qdd: self.qdd_ref,
            target_moment: torque,
            actual_q: q,
            actual_qd: qd,
            actual_torque: torque,
            actual_tcp_pose: kin::to_ur_pose(&tcp),
            actual_tcp_speed: twist.into(),
            actual_tcp_force: self.tcp_force,
            target_tcp_pose: kin::to_ur_pose(&target_tcp),
            target_tcp_speed: target_twist.into(),
            tcp_offset: [0.0, 0.0, self.tcp_length, 0.0, 0.0, 0.0],
            elbow_position: elbow,
            elbow_velocity: elbow_v.into(),
            robot_mode: self.robot_mode,
            safety_mode: self.safety,
            runtime_state: self.runtime_state(),
            digital_inputs: self.success as u64,
            digital_outputs: 0,
            speed_scaling: if self.robot_mode == RobotMode::Running
                && self.safety == SafetyMode::Normal
            {
                self.speed_slider
            } else {
                0.0
            },
            payload: model::GRIPPER_MASS + 2.0 * model::FINGER_MASS,
            gripper_opening: self.gripper_opening(),
            contact_force: self.contact_force,
            inputs,
            outputs: self.outputs,
            execution_time,
        }
    }
}
