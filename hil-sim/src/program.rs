//! Emulation of the servo robot program (`# s2s-servo v2`,
//! `s2s_rtde::servo_contract::SCRIPT`) and its register semantics.
//!
//! The script port hands the program text to [`ServoProgram::parse`]; the
//! simulator then runs [`ServoProgram::cycle`] once per 2 ms, as the real
//! program's `while True:` loop does on the controller. The logic mirrors
//! the script line by line: a command is accepted when its sequence number
//! changes (mode 0–3), echoed in output_int 26; hold = `stopj`, servo = bound
//! to `track_max`, the force limit + IK + `servoj`, home = per-joint rate-limited `servoj`
//! from the target joints, mode 3 ends the program. The watchdog
//! (`rtde_set_watchdog("input_int_register_24", S2S_WATCHDOG_HZ, "stop")`)
//! stops the program when input_int 24 stops changing.

use crate::state::Registers;
use s2s_rtde::servo_contract as sc;
pub use s2s_rtde::servo_contract::{Mode, ProgramState};

/// Register numbers of the servo contract (from `s2s_rtde::servo_contract`).
pub mod reg {
    use s2s_rtde::servo_contract as sc;
    /// input_double 24–26 target position, 27–29 rotation vector.
    pub const IN_TARGET: usize = sc::TARGET_POSE[0].index as usize;
    /// input_double 30: gripper opening (m).
    pub const IN_GRIPPER: usize = sc::GRIPPER_TARGET.index as usize;
    /// input_double 31–36: home joints.
    pub const IN_HOME: usize = sc::HOME_Q[0].index as usize;
    /// input_double 37: track_max.
    pub const IN_TRACK_MAX: usize = sc::TRACK_MAX.index as usize;
    /// input_double 39: force limit (N).
    pub const IN_FORCE_LIMIT: usize = sc::FORCE_LIMIT.index as usize;
    /// input_int 24: PC heartbeat.
    pub const IN_HEARTBEAT: usize = sc::PC_HEARTBEAT.index as usize;
    /// input_int 25: mode.
    pub const IN_MODE: usize = sc::MODE.index as usize;
    /// input_int 26: command sequence number.
    pub const IN_SEQ: usize = sc::COMMAND_SEQ.index as usize;
    /// input_int 27: controller tick (lockstep).
    pub const IN_TICK: usize = sc::CONTROLLER_TICK.index as usize;
    /// output_int 24: program heartbeat.
    pub const OUT_HEARTBEAT: usize = sc::PROGRAM_HEARTBEAT.index as usize;
    /// output_int 25: program state.
    pub const OUT_STATE: usize = sc::PROGRAM_STATE.index as usize;
    /// output_int 26: accepted sequence number.
    pub const OUT_SEQ: usize = sc::ACCEPTED_SEQ.index as usize;
    /// output_int 27: cycles the force limit acted.
    pub const OUT_FORCE_LIMITED: usize = sc::FORCE_LIMITED.index as usize;
    /// output_double 24: gripper opening.
    pub const OUT_GRIPPER: usize = sc::GRIPPER_MEASURED.index as usize;
}

/// Why a program text was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProgramParseError {
    /// Not the servo program.
    #[error(
        "refused: this simulator only runs the s2s servo program (first line `# s2s-servo v2`); got first line {0:?}"
    )]
    NotServoProgram(String),
    /// A servo program of another version.
    #[error("refused: servo program version {0} is not emulated (this simulator emulates v2)")]
    Version(u32),
}

/// What the program asks the motion layer for this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Nothing new (keep the current motion).
    None,
    /// `stopj(decel)`: decelerate and hold.
    Stop,
    /// Servo towards a target (bound, IK, servoj).
    Servo {
        /// Target TCP pose.
        pose: [f64; 6],
        /// Bound on target − measured distance.
        track_max: f64,
        /// Contact-force limit, N (≤ 0: off).
        force_limit: f64,
    },
    /// servoj to a joint configuration (home move step).
    ServoJoints([f64; 6]),
    /// The program ended (mode 3).
    Exit,
    /// The watchdog fired: the program stopped.
    WatchdogStop,
}

/// The emulated servo program.
#[derive(Debug, Clone)]
pub struct ServoProgram {
    /// `S2S_TCP_LENGTH` (m).
    pub tcp_length: f64,
    /// `S2S_LOOKAHEAD` (s).
    pub lookahead: f64,
    /// `S2S_GAIN`.
    pub gain: f64,
    /// `S2S_HOME_SPEED` (rad/s).
    pub home_speed: f64,
    /// `S2S_HOLD_DECEL` (rad/s²).
    pub hold_decel: f64,
    /// `S2S_WATCHDOG_HZ`.
    pub watchdog_hz: f64,
    /// `S2S_FORCE_COMPLIANCE` (m/N).
    pub force_compliance: f64,
    /// `S2S_FORCE_DEADBAND` (fraction of the limit).
    pub force_deadband: f64,
    /// `S2S_FORCE_SIGN`.
    pub force_sign: f64,
    /// When false the watchdog is judged by [`ServoProgram::feed_tick`]
    /// (lockstep) instead of robot time.
    pub watchdog_in_robot_time: bool,
    running: bool,
    mode: i32,
    accepted_seq: i32,
    faulted: bool,
    state: ProgramState,
    heartbeat: i32,
    last_pc_heartbeat: i32,
    last_pc_heartbeat_t: f64,
    tick_heartbeat: i32,
    /// Cycles the force limit acted (output_int 27).
    force_limited: i32,
    /// The speed slider in effect (0…1): scales the home move's speed.
    speed_fraction: f64,
}

/// Value of a `  global NAME = value` parameter line.
fn global_param(text: &str, name: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        let rest = l
            .trim()
            .strip_prefix("global ")?
            .trim_start()
            .strip_prefix(name)?;
        rest.trim_start().strip_prefix('=')?.trim().parse().ok()
    })
}

impl ServoProgram {
    /// Recognises the servo program; refuses anything else.
    pub fn parse(text: &str) -> Result<Self, ProgramParseError> {
        let text = text.trim_start();
        let Some(version) = sc::script_version(text) else {
            let first = text.lines().next().unwrap_or("");
            return Err(ProgramParseError::NotServoProgram(
                first.chars().take(80).collect(),
            ));
        };
        if version != sc::VERSION {
            return Err(ProgramParseError::Version(version));
        }
        let d = sc::ScriptParams::default();
        Ok(Self {
            tcp_length: global_param(text, "S2S_TCP_LENGTH").unwrap_or(d.tcp_length),
            lookahead: global_param(text, "S2S_LOOKAHEAD").unwrap_or(d.lookahead),
            gain: global_param(text, "S2S_GAIN").unwrap_or(d.gain),
            home_speed: global_param(text, "S2S_HOME_SPEED").unwrap_or(d.home_speed),
            hold_decel: global_param(text, "S2S_HOLD_DECEL").unwrap_or(d.hold_decel),
            watchdog_hz: global_param(text, "S2S_WATCHDOG_HZ").unwrap_or(sc::WATCHDOG_HZ),
            force_compliance: global_param(text, "S2S_FORCE_COMPLIANCE")
                .unwrap_or(d.force_compliance),
            force_deadband: global_param(text, "S2S_FORCE_DEADBAND").unwrap_or(d.force_deadband),
            force_sign: global_param(text, "S2S_FORCE_SIGN").unwrap_or(d.force_sign),
            watchdog_in_robot_time: true,
            running: false,
            mode: 0,
            accepted_seq: 0,
            faulted: false,
            state: ProgramState::Idle,
            heartbeat: 0,
            last_pc_heartbeat: 0,
            last_pc_heartbeat_t: 0.0,
            tick_heartbeat: 0,
            force_limited: 0,
            speed_fraction: 1.0,
        })
    }

    /// The speed slider fraction (0…1) the next cycles run at: on a UR
    /// it scales the program's motion speed.
    pub fn set_speed_fraction(&mut self, f: f64) {
        self.speed_fraction = f;
    }

    /// Resumes after a pause at robot time `t`: the watchdog, suspended
    /// with the program, counts from now.
    pub fn resume(&mut self, t: f64) {
        self.last_pc_heartbeat_t = t;
    }

    /// Whether the program runs.
    pub fn running(&self) -> bool {
        self.running
    }

    /// The program state it last wrote (output_int 25).
    pub fn state(&self) -> ProgramState {
        self.state
    }

    /// Starts (or restarts) the program at robot time `t`: the script's
    /// globals start from scratch.
    pub fn start(&mut self, t: f64, inputs: &Registers, outputs: &mut Registers) {
        self.running = true;
        self.mode = 0;
        self.accepted_seq = 0;
        self.faulted = false;
        self.state = ProgramState::Idle;
        self.heartbeat = 0;
        self.last_pc_heartbeat = inputs.int[reg::IN_HEARTBEAT];
        self.last_pc_heartbeat_t = t;
        self.tick_heartbeat = self.last_pc_heartbeat;
        self.force_limited = 0;
        outputs.int[reg::OUT_HEARTBEAT] = 0;
        outputs.int[reg::OUT_FORCE_LIMITED] = 0;
        outputs.int[reg::OUT_STATE] = ProgramState::Idle as i32;
        outputs.int[reg::OUT_SEQ] = 0;
    }

    /// Stops the program; `state` is what output_int 25 is left at.
    pub fn stop(&mut self, state: ProgramState, outputs: &mut Registers) {
        self.running = false;
        self.state = state;
        outputs.int[reg::OUT_STATE] = state as i32;
    }

    /// Lockstep watchdog: called when the controller's tick moved on; the
    /// PC heartbeat must have changed since the previous tick.
    pub fn feed_tick(&mut self, inputs: &Registers, outputs: &mut Registers) -> bool {
        if !self.running {
            return true;
        }
        let hb = inputs.int[reg::IN_HEARTBEAT];
        let alive = hb != self.tick_heartbeat;
        self.tick_heartbeat = hb;
        if !alive {
            self.stop(ProgramState::Fault, outputs);
        }
        alive
    }

    /// One program cycle. `q_target` is `get_target_joint_positions()`.
    pub fn cycle(
        &mut self,
        t: f64,
        inputs: &Registers,
        outputs: &mut Registers,
        q_target: &[f64; 6],
    ) -> Command {
        if !self.running {
            return Command::None;
        }
        let hb = inputs.int[reg::IN_HEARTBEAT];
        if hb != self.last_pc_heartbeat {
            self.last_pc_heartbeat = hb;
            self.last_pc_heartbeat_t = t;
        } else if self.watchdog_in_robot_time
            && t - self.last_pc_heartbeat_t > 1.0 / self.watchdog_hz.max(1e-3) + 1e-9
        {
            self.stop(ProgramState::Fault, outputs);
            return Command::WatchdogStop;
        }
        self.heartbeat += 1;
        if self.heartbeat > 2_000_000_000 {
            self.heartbeat = 1;
        }
        outputs.int[reg::OUT_HEARTBEAT] = self.heartbeat;

        let seq = inputs.int[reg::IN_SEQ];
        if seq != self.accepted_seq {
            let m = inputs.int[reg::IN_MODE];
            if (0..=3).contains(&m) {
                self.mode = m;
                self.accepted_seq = seq;
                self.faulted = false;
                outputs.int[reg::OUT_SEQ] = seq;
            }
        }
        let d = &inputs.double;
        let prev = self.state;
        let (state, cmd) = if self.mode == Mode::StopProgram as i32 {
            self.stop(ProgramState::Idle, outputs);
            return Command::Exit;
        } else if self.faulted {
            (ProgramState::Fault, Command::None)
        } else if self.mode == Mode::Servo as i32 {
            let mut pose = [0.0; 6];
            pose.copy_from_slice(&d[reg::IN_TARGET..reg::IN_TARGET + 6]);
            let track_max = d[reg::IN_TRACK_MAX];
            (
                ProgramState::Servoing,
                Command::Servo {
                    pose,
                    track_max: if track_max < 0.0 { 0.0 } else { track_max },
                    force_limit: d[reg::IN_FORCE_LIMIT],
                },
            )
        } else if self.mode == Mode::MoveHome as i32 {
            let step = self.home_speed * self.speed_fraction * sc::SERVO_T;
            let mut err: f64 = 0.0;
            let mut qn = [0.0; 6];
            for i in 0..6 {
                let e = d[reg::IN_HOME + i] - q_target[i];
                err = err.max(e.abs());
                qn[i] = q_target[i] + e.clamp(-step, step);
            }
            let state = if err < 0.001 {
                ProgramState::AtHome
            } else {
                ProgramState::MovingHome
            };
            (state, Command::ServoJoints(qn))
        } else if self.mode == Mode::Hold as i32 && self.accepted_seq != 0 {
            let cmd = if prev != ProgramState::Holding {
                Command::Stop
            } else {
                Command::None
            };
            (ProgramState::Holding, cmd)
        } else {
            (ProgramState::Idle, Command::None)
        };
        self.state = state;
        outputs.int[reg::OUT_STATE] = state as i32;
        cmd
    }

    /// The script's force-limit block, on the target already bounded to
    /// `track_max` around `measured` (positions, m): `force` is
    /// `get_tcp_force()`'s force part (N). Returns the target to servo to;
    /// counts the cycle in output_int 27 when it moved the target.
    pub fn limit_force(
        &mut self,
        target: [f64; 3],
        measured: [f64; 3],
        force: [f64; 3],
        track_max: f64,
        force_limit: f64,
        outputs: &mut Registers,
    ) -> [f64; 3] {
        if force_limit.is_nan() || force_limit <= 0.0 {
            return target;
        }
        let f = force.map(|v| self.force_sign * v);
        let fn_ = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
        // A NaN force reads as no contact, as in the script (NaN > x is false).
        if fn_.is_nan() || fn_ <= self.force_deadband * force_limit {
            return target;
        }
        let u = f.map(|v| v / fn_);
        let d: [f64; 3] = std::array::from_fn(|i| target[i] - measured[i]);
        let into = -(d[0] * u[0] + d[1] * u[1] + d[2] * u[2]);
        let allowed = (self.force_compliance * (force_limit - fn_)).clamp(-track_max, track_max);
        if into <= allowed {
            return target;
        }
        let k = into - allowed;
        self.force_limited += 1;
        if self.force_limited > 2_000_000_000 {
            self.force_limited = 1;
        }
        outputs.int[reg::OUT_FORCE_LIMITED] = self.force_limited;
        std::array::from_fn(|i| target[i] + k * u[i])
    }

    /// The IK had no solution: the program faults until a new command.
    pub fn fault(&mut self, outputs: &mut Registers) {
        self.faulted = true;
        self.state = ProgramState::Fault;
        outputs.int[reg::OUT_STATE] = ProgramState::Fault as i32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_header_tcp_and_watchdog() {
        let text = sc::ScriptParams {
            tcp_length: 0.16,
            lookahead: 0.05,
            gain: 500.0,
            ..Default::default()
        }
        .render()
        .unwrap();
        let p = ServoProgram::parse(&text).expect("parses");
        assert_eq!(p.tcp_length, 0.16);
        assert_eq!(p.watchdog_hz, 10.0);
        assert_eq!(p.lookahead, 0.05);
        assert_eq!(p.gain, 500.0);
        assert_eq!(p.home_speed, 0.5);
    }

    #[test]
    fn refuses_other_programs_and_versions() {
        assert!(matches!(
            ServoProgram::parse("movej([0,0,0,0,0,0])"),
            Err(ProgramParseError::NotServoProgram(_))
        ));
        assert!(matches!(
            ServoProgram::parse("# s2s-servo v1\nend\n"),
            Err(ProgramParseError::Version(_))
        ));
    }

    #[test]
    fn watchdog_stops_when_heartbeat_is_stale() {
        let mut p = ServoProgram::parse(sc::SCRIPT).unwrap();
        let mut i = Registers::default();
        let mut o = Registers::default();
        let q = [0.0; 6];
        p.start(0.0, &i, &mut o);
        i.int[reg::IN_HEARTBEAT] = 1;
        i.int[reg::IN_SEQ] = 1;
        assert_eq!(p.cycle(0.05, &i, &mut o, &q), Command::Stop);
        assert_eq!(o.int[reg::OUT_SEQ], 1);
        assert_eq!(p.cycle(0.14, &i, &mut o, &q), Command::None);
        assert_eq!(o.int[reg::OUT_STATE], ProgramState::Holding as i32);
        assert_eq!(p.cycle(0.16, &i, &mut o, &q), Command::WatchdogStop);
        assert!(!p.running());
        assert_eq!(o.int[reg::OUT_STATE], ProgramState::Fault as i32);
    }
}
