//! Planning a demo: a generated trajectory resampled into one waypoint
//! per tick within the controller's step limits, the Δ that walks the
//! target along it, and the gripper rule.
use super::{DemoError, Result};
pub use crate::formats::demo::{GripperRule, StepLimits};
use s2s_shm::ControllerStatus;

/// The first low point of a path: the index of the lowest point before the
/// path first rises 1 cm above its lowest height so far (where a grasp
/// closes). `None` when it never rises again.
pub fn first_low_point(path: &[[f64; 3]]) -> Option<usize> {
    let mut low = 0usize;
    for (i, p) in path.iter().enumerate() {
        if p[2] < path[low][2] {
            low = i;
        } else if p[2] > path[low][2] + 0.01 && low > 0 {
            return Some(low);
        }
    }
    None
}

/// One tick of a demo's plan: the target and the gripper opening.
pub type PlanTick = ([f64; 3], f64);

/// The per-tick plan of a demo: (target, gripper opening) for each tick
/// before the settle ticks, and the opening while settling.
pub fn gripper_plan(
    waypoints: &[[f64; 3]],
    rule: GripperRule,
    open: f64,
    closed: f64,
    grip_ticks: usize,
) -> Result<(Vec<PlanTick>, f64)> {
    match rule {
        GripperRule::Hold => Ok((waypoints.iter().map(|w| (*w, open)).collect(), open)),
        GripperRule::PickPlace => {
            let g = first_low_point(waypoints).ok_or_else(|| {
                DemoError::Invalid(
                    "gripper rule pick-place: the path has no low point it rises from (no grasp)"
                        .into(),
                )
            })?;
            let mut plan: Vec<PlanTick> = waypoints[..=g].iter().map(|w| (*w, open)).collect();
            plan.extend(std::iter::repeat_n((waypoints[g], closed), grip_ticks));
            plan.extend(waypoints[g + 1..].iter().map(|w| (*w, closed)));
            Ok((plan, open))
        }
    }
}

impl StepLimits {
    /// From the controller status.
    pub fn of(s: &ControllerStatus) -> Self {
        Self {
            axis: s.step_max_axis,
            norm: s.step_max_norm,
        }
    }

    /// The largest step length that every limit allows in any direction.
    pub fn isotropic(&self) -> Option<f64> {
        self.axis
            .iter()
            .copied()
            .chain(std::iter::once(self.norm))
            .filter(|v| v.is_finite() && *v > 0.0)
            .reduce(f64::min)
    }

    /// Whether `d` passes the limits unclamped (with a relative slack `eps`).
    pub fn admits(&self, d: [f64; 3], eps: f64) -> bool {
        let axis_ok =
            (0..3).all(|i| self.axis[i] <= 0.0 || d[i].abs() <= self.axis[i] * (1.0 + eps));
        axis_ok && (self.norm <= 0.0 || norm(d) <= self.norm * (1.0 + eps))
    }
}

pub(crate) use crate::support::geometry::{dist, lerp, norm, sub};

/// Resamples the polyline `start → path[0] → … → path[n-1]` by arc length
/// into waypoints `step` apart (the last one exactly the path's end, closer).
/// The start itself is not a waypoint: waypoint k is the target after k+1
/// ticks, so consecutive targets are never more than `step` apart.
pub fn plan_waypoints(start: [f64; 3], path: &[[f64; 3]], step: f64) -> Vec<[f64; 3]> {
    let mut pts = Vec::with_capacity(path.len() + 1);
    pts.push(start);
    pts.extend_from_slice(path);
    let mut out = Vec::new();
    if step.is_nan() || step <= 0.0 {
        return out;
    }
    let mut next = step; // arc length of the next waypoint
    let mut s0 = 0.0; // arc length at pts[i]
    for w in pts.windows(2) {
        let len = dist(w[0], w[1]);
        while len > 0.0 && next <= s0 + len {
            out.push(lerp(w[0], w[1], (next - s0) / len));
            next += step;
        }
        s0 += len;
    }
    let end = *pts.last().unwrap_or(&start);
    if out.last().is_none_or(|l| dist(*l, end) > 1e-9) && s0 > 0.0 {
        out.push(end);
    }
    out
}

/// Relative margin kept below the controller's step limits when a Δ has to
/// be scaled down: scaling exactly to the limit can land one ulp above it
/// (`d · (a/|d|)` rounds either way, and the controller computes the norm
/// its own overflow-safe way), which the controller's filter then flags as
/// STEP_CLAMPED. Seen after a held tick, when the base is re-seeded from the
/// measured pose and the next waypoint is further than one step away.
const CLAMP_MARGIN: f64 = 1e-9;

/// Scales `d` down so that it passes `lim` strictly (keeps the direction).
pub fn clamp_step(d: [f64; 3], lim: &StepLimits) -> [f64; 3] {
    let mut k: f64 = 1.0;
    for (di, ai) in d.iter().zip(lim.axis) {
        if ai > 0.0 && di.abs() > ai {
            k = k.min(ai / di.abs());
        }
    }
    let n = norm(d);
    if lim.norm > 0.0 && n > lim.norm {
        k = k.min(lim.norm / n);
    }
    if k < 1.0 {
        k *= 1.0 - CLAMP_MARGIN;
    }
    [d[0] * k, d[1] * k, d[2] * k]
}

/// The action's Δ from the controller's current target (`base`) towards
/// `waypoint`, within the limits.
pub fn delta_towards(base: [f64; 3], waypoint: [f64; 3], lim: &StepLimits) -> [f64; 3] {
    clamp_step(sub(waypoint, base), lim)
}

/// The Δ sequence that walks a target from `start` through `waypoints`,
/// integrating like the controller (`target += Δ`).
pub fn action_sequence(start: [f64; 3], waypoints: &[[f64; 3]], lim: &StepLimits) -> Vec<[f64; 3]> {
    let mut t = start;
    waypoints
        .iter()
        .map(|w| {
            let d = delta_towards(t, *w, lim);
            t = [t[0] + d[0], t[1] + d[1], t[2] + d[2]];
            d
        })
        .collect()
}

/// Distance from `p` to the polyline `path`.
pub fn dist_to_polyline(p: [f64; 3], path: &[[f64; 3]]) -> f64 {
    if path.len() == 1 {
        return dist(p, path[0]);
    }
    path.windows(2)
        .map(|s| {
            let d = sub(s[1], s[0]);
            let l2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let t = if l2 > 0.0 {
                let v = sub(p, s[0]);
                ((v[0] * d[0] + v[1] * d[1] + v[2] * d[2]) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            dist(p, lerp(s[0], s[1], t))
        })
        .fold(f64::INFINITY, f64::min)
}

pub(crate) fn mean_dist(path: &[[f64; 3]], to: &[[f64; 3]]) -> f64 {
    if path.is_empty() || to.is_empty() {
        return f64::NAN;
    }
    path.iter().map(|p| dist_to_polyline(*p, to)).sum::<f64>() / path.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: StepLimits = StepLimits {
        axis: [0.01, 0.01, 0.01],
        norm: 0.015,
    };

    #[test]
    fn collect_waypoints_respect_step_max_and_end_on_the_path_end() {
        let start = [-0.3, -0.2, 0.2];
        let path: Vec<[f64; 3]> = (0..100)
            .map(|i| {
                let t = i as f64 / 99.0;
                [
                    -0.25 + 0.1 * t,
                    -0.1 + 0.05 * (6.0 * t).sin(),
                    0.2 - 0.15 * t,
                ]
            })
            .collect();
        let step = 0.9 * LIM.isotropic().unwrap();
        assert!((step - 0.009).abs() < 1e-12);
        let wps = plan_waypoints(start, &path, step);
        assert!(dist(*wps.last().unwrap(), *path.last().unwrap()) < 1e-12);
        let mut prev = start;
        for w in &wps {
            assert!(dist(*w, prev) <= step + 1e-9, "{w:?} {prev:?}");
            prev = *w;
        }
        // Every waypoint lies on the polyline start → path.
        let mut full = vec![start];
        full.extend(&path);
        for w in &wps {
            assert!(dist_to_polyline(*w, &full) < 1e-9);
        }
        // The controller's clamp never fires: Δ integrates to the waypoints exactly.
        let acts = action_sequence(start, &wps, &LIM);
        let mut t = start;
        for (d, w) in acts.iter().zip(&wps) {
            assert!(LIM.admits(*d, 0.0), "{d:?}");
            t = [t[0] + d[0], t[1] + d[1], t[2] + d[2]];
            assert!(dist(t, *w) < 1e-12);
        }
    }

    #[test]
    fn collect_clamp_keeps_direction_within_every_limit() {
        let d = clamp_step([0.05, -0.002, 0.03], &LIM);
        assert!(LIM.admits(d, 1e-12));
        assert!((d[0] - 0.01).abs() < 1e-10);
        assert!((d[2] / d[0] - 0.6).abs() < 1e-12);
        let small = [0.001, 0.002, -0.003];
        assert_eq!(clamp_step(small, &LIM), small);
        // A scaled Δ is strictly inside every limit, as the controller's
        // filter checks it (`|d_i| > axis_i`, overflow-safe norm), for many
        // directions and sizes: no STEP_CLAMPED from rounding.
        let mut x = 0.123_456_789f64;
        for _ in 0..20_000 {
            let mut r = [0.0; 3];
            for v in r.iter_mut() {
                x = (x * 9301.0 + 0.497_31).fract();
                *v = (x - 0.5) * 0.2;
            }
            let d = clamp_step(r, &LIM);
            for (di, ai) in d.iter().zip(LIM.axis) {
                assert!(di.abs() <= ai, "{d:?} over axis {ai}");
            }
            let m = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if m > 0.0 {
                let (a, b, c) = (d[0] / m, d[1] / m, d[2] / m);
                let n = m * (a * a + b * b + c * c).sqrt();
                assert!(n <= LIM.norm, "{d:?} norm {n} over {}", LIM.norm);
            }
        }
        // A target far from the waypoint (after a re-seed) is approached in limited steps.
        let acts = action_sequence([0.0; 3], &[[0.1, 0.0, 0.0]], &LIM);
        assert!((acts[0][0] - 0.01).abs() < 1e-10);
    }

    #[test]
    fn pick_place_rule_closes_at_the_first_low_point_and_opens_at_the_end() {
        // down to z 0.10 (grasp), up to 0.20, across, down to 0.05 (place)
        let mut path: Vec<[f64; 3]> = (0..=10)
            .map(|i| [0.0, 0.0, 0.2 - 0.01 * i as f64])
            .collect();
        path.extend((1..=10).map(|i| [0.0, 0.0, 0.1 + 0.01 * i as f64]));
        path.extend((1..=15).map(|i| [0.01 * i as f64, 0.0, 0.2 - 0.01 * i as f64]));
        assert_eq!(first_low_point(&path), Some(10));
        let (plan, settle) = gripper_plan(&path, GripperRule::PickPlace, 0.05, 0.0, 4).unwrap();
        assert_eq!(plan.len(), path.len() + 4);
        assert!(plan[..=10].iter().all(|p| p.1 == 0.05));
        assert!(plan[11..].iter().all(|p| p.1 == 0.0));
        assert!(
            plan[10..15].iter().all(|p| p.0 == path[10]),
            "waits at the grasp"
        );
        assert_eq!(settle, 0.05);
        // a path that only goes down has no grasp: refused, with the reason
        let down: Vec<[f64; 3]> = (0..10).map(|i| [0.0, 0.0, 0.2 - 0.01 * i as f64]).collect();
        let e = gripper_plan(&down, GripperRule::PickPlace, 0.05, 0.0, 4).unwrap_err();
        assert!(e.to_string().contains("no low point"), "{e}");
        let (hold, s) = gripper_plan(&down, GripperRule::Hold, 0.0, 0.0, 4).unwrap();
        assert_eq!((hold.len(), s), (10, 0.0));
    }

    #[test]
    fn collect_degenerate_paths() {
        assert!(plan_waypoints([0.0; 3], &[[0.0; 3], [0.0; 3]], 0.01).is_empty());
        assert!(plan_waypoints([0.0; 3], &[[0.1, 0.0, 0.0]], 0.0).is_empty());
        let w = plan_waypoints([0.0; 3], &[[0.025, 0.0, 0.0]], 0.01);
        assert_eq!(w.len(), 3);
        assert!((w[2][0] - 0.025).abs() < 1e-12);
    }
}
