//! The servo contract of `robot-contract.md`: the register map between the
//! PC and the robot program, and the URScript program itself.
//!
//! The controller uploads [`SCRIPT`] (or [`ScriptParams::render`]) to port
//! 30002 and writes the input registers; the simulator recognises the
//! [`HEADER`] line and emulates the program on the same registers. Neither
//! depends on the other: both depend on this module.
//!
//! | register | direction | constant |
//! |---|---|---|
//! | input_double 24–29 | PC → robot | [`TARGET_POSE`] (x y z rx ry rz) |
//! | input_double 30 | PC → robot | [`GRIPPER_TARGET`] (m, 0 … 0.05) |
//! | input_double 31–36 | PC → robot | [`HOME_Q`] (rad) |
//! | input_double 37 | PC → robot | [`TRACK_MAX`] (m) |
//! | input_double 38 | PC → robot | [`CONTROL_RATE`] (Hz; lockstep simulator) |
//! | input_double 39 | PC → robot | [`FORCE_LIMIT`] (N; ≤ 0 off) |
//! | input_int 24 | PC → robot | [`PC_HEARTBEAT`] (watchdog, ≥ 50 Hz robot time) |
//! | input_int 25 | PC → robot | [`MODE`] ([`Mode`]) |
//! | input_int 26 | PC → robot | [`COMMAND_SEQ`] |
//! | input_int 27 | PC → robot | [`CONTROLLER_TICK`] (lockstep) |
//! | output_int 24 | robot → PC | [`PROGRAM_HEARTBEAT`] |
//! | output_int 25 | robot → PC | [`PROGRAM_STATE`] ([`ProgramState`]) |
//! | output_int 26 | robot → PC | [`ACCEPTED_SEQ`] |
//! | output_int 27 | robot → PC | [`FORCE_LIMITED`] (cycles the force limit acted) |
//! | output_double 24 | robot → PC | [`GRIPPER_MEASURED`] (m) |
//! | output_double 25 | simulator → PC | [`LOCKSTEP_RATE`] (Hz; 0 on a robot) |
//!
//! # What the program does (what a simulator must emulate)
//! At start: `set_tcp(p[0,0,tcp_length,0,0,0])`, arm
//! `rtde_set_watchdog("input_int_register_24", 10, "stop")` (the program
//! stops if no input package writing input_int_register_24 arrives for
//! 0.1 s — a simulator can check the server's
//! `IoState::int_register_write_ns[24]` against its clock), write
//! heartbeat 0, state 0 (idle), accepted seq 0, gripper 0.0. Then one cycle
//! per 2 ms:
//! 1. heartbeat += 1 → output_int 24 (wraps to 1 after 2·10⁹);
//! 2. if input_int 26 (seq) ≠ last accepted and input_int 25 ∈ 0..=3:
//!    accept the mode, clear a fault, echo seq → output_int 26 (an invalid
//!    mode is not accepted and not echoed);
//! 3. by mode:
//!    - 3 stop: leave the loop, `stopj`, state 0, program ends;
//!    - faulted: state 5, hold (a fault clears only with a new command);
//!    - 1 servo: target = input_double 24..29; if the TCP-position distance
//!      to `get_actual_tcp_pose()` exceeds `track_max` (input_double 37,
//!      negative = 0) the position is pulled back onto the sphere of radius
//!      `track_max` around the measured position (orientation kept);
//!      the force limit (input_double 39, N; ≤ 0 off): f =
//!      `S2S_FORCE_SIGN · get_tcp_force()[0:3]` (the force the
//!      environment exerts on the tool, base frame), F = |f|; above
//!      `S2S_FORCE_DEADBAND · limit` the part of the step (target −
//!      measured) that points into the contact, `into = −(target −
//!      measured) · f/F`, is capped at
//!      `clamp(S2S_FORCE_COMPLIANCE · (limit − F), −track_max, track_max)`
//!      (a retreat once F is past the limit) by moving the target along
//!      f/F; each cycle the cap moved the target, output_int 27 += 1;
//!      `get_inverse_kin(target, qnear=actual q)`; no solution → fault
//!      (state 5, `stopj`); else state 2 and
//!      `servoj(q, t=0.002, lookahead_time, gain)`;
//!    - 2 home: per cycle each joint moves toward input_double 31..36 by at
//!      most `home_speed · 0.002` rad from the *target* joint positions
//!      (servoj); state 4 once every joint is within 1e-3 rad, else 3;
//!    - 0 hold (after a first command): `stopj` on entering, then state 1;
//!    - no command yet: state 0.
//!
//! A gripper thread (every 20 ms) maps input_double 30 (clamped to
//! 0 … 0.05 m) to `SET POS round((0.05 − opening)/0.05 · 255)` on the Hand-E
//! URCap socket (127.0.0.1:63352) and writes `GET POS` back as an opening
//! `0.05 · (255 − pos)/255` → output_double 24.
//!
//! ```
//! use s2s_rtde::servo_contract::{self as sc, Mode};
//! use s2s_rtde::InputState;
//! let mut inputs = InputState::default();
//! sc::TARGET_POSE[2].set(&mut inputs, 0.25);
//! sc::MODE.set(&mut inputs, Mode::Servo as i32);
//! assert_eq!(inputs.input_double_registers[26], 0.25);
//! assert_eq!(sc::script_version(sc::SCRIPT), Some(sc::VERSION));
//! ```

use crate::vars::{InputState, InputVar, OutputVar, RegisterIndex, RobotState};

/// The contract version (`# s2s-servo v2`: v1 + the force limit).
pub const VERSION: u32 = 2;
/// The first line of the program.
pub const HEADER: &str = "# s2s-servo v2";
/// The URScript robot program, as uploaded to port 30002.
pub const SCRIPT: &str = include_str!("s2s-servo.script");

/// The contract version named by a program's first line (`# s2s-servo v<N>`),
/// or `None` if the text is no s2s-servo program.
pub fn script_version(text: &str) -> Option<u32> {
    let first = text.lines().next()?.trim();
    first.strip_prefix("# s2s-servo v")?.trim().parse().ok()
}

/// An `input_double_register_N` of the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputDoubleReg {
    /// Register number.
    pub index: u8,
    /// Wire name, for recipes.
    pub name: &'static str,
}

/// An `input_int_register_N` of the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputIntReg {
    /// Register number.
    pub index: u8,
    /// Wire name, for recipes.
    pub name: &'static str,
}

/// An `output_int_register_N` of the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputIntReg {
    /// Register number.
    pub index: u8,
    /// Wire name, for recipes.
    pub name: &'static str,
}

/// An `output_double_register_N` of the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputDoubleReg {
    /// Register number.
    pub index: u8,
    /// Wire name, for recipes.
    pub name: &'static str,
}

fn ri(index: u8) -> RegisterIndex {
    // Every contract register is in 24..47 (checked by a unit test).
    RegisterIndex::saturating(index)
}

impl InputDoubleReg {
    /// The variable, for recipes.
    pub fn var(self) -> InputVar {
        InputVar::DoubleRegister(ri(self.index))
    }
    /// Reads it from an input state (PC side / simulator side).
    pub fn get(self, s: &InputState) -> f64 {
        s.input_double_registers[self.index as usize % 48]
    }
    /// Writes it into an input state.
    pub fn set(self, s: &mut InputState, v: f64) {
        s.input_double_registers[self.index as usize % 48] = v;
    }
}

impl InputIntReg {
    /// The variable, for recipes.
    pub fn var(self) -> InputVar {
        InputVar::IntRegister(ri(self.index))
    }
    /// Reads it from an input state.
    pub fn get(self, s: &InputState) -> i32 {
        s.input_int_registers[self.index as usize % 48]
    }
    /// Writes it into an input state.
    pub fn set(self, s: &mut InputState, v: i32) {
        s.input_int_registers[self.index as usize % 48] = v;
    }
}

impl OutputIntReg {
    /// The variable, for recipes.
    pub fn var(self) -> OutputVar {
        OutputVar::OutputIntRegister(ri(self.index))
    }
    /// Reads it from a robot state (PC side).
    pub fn get(self, s: &RobotState) -> i32 {
        s.output_int_registers[self.index as usize % 48]
    }
    /// Writes it into a robot state (simulator side).
    pub fn set(self, s: &mut RobotState, v: i32) {
        s.output_int_registers[self.index as usize % 48] = v;
    }
}

impl OutputDoubleReg {
    /// The variable, for recipes.
    pub fn var(self) -> OutputVar {
        OutputVar::OutputDoubleRegister(ri(self.index))
    }
    /// Reads it from a robot state.
    pub fn get(self, s: &RobotState) -> f64 {
        s.output_double_registers[self.index as usize % 48]
    }
    /// Writes it into a robot state.
    pub fn set(self, s: &mut RobotState, v: f64) {
        s.output_double_registers[self.index as usize % 48] = v;
    }
}

macro_rules! idr {
    ($n:literal) => {
        InputDoubleReg {
            index: $n,
            name: concat!("input_double_register_", $n),
        }
    };
}
macro_rules! iir {
    ($n:literal) => {
        InputIntReg {
            index: $n,
            name: concat!("input_int_register_", $n),
        }
    };
}

/// input_double 24–29: target TCP pose x, y, z (m), rx, ry, rz (rotation vector).
pub const TARGET_POSE: [InputDoubleReg; 6] =
    [idr!(24), idr!(25), idr!(26), idr!(27), idr!(28), idr!(29)];
/// input_double 30: gripper target opening, m (0 … 0.05).
pub const GRIPPER_TARGET: InputDoubleReg = idr!(30);
/// input_double 31–36: home joint configuration, rad.
pub const HOME_Q: [InputDoubleReg; 6] =
    [idr!(31), idr!(32), idr!(33), idr!(34), idr!(35), idr!(36)];
/// input_double 37: `track_max`, the bound on |target − measured TCP| (m)
/// applied by the program at servo rate.
pub const TRACK_MAX: InputDoubleReg = idr!(37);
/// input_double 38: the controller's tick rate, Hz. A lockstep simulator
/// advances one period of `1/rate` robot time per tick (and refuses a rate
/// that contradicts its own `--lockstep-rate`); a robot ignores it.
pub const CONTROL_RATE: InputDoubleReg = idr!(38);
/// input_double 39: the contact-force limit, N (≤ 0: off). In servo mode
/// the program keeps the target from pushing further into a contact whose
/// measured force nears it, and pulls it back past it (see the module
/// docs), so the robot's protective stop (150 N) is never reached by
/// allowed motion.
pub const FORCE_LIMIT: InputDoubleReg = idr!(39);
/// input_int 24: PC heartbeat counter; the program's watchdog stops the arm
/// when it goes stale.
pub const PC_HEARTBEAT: InputIntReg = iir!(24);
/// input_int 25: mode ([`Mode`]).
pub const MODE: InputIntReg = iir!(25);
/// input_int 26: command sequence number; a mode change counts once echoed
/// in [`ACCEPTED_SEQ`].
pub const COMMAND_SEQ: InputIntReg = iir!(26);
/// input_int 27: the controller's tick counter (lockstep simulation).
pub const CONTROLLER_TICK: InputIntReg = iir!(27);
/// output_int 24: program heartbeat, +1 every program cycle.
pub const PROGRAM_HEARTBEAT: OutputIntReg = OutputIntReg {
    index: 24,
    name: "output_int_register_24",
};
/// output_int 25: program state ([`ProgramState`]).
pub const PROGRAM_STATE: OutputIntReg = OutputIntReg {
    index: 25,
    name: "output_int_register_25",
};
/// output_int 26: last accepted command sequence number.
pub const ACCEPTED_SEQ: OutputIntReg = OutputIntReg {
    index: 26,
    name: "output_int_register_26",
};
/// output_int 27: program cycles in which the force limit moved the servo
/// target back (counts from 0 at program start, wraps to 1 after 2·10⁹).
/// The controller flags `FORCE_LIMITED` on a tick when it changed.
pub const FORCE_LIMITED: OutputIntReg = OutputIntReg {
    index: 27,
    name: "output_int_register_27",
};
/// output_double 24: gripper measured opening, m.
pub const GRIPPER_MEASURED: OutputDoubleReg = OutputDoubleReg {
    index: 24,
    name: "output_double_register_24",
};

/// output_double 25: a lockstep simulator's control rate, Hz (0: none
/// fixed — it takes the controller's [`CONTROL_RATE`]; always 0 on a
/// robot). The controller refuses a non-zero one that is not its own.
pub const LOCKSTEP_RATE: OutputDoubleReg = OutputDoubleReg {
    index: 25,
    name: "output_double_register_25",
};

/// The watchdog frequency the program arms on [`PC_HEARTBEAT`] (Hz).
pub const WATCHDOG_HZ: f64 = 10.0;
/// The rate at which the PC must send its heartbeat, in robot time (Hz).
pub const PC_HEARTBEAT_MIN_HZ: f64 = 50.0;
/// Gripper opening range, m.
pub const GRIPPER_RANGE: (f64, f64) = (0.0, 0.05);
/// servoj period of the program (s): the robot's control cycle, and the
/// simulator's physics step.
pub const SERVO_T: f64 = 0.002;

/// Lockstep: the robot cycle after which control period `k` ends (and the
/// simulator waits for the next tick) at a control rate of `rate_hz`:
/// `⌈k / (rate_hz · SERVO_T)⌉` (66 or 67 cycles a period at 7.5 Hz). The
/// one formula of the simulator's period grid and the controller's
/// deadlines.
pub fn lockstep_period_end_cycle(k: u64, rate_hz: f64) -> u64 {
    ((k as f64) / rate_hz / SERVO_T - 1e-9).ceil() as u64
}

/// Lockstep: the robot time (ns) at which control period `k` ends.
pub fn lockstep_period_end_ns(k: u64, rate_hz: f64) -> u64 {
    (lockstep_period_end_cycle(k, rate_hz) as f64 * SERVO_T * 1e9).round() as u64
}

/// Every input register the PC writes, in one recipe (20 fields).
pub const COMMAND_INPUTS: [&str; 20] = [
    TARGET_POSE[0].name,
    TARGET_POSE[1].name,
    TARGET_POSE[2].name,
    TARGET_POSE[3].name,
    TARGET_POSE[4].name,
    TARGET_POSE[5].name,
    GRIPPER_TARGET.name,
    HOME_Q[0].name,
    HOME_Q[1].name,
    HOME_Q[2].name,
    HOME_Q[3].name,
    HOME_Q[4].name,
    HOME_Q[5].name,
    TRACK_MAX.name,
    PC_HEARTBEAT.name,
    MODE.name,
    COMMAND_SEQ.name,
    CONTROLLER_TICK.name,
    CONTROL_RATE.name,
    FORCE_LIMIT.name,
];

/// The program's output registers, for an output recipe.
pub const STATUS_OUTPUTS: [&str; 6] = [
    PROGRAM_HEARTBEAT.name,
    PROGRAM_STATE.name,
    ACCEPTED_SEQ.name,
    FORCE_LIMITED.name,
    GRIPPER_MEASURED.name,
    LOCKSTEP_RATE.name,
];

/// input_int 25: what the program should do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(i32)]
pub enum Mode {
    /// 0: stay where you are.
    #[default]
    Hold = 0,
    /// 1: servo to the target pose (step bounded by `track_max`).
    Servo = 1,
    /// 2: joint move to the home configuration.
    MoveHome = 2,
    /// 3: stop the program.
    StopProgram = 3,
}

impl TryFrom<i32> for Mode {
    type Error = i32;
    fn try_from(v: i32) -> Result<Self, i32> {
        Ok(match v {
            0 => Mode::Hold,
            1 => Mode::Servo,
            2 => Mode::MoveHome,
            3 => Mode::StopProgram,
            other => return Err(other),
        })
    }
}

/// output_int 25: what the program is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(i32)]
pub enum ProgramState {
    /// 0: started, no command yet (or stopped).
    Idle = 0,
    /// 1: holding position.
    Holding = 1,
    /// 2: servoing to the target.
    Servoing = 2,
    /// 3: moving home.
    MovingHome = 3,
    /// 4: at home.
    AtHome = 4,
    /// 5: fault (e.g. no IK solution); holds until a new command.
    Fault = 5,
}

impl TryFrom<i32> for ProgramState {
    type Error = i32;
    fn try_from(v: i32) -> Result<Self, i32> {
        Ok(match v {
            0 => ProgramState::Idle,
            1 => ProgramState::Holding,
            2 => ProgramState::Servoing,
            3 => ProgramState::MovingHome,
            4 => ProgramState::AtHome,
            5 => ProgramState::Fault,
            other => return Err(other),
        })
    }
}

/// The program's tunable parameters (the `global S2S_*` lines of [`SCRIPT`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptParams {
    /// TCP offset along the flange z axis, m (Hand-E ≈ 0.15).
    pub tcp_length: f64,
    /// servoj lookahead time, s (0.03 … 0.2).
    pub lookahead: f64,
    /// servoj gain (100 … 2000).
    pub gain: f64,
    /// Joint speed of the home move, rad/s.
    pub home_speed: f64,
    /// Deceleration of hold/stop, rad/s².
    pub hold_decel: f64,
    /// Force limit's compliance: how far the target may lie into a contact
    /// per newton below the limit, m/N (≈ 1 / the arm's Cartesian
    /// stiffness in contact).
    pub force_compliance: f64,
    /// The force limit acts above this fraction of the limit (the sensor's
    /// noise floor), 0 … 0.9.
    pub force_deadband: f64,
    /// +1 when `get_tcp_force()` reads the force the environment exerts on
    /// the tool (pressing the tool down reads +z), −1 for the opposite
    /// convention. Check on the rig at commissioning.
    pub force_sign: f64,
}

impl Default for ScriptParams {
    fn default() -> Self {
        ScriptParams {
            tcp_length: 0.15,
            lookahead: 0.1,
            gain: 300.0,
            home_speed: 0.5,
            hold_decel: 3.0,
            force_compliance: 1e-4,
            force_deadband: 0.1,
            force_sign: 1.0,
        }
    }
}

/// A parameter out of the range the robot accepts.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("script parameter {name} = {value} is outside {min} … {max}")]
pub struct ScriptRenderError {
    /// The parameter.
    pub name: &'static str,
    /// Its value.
    pub value: f64,
    /// Lowest allowed.
    pub min: f64,
    /// Highest allowed.
    pub max: f64,
}

impl ScriptParams {
    /// The program text with these parameters.
    pub fn render(&self) -> Result<String, ScriptRenderError> {
        let checks: [(&'static str, f64, f64, f64); 8] = [
            ("tcp_length", self.tcp_length, 0.0, 0.5),
            ("lookahead", self.lookahead, 0.03, 0.2),
            ("gain", self.gain, 100.0, 2000.0),
            ("home_speed", self.home_speed, 0.01, 3.0),
            ("hold_decel", self.hold_decel, 0.1, 20.0),
            ("force_compliance", self.force_compliance, 1e-6, 1e-2),
            ("force_deadband", self.force_deadband, 0.0, 0.9),
            ("force_sign", self.force_sign.abs(), 1.0, 1.0),
        ];
        for (name, value, min, max) in checks {
            if !(value >= min && value <= max) {
                return Err(ScriptRenderError {
                    name,
                    value,
                    min,
                    max,
                });
            }
        }
        let mut out = String::with_capacity(SCRIPT.len() + 64);
        for line in SCRIPT.lines() {
            let replaced = match line.trim_start().split(" = ").next() {
                Some("global S2S_TCP_LENGTH") => Some(("S2S_TCP_LENGTH", self.tcp_length)),
                Some("global S2S_LOOKAHEAD") => Some(("S2S_LOOKAHEAD", self.lookahead)),
                Some("global S2S_GAIN") => Some(("S2S_GAIN", self.gain)),
                Some("global S2S_HOME_SPEED") => Some(("S2S_HOME_SPEED", self.home_speed)),
                Some("global S2S_HOLD_DECEL") => Some(("S2S_HOLD_DECEL", self.hold_decel)),
                Some("global S2S_FORCE_COMPLIANCE") => {
                    Some(("S2S_FORCE_COMPLIANCE", self.force_compliance))
                }
                Some("global S2S_FORCE_DEADBAND") => {
                    Some(("S2S_FORCE_DEADBAND", self.force_deadband))
                }
                Some("global S2S_FORCE_SIGN") => Some(("S2S_FORCE_SIGN", self.force_sign)),
                _ => None,
            };
            match replaced {
                Some((name, v)) => out.push_str(&format!("  global {name} = {v:?}")),
                None => out.push_str(line),
            }
            out.push('\n');
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn script_has_header_and_contract() {
        assert!(SCRIPT.starts_with(HEADER));
        assert_eq!(script_version(SCRIPT), Some(2));
        assert_eq!(script_version("def x():\nend"), None);
        for needle in [
            "rtde_set_watchdog(\"input_int_register_24\"",
            "get_inverse_kin(",
            "servoj(",
            "set_tcp(",
            "get_actual_tcp_pose()",
            "write_output_integer_register(24",
            "write_output_integer_register(25",
            "write_output_integer_register(26",
            "write_output_float_register(24",
            "read_input_float_reg(30)",
            "read_input_float_reg(37)",
            "read_input_float_reg(39)",
            "get_tcp_force()",
            "write_output_integer_register(27",
            "read_input_integer_reg(25)",
            "read_input_integer_reg(26)",
        ] {
            assert!(SCRIPT.contains(needle), "{needle}");
        }
        // every def/thread/if/while is closed (a cheap structural check)
        let opens = SCRIPT
            .lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .filter(|l| {
                l.starts_with("def ")
                    || l.starts_with("thread ")
                    || l.starts_with("if ")
                    || l.starts_with("while ")
            })
            .count();
        let ends = SCRIPT.lines().filter(|l| l.trim() == "end").count();
        assert_eq!(opens, ends);
    }

    #[test]
    fn lockstep_periods_end_on_whole_robot_cycles() {
        // 7.5 Hz: 66 or 67 cycles of 2 ms a period, 200 cycles per 3.
        let ends: Vec<u64> = (0..4).map(|k| lockstep_period_end_cycle(k, 7.5)).collect();
        assert_eq!(ends, [0, 67, 134, 200]);
        assert_eq!(lockstep_period_end_ns(3, 7.5), 400_000_000);
        // 10 Hz: exactly 50 cycles.
        assert_eq!(lockstep_period_end_cycle(7, 10.0), 350);
    }

    #[test]
    fn registers_match_their_names() {
        for r in
            TARGET_POSE
                .iter()
                .chain(&HOME_Q)
                .chain([&GRIPPER_TARGET, &TRACK_MAX, &CONTROL_RATE])
        {
            assert_eq!(r.var().to_string(), r.name);
            assert!((24..48).contains(&r.index));
        }
        for r in [PC_HEARTBEAT, MODE, COMMAND_SEQ, CONTROLLER_TICK] {
            assert_eq!(r.var().to_string(), r.name);
        }
        for r in [PROGRAM_HEARTBEAT, PROGRAM_STATE, ACCEPTED_SEQ] {
            assert_eq!(r.var().to_string(), r.name);
        }
        assert_eq!(GRIPPER_MEASURED.var().to_string(), GRIPPER_MEASURED.name);
        assert_eq!(LOCKSTEP_RATE.var().to_string(), LOCKSTEP_RATE.name);
        for n in COMMAND_INPUTS.iter() {
            assert!(InputVar::from_name(n).is_some());
        }
        for n in STATUS_OUTPUTS.iter() {
            assert!(OutputVar::from_name(n).is_some());
        }
    }

    #[test]
    fn render_rewrites_parameters_only() {
        let p = ScriptParams {
            gain: 500.0,
            ..Default::default()
        };
        let s = p.render().unwrap();
        assert!(s.starts_with(HEADER));
        assert!(s.contains("  global S2S_GAIN = 500.0\n"));
        assert_eq!(s.lines().count(), SCRIPT.lines().count());
        assert!(
            ScriptParams {
                lookahead: 1.0,
                ..Default::default()
            }
            .render()
            .is_err()
        );
    }
}
