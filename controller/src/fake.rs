//! Fakes for tests and benchmarks. **These are fakes, not the robot:** a
//! kinematic point that follows the servo target, and an in-process learner.

use crate::clock::{FakeClock, Now};
use crate::core::codes::DI_SUCCESS;
use crate::io::{
    ActionWait, Bus, ColdIo, RobotCommand, RobotIo, RobotRequestError, RobotSnapshot,
    RobotWriteError,
};
use s2s_rtde::servo_contract::{Mode, ProgramState};
use s2s_rtde::ur_codes::{RobotMode, RuntimeState, SafetyMode};
use s2s_shm::{Action, Command, CommandResult, ControllerStatus, Observation, StepRecord};

/// A fake robot: the TCP moves toward the servo target by at most
/// `speed_per_read` per read, home is a fixed pose, the heartbeat counts reads.
#[derive(Debug, Clone)]
pub struct FakeRobot {
    /// The state it reports.
    pub state: RobotSnapshot,
    /// The last command written.
    pub last_cmd: RobotCommand,
    /// Commands written.
    pub writes: u64,
    /// Max TCP motion per read, m.
    pub speed_per_read: f64,
    /// TCP pose at home.
    pub home_pose: [f64; 6],
    /// Reads that homing takes.
    pub home_reads: u32,
    home_left: u32,
    /// Freeze the program heartbeat (simulates a dead program).
    pub freeze_heartbeat: bool,
    /// Report this age (stale state).
    pub age_ns: u64,
    /// Make writes fail.
    pub fail_writes: bool,
    /// Protective stop unlocks / uploads / scene resets requested.
    pub unlocks: u32,
    /// Program uploads requested.
    pub uploads: u32,
    /// Refuse this many unlock attempts (UR: within 5 s of the stop).
    pub refuse_unlocks: u32,
    /// Scene resets requested.
    pub scene_resets: u32,
    /// Time source for the robot timestamp (None: +2 ms per read).
    pub clock: Option<FakeClock>,
}

impl FakeRobot {
    /// A healthy robot at `pose`.
    pub fn new(pose: [f64; 6]) -> Self {
        FakeRobot {
            state: RobotSnapshot {
                valid: true,
                packet_seq: 0,
                age_ns: 0,
                timestamp: 1.0,
                tcp_pose: pose,
                robot_mode: RobotMode::Running.code(),
                safety_mode: SafetyMode::Normal.code(),
                runtime_state: RuntimeState::Playing.code(),
                program_heartbeat: 1,
                program_state: ProgramState::Holding as i32,
                gripper_opening: 0.02,
                // The default home_q: the joint move home is trivially
                // inside (this fake has no joints of its own).
                q: [
                    0.0,
                    -std::f64::consts::FRAC_PI_2,
                    std::f64::consts::FRAC_PI_2,
                    -std::f64::consts::FRAC_PI_2,
                    -std::f64::consts::FRAC_PI_2,
                    0.0,
                ],
                ..Default::default()
            },
            last_cmd: RobotCommand::default(),
            writes: 0,
            speed_per_read: 0.05,
            // The TCP of the default config's home_q (0.15 m tool): the
            // controller checks the arm arrived there before a new episode.
            home_pose: {
                let h = crate::kin::tcp_xyz(&crate::config::Config::default().robot.home_q, 0.15);
                [h[0], h[1], h[2], 0.0, std::f64::consts::PI, 0.0]
            },
            home_reads: 3,
            home_left: 0,
            freeze_heartbeat: false,
            age_ns: 0,
            fail_writes: false,
            unlocks: 0,
            uploads: 0,
            refuse_unlocks: 0,
            scene_resets: 0,
            clock: None,
        }
    }

    /// Trips a protective stop: safety_mode 3, the program stops.
    pub fn protective_stop(&mut self) {
        self.state.safety_mode = SafetyMode::ProtectiveStop.code();
        self.state.runtime_state = RuntimeState::Stopped.code();
    }

    fn physics(&mut self) {
        let c = self.last_cmd;
        match c.mode {
            Mode::Servo
                if self.state.runtime_state == RuntimeState::Playing.code()
                    && self.state.safety_mode == SafetyMode::Normal.code() =>
            {
                for i in 0..3 {
                    let d = (c.target_pose[i] - self.state.tcp_pose[i])
                        .clamp(-self.speed_per_read, self.speed_per_read);
                    self.state.tcp_pose[i] += d;
                }
                self.state.gripper_opening = c.gripper;
                self.state.program_state = ProgramState::Servoing as i32;
            }
            Mode::MoveHome if self.state.runtime_state == RuntimeState::Playing.code() => {
                if self.home_left == 0 && self.state.program_state != ProgramState::AtHome as i32 {
                    self.home_left = self.home_reads;
                    self.state.program_state = ProgramState::MovingHome as i32;
                }
                if self.home_left > 0 {
                    self.home_left -= 1;
                    if self.home_left == 0 {
                        self.state.tcp_pose = self.home_pose;
                        self.state.program_state = ProgramState::AtHome as i32;
                    }
                }
            }
            Mode::StopProgram => {
                self.state.runtime_state = RuntimeState::Stopped.code();
                self.state.program_state = ProgramState::Idle as i32;
            }
            _ => {
                if self.state.runtime_state == RuntimeState::Playing.code() {
                    self.state.program_state = ProgramState::Holding as i32;
                }
            }
        }
        self.state.accepted_seq = c.cmd_seq;
    }
}

impl RobotIo for FakeRobot {
    fn read(&mut self, out: &mut RobotSnapshot) {
        self.physics();
        self.state.packet_seq += 1;
        self.state.timestamp = match &self.clock {
            Some(c) => c.now_ns() as f64 * 1e-9,
            None => self.state.timestamp + 0.002,
        };
        if !self.freeze_heartbeat && self.state.runtime_state == RuntimeState::Playing.code() {
            self.state.program_heartbeat = self.state.program_heartbeat.wrapping_add(1);
        }
        self.state.age_ns = self.age_ns;
        *out = self.state;
    }

    fn write(&mut self, cmd: &RobotCommand) -> Result<(), RobotWriteError> {
        if self.fail_writes {
            return Err(RobotWriteError::Link);
        }
        self.last_cmd = *cmd;
        self.writes += 1;
        Ok(())
    }

    fn wait_robot_time(&mut self, t_s: f64, _wall_timeout_ns: u64) -> bool {
        if let Some(c) = &self.clock {
            let t = (t_s * 1e9) as u64;
            if c.now_ns() < t {
                c.set(t);
            }
        } else if self.state.timestamp < t_s {
            self.state.timestamp = t_s;
        }
        true
    }
}

impl ColdIo for FakeRobot {
    fn unlock_protective_stop(&mut self) -> Result<bool, RobotRequestError> {
        self.unlocks += 1;
        if self.refuse_unlocks > 0 {
            self.refuse_unlocks -= 1;
            return Ok(false);
        }
        if self.state.safety_mode == SafetyMode::ProtectiveStop.code() {
            self.state.safety_mode = SafetyMode::Normal.code();
        }
        Ok(true)
    }

    fn upload_program(&mut self) -> Result<(), RobotRequestError> {
        self.uploads += 1;
        if self.state.safety_mode == SafetyMode::Normal.code() {
            self.state.runtime_state = RuntimeState::Playing.code();
            self.state.program_state = ProgramState::Idle as i32;
        }
        Ok(())
    }

    fn reset_scene(&mut self) -> Result<(), RobotRequestError> {
        self.scene_resets += 1;
        self.state.digital_inputs &= !DI_SUCCESS;
        Ok(())
    }
}

/// A learner policy for [`FakeBus`]: observation → action (or none).
pub type Policy = Box<dyn FnMut(&Observation) -> Option<Action>>;

/// A fake bus with an in-process learner. It keeps only the latest
/// messages (no allocation per tick).
pub struct FakeBus {
    /// The learner; `None`: a dead learner.
    pub policy: Option<Policy>,
    /// Answer the previous observation instead of the current one (stale learner).
    pub answer_old: bool,
    /// Pending commands (fixed capacity).
    pub commands: heapless::Deque<Command, 16>,
    /// The last observation published.
    pub last_obs: Observation,
    /// The last step record.
    pub last_step: StepRecord,
    /// The last status.
    pub last_status: ControllerStatus,
    /// Observations published.
    pub observations: u64,
    /// Command results published (the newest 32).
    pub results: heapless::Deque<CommandResult, 32>,
    prev_obs: Option<Observation>,
}

impl Default for FakeBus {
    fn default() -> Self {
        FakeBus {
            policy: None,
            answer_old: false,
            commands: heapless::Deque::new(),
            last_obs: Observation::default(),
            last_step: StepRecord::default(),
            last_status: ControllerStatus::default(),
            observations: 0,
            results: heapless::Deque::new(),
            prev_obs: None,
        }
    }
}

impl FakeBus {
    /// A bus whose learner is `policy`.
    pub fn with_policy(policy: impl FnMut(&Observation) -> Option<Action> + 'static) -> Self {
        FakeBus {
            policy: Some(Box::new(policy)),
            ..Default::default()
        }
    }

    /// Queues a command; hands it back when full.
    pub fn push_command(&mut self, c: Command) -> Result<(), Command> {
        self.commands.push_back(c)
    }
}

impl Bus for FakeBus {
    fn publish_observation(&mut self, obs: &Observation) {
        self.prev_obs = Some(self.last_obs);
        self.last_obs = *obs;
        self.observations += 1;
    }

    fn wait_action(&mut self, seq: u64, _timeout_ns: u64) -> ActionWait {
        let obs = if self.answer_old {
            match self.prev_obs {
                Some(o) => o,
                None => return ActionWait::default(),
            }
        } else {
            self.last_obs
        };
        let Some(p) = self.policy.as_mut() else {
            return ActionWait::default();
        };
        match p(&obs) {
            Some(a) if a.obs_seq == seq => ActionWait {
                fresh: Some(a),
                stale: None,
                waited_ns: 1_000,
                by_command: false,
            },
            Some(a) => ActionWait {
                fresh: None,
                stale: Some(a),
                waited_ns: 0,
                by_command: false,
            },
            None => ActionWait::default(),
        }
    }

    fn drain_actions(&mut self) {}

    fn publish_step(&mut self, rec: &StepRecord) {
        self.last_step = *rec;
    }

    fn publish_status(&mut self, st: &ControllerStatus) {
        self.last_status = *st;
    }

    fn poll_command(&mut self) -> Option<Command> {
        self.commands.pop_front()
    }

    fn publish_result(&mut self, res: &CommandResult) {
        if self.results.is_full() {
            self.results.pop_front();
        }
        let _ = self.results.push_back(*res);
    }
}
