//! Emulation of the servo robot program (`# s2s-servo v1`) and its register
//! semantics (robot-contract.md).
//!
//! The script port hands the program text to [`ServoProgram::parse`]; the
//! simulator then runs [`ServoProgram::cycle`] once per 2 ms, as the real
//! program's loop does on the controller.

use crate::state::Registers;

/// The header line a program must start with.
pub const HEADER_PREFIX: &str = "# s2s-servo v";
/// The program version this simulator emulates.
pub const SUPPORTED_VERSION: u32 = 1;

/// Register numbers of the servo contract.
pub mod reg {
    /// input_double 24–26 target position, 27–29 rotation vector.
    pub const IN_TARGET: usize = 24;
    /// input_double 30: gripper opening (m).
    pub const IN_GRIPPER: usize = 30;
    /// input_double 31–36: home joints.
    pub const IN_HOME: usize = 31;
    /// input_double 37: track_max.
    pub const IN_TRACK_MAX: usize = 37;
    /// input_int 24: PC heartbeat.
    pub const IN_HEARTBEAT: usize = 24;
    /// input_int 25: mode.
    pub const IN_MODE: usize = 25;
    /// input_int 26: command sequence number.
    pub const IN_SEQ: usize = 26;
    /// input_int 27: controller tick (lockstep).
    pub const IN_TICK: usize = 27;
    /// output_int 24: program heartbeat.
    pub const OUT_HEARTBEAT: usize = 24;
    /// output_int 25: program state.
    pub const OUT_STATE: usize = 25;
    /// output_int 26: accepted sequence number.
    pub const OUT_SEQ: usize = 26;
    /// output_double 24: gripper opening.
    pub const OUT_GRIPPER: usize = 24;
}

/// `output_int_register_25` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum ProgramState {
    /// Idle (not started / stopped normally).
    Idle = 0,
    /// Holding.
    Holding = 1,
    /// Servoing.
    Servoing = 2,
    /// Moving home.
    MovingHome = 3,
    /// At home.
    AtHome = 4,
    /// Fault (safety stop or watchdog).
    Fault = 5,
}

/// Why a program text was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProgramParseError {
    /// Not the servo program.
    #[error(
        "refused: this simulator only runs the s2s servo program (first line `# s2s-servo v1`); got first line {0:?}"
    )]
    NotServoProgram(String),
    /// A servo program of another version.
    #[error("refused: servo program version {0} is not emulated (this simulator emulates v1)")]
    Version(String),
}

/// What the program asks the motion layer for this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Nothing new.
    None,
    /// Hold here (entering mode 0).
    Hold,
    /// Servo towards a target.
    Servo {
        /// Target TCP pose.
        pose: [f64; 6],
        /// Bound on target − measured distance.
        track_max: f64,
        /// Gripper opening, if valid.
        gripper: Option<f64>,
    },
    /// Joint move home (entering mode 2).
    Home([f64; 6]),
    /// The program ended (mode 3).
    Exit,
    /// The watchdog fired: the program stopped.
    WatchdogStop,
}

/// The emulated servo program.
#[derive(Debug, Clone)]
pub struct ServoProgram {
    /// `set_tcp` length found in the text (m).
    pub tcp_length: Option<f64>,
    /// servoj lookahead_time (s).
    pub lookahead: f64,
    /// servoj gain.
    pub gain: f64,
    /// Watchdog minimum frequency (Hz).
    pub watchdog_hz: f64,
    running: bool,
    mode: i32,
    heartbeat: i32,
    last_pc_heartbeat: i32,
    last_pc_heartbeat_t: f64,
    home_reached: bool,
    /// Why it last stopped.
    pub end_state: ProgramState,
}

fn number_after(text: &str, key: &str) -> Option<f64> {
    let i = text.find(key)? + key.len();
    let rest = text[i..].trim_start().strip_prefix('=')?.trim_start();
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e' || c == '+'))
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

impl ServoProgram {
    /// Recognises the servo program; refuses anything else.
    pub fn parse(text: &str) -> Result<Self, ProgramParseError> {
        let first = text
            .lines()
            .map(str::trim)
            .find(|l| !l.is_empty())
            .unwrap_or("");
        let Some(ver) = first.strip_prefix(HEADER_PREFIX) else {
            return Err(ProgramParseError::NotServoProgram(
                first.chars().take(80).collect(),
            ));
        };
        let ver = ver.trim();
        if ver.parse::<u32>().ok() != Some(SUPPORTED_VERSION) {
            return Err(ProgramParseError::Version(ver.to_string()));
        }
        // set_tcp(p[0, 0, 0.15, 0, 0, 0]): the z entry, when literal.
        let tcp_length = text.find("set_tcp(p[").and_then(|i| {
            let rest = &text[i + "set_tcp(p[".len()..];
            let end = rest.find(']')?;
            let v: Vec<f64> = rest[..end]
                .split(',')
                .filter_map(|s| s.trim().parse().ok())
                .collect();
            (v.len() == 6).then(|| v[2])
        });
        let watchdog_hz = text
            .find("rtde_set_watchdog(")
            .and_then(|i| {
                let rest = &text[i..];
                let a = rest.find(',')? + 1;
                let rest = &rest[a..];
                let b = rest.find(',')?;
                rest[..b].trim().parse().ok()
            })
            .unwrap_or(10.0);
        Ok(Self {
            tcp_length,
            lookahead: number_after(text, "lookahead_time").unwrap_or(0.1),
            gain: number_after(text, "gain").unwrap_or(300.0),
            watchdog_hz,
            running: false,
            mode: -1,
            heartbeat: 0,
            last_pc_heartbeat: 0,
            last_pc_heartbeat_t: 0.0,
            home_reached: false,
            end_state: ProgramState::Idle,
        })
    }

    /// Whether the program runs.
    pub fn running(&self) -> bool {
        self.running
    }

    /// Starts (or restarts) the program at robot time `t`.
    pub fn start(&mut self, t: f64, inputs: &Registers) {
        self.running = true;
        self.mode = -1;
        self.last_pc_heartbeat = inputs.int[reg::IN_HEARTBEAT];
        self.last_pc_heartbeat_t = t;
        self.home_reached = false;
    }

    /// Stops the program, recording why.
    pub fn stop(&mut self, why: ProgramState) {
        self.running = false;
        self.end_state = why;
    }

    /// The motion layer reports that the home move ended at home.
    pub fn reached_home(&mut self) {
        self.home_reached = true;
    }

    /// One program cycle: watchdog, mode, registers.
    pub fn cycle(&mut self, t: f64, inputs: &Registers, outputs: &mut Registers) -> Command {
        if !self.running {
            return Command::None;
        }
        let hb = inputs.int[reg::IN_HEARTBEAT];
        if hb != self.last_pc_heartbeat {
            self.last_pc_heartbeat = hb;
            self.last_pc_heartbeat_t = t;
        } else if t - self.last_pc_heartbeat_t > 1.0 / self.watchdog_hz.max(1e-3) {
            self.stop(ProgramState::Fault);
            outputs.int[reg::OUT_STATE] = ProgramState::Fault as i32;
            return Command::WatchdogStop;
        }
        self.heartbeat = self.heartbeat.wrapping_add(1);
        outputs.int[reg::OUT_HEARTBEAT] = self.heartbeat;
        let mode = inputs.int[reg::IN_MODE];
        let entering = mode != self.mode;
        self.mode = mode;
        outputs.int[reg::OUT_SEQ] = inputs.int[reg::IN_SEQ];
        let d = &inputs.double;
        match mode {
            1 => {
                outputs.int[reg::OUT_STATE] = ProgramState::Servoing as i32;
                let mut pose = [0.0; 6];
                pose.copy_from_slice(&d[reg::IN_TARGET..reg::IN_TARGET + 6]);
                let g = d[reg::IN_GRIPPER];
                Command::Servo {
                    pose,
                    track_max: d[reg::IN_TRACK_MAX],
                    gripper: g
                        .is_finite()
                        .then(|| g.clamp(0.0, crate::model::GRIPPER_STROKE)),
                }
            }
            2 => {
                if entering {
                    self.home_reached = false;
                    let mut q = [0.0; 6];
                    q.copy_from_slice(&d[reg::IN_HOME..reg::IN_HOME + 6]);
                    outputs.int[reg::OUT_STATE] = ProgramState::MovingHome as i32;
                    Command::Home(q)
                } else {
                    outputs.int[reg::OUT_STATE] = if self.home_reached {
                        ProgramState::AtHome
                    } else {
                        ProgramState::MovingHome
                    } as i32;
                    Command::None
                }
            }
            3 => {
                self.stop(ProgramState::Idle);
                outputs.int[reg::OUT_STATE] = ProgramState::Idle as i32;
                Command::Exit
            }
            _ => {
                outputs.int[reg::OUT_STATE] = ProgramState::Holding as i32;
                if entering {
                    Command::Hold
                } else {
                    Command::None
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_header_tcp_and_watchdog() {
        let p = ServoProgram::parse(
            "# s2s-servo v1\ndef s2s():\n set_tcp(p[0, 0, 0.16, 0, 0, 0])\n rtde_set_watchdog(\"input_int_register_24\", 20, \"stop\")\n servoj(q, t=0.002, lookahead_time=0.05, gain=500)\nend\n",
        )
        .expect("parses");
        assert_eq!(p.tcp_length, Some(0.16));
        assert_eq!(p.watchdog_hz, 20.0);
        assert_eq!(p.lookahead, 0.05);
        assert_eq!(p.gain, 500.0);
    }

    #[test]
    fn refuses_other_programs_and_versions() {
        assert!(matches!(
            ServoProgram::parse("movej([0,0,0,0,0,0])"),
            Err(ProgramParseError::NotServoProgram(_))
        ));
        assert!(matches!(
            ServoProgram::parse("# s2s-servo v2\n"),
            Err(ProgramParseError::Version(_))
        ));
    }

    #[test]
    fn watchdog_stops_when_heartbeat_is_stale() {
        let mut p = ServoProgram::parse("# s2s-servo v1\n").unwrap();
        let mut i = Registers::default();
        let mut o = Registers::default();
        p.start(0.0, &i);
        i.int[reg::IN_HEARTBEAT] = 1;
        assert_eq!(p.cycle(0.05, &i, &mut o), Command::Hold);
        assert_eq!(p.cycle(0.14, &i, &mut o), Command::None);
        assert_eq!(p.cycle(0.16, &i, &mut o), Command::WatchdogStop);
        assert!(!p.running());
        assert_eq!(o.int[reg::OUT_STATE], ProgramState::Fault as i32);
    }
}
