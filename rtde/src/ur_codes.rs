//! The UR controller's own state codes, as RTDE and the dashboard server
//! carry them (`robot_mode`, `safety_mode` INT32; `runtime_state` UINT32;
//! `joint_mode` VECTOR6INT32): one definition for the PC side (the
//! controller's fault checks) and the robot side (the simulator). The s2s
//! program's codes ([`crate::servo_contract::Mode`], `ProgramState`) are
//! the servo contract's.
//!
//! A robot may send a code this list does not name (a newer controller):
//! `from_code` then says `None`, and the controller treats it as "not
//! healthy".
//!
//! ```
//! use s2s_rtde::ur_codes::{RobotMode, SafetyMode};
//! assert_eq!(RobotMode::from_code(7), Some(RobotMode::Running));
//! assert_eq!(SafetyMode::ProtectiveStop as i32, 3);
//! assert!(SafetyMode::Reduced.allows_motion());
//! ```

macro_rules! codes {
    ($(#[$m:meta])* $name:ident : $repr:ty { $($(#[$vm:meta])* $v:ident = $n:literal, $dash:literal;)* }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr($repr)]
        pub enum $name {
            $($(#[$vm])* $v = $n,)*
        }

        impl $name {
            /// The variant with this wire code, if the list names it.
            pub fn from_code(code: $repr) -> Option<Self> {
                match code {
                    $($n => Some(Self::$v),)*
                    _ => None,
                }
            }
            /// The wire code.
            pub fn code(self) -> $repr {
                self as $repr
            }
            /// The dashboard server's name for it.
            pub fn dashboard_name(self) -> &'static str {
                match self {
                    $(Self::$v => $dash,)*
                }
            }
        }

        impl TryFrom<$repr> for $name {
            type Error = $repr;
            fn try_from(code: $repr) -> Result<Self, $repr> {
                Self::from_code(code).ok_or(code)
            }
        }
    };
}

codes! {
    /// `robot_mode` (RTDE) / dashboard `robotmode`.
    RobotMode: i32 {
        /// No controller.
        NoController = -1, "NO_CONTROLLER";
        /// Disconnected.
        Disconnected = 0, "DISCONNECTED";
        /// Safety configuration to confirm.
        ConfirmSafety = 1, "CONFIRM_SAFETY";
        /// Booting.
        Booting = 2, "BOOTING";
        /// Arm powered off, brakes engaged.
        PowerOff = 3, "POWER_OFF";
        /// Powering on.
        PowerOn = 4, "POWER_ON";
        /// Powered, brakes engaged.
        Idle = 5, "IDLE";
        /// Backdrive.
        Backdrive = 6, "BACKDRIVE";
        /// Powered, brakes released: the only mode that moves.
        Running = 7, "RUNNING";
        /// Firmware update.
        UpdatingFirmware = 8, "UPDATING_FIRMWARE";
    }
}

codes! {
    /// `safety_mode` (RTDE) / dashboard `safetymode`.
    SafetyMode: i32 {
        /// Normal.
        Normal = 1, "NORMAL";
        /// Reduced (slower limits, still moving).
        Reduced = 2, "REDUCED";
        /// Protective stop (unlock through the dashboard, not within 5 s).
        ProtectiveStop = 3, "PROTECTIVE_STOP";
        /// Recovery.
        Recovery = 4, "RECOVERY";
        /// Safeguard stop.
        SafeguardStop = 5, "SAFEGUARD_STOP";
        /// System emergency stop.
        SystemEmergencyStop = 6, "SYSTEM_EMERGENCY_STOP";
        /// Robot emergency stop.
        RobotEmergencyStop = 7, "ROBOT_EMERGENCY_STOP";
        /// Violation.
        Violation = 8, "VIOLATION";
        /// Fault.
        Fault = 9, "FAULT";
    }
}

codes! {
    /// `runtime_state` (RTDE, UINT32): the program's state.
    RuntimeState: u32 {
        /// Stopping.
        Stopping = 0, "STOPPING";
        /// Stopped.
        Stopped = 1, "STOPPED";
        /// Playing.
        Playing = 2, "PLAYING";
        /// Pausing (dashboard `pause`: the arm decelerates).
        Pausing = 3, "PAUSING";
        /// Paused (the arm is still; `play` resumes).
        Paused = 4, "PAUSED";
        /// Resuming.
        Resuming = 5, "RESUMING";
    }
}

codes! {
    /// `joint_mode` of one joint (RTDE).
    JointMode: i32 {
        /// Powered off.
        PowerOff = 239, "POWER_OFF";
        /// Running.
        Running = 253, "RUNNING";
        /// Idle (powered, brakes on).
        Idle = 255, "IDLE";
    }
}

impl SafetyMode {
    /// Modes in which the arm may move (normal and reduced).
    pub fn allows_motion(self) -> bool {
        matches!(self, SafetyMode::Normal | SafetyMode::Reduced)
    }

    /// Modes a dashboard `unlock protective stop` (and a program restart)
    /// can leave: normal, reduced, protective stop.
    pub fn recoverable(self) -> bool {
        self.allows_motion() || self == SafetyMode::ProtectiveStop
    }

    /// `safety_status_bits` of the mode (bit 0 normal, 1 reduced, 2
    /// protective stop, 3 recovery, 4 safeguard stop, 5 system e-stop,
    /// 6 robot e-stop, 7 emergency stopped, 8 violation, 9 fault, 10
    /// stopped due to safety).
    pub fn status_bits(self) -> u32 {
        match self {
            SafetyMode::Normal => 1,
            SafetyMode::Reduced => 1 << 1,
            SafetyMode::ProtectiveStop => 1 << 2,
            SafetyMode::Recovery => 1 << 3,
            SafetyMode::SafeguardStop => (1 << 4) | (1 << 10),
            SafetyMode::SystemEmergencyStop => (1 << 5) | (1 << 7) | (1 << 10),
            SafetyMode::RobotEmergencyStop => (1 << 6) | (1 << 7) | (1 << 10),
            SafetyMode::Violation => (1 << 8) | (1 << 10),
            SafetyMode::Fault => (1 << 9) | (1 << 10),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_unknown_ones_are_none() {
        for c in -1..=8 {
            assert_eq!(RobotMode::from_code(c).unwrap().code(), c);
        }
        for c in 1..=9 {
            assert_eq!(SafetyMode::from_code(c).unwrap().code(), c);
        }
        for c in 0..=5 {
            assert_eq!(RuntimeState::from_code(c).unwrap().code(), c);
        }
        assert_eq!(RobotMode::from_code(9), None);
        assert_eq!(SafetyMode::try_from(0), Err(0));
        assert_eq!(RuntimeState::from_code(6), None);
        assert_eq!(JointMode::from_code(253), Some(JointMode::Running));
        assert_eq!(RobotMode::Running.dashboard_name(), "RUNNING");
        assert_eq!(
            SafetyMode::ProtectiveStop.dashboard_name(),
            "PROTECTIVE_STOP"
        );
    }

    #[test]
    fn only_normal_and_reduced_move() {
        let moving: Vec<_> = (1..=9)
            .filter_map(SafetyMode::from_code)
            .filter(|m| m.allows_motion())
            .collect();
        assert_eq!(moving, [SafetyMode::Normal, SafetyMode::Reduced]);
        assert!(SafetyMode::ProtectiveStop.recoverable());
        assert!(!SafetyMode::RobotEmergencyStop.recoverable());
    }
}
