//! The variable table: every standard RTDE output and input with its exact
//! type, the register families, and the two fixed-size state structs they
//! live in ([`RobotState`] for outputs, [`InputState`] for inputs).
//!
//! Field names of the structs are the wire names (`actual_TCP_pose` included),
//! so `state.actual_q` is the value of the output `actual_q`.
//!
//! Register families:
//! - `output_int_register_N` / `input_int_register_N`: INT32, N 0..47
//! - `output_double_register_N` / `input_double_register_N`: DOUBLE, N 0..47
//! - `output_bit_register_N` / `input_bit_register_N`: BOOL, N 64..127
//! - `*_bit_registers0_to_31` / `*_bit_registers32_to_63`: UINT32 views on
//!   bits 0..63 of the same 128-bit register bank.
//!
//! Input registers (and the input bit bundles) are also readable as outputs;
//! in [`RobotState`] they live in `input_*_registers` mirror fields.

use core::fmt;

use crate::types::{
    DataType, Value, ValueDecodeError, be_f64, be_f64s, be_u32, be_u32s, be_u64, put_f64s,
    read_bool,
};

/// Number of int and double registers per direction (0..47).
pub const REGISTER_COUNT: usize = 48;
/// First bit register addressable by name (`*_bit_register_64`).
pub const BIT_REGISTER_FIRST: u8 = 64;
/// Last bit register addressable by name (`*_bit_register_127`).
pub const BIT_REGISTER_LAST: u8 = 127;

/// Index of an int/double register, guaranteed to be in 0..47.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RegisterIndex(u8);

impl RegisterIndex {
    /// `Some` for 0..47.
    pub const fn new(n: u8) -> Option<Self> {
        if (n as usize) < REGISTER_COUNT {
            Some(RegisterIndex(n))
        } else {
            None
        }
    }
    /// The register number.
    pub const fn get(self) -> u8 {
        self.0
    }
    /// `n` clamped into 0..47 (for constants known to be in range).
    pub const fn saturating(n: u8) -> Self {
        if (n as usize) < REGISTER_COUNT {
            RegisterIndex(n)
        } else {
            RegisterIndex(REGISTER_COUNT as u8 - 1)
        }
    }
    #[inline]
    pub(crate) const fn idx(self) -> usize {
        // The invariant (< 48) makes every array access with it in bounds.
        self.0 as usize % REGISTER_COUNT
    }
}

/// Index of a named bit register, guaranteed to be in 64..127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BitRegisterIndex(u8);

impl BitRegisterIndex {
    /// `Some` for 64..127.
    pub const fn new(n: u8) -> Option<Self> {
        if n >= BIT_REGISTER_FIRST && n <= BIT_REGISTER_LAST {
            Some(BitRegisterIndex(n))
        } else {
            None
        }
    }
    /// The register number.
    pub const fn get(self) -> u8 {
        self.0
    }
    #[inline]
    const fn mask(self) -> u128 {
        1u128 << (self.0 & 127)
    }
}

macro_rules! rust_ty {
    (Bool) => {
        bool
    };
    (Uint8) => {
        u8
    };
    (Uint32) => {
        u32
    };
    (Uint64) => {
        u64
    };
    (Int32) => {
        i32
    };
    (Double) => {
        f64
    };
    (Vector3d) => {
        [f64; 3]
    };
    (Vector6d) => {
        [f64; 6]
    };
    (Vector6Int32) => {
        [i32; 6]
    };
    (Vector6Uint32) => {
        [u32; 6]
    };
}

/// Decodes bytes (already length-checked) of a type into its Rust type.
macro_rules! dec {
    (Bool, $b:expr) => {
        read_bool($b[0])?
    };
    (Uint8, $b:expr) => {
        $b[0]
    };
    (Uint32, $b:expr) => {
        be_u32($b)
    };
    (Uint64, $b:expr) => {
        be_u64($b)
    };
    (Int32, $b:expr) => {
        be_u32($b) as i32
    };
    (Double, $b:expr) => {
        be_f64($b)
    };
    (Vector3d, $b:expr) => {
        be_f64s::<3>($b)
    };
    (Vector6d, $b:expr) => {
        be_f64s::<6>($b)
    };
    (Vector6Int32, $b:expr) => {
        be_u32s::<6>($b).map(|x| x as i32)
    };
    (Vector6Uint32, $b:expr) => {
        be_u32s::<6>($b)
    };
}

/// Encodes a Rust value into bytes (already length-checked).
macro_rules! enc {
    (Bool, $o:expr, $v:expr) => {
        $o[0] = $v as u8
    };
    (Uint8, $o:expr, $v:expr) => {
        $o[0] = $v
    };
    (Uint32, $o:expr, $v:expr) => {
        $o[..4].copy_from_slice(&$v.to_be_bytes())
    };
    (Uint64, $o:expr, $v:expr) => {
        $o[..8].copy_from_slice(&$v.to_be_bytes())
    };
    (Int32, $o:expr, $v:expr) => {
        $o[..4].copy_from_slice(&$v.to_be_bytes())
    };
    (Double, $o:expr, $v:expr) => {
        $o[..8].copy_from_slice(&$v.to_be_bytes())
    };
    (Vector3d, $o:expr, $v:expr) => {
        put_f64s($o, &$v)
    };
    (Vector6d, $o:expr, $v:expr) => {
        put_f64s($o, &$v)
    };
    (Vector6Int32, $o:expr, $v:expr) => {
        for (c, x) in $o.chunks_exact_mut(4).zip($v) {
            c.copy_from_slice(&x.to_be_bytes());
        }
    };
    (Vector6Uint32, $o:expr, $v:expr) => {
        for (c, x) in $o.chunks_exact_mut(4).zip($v) {
            c.copy_from_slice(&x.to_be_bytes());
        }
    };
}

/// A value did not have the type its variable needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("variable has type {expected}, value has type {got}")]
pub struct TypeMismatchError {
    /// The variable's type.
    pub expected: DataType,
    /// The value's type.
    pub got: DataType,
}

macro_rules! std_vars {
    (
        $(#[$smeta:meta])* struct $State:ident;
        $(#[$emeta:meta])* enum $Enum:ident;
        table $TABLE:ident;
        extra { $( $(#[$xm:meta])* $xf:ident : $xt:ty = $xd:expr ),* $(,)? }
        $( $f:ident : $ty:ident = $d:expr ),* $(,)?
    ) => {
        $(#[$smeta])*
        #[derive(Debug, Clone, Copy, PartialEq)]
        #[allow(non_snake_case)]
        pub struct $State {
            $(
                #[doc = concat!("`", stringify!($f), "` (", stringify!($ty), ").")]
                pub $f: rust_ty!($ty),
            )*
            $( $(#[$xm])* pub $xf: $xt, )*
        }

        impl Default for $State {
            fn default() -> Self {
                $State { $( $f: $d, )* $( $xf: $xd, )* }
            }
        }

        $(#[$emeta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[allow(non_camel_case_types)]
        #[repr(u8)]
        pub enum $Enum {
            $(
                #[doc = concat!("`", stringify!($f), "` (", stringify!($ty), ").")]
                $f,
            )*
        }

        /// Every standard (non-register) variable: name, type, id.
        pub const $TABLE: &[(&str, DataType, $Enum)] = &[
            $( (stringify!($f), DataType::$ty, $Enum::$f), )*
        ];

        impl $Enum {
            /// The wire name.
            pub const fn name(self) -> &'static str {
                match self { $( $Enum::$f => stringify!($f), )* }
            }
            /// The wire type.
            pub const fn data_type(self) -> DataType {
                match self { $( $Enum::$f => DataType::$ty, )* }
            }
            /// Looks a standard variable up by its wire name.
            pub fn from_name(name: &str) -> Option<Self> {
                $TABLE.iter().find(|e| e.0 == name).map(|e| e.2)
            }
        }

        impl $State {
            /// Reads a standard variable as a [`Value`].
            pub fn get_std(&self, v: $Enum) -> Value {
                match v { $( $Enum::$f => Value::$ty(self.$f), )* }
            }
            /// Writes a standard variable from a [`Value`] of the right type.
            pub fn set_std(&mut self, v: $Enum, val: Value) -> Result<(), TypeMismatchError> {
                match (v, val) {
                    $( ($Enum::$f, Value::$ty(x)) => { self.$f = x; Ok(()) } )*
                    _ => Err(TypeMismatchError { expected: v.data_type(), got: val.data_type() }),
                }
            }
            /// Decodes a standard variable from its wire bytes; `b` must hold
            /// at least `v.data_type().wire_size()` bytes (checked by callers).
            #[inline]
            #[cfg_attr(not(test), allow(dead_code))] // outputs decode through plan.rs
            pub(crate) fn decode_std(&mut self, v: $Enum, b: &[u8]) -> Result<(), ValueDecodeError> {
                match v { $( $Enum::$f => { self.$f = dec!($ty, b); } )* }
                Ok(())
            }
            /// Byte offset of a standard variable's field in the state struct.
            #[allow(dead_code)] // used for outputs only
            pub(crate) const fn field_offset(v: $Enum) -> usize {
                match v { $( $Enum::$f => core::mem::offset_of!($State, $f), )* }
            }
            /// Encodes a standard variable into `o` (at least its wire size).
            #[inline]
            #[cfg_attr(not(test), allow(dead_code))] // outputs encode through plan.rs
            pub(crate) fn encode_std(&self, v: $Enum, o: &mut [u8]) {
                match v { $( $Enum::$f => { enc!($ty, o, self.$f); } )* }
            }
        }
    };
}

std_vars! {
    /// Every RTDE output of the controller, fixed size (about 3 KB), `Copy`.
    ///
    /// The client decodes data packages into it; the server encodes data
    /// packages from it. Values a simulator does not model (voltages,
    /// temperatures, euromap) default to plausible constants.
    struct RobotState;
    /// A standard (non-register) output variable.
    enum StdOutput;
    table STD_OUTPUTS;
    extra {
        /// `output_int_register_0..47` (INT32).
        output_int_registers: [i32; REGISTER_COUNT] = [0; REGISTER_COUNT],
        /// `output_double_register_0..47` (DOUBLE).
        output_double_registers: [f64; REGISTER_COUNT] = [0.0; REGISTER_COUNT],
        /// Output bit registers 0..127, bit N = register N (64..127 by name,
        /// 0..63 through the `output_bit_registers*_to_*` UINT32 views).
        output_bit_registers: u128 = 0,
        /// Mirror of `input_int_register_0..47` read as outputs.
        input_int_registers: [i32; REGISTER_COUNT] = [0; REGISTER_COUNT],
        /// Mirror of `input_double_register_0..47` read as outputs.
        input_double_registers: [f64; REGISTER_COUNT] = [0.0; REGISTER_COUNT],
        /// Mirror of the input bit registers 0..127 read as outputs.
        input_bit_registers: u128 = 0,
    }
    // DOUBLE
    actual_execution_time: Double = 0.0,
    actual_main_voltage: Double = 48.0,
    actual_momentum: Double = 0.0,
    actual_robot_current: Double = 0.5,
    actual_robot_voltage: Double = 48.0,
    collision_detection_ratio: Double = 0.0,
    euromap67_24V_current: Double = 0.0,
    euromap67_24V_voltage: Double = 0.0,
    io_current: Double = 0.0,
    joint_position_deviation_ratio: Double = 0.0,
    payload: Double = 0.0,
    speed_scaling: Double = 1.0,
    standard_analog_input0: Double = 0.0,
    standard_analog_input1: Double = 0.0,
    standard_analog_output0: Double = 0.0,
    standard_analog_output1: Double = 0.0,
    target_execution_time: Double = 0.0,
    target_speed_fraction: Double = 1.0,
    tcp_force_scalar: Double = 0.0,
    timestamp: Double = 0.0,
    tool_analog_input0: Double = 0.0,
    tool_analog_input1: Double = 0.0,
    tool_output_current: Double = 0.0,
    tool_temperature: Double = 30.0,
    // INT32
    encoder0_raw: Int32 = 0,
    encoder1_raw: Int32 = 0,
    robot_mode: Int32 = 7,
    safety_mode: Int32 = 1,
    safety_status: Int32 = 1,
    tool_output_voltage: Int32 = 24,
    // UINT32 (the bit-register bundles are register views, not fields)
    analog_io_types: Uint32 = 0,
    euromap67_input_bits: Uint32 = 0,
    euromap67_output_bits: Uint32 = 0,
    robot_status_bits: Uint32 = 1,
    runtime_state: Uint32 = 1,
    safety_status_bits: Uint32 = 1,
    script_control_line: Uint32 = 0,
    tool_analog_input_types: Uint32 = 0,
    tool_mode: Uint32 = 0,
    // UINT64
    actual_configurable_digital_input_bits: Uint64 = 0,
    actual_configurable_digital_output_bits: Uint64 = 0,
    actual_digital_input_bits: Uint64 = 0,
    actual_digital_output_bits: Uint64 = 0,
    // UINT8
    tool_digital_output0_mode: Uint8 = 0,
    tool_digital_output1_mode: Uint8 = 0,
    tool_output_mode: Uint8 = 0,
    // VECTOR3D
    actual_tool_accelerometer: Vector3d = [0.0, 0.0, 9.81],
    elbow_position: Vector3d = [0.0; 3],
    elbow_velocity: Vector3d = [0.0; 3],
    payload_cog: Vector3d = [0.0; 3],
    // VECTOR6D
    actual_TCP_acceleration: Vector6d = [0.0; 6],
    actual_TCP_force: Vector6d = [0.0; 6],
    actual_TCP_pose: Vector6d = [0.0; 6],
    actual_TCP_speed: Vector6d = [0.0; 6],
    actual_current: Vector6d = [0.0; 6],
    actual_current_as_torque: Vector6d = [0.0; 6],
    actual_current_window: Vector6d = [0.0; 6],
    actual_joint_voltage: Vector6d = [48.0; 6],
    actual_q: Vector6d = [0.0; 6],
    actual_qd: Vector6d = [0.0; 6],
    ft_raw_wrench: Vector6d = [0.0; 6],
    joint_control_output: Vector6d = [0.0; 6],
    joint_temperatures: Vector6d = [30.0; 6],
    payload_inertia: Vector6d = [0.0; 6],
    target_TCP_acceleration: Vector6d = [0.0; 6],
    target_TCP_pose: Vector6d = [0.0; 6],
    target_TCP_speed: Vector6d = [0.0; 6],
    target_current: Vector6d = [0.0; 6],
    target_moment: Vector6d = [0.0; 6],
    target_q: Vector6d = [0.0; 6],
    target_qd: Vector6d = [0.0; 6],
    target_qdd: Vector6d = [0.0; 6],
    tcp_offset: Vector6d = [0.0; 6],
    wrench_calc_from_currents: Vector6d = [0.0; 6],
    // VECTOR6INT32 (253 = JOINT_RUNNING_MODE)
    joint_mode: Vector6Int32 = [253; 6],
}

std_vars! {
    /// Every RTDE input of the controller, fixed size, `Copy`.
    ///
    /// The client encodes input packages from it; the server applies input
    /// packages to it. Fields hold the last value written by a client; the
    /// mask semantics (digital outputs, speed slider, analog outputs) are
    /// applied by the server's `IoState`.
    struct InputState;
    /// A standard (non-register) input variable.
    enum StdInput;
    table STD_INPUTS;
    extra {
        /// `input_int_register_0..47` (INT32).
        input_int_registers: [i32; REGISTER_COUNT] = [0; REGISTER_COUNT],
        /// `input_double_register_0..47` (DOUBLE).
        input_double_registers: [f64; REGISTER_COUNT] = [0.0; REGISTER_COUNT],
        /// Input bit registers 0..127, bit N = register N.
        input_bit_registers: u128 = 0,
    }
    speed_slider_fraction: Double = 0.0,
    standard_analog_output_0: Double = 0.0,
    standard_analog_output_1: Double = 0.0,
    speed_slider_mask: Uint32 = 0,
    configurable_digital_output: Uint8 = 0,
    configurable_digital_output_mask: Uint8 = 0,
    standard_analog_output_mask: Uint8 = 0,
    standard_analog_output_type: Uint8 = 0,
    standard_digital_output: Uint8 = 0,
    standard_digital_output_mask: Uint8 = 0,
    tool_digital_output: Uint8 = 0,
    tool_digital_output_mask: Uint8 = 0,
    external_force_torque: Vector6d = [0.0; 6],
}

/// One output variable: a standard one or a register.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutputVar {
    /// A standard output (see [`STD_OUTPUTS`]).
    Std(StdOutput),
    /// `output_int_register_N`.
    OutputIntRegister(RegisterIndex),
    /// `output_double_register_N`.
    OutputDoubleRegister(RegisterIndex),
    /// `output_bit_register_N` (64..127).
    OutputBitRegister(BitRegisterIndex),
    /// `output_bit_registers0_to_31` (UINT32).
    OutputBitRegisters0To31,
    /// `output_bit_registers32_to_63` (UINT32).
    OutputBitRegisters32To63,
    /// `input_int_register_N` read as an output.
    InputIntRegister(RegisterIndex),
    /// `input_double_register_N` read as an output.
    InputDoubleRegister(RegisterIndex),
    /// `input_bit_register_N` read as an output.
    InputBitRegister(BitRegisterIndex),
    /// `input_bit_registers0_to_31` read as an output.
    InputBitRegisters0To31,
    /// `input_bit_registers32_to_63` read as an output.
    InputBitRegisters32To63,
}

/// One input variable: a standard one or a register.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum InputVar {
    /// A standard input (see [`STD_INPUTS`]).
    Std(StdInput),
    /// `input_int_register_N`.
    IntRegister(RegisterIndex),
    /// `input_double_register_N`.
    DoubleRegister(RegisterIndex),
    /// `input_bit_register_N` (64..127).
    BitRegister(BitRegisterIndex),
    /// `input_bit_registers0_to_31` (UINT32, bits 0..31).
    BitRegisters0To31,
    /// `input_bit_registers32_to_63` (UINT32, bits 32..63).
    BitRegisters32To63,
}

/// Parses the decimal suffix of `name` after `prefix`: digits only, no sign,
/// no leading zero (so `_07` is not `_7`).
fn suffix(name: &str, prefix: &str) -> Option<u8> {
    let digits = name.strip_prefix(prefix)?;
    if digits.is_empty()
        || digits.len() > 3
        || !digits.bytes().all(|b| b.is_ascii_digit())
        || (digits.len() > 1 && digits.starts_with('0'))
    {
        return None;
    }
    digits.parse().ok()
}

fn reg(name: &str, prefix: &str) -> Option<RegisterIndex> {
    RegisterIndex::new(suffix(name, prefix)?)
}

fn bitreg(name: &str, prefix: &str) -> Option<BitRegisterIndex> {
    BitRegisterIndex::new(suffix(name, prefix)?)
}

fn bits_lo(bank: u128) -> u32 {
    bank as u32
}

fn bits_hi(bank: u128) -> u32 {
    (bank >> 32) as u32
}

fn set_bits(bank: &mut u128, shift: u32, v: u32) {
    *bank = (*bank & !((u32::MAX as u128) << shift)) | ((v as u128) << shift);
}

fn set_bit(bank: &mut u128, mask: u128, on: bool) {
    if on {
        *bank |= mask;
    } else {
        *bank &= !mask;
    }
}

impl OutputVar {
    /// Looks an output variable up by its wire name (exact, case-sensitive).
    pub fn from_name(name: &str) -> Option<OutputVar> {
        if let Some(s) = StdOutput::from_name(name) {
            return Some(OutputVar::Std(s));
        }
        Some(match name {
            "output_bit_registers0_to_31" => OutputVar::OutputBitRegisters0To31,
            "output_bit_registers32_to_63" => OutputVar::OutputBitRegisters32To63,
            "input_bit_registers0_to_31" => OutputVar::InputBitRegisters0To31,
            "input_bit_registers32_to_63" => OutputVar::InputBitRegisters32To63,
            _ => {
                if let Some(r) = reg(name, "output_int_register_") {
                    OutputVar::OutputIntRegister(r)
                } else if let Some(r) = reg(name, "output_double_register_") {
                    OutputVar::OutputDoubleRegister(r)
                } else if let Some(r) = bitreg(name, "output_bit_register_") {
                    OutputVar::OutputBitRegister(r)
                } else if let Some(r) = reg(name, "input_int_register_") {
                    OutputVar::InputIntRegister(r)
                } else if let Some(r) = reg(name, "input_double_register_") {
                    OutputVar::InputDoubleRegister(r)
                } else if let Some(r) = bitreg(name, "input_bit_register_") {
                    OutputVar::InputBitRegister(r)
                } else {
                    return None;
                }
            }
        })
    }

    /// The wire type.
    pub const fn data_type(self) -> DataType {
        match self {
            OutputVar::Std(s) => s.data_type(),
            OutputVar::OutputIntRegister(_) | OutputVar::InputIntRegister(_) => DataType::Int32,
            OutputVar::OutputDoubleRegister(_) | OutputVar::InputDoubleRegister(_) => {
                DataType::Double
            }
            OutputVar::OutputBitRegister(_) | OutputVar::InputBitRegister(_) => DataType::Bool,
            OutputVar::OutputBitRegisters0To31
            | OutputVar::OutputBitRegisters32To63
            | OutputVar::InputBitRegisters0To31
            | OutputVar::InputBitRegisters32To63 => DataType::Uint32,
        }
    }

    /// Reads this variable from a state as a [`Value`].
    pub fn get(self, s: &RobotState) -> Value {
        match self {
            OutputVar::Std(v) => s.get_std(v),
            OutputVar::OutputIntRegister(r) => Value::Int32(s.output_int_registers[r.idx()]),
            OutputVar::OutputDoubleRegister(r) => Value::Double(s.output_double_registers[r.idx()]),
            OutputVar::OutputBitRegister(r) => Value::Bool(s.output_bit_registers & r.mask() != 0),
            OutputVar::OutputBitRegisters0To31 => Value::Uint32(bits_lo(s.output_bit_registers)),
            OutputVar::OutputBitRegisters32To63 => Value::Uint32(bits_hi(s.output_bit_registers)),
            OutputVar::InputIntRegister(r) => Value::Int32(s.input_int_registers[r.idx()]),
            OutputVar::InputDoubleRegister(r) => Value::Double(s.input_double_registers[r.idx()]),
            OutputVar::InputBitRegister(r) => Value::Bool(s.input_bit_registers & r.mask() != 0),
            OutputVar::InputBitRegisters0To31 => Value::Uint32(bits_lo(s.input_bit_registers)),
            OutputVar::InputBitRegisters32To63 => Value::Uint32(bits_hi(s.input_bit_registers)),
        }
    }

    /// Writes this variable of a state from a [`Value`] of the right type.
    pub fn set(self, s: &mut RobotState, val: Value) -> Result<(), TypeMismatchError> {
        let mismatch = TypeMismatchError {
            expected: self.data_type(),
            got: val.data_type(),
        };
        match (self, val) {
            (OutputVar::Std(v), val) => s.set_std(v, val)?,
            (OutputVar::OutputIntRegister(r), Value::Int32(x)) => {
                s.output_int_registers[r.idx()] = x
            }
            (OutputVar::OutputDoubleRegister(r), Value::Double(x)) => {
                s.output_double_registers[r.idx()] = x
            }
            (OutputVar::OutputBitRegister(r), Value::Bool(x)) => {
                set_bit(&mut s.output_bit_registers, r.mask(), x)
            }
            (OutputVar::OutputBitRegisters0To31, Value::Uint32(x)) => {
                set_bits(&mut s.output_bit_registers, 0, x)
            }
            (OutputVar::OutputBitRegisters32To63, Value::Uint32(x)) => {
                set_bits(&mut s.output_bit_registers, 32, x)
            }
            (OutputVar::InputIntRegister(r), Value::Int32(x)) => s.input_int_registers[r.idx()] = x,
            (OutputVar::InputDoubleRegister(r), Value::Double(x)) => {
                s.input_double_registers[r.idx()] = x
            }
            (OutputVar::InputBitRegister(r), Value::Bool(x)) => {
                set_bit(&mut s.input_bit_registers, r.mask(), x)
            }
            (OutputVar::InputBitRegisters0To31, Value::Uint32(x)) => {
                set_bits(&mut s.input_bit_registers, 0, x)
            }
            (OutputVar::InputBitRegisters32To63, Value::Uint32(x)) => {
                set_bits(&mut s.input_bit_registers, 32, x)
            }
            _ => return Err(mismatch),
        }
        Ok(())
    }

    /// Decodes wire bytes (at least the type's size) into the state. The
    /// reference path: recipes use the compiled plan (plan.rs), whose tests
    /// check it against this.
    #[inline]
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) fn decode_into(self, s: &mut RobotState, b: &[u8]) -> Result<(), ValueDecodeError> {
        match self {
            OutputVar::Std(v) => return s.decode_std(v, b),
            OutputVar::OutputIntRegister(r) => s.output_int_registers[r.idx()] = be_u32(b) as i32,
            OutputVar::OutputDoubleRegister(r) => s.output_double_registers[r.idx()] = be_f64(b),
            OutputVar::OutputBitRegister(r) => {
                set_bit(&mut s.output_bit_registers, r.mask(), read_bool(b[0])?)
            }
            OutputVar::OutputBitRegisters0To31 => {
                set_bits(&mut s.output_bit_registers, 0, be_u32(b))
            }
            OutputVar::OutputBitRegisters32To63 => {
                set_bits(&mut s.output_bit_registers, 32, be_u32(b))
            }
            OutputVar::InputIntRegister(r) => s.input_int_registers[r.idx()] = be_u32(b) as i32,
            OutputVar::InputDoubleRegister(r) => s.input_double_registers[r.idx()] = be_f64(b),
            OutputVar::InputBitRegister(r) => {
                set_bit(&mut s.input_bit_registers, r.mask(), read_bool(b[0])?)
            }
            OutputVar::InputBitRegisters0To31 => set_bits(&mut s.input_bit_registers, 0, be_u32(b)),
            OutputVar::InputBitRegisters32To63 => {
                set_bits(&mut s.input_bit_registers, 32, be_u32(b))
            }
        }
        Ok(())
    }

    /// Encodes this variable into `o` (at least the type's size). Input
    /// registers are read from `inputs` (the live input state), everything
    /// else from `s`. The reference path (see `decode_into`).
    #[inline]
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) fn encode_from(self, s: &RobotState, inputs: &InputState, o: &mut [u8]) {
        let put32 = |o: &mut [u8], v: u32| o[..4].copy_from_slice(&v.to_be_bytes());
        match self {
            OutputVar::Std(v) => s.encode_std(v, o),
            OutputVar::OutputIntRegister(r) => put32(o, s.output_int_registers[r.idx()] as u32),
            OutputVar::OutputDoubleRegister(r) => {
                o[..8].copy_from_slice(&s.output_double_registers[r.idx()].to_be_bytes())
            }
            OutputVar::OutputBitRegister(r) => {
                o[0] = (s.output_bit_registers & r.mask() != 0) as u8
            }
            OutputVar::OutputBitRegisters0To31 => put32(o, bits_lo(s.output_bit_registers)),
            OutputVar::OutputBitRegisters32To63 => put32(o, bits_hi(s.output_bit_registers)),
            OutputVar::InputIntRegister(r) => put32(o, inputs.input_int_registers[r.idx()] as u32),
            OutputVar::InputDoubleRegister(r) => {
                o[..8].copy_from_slice(&inputs.input_double_registers[r.idx()].to_be_bytes())
            }
            OutputVar::InputBitRegister(r) => {
                o[0] = (inputs.input_bit_registers & r.mask() != 0) as u8
            }
            OutputVar::InputBitRegisters0To31 => put32(o, bits_lo(inputs.input_bit_registers)),
            OutputVar::InputBitRegisters32To63 => put32(o, bits_hi(inputs.input_bit_registers)),
        }
    }
}

impl fmt::Display for OutputVar {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OutputVar::Std(s) => f.write_str(s.name()),
            OutputVar::OutputIntRegister(r) => write!(f, "output_int_register_{}", r.get()),
            OutputVar::OutputDoubleRegister(r) => write!(f, "output_double_register_{}", r.get()),
            OutputVar::OutputBitRegister(r) => write!(f, "output_bit_register_{}", r.get()),
            OutputVar::OutputBitRegisters0To31 => f.write_str("output_bit_registers0_to_31"),
            OutputVar::OutputBitRegisters32To63 => f.write_str("output_bit_registers32_to_63"),
            OutputVar::InputIntRegister(r) => write!(f, "input_int_register_{}", r.get()),
            OutputVar::InputDoubleRegister(r) => write!(f, "input_double_register_{}", r.get()),
            OutputVar::InputBitRegister(r) => write!(f, "input_bit_register_{}", r.get()),
            OutputVar::InputBitRegisters0To31 => f.write_str("input_bit_registers0_to_31"),
            OutputVar::InputBitRegisters32To63 => f.write_str("input_bit_registers32_to_63"),
        }
    }
}

impl InputVar {
    /// Looks an input variable up by its wire name (exact, case-sensitive).
    pub fn from_name(name: &str) -> Option<InputVar> {
        if let Some(s) = StdInput::from_name(name) {
            return Some(InputVar::Std(s));
        }
        Some(match name {
            "input_bit_registers0_to_31" => InputVar::BitRegisters0To31,
            "input_bit_registers32_to_63" => InputVar::BitRegisters32To63,
            _ => {
                if let Some(r) = reg(name, "input_int_register_") {
                    InputVar::IntRegister(r)
                } else if let Some(r) = reg(name, "input_double_register_") {
                    InputVar::DoubleRegister(r)
                } else if let Some(r) = bitreg(name, "input_bit_register_") {
                    InputVar::BitRegister(r)
                } else {
                    return None;
                }
            }
        })
    }

    /// The wire type.
    pub const fn data_type(self) -> DataType {
        match self {
            InputVar::Std(s) => s.data_type(),
            InputVar::IntRegister(_) => DataType::Int32,
            InputVar::DoubleRegister(_) => DataType::Double,
            InputVar::BitRegister(_) => DataType::Bool,
            InputVar::BitRegisters0To31 | InputVar::BitRegisters32To63 => DataType::Uint32,
        }
    }

    /// The same variable read as an output.
    pub const fn as_output(self) -> Option<OutputVar> {
        match self {
            InputVar::IntRegister(r) => Some(OutputVar::InputIntRegister(r)),
            InputVar::DoubleRegister(r) => Some(OutputVar::InputDoubleRegister(r)),
            InputVar::BitRegister(r) => Some(OutputVar::InputBitRegister(r)),
            InputVar::BitRegisters0To31 => Some(OutputVar::InputBitRegisters0To31),
            InputVar::BitRegisters32To63 => Some(OutputVar::InputBitRegisters32To63),
            InputVar::Std(_) => None,
        }
    }

    /// Reads this variable from an input state.
    pub fn get(self, s: &InputState) -> Value {
        match self {
            InputVar::Std(v) => s.get_std(v),
            InputVar::IntRegister(r) => Value::Int32(s.input_int_registers[r.idx()]),
            InputVar::DoubleRegister(r) => Value::Double(s.input_double_registers[r.idx()]),
            InputVar::BitRegister(r) => Value::Bool(s.input_bit_registers & r.mask() != 0),
            InputVar::BitRegisters0To31 => Value::Uint32(bits_lo(s.input_bit_registers)),
            InputVar::BitRegisters32To63 => Value::Uint32(bits_hi(s.input_bit_registers)),
        }
    }

    /// Writes this variable of an input state from a [`Value`] of the right type.
    pub fn set(self, s: &mut InputState, val: Value) -> Result<(), TypeMismatchError> {
        let mismatch = TypeMismatchError {
            expected: self.data_type(),
            got: val.data_type(),
        };
        match (self, val) {
            (InputVar::Std(v), val) => s.set_std(v, val)?,
            (InputVar::IntRegister(r), Value::Int32(x)) => s.input_int_registers[r.idx()] = x,
            (InputVar::DoubleRegister(r), Value::Double(x)) => {
                s.input_double_registers[r.idx()] = x
            }
            (InputVar::BitRegister(r), Value::Bool(x)) => {
                set_bit(&mut s.input_bit_registers, r.mask(), x)
            }
            (InputVar::BitRegisters0To31, Value::Uint32(x)) => {
                set_bits(&mut s.input_bit_registers, 0, x)
            }
            (InputVar::BitRegisters32To63, Value::Uint32(x)) => {
                set_bits(&mut s.input_bit_registers, 32, x)
            }
            _ => return Err(mismatch),
        }
        Ok(())
    }

    /// Decodes wire bytes (at least the type's size) into the input state.
    #[inline]
    pub(crate) fn decode_into(self, s: &mut InputState, b: &[u8]) -> Result<(), ValueDecodeError> {
        match self {
            InputVar::Std(v) => return s.decode_std(v, b),
            InputVar::IntRegister(r) => s.input_int_registers[r.idx()] = be_u32(b) as i32,
            InputVar::DoubleRegister(r) => s.input_double_registers[r.idx()] = be_f64(b),
            InputVar::BitRegister(r) => {
                set_bit(&mut s.input_bit_registers, r.mask(), read_bool(b[0])?)
            }
            InputVar::BitRegisters0To31 => set_bits(&mut s.input_bit_registers, 0, be_u32(b)),
            InputVar::BitRegisters32To63 => set_bits(&mut s.input_bit_registers, 32, be_u32(b)),
        }
        Ok(())
    }

    /// Encodes this variable from the input state into `o`.
    #[inline]
    pub(crate) fn encode_from(self, s: &InputState, o: &mut [u8]) {
        let put32 = |o: &mut [u8], v: u32| o[..4].copy_from_slice(&v.to_be_bytes());
        match self {
            InputVar::Std(v) => s.encode_std(v, o),
            InputVar::IntRegister(r) => put32(o, s.input_int_registers[r.idx()] as u32),
            InputVar::DoubleRegister(r) => {
                o[..8].copy_from_slice(&s.input_double_registers[r.idx()].to_be_bytes())
            }
            InputVar::BitRegister(r) => o[0] = (s.input_bit_registers & r.mask() != 0) as u8,
            InputVar::BitRegisters0To31 => put32(o, bits_lo(s.input_bit_registers)),
            InputVar::BitRegisters32To63 => put32(o, bits_hi(s.input_bit_registers)),
        }
    }
}

impl fmt::Display for InputVar {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InputVar::Std(s) => f.write_str(s.name()),
            InputVar::IntRegister(r) => write!(f, "input_int_register_{}", r.get()),
            InputVar::DoubleRegister(r) => write!(f, "input_double_register_{}", r.get()),
            InputVar::BitRegister(r) => write!(f, "input_bit_register_{}", r.get()),
            InputVar::BitRegisters0To31 => f.write_str("input_bit_registers0_to_31"),
            InputVar::BitRegisters32To63 => f.write_str("input_bit_registers32_to_63"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The full output table of rtde.md, by type.
    const DOC_OUTPUTS: &[(&str, &str)] = &[
        (
            "DOUBLE",
            "actual_execution_time, actual_main_voltage, actual_momentum, actual_robot_current, actual_robot_voltage, collision_detection_ratio, euromap67_24V_current, euromap67_24V_voltage, io_current, joint_position_deviation_ratio, payload, speed_scaling, standard_analog_input0, standard_analog_input1, standard_analog_output0, standard_analog_output1, target_execution_time, target_speed_fraction, tcp_force_scalar, timestamp, tool_analog_input0, tool_analog_input1, tool_output_current, tool_temperature",
        ),
        (
            "INT32",
            "encoder0_raw, encoder1_raw, robot_mode, safety_mode, safety_status, tool_output_voltage",
        ),
        (
            "UINT32",
            "analog_io_types, euromap67_input_bits, euromap67_output_bits, input_bit_registers0_to_31, input_bit_registers32_to_63, output_bit_registers0_to_31, output_bit_registers32_to_63, robot_status_bits, runtime_state, safety_status_bits, script_control_line, tool_analog_input_types, tool_mode",
        ),
        (
            "UINT64",
            "actual_configurable_digital_input_bits, actual_configurable_digital_output_bits, actual_digital_input_bits, actual_digital_output_bits",
        ),
        (
            "UINT8",
            "tool_digital_output0_mode, tool_digital_output1_mode, tool_output_mode",
        ),
        (
            "VECTOR3D",
            "actual_tool_accelerometer, elbow_position, elbow_velocity, payload_cog",
        ),
        (
            "VECTOR6D",
            "actual_TCP_acceleration, actual_TCP_force, actual_TCP_pose, actual_TCP_speed, actual_current, actual_current_as_torque, actual_current_window, actual_joint_voltage, actual_q, actual_qd, ft_raw_wrench, joint_control_output, joint_temperatures, payload_inertia, target_TCP_acceleration, target_TCP_pose, target_TCP_speed, target_current, target_moment, target_q, target_qd, target_qdd, tcp_offset, wrench_calc_from_currents",
        ),
        ("VECTOR6INT32", "joint_mode"),
    ];

    const DOC_INPUTS: &[(&str, &str)] = &[
        (
            "DOUBLE",
            "speed_slider_fraction, standard_analog_output_0, standard_analog_output_1",
        ),
        (
            "UINT32",
            "input_bit_registers0_to_31, input_bit_registers32_to_63, speed_slider_mask",
        ),
        (
            "UINT8",
            "configurable_digital_output, configurable_digital_output_mask, standard_analog_output_mask, standard_analog_output_type, standard_digital_output, standard_digital_output_mask, tool_digital_output, tool_digital_output_mask",
        ),
        ("VECTOR6D", "external_force_torque"),
    ];

    #[test]
    fn every_documented_output_has_its_type() {
        let mut n = 0;
        for (ty, names) in DOC_OUTPUTS {
            for name in names.split(", ") {
                let v = OutputVar::from_name(name).unwrap_or_else(|| panic!("{name} missing"));
                assert_eq!(v.data_type().name(), *ty, "{name}");
                assert_eq!(v.to_string(), name);
                n += 1;
            }
        }
        // every standard output is in the doc table
        assert_eq!(n, STD_OUTPUTS.len() + 4);
    }

    #[test]
    fn every_documented_input_has_its_type() {
        let mut n = 0;
        for (ty, names) in DOC_INPUTS {
            for name in names.split(", ") {
                let v = InputVar::from_name(name).unwrap_or_else(|| panic!("{name} missing"));
                assert_eq!(v.data_type().name(), *ty, "{name}");
                assert_eq!(v.to_string(), name);
                n += 1;
            }
        }
        assert_eq!(n, STD_INPUTS.len() + 2);
    }

    #[test]
    fn register_families_and_their_bounds() {
        for n in 0..48u8 {
            for (p, t) in [
                ("output_int_register_", DataType::Int32),
                ("output_double_register_", DataType::Double),
                ("input_int_register_", DataType::Int32),
                ("input_double_register_", DataType::Double),
            ] {
                let name = format!("{p}{n}");
                let v = OutputVar::from_name(&name).unwrap();
                assert_eq!(v.data_type(), t);
                assert_eq!(v.to_string(), name);
            }
            assert!(InputVar::from_name(&format!("input_int_register_{n}")).is_some());
            assert!(InputVar::from_name(&format!("input_double_register_{n}")).is_some());
            assert!(OutputVar::from_name(&format!("output_bit_register_{n}")).is_none());
        }
        for n in 64..128u8 {
            let v = OutputVar::from_name(&format!("output_bit_register_{n}")).unwrap();
            assert_eq!(v.data_type(), DataType::Bool);
            let i = InputVar::from_name(&format!("input_bit_register_{n}")).unwrap();
            assert_eq!(i.data_type(), DataType::Bool);
            assert_eq!(i.to_string(), format!("input_bit_register_{n}"));
        }
        for bad in [
            "output_int_register_48",
            "output_int_register_",
            "output_int_register_07",
            "output_int_register_+7",
            "output_int_register_255",
            "output_int_register_1000",
            "output_bit_register_128",
            "output_bit_register_63",
            "Timestamp",
            "timestamp ",
            "",
        ] {
            assert_eq!(OutputVar::from_name(bad), None, "{bad}");
        }
        // outputs are not inputs
        assert_eq!(InputVar::from_name("output_int_register_24"), None);
        assert_eq!(InputVar::from_name("actual_q"), None);
    }

    #[test]
    fn bit_views_share_one_bank() {
        let mut s = RobotState::default();
        OutputVar::from_name("output_bit_register_64")
            .unwrap()
            .set(&mut s, Value::Bool(true))
            .unwrap();
        OutputVar::OutputBitRegisters32To63
            .set(&mut s, Value::Uint32(0x8000_0001))
            .unwrap();
        assert_eq!(s.output_bit_registers, (1 << 64) | (1 << 63) | (1 << 32));
        assert_eq!(OutputVar::OutputBitRegisters0To31.get(&s), Value::Uint32(0));
        let mut i = InputState::default();
        InputVar::BitRegisters0To31
            .set(&mut i, Value::Uint32(5))
            .unwrap();
        assert_eq!(i.input_bit_registers, 5);
        assert!(
            InputVar::BitRegisters0To31
                .set(&mut i, Value::Double(1.0))
                .is_err()
        );
    }
}
