//! Bit sets carried in the messages. Plain `u32` newtypes so the wire type is
//! an ordinary little-endian `u32` for other languages.

macro_rules! bitset {
    ($(#[$m:meta])* $name:ident { $($(#[$fm:meta])* $flag:ident = $bit:expr,)* }) => {
        $(#[$m])*
        #[derive(Clone, Copy, PartialEq, Eq, Default, Hash)]
        #[repr(transparent)]
        pub struct $name(pub u32);

        impl $name {
            /// No bit set.
            pub const EMPTY: Self = Self(0);
            $($(#[$fm])* pub const $flag: Self = Self(1 << $bit);)*
            /// Every named flag with its name, in bit order.
            pub const ALL: &'static [(&'static str, Self)] = &[$((stringify!($flag), Self::$flag),)*];

            /// True when every bit of `other` is set in `self`.
            #[inline]
            pub const fn contains(self, other: Self) -> bool {
                self.0 & other.0 == other.0 && other.0 != 0
            }
            /// True when any bit of `other` is set in `self`.
            #[inline]
            pub const fn intersects(self, other: Self) -> bool {
                self.0 & other.0 != 0
            }
            /// True when no bit is set.
            #[inline]
            pub const fn is_empty(self) -> bool {
                self.0 == 0
            }
            /// Sets the bits of `other`.
            #[inline]
            pub fn insert(&mut self, other: Self) {
                self.0 |= other.0;
            }
            /// Clears the bits of `other`.
            #[inline]
            pub fn remove(&mut self, other: Self) {
                self.0 &= !other.0;
            }
        }

        impl core::ops::BitOr for $name {
            type Output = Self;
            #[inline]
            fn bitor(self, rhs: Self) -> Self {
                Self(self.0 | rhs.0)
            }
        }

        impl core::ops::BitOrAssign for $name {
            #[inline]
            fn bitor_assign(&mut self, rhs: Self) {
                self.0 |= rhs.0;
            }
        }

        impl core::fmt::Debug for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                write!(f, "{}(", stringify!($name))?;
                let mut first = true;
                for (n, v) in Self::ALL {
                    if self.contains(*v) {
                        if !first {
                            write!(f, "|")?;
                        }
                        write!(f, "{n}")?;
                        first = false;
                    }
                }
                write!(f, ")")
            }
        }
    };
}

bitset! {
    /// Which safety limits fired on one tick (in [`StepRecord::limit_flags`](crate::StepRecord)).
    LimitFlags {
        /// The action held a NaN or ±inf: rejected, the arm did not move.
        NON_FINITE = 0,
        /// The step exceeded `step_max` and was scaled down (mode `clamp`).
        STEP_CLAMPED = 1,
        /// The step exceeded `step_max` and was not executed (mode `reject`).
        STEP_REJECTED = 2,
        /// The target was clamped into the workspace box.
        BOX = 3,
        /// The target was clamped up to `z_min`.
        FLOOR = 4,
        /// The gripper target was clamped to its range or rate.
        GRIPPER = 5,
        /// No fresh action this tick: the arm held.
        HOLD = 6,
        /// The controller is in fault (or stopped): no motion streamed.
        FAULT = 7,
        /// An action arrived but answered an older observation (stale/replayed).
        STALE_ACTION = 8,
        /// The target was re-seeded from the measured pose this tick.
        RESEEDED = 9,
        /// Episode reset in progress (homing / scene reset): actions ignored.
        RESETTING = 10,
        /// The episode ended (terminal or truncated): actions ignored until reset.
        EPISODE_ENDED = 11,
        /// The target was clamped into the arm's reach (`reach_min_radius`,
        /// `reach_max`; ControllerStatus publishes both).
        REACH = 12,
        /// Homing: the target followed the planned in-box path (up, across,
        /// down) instead of the joint move.
        HOME_PATH = 13,
        /// The robot program's force limit held the servo target back from
        /// a contact (or pulled it out) during this tick's period.
        FORCE_LIMITED = 14,
    }
}

bitset! {
    /// Controller status bits in every [`Observation`](crate::Observation).
    StatusFlags {
        /// Streaming motion (mode servo).
        SERVOING = 0,
        /// Holding (no fresh action).
        HOLDING = 1,
        /// In fault: motion stopped until an explicit clear.
        FAULT = 2,
        /// Episode reset in progress.
        RESETTING = 3,
        /// The robot state is older than the staleness threshold.
        STATE_STALE = 4,
        /// The learner may clear faults (`allow_learner_clear`).
        LEARNER_MAY_CLEAR = 5,
        /// The program was stopped by a Stop command.
        STOPPED = 6,
        /// The controller ticks on robot time (accelerated or lockstep simulation).
        ROBOT_CLOCK = 7,
        /// A cold-path robot request (dashboard / script port) is running on
        /// the controller's worker thread; `ControllerStatus::pending_request`
        /// says which.
        REQUEST_PENDING = 8,
        /// The current fault needs the operator (`s2s-controller ctl
        /// clear-fault` through the operator socket): a measured pose outside
        /// box ∩ reach, or an operator's Stop. A learner cannot clear it,
        /// whatever `allow_learner_clear` says.
        OPERATOR_REQUIRED = 9,
    }
}

bitset! {
    /// Why the controller is in fault (in [`ControllerStatus::fault_flags`](crate::ControllerStatus)).
    FaultFlags {
        /// robot_mode is not RUNNING (7).
        ROBOT_MODE = 0,
        /// safety_mode is not normal/reduced (protective stop, e-stop, …).
        SAFETY_MODE = 1,
        /// runtime_state is not PLAYING (2): the program is not running.
        PROGRAM_NOT_RUNNING = 2,
        /// The program heartbeat (output_int 24) stopped changing.
        HEARTBEAT_LOST = 3,
        /// The program reports state 5 (fault).
        PROGRAM_FAULT = 4,
        /// The RTDE state is stale (nothing received within the threshold).
        STATE_STALE = 5,
        /// Writing the RTDE inputs failed (connection lost).
        RTDE_WRITE = 6,
        /// An operator Stop command.
        STOP_COMMAND = 7,
        /// Homing or scene reset did not finish in time.
        RESET_TIMEOUT = 8,
        /// The start-up sequence (upload, heartbeat) has not completed.
        STARTUP = 9,
        /// The measured TCP left box ∩ reach (or went below the floor) by
        /// more than `limits.watch_margin` (checked on every RTDE packet):
        /// motion stopped, only the operator clears it.
        POSE_LIMIT = 10,
        /// The joint move home would leave box ∩ reach even from the end of
        /// the planned in-box path: homing refused.
        HOME_UNSAFE = 11,
        /// The command the tick was about to write had a NaN/inf field:
        /// not written; the last written one went out in hold instead.
        NON_FINITE_COMMAND = 12,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn debug_lists_names() {
        let f = LimitFlags::BOX | LimitFlags::FLOOR;
        assert_eq!(format!("{f:?}"), "LimitFlags(BOX|FLOOR)");
        assert!(f.contains(LimitFlags::BOX));
        assert!(!f.contains(LimitFlags::HOLD));
        assert!(!f.contains(LimitFlags::EMPTY));
    }
}
