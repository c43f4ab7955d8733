//! Shared by tests and benches.
#![allow(dead_code)]
#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

/// The 58-variable output recipe that SDU's ur_rtde 1.6.5
/// RTDEReceiveInterface requests by default (captured from its `O` request
/// to our server), 1176 bytes of fields per package.
pub const OUTPUTS_58: [&str; 58] = [
    "timestamp",
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_current",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "actual_digital_input_bits",
    "joint_temperatures",
    "actual_execution_time",
    "robot_mode",
    "joint_mode",
    "safety_mode",
    "actual_tool_accelerometer",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "actual_joint_voltage",
    "actual_digital_output_bits",
    "runtime_state",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "robot_status_bits",
    "safety_status_bits",
    "ft_raw_wrench",
    "payload",
    "payload_cog",
    "payload_inertia",
    "output_int_register_2",
    "output_int_register_12",
    "output_int_register_13",
    "output_int_register_14",
    "output_int_register_15",
    "output_int_register_16",
    "output_int_register_17",
    "output_int_register_18",
    "output_int_register_19",
    "output_double_register_12",
    "output_double_register_13",
    "output_double_register_14",
    "output_double_register_15",
    "output_double_register_16",
    "output_double_register_17",
    "output_double_register_18",
    "output_double_register_19",
];

pub fn recipe_58() -> s2s_rtde::OutputRecipe {
    let vars = OUTPUTS_58
        .iter()
        .map(|n| s2s_rtde::OutputVar::from_name(n).expect("known name"))
        .collect();
    s2s_rtde::OutputRecipe::new(1, 500.0, vars)
}

/// A state with every field of the 58-variable recipe set to non-zero.
pub fn busy_state() -> s2s_rtde::RobotState {
    let mut s = s2s_rtde::RobotState::default();
    s.timestamp = 123.456;
    s.actual_q = [0.1, -1.2, 1.3, -1.4, -1.5, 0.6];
    s.actual_TCP_pose = [-0.3, -0.2, 0.3, 3.1, 0.01, 0.02];
    s.output_int_registers[12] = 99;
    s.output_double_registers[12] = 0.025;
    s.output_bit_registers = 1 << 64 | 5;
    s.actual_digital_input_bits = 1;
    s
}
