//! The robot's externally visible state: modes as the UR controller numbers
//! them ([`s2s_rtde::ur_codes`], the codes the controller checks), the
//! register file, and one snapshot of everything RTDE can serve.

pub use s2s_rtde::ur_codes::{JointMode, RobotMode, RuntimeState, SafetyMode};

/// The RTDE general-purpose register file (0–47; bits 64–127).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registers {
    /// `*_int_register_N`.
    pub int: [i32; 48],
    /// `*_double_register_N`.
    pub double: [f64; 48],
    /// `*_bit_register_N` for N = 64..127, bit N-64.
    pub bits: u64,
}

impl Default for Registers {
    fn default() -> Self {
        Self {
            int: [0; 48],
            double: [0.0; 48],
            bits: 0,
        }
    }
}

/// Everything the RTDE output table is served from, one snapshot per
/// 2 ms cycle (plain `Copy` data; no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Simulated time since start (s).
    pub timestamp: f64,
    /// Servo reference joint positions.
    pub target_q: [f64; 6],
    /// Servo reference joint velocities.
    pub target_qd: [f64; 6],
    /// Servo reference joint accelerations.
    pub target_qdd: [f64; 6],
    /// Commanded joint torques (N·m), servo + gravity, clipped.
    pub target_moment: [f64; 6],
    /// Measured joint positions.
    pub actual_q: [f64; 6],
    /// Measured joint velocities.
    pub actual_qd: [f64; 6],
    /// Joint torques applied (N·m).
    pub actual_torque: [f64; 6],
    /// Measured TCP pose (x, y, z, rotation vector).
    pub actual_tcp_pose: [f64; 6],
    /// Measured TCP twist.
    pub actual_tcp_speed: [f64; 6],
    /// External wrench at the TCP from contacts (base frame).
    pub actual_tcp_force: [f64; 6],
    /// TCP pose of the servo reference.
    pub target_tcp_pose: [f64; 6],
    /// TCP twist of the servo reference.
    pub target_tcp_speed: [f64; 6],
    /// TCP offset (set_tcp).
    pub tcp_offset: [f64; 6],
    /// Elbow (joint 3) position.
    pub elbow_position: [f64; 3],
    /// Elbow velocity.
    pub elbow_velocity: [f64; 3],
    /// Robot mode.
    pub robot_mode: RobotMode,
    /// Safety mode.
    pub safety_mode: SafetyMode,
    /// Runtime state of the program.
    pub runtime_state: RuntimeState,
    /// Digital inputs (bit 0 task success, latched).
    pub digital_inputs: u64,
    /// Digital outputs.
    pub digital_outputs: u64,
    /// Speed scaling (1 while running normally).
    pub speed_scaling: f64,
    /// Payload mass (kg).
    pub payload: f64,
    /// Measured gripper opening (m).
    pub gripper_opening: f64,
    /// Net external contact force magnitude on the robot (N).
    pub contact_force: f64,
    /// Register inputs as last applied.
    pub inputs: Registers,
    /// Register outputs.
    pub outputs: Registers,
    /// Physics wall time of this cycle (s).
    pub execution_time: f64,
}

impl RobotState {
    /// `robot_status_bits`: bit 0 power on, bit 1 program running.
    pub fn robot_status_bits(&self) -> u32 {
        let mut b = 0;
        if self.robot_mode != RobotMode::PowerOff {
            b |= 1;
        }
        if self.runtime_state == RuntimeState::Playing {
            b |= 2;
        }
        b
    }

    /// `joint_mode` of each joint.
    pub fn joint_mode(&self) -> [i32; 6] {
        let m = match self.robot_mode {
            RobotMode::Running => JointMode::Running,
            RobotMode::PowerOff => JointMode::PowerOff,
            _ => JointMode::Idle,
        };
        [m.code(); 6]
    }
}
