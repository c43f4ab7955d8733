//! Shared by tests and benches.
#![allow(dead_code)]
#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

/// A 58-variable output recipe of about 1.2 KB per package, like the default
/// recipe of SDU's ur_rtde receive interface.
pub const OUTPUTS_58: [&str; 58] = [
    // 18 × VECTOR6D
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
    "joint_temperatures",
    "actual_joint_voltage",
    "ft_raw_wrench",
    "actual_current_window",
    // 22 × DOUBLE
    "timestamp",
    "actual_execution_time",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "io_current",
    "tool_analog_input0",
    "tool_analog_input1",
    "tool_output_current",
    "tool_temperature",
    "payload",
    "output_double_register_24",
    "output_double_register_25",
    "output_double_register_26",
    "output_double_register_27",
    // 3 × VECTOR3D
    "actual_tool_accelerometer",
    "payload_cog",
    "elbow_position",
    // VECTOR6INT32
    "joint_mode",
    // 6 × INT32
    "robot_mode",
    "safety_mode",
    "safety_status",
    "output_int_register_24",
    "output_int_register_25",
    "output_int_register_26",
    // 4 × UINT32
    "runtime_state",
    "robot_status_bits",
    "safety_status_bits",
    "output_bit_registers0_to_31",
    // 2 × UINT64
    "actual_digital_input_bits",
    "actual_digital_output_bits",
    // UINT8, BOOL
    "tool_output_mode",
    "output_bit_register_64",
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
    s.output_int_registers[24] = 99;
    s.output_double_registers[24] = 0.025;
    s.output_bit_registers = 1 << 64 | 5;
    s.actual_digital_input_bits = 1;
    s
}
