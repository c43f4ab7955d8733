//! The robot's externally visible state: modes as the UR controller numbers
//! them, the register file, and one snapshot of everything RTDE can serve.

/// `robot_mode` values (RTDE / dashboard).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum RobotMode {
    /// Arm powered off, brakes engaged.
    PowerOff = 3,
    /// Powered, brakes engaged.
    Idle = 5,
    /// Powered, brakes released.
    Running = 7,
}

impl RobotMode {
    /// The dashboard's name.
    pub fn dashboard_name(self) -> &'static str {
        match self {
            RobotMode::PowerOff => "POWER_OFF",
            RobotMode::Idle => "IDLE",
            RobotMode::Running => "RUNNING",
        }
    }
}

/// `safety_mode` / `safety_status` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum SafetyMode {
    /// Normal.
    Normal = 1,
    /// Protective stop.
    ProtectiveStop = 3,
    /// Robot emergency stop.
    RobotEmergencyStop = 7,
}

impl SafetyMode {
    /// The dashboard's name.
    pub fn dashboard_name(self) -> &'static str {
        match self {
            SafetyMode::Normal => "NORMAL",
            SafetyMode::ProtectiveStop => "PROTECTIVE_STOP",
            SafetyMode::RobotEmergencyStop => "ROBOT_EMERGENCY_STOP",
        }
    }

    /// `safety_status_bits`.
    pub fn bits(self) -> u32 {
        match self {
            SafetyMode::Normal => 1,
            SafetyMode::ProtectiveStop => 1 << 2,
            // robot e-stop + emergency stopped + stopped due to safety
            SafetyMode::RobotEmergencyStop => (1 << 6) | (1 << 7) | (1 << 10),
        }
    }
}

/// `runtime_state` values.
pub mod runtime_state {
    /// Stopped.
    pub const STOPPED: u32 = 1;
    /// Playing.
    pub const PLAYING: u32 = 2;
    /// Pausing (dashboard `pause`: the arm decelerates).
    pub const PAUSING: u32 = 3;
    /// Paused (the arm is still; `play` resumes).
    pub const PAUSED: u32 = 4;
}

/// Joint modes (`joint_mode`).
pub mod joint_mode {
    /// Powered off.
    pub const POWER_OFF: i32 = 239;
    /// Running.
    pub const RUNNING: i32 = 253;
    /// Idle (powered, brakes on).
    pub const IDLE: i32 = 255;
}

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
    pub runtime_state: u32,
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
        if self.runtime_state == runtime_state::PLAYING {
            b |= 2;
        }
        b
    }

    /// `joint_mode` of each joint.
    pub fn joint_mode(&self) -> [i32; 6] {
        [match self.robot_mode {
            RobotMode::PowerOff => joint_mode::POWER_OFF,
            RobotMode::Idle => joint_mode::IDLE,
            RobotMode::Running => joint_mode::RUNNING,
        }; 6]
    }
}
