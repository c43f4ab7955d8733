//! The safety filter: a pure function on fixed-size data.
//!
//! Order (libfranka style): finite check → step limit → the safe region
//! ([`crate::region`]: workspace box, floor, the arm's reach) on the target →
//! the inset ([`TARGET_INSET`]: a target never moves farther outside the
//! region shrunk by 5 mm than it was, so from inside it stays 5 mm clear of
//! every bound, room for the servo's overshoot under the pose watch) →
//! gripper range and rate. Orientation is not an input:
//! the controller keeps it fixed.
//!
//! `step_max` is enforced **per axis and on the Euclidean norm**: a step is
//! over the limit when any |Δᵢ| > `step_max_axis[i]` or ‖Δ‖ > `step_max_norm`.
//! In `clamp` mode the whole vector is scaled by the largest factor s ≤ 1 that
//! satisfies both (direction kept); in `reject` mode the arm does not move on
//! that tick (the gripper is still filtered and applied by its own limits).
//!
//! The region clamps the target (previous target + Δ). When the previous
//! target is inside, the new one is inside too (if the clamp does not settle
//! in a corner, the target moves along the segment from the previous target
//! only as far as it stays inside); when the previous target is outside (a
//! seed from a measured pose outside), the correction toward the region is
//! itself bounded by the step limit, so nothing ever jumps. The step limit
//! is checked again only when the region moved the target, with a relative
//! tolerance of 1e-9, so a step at the limit is not flagged `STEP_CLAMPED`
//! for the rounding of `target + Δ − target` (issue 12).

use s2s_shm::{ControllerStatus, LimitFlags, StepMode};

use crate::region::{REACH_MAX, REACH_MIN_RADIUS, Reach, Region};

/// The limits in force: the config's `[limits]` table, deserialised
/// straight into this type (`deny_unknown_fields`; defaults below), and
/// published once per tick in the `ControllerStatus`
/// ([`Limits::publish`]) — the one definition of the limits.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Per-axis step limit, m per tick (each > 0).
    pub step_max_axis: [f64; 3],
    /// Step limit on the norm, m per tick (> 0).
    pub step_max_norm: f64,
    /// Clamp or reject over-limit steps (`"clamp"`, `"reject"`).
    #[serde(with = "step_mode_name")]
    pub step_mode: StepMode,
    /// Workspace box minimum corner, m, base frame.
    pub box_min: [f64; 3],
    /// Workspace box maximum corner.
    pub box_max: [f64; 3],
    /// Floor for the target z (the effective lower z bound is max(box_min.z, z_min)).
    pub z_min: f64,
    /// Gripper range, m.
    pub gripper_min: f64,
    /// Gripper range, m.
    pub gripper_max: f64,
    /// Gripper change per tick, m.
    pub gripper_step_max: f64,
    /// Reach: least TCP distance from the base axis, m (UR3e shoulder
    /// singularity at 0.131 m).
    pub reach_min_radius: f64,
    /// Reach: most shoulder-to-wrist-1 distance for the tool pointing down,
    /// m (0.457 m stretched).
    pub reach_max: f64,
    /// Measured TCP outside box ∩ reach by more than this (or below the
    /// floor by more than it) stops motion: fault POSE_LIMIT, operator only.
    pub watch_margin: f64,
    /// Contact-force limit the robot program holds the servo under, N (0:
    /// off; below the robot's protective stop, 150 N on the simulator and
    /// a UR3e's default safety settings).
    pub force_limit: f64,
    /// TCP length (flange to TCP), m: not a `[limits]` key — the config
    /// sets it from `robot.tcp_length` when it loads.
    #[serde(skip)]
    pub tcp_length: f64,
}

/// `step_mode` by its config name.
mod step_mode_name {
    use s2s_shm::StepMode;
    use serde::{Deserialize, Deserializer, de::Error};

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<StepMode, D::Error> {
        match String::deserialize(d)?.as_str() {
            "clamp" => Ok(StepMode::Clamp),
            "reject" => Ok(StepMode::Reject),
            other => Err(D::Error::unknown_variant(other, &["clamp", "reject"])),
        }
    }
}

/// How far inside box ∩ floor ∩ reach the controller keeps the targets it
/// commands, m. A servo stopped at a wall from full step speed overshoots
/// (IBRL's exploration in the simulator: 5.0 and 7.4 mm past a face), and the
/// pose watch faults at `watch_margin` (5 mm) outside the region: with the
/// targets 5 mm in, the measured TCP stays inside region + margin.
pub const TARGET_INSET: f64 = 0.005;

impl Limits {
    /// The safe region (box ∩ floor ∩ reach), the one the pose watch guards.
    pub fn region(&self) -> Region {
        Region::new(self.box_min, self.box_max, self.z_min, self.reach())
    }

    /// The arm's reach (tool pointing down).
    pub fn reach(&self) -> Reach {
        Reach {
            min_radius: self.reach_min_radius,
            max: self.reach_max,
            tcp_length: self.tcp_length,
        }
    }

    /// Writes the limits into the status (the only place the status's
    /// limit fields are filled).
    pub fn publish(&self, st: &mut ControllerStatus) {
        st.step_mode = self.step_mode as u32;
        st.step_max_axis = self.step_max_axis;
        st.step_max_norm = self.step_max_norm;
        st.box_min = self.box_min;
        st.box_max = self.box_max;
        st.z_min = self.z_min;
        st.gripper_min = self.gripper_min;
        st.gripper_max = self.gripper_max;
        st.gripper_step_max = self.gripper_step_max;
        st.reach_min_radius = self.reach_min_radius;
        st.reach_max = self.reach_max;
        st.watch_margin = self.watch_margin;
        st.force_limit = self.force_limit;
        st.tcp_length = self.tcp_length;
    }

    /// The region commanded targets are clamped into: [`Self::region`] inset
    /// by [`TARGET_INSET`].
    pub fn target_region(&self) -> Region {
        self.region().inset(TARGET_INSET)
    }
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            step_max_axis: [0.01; 3],
            step_max_norm: 0.015,
            step_mode: StepMode::Clamp,
            box_min: [-0.45, -0.45, 0.0],
            box_max: [0.45, 0.45, 0.5],
            z_min: 0.02,
            gripper_min: 0.0,
            gripper_max: 0.05,
            gripper_step_max: 0.01,
            reach_min_radius: REACH_MIN_RADIUS,
            reach_max: REACH_MAX,
            watch_margin: 0.005,
            force_limit: 100.0,
            tcp_length: 0.15,
        }
    }
}

/// Relative tolerance of the second step-limit check (rounding).
const STEP_TOL: f64 = 1e-9;

/// What the filter decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    /// The new target position (m).
    pub target: [f64; 3],
    /// The new gripper target (m).
    pub gripper: f64,
    /// The step actually applied: `target - previous target`.
    pub delta: [f64; 3],
    /// Every limit that fired.
    pub flags: LimitFlags,
}

/// Largest s in [0, 1] with s·|dᵢ| ≤ axisᵢ for all i and s·‖d‖ ≤ norm.
/// `d` must be finite.
#[inline]
pub fn step_scale(d: [f64; 3], axis: [f64; 3], norm_max: f64) -> f64 {
    let mut s = 1.0f64;
    let mut m = 0.0f64;
    for i in 0..3 {
        let a = d[i].abs();
        if a > axis[i] {
            s = s.min(axis[i] / a);
        }
        m = m.max(a);
    }
    if m > 0.0 {
        // Overflow-safe norm: m · ‖d/m‖.
        let (x, y, z) = (d[0] / m, d[1] / m, d[2] / m);
        let n = m * (x * x + y * y + z * z).sqrt();
        if n > norm_max {
            s = s.min(norm_max / n);
        }
    }
    s
}

#[inline]
fn clamp(v: f64, lo: f64, hi: f64) -> f64 {
    if v < lo {
        lo
    } else if v > hi {
        hi
    } else {
        v
    }
}

/// Filters one action. `target`/`gripper` are the last executed targets
/// (finite); `action` is Δx, Δy, Δz, gripper as proposed.
#[inline]
pub fn filter(lim: &Limits, target: [f64; 3], gripper: f64, action: [f64; 4]) -> Filtered {
    let mut flags = LimitFlags::EMPTY;
    if !(action[0].is_finite()
        && action[1].is_finite()
        && action[2].is_finite()
        && action[3].is_finite())
    {
        return Filtered {
            target,
            gripper,
            delta: [0.0; 3],
            flags: LimitFlags::NON_FINITE,
        };
    }

    // 1. Step limit on the proposed step.
    let mut d = [action[0], action[1], action[2]];
    let s = step_scale(d, lim.step_max_axis, lim.step_max_norm);
    if s < 1.0 {
        match lim.step_mode {
            StepMode::Clamp => {
                flags.insert(LimitFlags::STEP_CLAMPED);
                d = [d[0] * s, d[1] * s, d[2] * s];
            }
            StepMode::Reject => {
                flags.insert(LimitFlags::STEP_REJECTED);
                d = [0.0; 3];
            }
        }
    }

    // 2. The region (box, floor, reach) on the target.
    let region = lim.region();
    let want = [target[0] + d[0], target[1] + d[1], target[2] + d[2]];
    let (desired, rflags) = region.project(want, target);
    flags.insert(rflags);
    // 3. A correction by the region must itself respect the step limit
    //    (only matters when the previous target was outside).
    let mut new_target = desired;
    if desired != want {
        let step = [
            desired[0] - target[0],
            desired[1] - target[1],
            desired[2] - target[2],
        ];
        let s2 = step_scale(step, lim.step_max_axis, lim.step_max_norm);
        if s2 < 1.0 - STEP_TOL {
            flags.insert(LimitFlags::STEP_CLAMPED);
            new_target = [
                target[0] + step[0] * s2,
                target[1] + step[1] * s2,
                target[2] + step[2] * s2,
            ];
        }
    }
    // 4. From inside, never leave: if the clamp did not settle, go along the
    //    segment from the previous target only as far as it stays inside.
    if region.contains(target, 0.0) && !region.contains(new_target, 0.0) {
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let p = [
                target[0] + (new_target[0] - target[0]) * mid,
                target[1] + (new_target[1] - target[1]) * mid,
                target[2] + (new_target[2] - target[2]) * mid,
            ];
            if region.contains(p, 0.0) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        new_target = [
            target[0] + (new_target[0] - target[0]) * lo,
            target[1] + (new_target[1] - target[1]) * lo,
            target[2] + (new_target[2] - target[2]) * lo,
        ];
        flags.insert(LimitFlags::REACH);
    }

    // 5. The inset (TARGET_INSET): a target never moves farther outside the
    //    inset region than the previous one was (from inside it, never
    //    leaves it). The inset region's excess is the region's plus the
    //    inset, so this keeps the target inside the region too, and an
    //    unmoved target (reject, NaN) stays unmoved.
    //    Only from inside the region: a target seeded outside it (a
    //    measured pose after a fault) is brought in by steps 2–4 alone,
    //    which the inset must not hold back.
    let inner = lim.target_region();
    let e0 = inner.excess(target).max(0.0);
    if region.contains(target, 0.0) && inner.excess(new_target) > e0 + 1e-12 {
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        let at = |s: f64| {
            [
                target[0] + (new_target[0] - target[0]) * s,
                target[1] + (new_target[1] - target[1]) * s,
                target[2] + (new_target[2] - target[2]) * s,
            ]
        };
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if inner.excess(at(mid)) <= e0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let was = new_target;
        new_target = at(lo);
        // which bound held it: a box face or the floor, else the reach
        let box_hit = (0..3).any(|i| was[i] < inner.lo[i] || was[i] > inner.hi[i]);
        if !box_hit {
            flags.insert(LimitFlags::REACH);
        } else if was[2] < inner.lo[2] && inner.floor_binds {
            flags.insert(LimitFlags::FLOOR);
        } else {
            flags.insert(LimitFlags::BOX);
        }
    }

    // 6. Gripper: range, then rate, then range again (range wins).
    let g_in = action[3];
    let mut g = clamp(g_in, lim.gripper_min, lim.gripper_max);
    let g_rated = clamp(
        g,
        gripper - lim.gripper_step_max,
        gripper + lim.gripper_step_max,
    );
    g = clamp(g_rated, lim.gripper_min, lim.gripper_max);
    if g != g_in {
        flags.insert(LimitFlags::GRIPPER);
    }

    Filtered {
        target: new_target,
        gripper: g,
        delta: [
            new_target[0] - target[0],
            new_target[1] - target[1],
            new_target[2] - target[2],
        ],
        flags,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lim() -> Limits {
        Limits {
            step_max_axis: [0.01, 0.01, 0.01],
            step_max_norm: 0.012,
            step_mode: StepMode::Clamp,
            box_min: [-0.3, -0.4, 0.0],
            box_max: [0.3, 0.0, 0.4],
            z_min: 0.05,
            gripper_min: 0.0,
            gripper_max: 0.05,
            gripper_step_max: 0.01,
            // Reach out of the way of these box tests (see the reach tests).
            reach_min_radius: 0.0,
            reach_max: 10.0,
            watch_margin: 0.005,
            force_limit: 100.0,
            tcp_length: 0.15,
        }
    }

    const T: [f64; 3] = [0.0, -0.2, 0.2];

    #[test]
    fn small_step_passes_unchanged() {
        let f = filter(&lim(), T, 0.02, [0.001, -0.002, 0.003, 0.025]);
        assert_eq!(f.flags, LimitFlags::EMPTY);
        assert_eq!(f.target, [0.001, -0.202, 0.203]);
        assert_eq!(f.gripper, 0.025);
    }

    #[test]
    fn nan_and_inf_are_rejected_without_motion() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for i in 0..4 {
                let mut a = [0.001, 0.001, 0.001, 0.02];
                a[i] = bad;
                let f = filter(&lim(), T, 0.02, a);
                assert_eq!(f.flags, LimitFlags::NON_FINITE);
                assert_eq!(f.target, T);
                assert_eq!(f.gripper, 0.02);
                assert_eq!(f.delta, [0.0; 3]);
            }
        }
    }

    #[test]
    fn clamp_scales_keeping_direction() {
        let f = filter(&lim(), T, 0.02, [0.1, 0.0, 0.0, 0.02]);
        assert!(f.flags.contains(LimitFlags::STEP_CLAMPED));
        assert!((f.delta[0] - 0.01).abs() < 1e-15);
        assert_eq!(f.delta[1], 0.0);
        // Norm limit binds on a diagonal step.
        let f = filter(&lim(), T, 0.02, [0.01, 0.01, 0.0, 0.02]);
        let n = (f.delta[0].powi(2) + f.delta[1].powi(2)).sqrt();
        assert!((n - 0.012).abs() < 1e-12, "{n}");
        assert!((f.delta[0] - f.delta[1]).abs() < 1e-15);
    }

    #[test]
    fn huge_step_is_clamped_not_zeroed() {
        let f = filter(&lim(), T, 0.02, [1e308, -1e308, 0.0, 0.02]);
        assert!(f.flags.contains(LimitFlags::STEP_CLAMPED));
        assert!(f.delta[0] > 0.008 && f.delta[1] < -0.008, "{:?}", f.delta);
    }

    #[test]
    fn reject_does_not_move() {
        let l = Limits {
            step_mode: StepMode::Reject,
            ..lim()
        };
        let f = filter(&l, T, 0.02, [0.02, 0.0, 0.0, 0.03]);
        assert!(f.flags.contains(LimitFlags::STEP_REJECTED));
        assert_eq!(f.target, T);
        assert_eq!(f.gripper, 0.03);
    }

    #[test]
    fn floor_and_box() {
        let f = filter(&lim(), [0.0, -0.2, 0.055], 0.02, [0.0, 0.0, -0.01, 0.02]);
        assert!(f.flags.contains(LimitFlags::FLOOR));
        // targets stay TARGET_INSET inside the floor and the faces
        assert!(
            (f.target[2] - (0.05 + TARGET_INSET)).abs() < 1e-12,
            "{:?}",
            f.target
        );
        let f = filter(&lim(), [0.29, -0.2, 0.2], 0.02, [0.01, 0.0, 0.0, 0.02]);
        assert!(f.flags.contains(LimitFlags::BOX));
        assert!(
            (f.target[0] - (0.3 - TARGET_INSET)).abs() < 1e-12,
            "{:?}",
            f.target
        );
    }

    #[test]
    fn outside_box_seed_moves_back_by_at_most_step_max() {
        let f = filter(&lim(), [0.5, -0.2, 0.2], 0.02, [0.0, 0.0, 0.0, 0.02]);
        assert!(f.flags.contains(LimitFlags::BOX));
        assert!((f.delta[0] + 0.01).abs() < 1e-12, "{:?}", f.delta);
    }

    #[test]
    fn gripper_range_and_rate() {
        let f = filter(&lim(), T, 0.02, [0.0, 0.0, 0.0, 0.2]);
        assert!(f.flags.contains(LimitFlags::GRIPPER));
        assert!((f.gripper - 0.03).abs() < 1e-15);
        let f = filter(&lim(), T, 0.005, [0.0, 0.0, 0.0, -1.0]);
        assert_eq!(f.gripper, 0.0);
    }

    #[test]
    fn a_step_at_the_limit_is_not_flagged_clamped() {
        // Issue 12: 0.01 executed as 0.010000000000000009 and flagged.
        let l = Limits {
            step_max_norm: 0.015,
            ..lim()
        };
        for t in [
            [-0.2435, -0.0275, 0.202],
            [0.1, -0.3, 0.05],
            [-0.29, -0.11, 0.33],
        ] {
            for d in [
                [0.01, 0.0, 0.0],
                [0.0, -0.01, 0.0],
                [0.0, 0.0, 0.01],
                [0.01, 0.01, 0.0],
            ] {
                let f = filter(&l, t, 0.02, [d[0], d[1], d[2], 0.02]);
                assert!(
                    !f.flags.contains(LimitFlags::STEP_CLAMPED),
                    "{t:?} {d:?}: {:?}",
                    f.flags
                );
            }
        }
        // Against a box wall, too (the region moved the target).
        let f = filter(&l, [0.295, -0.2, 0.2], 0.02, [0.01, 0.01, 0.0, 0.02]);
        assert!(f.flags.contains(LimitFlags::BOX));
        assert!(!f.flags.contains(LimitFlags::STEP_CLAMPED), "{:?}", f.flags);
    }

    #[test]
    fn reach_clamps_like_the_box() {
        let l = Limits {
            box_min: [-0.6, -0.6, 0.0],
            box_max: [0.6, 0.6, 0.6],
            reach_min_radius: REACH_MIN_RADIUS,
            reach_max: REACH_MAX,
            ..lim()
        };
        let r = l.region();
        // Walking outward along -x at z 0.3 stops at the reach bound.
        let mut t = [-0.25, -0.1, 0.3];
        let mut flagged = false;
        for _ in 0..60 {
            let f = filter(&l, t, 0.02, [-0.01, 0.0, 0.0, 0.02]);
            assert!(r.contains(f.target, 1e-12), "{:?}", f.target);
            flagged |= f.flags.contains(LimitFlags::REACH);
            t = f.target;
        }
        assert!(flagged);
        assert!(
            r.reach.stretch(t) > r.reach.max - TARGET_INSET - 0.005,
            "{t:?}"
        );
        assert!(l.target_region().contains(t, 1e-12), "{t:?}");
    }
}
