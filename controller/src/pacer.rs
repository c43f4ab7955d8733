//! When a tick starts and how long it may wait for the action: one
//! [`Pacer`] per clock mode (`timing.clock`), outside the tick, so the tick
//! itself reads like libfranka's cycle (read state → commands → filter →
//! finite check → write → records).
//!
//! - [`Pacer::Wall`]: absolute deadlines on the wall clock
//!   (`clock_nanosleep` through [`Clock`]), the real robot and real-time
//!   simulation;
//! - [`Pacer::Robot`]: deadlines on the robot's `timestamp`, for an
//!   accelerated simulator (wall timeouts scaled by `time_scale`);
//! - [`Pacer::Lockstep`]: the simulator advances one period per tick and
//!   waits; the controller ticks exactly on the simulator's period grid
//!   ([`s2s_rtde::servo_contract::lockstep_period_end_ns`]).
//!
//! Wall and robot pacing skip whole periods after an overrun and report
//! them ([`Pacer::overrun`]) before the tick publishes its step record.

use crate::clock::{Clock, Schedule};
use crate::config::{ClockMode, Config};
use crate::io::{RobotIo, RobotSnapshot};

/// Lockstep: slack for the robot timestamp's rounding to ns.
const LOCKSTEP_SLACK_NS: u64 = 1_000;

/// The start of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickStart {
    /// The deadline the tick ran for, ns (controller clock).
    pub deadline_ns: u64,
    /// How late it woke, ns (0 in lockstep, where it is not defined).
    pub late_ns: u64,
}

/// Deadlines on a clock: a schedule of whole periods.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Periodic {
    period_ns: u64,
    action_deadline_ns: u64,
    sched: Option<Schedule>,
}

/// Deadlines on the robot's timestamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotTime {
    periodic: Periodic,
    time_scale: f64,
    timeout_ns: u64,
}

/// The simulator's period grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lockstep {
    rate_hz: f64,
    action_timeout_ns: u64,
    timeout_ns: u64,
    last_ns: Option<u64>,
}

/// How the loop keeps time (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacer {
    /// Wall clock.
    Wall(Periodic),
    /// Robot time.
    Robot(RobotTime),
    /// Lockstep with the simulator.
    Lockstep(Lockstep),
}

/// Robot time of a snapshot, ns (0: none yet).
pub fn robot_now_ns(snap: &RobotSnapshot) -> u64 {
    if snap.valid && snap.timestamp.is_finite() && snap.timestamp > 0.0 {
        (snap.timestamp * 1e9) as u64
    } else {
        0
    }
}

impl Periodic {
    fn deadline(&mut self, start_ns: u64) -> u64 {
        let period = self.period_ns;
        self.sched
            .get_or_insert_with(|| Schedule::new(start_ns, period))
            .next_deadline()
    }

    fn advance(&mut self, after_ns: u64) -> u64 {
        self.sched.as_mut().map_or(0, |s| s.advance(after_ns))
    }
}

impl Pacer {
    /// The pacer of `clock` with the loop's timing.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        clock: ClockMode,
        period_ns: u64,
        action_deadline_ns: u64,
        time_scale: f64,
        rate_hz: f64,
        lockstep_action_timeout_ns: u64,
        robot_clock_timeout_ns: u64,
    ) -> Self {
        let periodic = Periodic {
            period_ns,
            action_deadline_ns,
            sched: None,
        };
        match clock {
            ClockMode::Wall => Pacer::Wall(periodic),
            ClockMode::Robot => Pacer::Robot(RobotTime {
                periodic,
                time_scale,
                timeout_ns: robot_clock_timeout_ns,
            }),
            ClockMode::Lockstep => Pacer::Lockstep(Lockstep {
                rate_hz,
                action_timeout_ns: lockstep_action_timeout_ns,
                timeout_ns: robot_clock_timeout_ns,
                last_ns: None,
            }),
        }
    }

    /// From a validated config (time scale resolved at start).
    pub fn from_config(c: &Config) -> Self {
        let ns = |s: f64| (s * 1e9).round() as u64;
        Pacer::new(
            c.timing.clock,
            c.period_ns(),
            ns(c.timing.action_deadline),
            c.timing.time_scale.unwrap_or(1.0),
            c.timing.rate_hz,
            ns(c.timing.lockstep_action_timeout),
            ns(c.timing.robot_clock_timeout),
        )
    }

    /// Waits for the next deadline and reads the robot state into `snap`
    /// (caller-owned; no allocation).
    pub fn wait<R: RobotIo, C: Clock>(
        &mut self,
        robot: &mut R,
        clock: &mut C,
        snap: &mut RobotSnapshot,
    ) -> TickStart {
        match self {
            Pacer::Wall(p) => {
                let d = p.deadline(clock.now_ns());
                clock.sleep_until(d);
                let woke = clock.now_ns();
                robot.read(snap);
                TickStart {
                    deadline_ns: d,
                    late_ns: woke.saturating_sub(d),
                }
            }
            Pacer::Robot(p) => {
                robot.read(snap);
                if p.periodic.sched.is_none() && robot_now_ns(snap) == 0 {
                    // No state yet: anchor the schedule on the first real
                    // robot time, not on 0.
                    robot.wait_robot_time(1e-9, p.timeout_ns);
                    robot.read(snap);
                }
                let d = p.periodic.deadline(robot_now_ns(snap));
                if robot_now_ns(snap) < d {
                    robot.wait_robot_time(d as f64 * 1e-9, p.timeout_ns);
                    robot.read(snap);
                }
                TickStart {
                    deadline_ns: d,
                    late_ns: robot_now_ns(snap).saturating_sub(d),
                }
            }
            Pacer::Lockstep(p) => {
                // The simulator advances one period (its boundaries rounded
                // to whole robot cycles) once our tick counter moved, then
                // waits: tick on its next boundary (the first tick too, so
                // that no tick counter is ever written mid-period).
                robot.read(snap);
                let d = lockstep_deadline_ns(p.last_ns, robot_now_ns(snap), p.rate_hz);
                if robot_now_ns(snap) < d {
                    robot.wait_robot_time(d as f64 * 1e-9, p.timeout_ns);
                    robot.read(snap);
                }
                // The simulator sends nothing while it waits for our tick,
                // so wall age means nothing: the state is fresh when robot
                // time reached the deadline (else the wait above timed out
                // and the real age makes it stale).
                if robot_now_ns(snap) >= d {
                    snap.age_ns = 0;
                    p.last_ns = Some(robot_now_ns(snap));
                }
                TickStart {
                    deadline_ns: d,
                    late_ns: 0,
                }
            }
        }
    }

    /// How long (wall ns) the tick may wait for the action, from `wall_now_ns`.
    pub fn action_timeout_ns(&self, start: TickStart, wall_now_ns: u64) -> u64 {
        match self {
            Pacer::Wall(p) => {
                (start.deadline_ns + p.action_deadline_ns).saturating_sub(wall_now_ns)
            }
            Pacer::Robot(p) => (p.periodic.action_deadline_ns as f64 / p.time_scale) as u64,
            Pacer::Lockstep(p) => p.action_timeout_ns,
        }
    }

    /// After the write: moves on to the next deadline still ahead and
    /// returns how many whole periods this tick overran (never bursts to
    /// catch up). Lockstep: 0 — robot time only moves once the tick
    /// counter moved on, so nothing is ever skipped.
    pub fn overrun<R: RobotIo, C: Clock>(
        &mut self,
        robot: &mut R,
        clock: &C,
        snap: &mut RobotSnapshot,
    ) -> u64 {
        match self {
            Pacer::Wall(p) => p.advance(clock.now_ns()),
            Pacer::Robot(p) => {
                robot.read(snap);
                p.periodic.advance(robot_now_ns(snap))
            }
            Pacer::Lockstep(_) => 0,
        }
    }

    /// The controller clock now: wall, or the robot's timestamp.
    pub fn now_ns<C: Clock>(&self, clock: &C, snap: &RobotSnapshot) -> u64 {
        match self {
            Pacer::Wall(_) => clock.now_ns(),
            _ => robot_now_ns(snap),
        }
    }
}

/// Lockstep: robot time of the simulator's first period boundary after
/// `t_ns`. The simulator (`s2s-hil-sim --lockstep`, at our rate R, which we
/// send it) ends period k after cycle ⌈k / (R · SERVO_T)⌉
/// ([`s2s_rtde::servo_contract::lockstep_period_end_cycle`], the one formula
/// both sides use; 66 or 67 cycles of 2 ms at 7.5 Hz) and waits there for
/// the tick counter; ticking exactly on that grid reads the state while the
/// simulator waits, so every observation is one period after the previous
/// one.
///
/// Issue 12 (about one run in ten had two observations 0.17–0.26 s of robot
/// time apart, period 0.133 s): the loop used to wait for "previous read +
/// period − 3 ms". A 67-cycle period was then read one cycle early, the read
/// phase drifted earlier every tick, and a tick counter written before the
/// simulator reached its boundary let it run on through the next period
/// without waiting; a read delayed in wall time (a slow first Servo step, a
/// Homing IK) then saw up to two periods at once. The very first tick also
/// read mid-period. Both now wait for a boundary of the grid.
pub fn next_lockstep_boundary_ns(t_ns: u64, rate_hz: f64) -> u64 {
    let at = |k: u64| s2s_rtde::servo_contract::lockstep_period_end_ns(k, rate_hz);
    let mut k = ((t_ns as f64) * 1e-9 * rate_hz).floor() as u64;
    while at(k) <= t_ns {
        k += 1;
    }
    at(k)
}

/// Lockstep: the robot time to wait for before the next tick, given the
/// robot time of the last tick (`None`: the first) and now.
pub fn lockstep_deadline_ns(last: Option<u64>, now: u64, rate_hz: f64) -> u64 {
    match last {
        // At a boundary (the simulator waits there): tick now; else the next.
        None => {
            let b = next_lockstep_boundary_ns(now.saturating_sub(LOCKSTEP_SLACK_NS), rate_hz);
            if b <= now + LOCKSTEP_SLACK_NS {
                now
            } else {
                b - LOCKSTEP_SLACK_NS
            }
        }
        Some(t) => next_lockstep_boundary_ns(t + LOCKSTEP_SLACK_NS, rate_hz) - LOCKSTEP_SLACK_NS,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::FakeClock;
    use crate::fake::FakeRobot;

    #[test]
    fn lockstep_ticks_follow_the_simulators_period_grid() {
        // 7.5 Hz: boundaries after 67, 134, 200, 267, … cycles of 2 ms.
        let ms = 1_000_000u64;
        assert_eq!(next_lockstep_boundary_ns(0, 7.5), 134 * ms);
        assert_eq!(next_lockstep_boundary_ns(134 * ms, 7.5), 268 * ms);
        assert_eq!(next_lockstep_boundary_ns(268 * ms, 7.5), 400 * ms);
        // A first tick mid-period waits for the boundary; one at a
        // boundary (even rounded 1 ns low) ticks at once.
        assert_eq!(lockstep_deadline_ns(None, 50 * ms, 7.5), 134 * ms - 1_000);
        assert_eq!(lockstep_deadline_ns(None, 268 * ms - 1, 7.5), 268 * ms - 1);
        // Every later tick is exactly one boundary on, never one cycle
        // early (issue 12: the old "+ period − 3 ms" read 67-cycle periods
        // one cycle early and drifted).
        let mut prev = 134 * ms;
        let mut t = prev;
        for _ in 0..3000 {
            let d = lockstep_deadline_ns(Some(t), t, 7.5);
            let b = d + 1_000;
            let gap = b - prev;
            assert!(gap == 132 * ms || gap == 134 * ms, "{gap}");
            prev = b;
            t = b - 1; // a timestamp rounded down by a ns
        }
    }

    #[test]
    fn wall_pacing_skips_whole_periods_after_an_overrun() {
        // A fake clock and a fake robot (unit test).
        let period = 100_000_000;
        let mut p = Pacer::new(ClockMode::Wall, period, 50_000_000, 1.0, 10.0, 0, 0);
        let mut clock = FakeClock::new(1_000);
        let mut robot = FakeRobot::new([0.0; 6]);
        let mut snap = RobotSnapshot::default();
        let s = p.wait(&mut robot, &mut clock, &mut snap);
        assert_eq!((s.deadline_ns, s.late_ns), (1_000, 0));
        assert_eq!(p.action_timeout_ns(s, 11_000), 50_000_000 - 10_000);
        assert_eq!(p.overrun(&mut robot, &clock, &mut snap), 0);
        // The next tick ends 2.5 periods late: two deadlines skipped.
        let s = p.wait(&mut robot, &mut clock, &mut snap);
        assert_eq!(s.deadline_ns, 1_000 + period);
        clock.advance(period * 5 / 2);
        assert_eq!(p.overrun(&mut robot, &clock, &mut snap), 2);
        let s = p.wait(&mut robot, &mut clock, &mut snap);
        assert_eq!(s.deadline_ns, 1_000 + 4 * period);
    }
}
