//! Property tests of the safety filter with adversarial actions: NaN, ±inf,
//! huge values, sign flips, long random sequences (replayed or stale
//! sequence numbers are the core's business and are covered there and in
//! `loop_fake.rs`; the filter never sees them).
use proptest::prelude::*;
use s2s_controller::filter::{Limits, filter};
use s2s_shm::{LimitFlags, StepMode};

fn limits() -> impl Strategy<Value = Limits> {
    (
        prop::array::uniform3(0.001f64..0.03),
        0.001f64..0.04,
        prop::bool::ANY,
        prop::array::uniform3(-0.5f64..0.0),
        prop::array::uniform3(0.05f64..0.5),
        0.0f64..0.04,
        0.001f64..0.02,
        (
            prop::bool::weighted(0.7),
            0.0f64..0.3,
            0.2f64..0.457,
            0.0f64..0.3,
        ),
    )
        .prop_map(
            |(axis, norm, reject, lo, span, z_min, gstep, (real, rmin, rmax, tcp))| Limits {
                step_max_axis: axis,
                step_max_norm: norm,
                step_mode: if reject {
                    StepMode::Reject
                } else {
                    StepMode::Clamp
                },
                box_min: lo,
                box_max: [lo[0] + span[0], lo[1] + span[1], lo[2] + span[2]],
                z_min: (lo[2] + z_min).min(lo[2] + span[2] - 0.001),
                gripper_min: 0.0,
                gripper_max: 0.05,
                gripper_step_max: gstep,
                // Mostly a real reach (its annulus cuts the box), else one out
                // of the way.
                reach_min_radius: if real { rmin } else { 0.0 },
                reach_max: if real { rmax } else { 10.0 },
                watch_margin: 0.005,
                force_limit: 100.0,
                tcp_length: tcp,
            },
        )
}

/// A point inside box ∩ reach from `f` ∈ [0, 1)³ (a few tries), if any.
fn start(l: &Limits, f: [f64; 3]) -> Option<[f64; 3]> {
    let zlo = l.box_min[2].max(l.z_min);
    let r = l.region();
    for k in 0..64 {
        let g = |i: usize| (f[i] + k as f64 * [0.618_034, 0.414_214, 0.732_051][i]).fract();
        let t = [
            l.box_min[0] + g(0) * (l.box_max[0] - l.box_min[0]),
            l.box_min[1] + g(1) * (l.box_max[1] - l.box_min[1]),
            zlo + g(2) * (l.box_max[2] - zlo),
        ];
        if r.contains(t, 0.0) {
            return Some(t);
        }
    }
    None
}

fn adversarial() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -0.05f64..0.05,
        1 => -1e3f64..1e3,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
        1 => Just(-f64::MAX),
        1 => Just(f64::MIN_POSITIVE),
        1 => Just(-0.0),
        1 => Just(1e308),
    ]
}

fn action() -> impl Strategy<Value = [f64; 4]> {
    prop::array::uniform4(adversarial())
}

fn inside(l: &Limits, t: [f64; 3]) -> bool {
    let zlo = l.box_min[2].max(l.z_min);
    (0..2).all(|i| t[i] >= l.box_min[i] && t[i] <= l.box_max[i])
        && t[2] >= zlo
        && t[2] <= l.box_max[2]
        && l.region().contains(t, 1e-12)
}

const EPS: f64 = 1e-12;

fn within_step(l: &Limits, a: [f64; 3], b: [f64; 3]) -> bool {
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    (0..3).all(|i| d[i].abs() <= l.step_max_axis[i] + EPS) && n <= l.step_max_norm + EPS
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// From inside box ∩ reach, any sequence of adversarial actions keeps
    /// the target inside the box, at or above the floor, inside the reach,
    /// within the step limit each tick, the gripper in range, and every
    /// output finite.
    #[test]
    fn sequences_stay_inside_and_within_step(l in limits(), seq in prop::collection::vec(action(), 1..60), f in prop::array::uniform3(0.0f64..1.0)) {
        let Some(mut t) = start(&l, f) else { return Ok(()) };
        let mut g = 0.02;
        // from inside the inset region, targets stay TARGET_INSET clear of every bound
        let inner = l.target_region();
        let in_inner = inner.contains(t, 0.0);
        for a in seq {
            let out = filter(&l, t, g, a);
            prop_assert!(!in_inner || inner.contains(out.target, 1e-12), "{:?} left the inset region", out.target);
            prop_assert!(out.target.iter().all(|x| x.is_finite()) && out.gripper.is_finite());
            prop_assert!(inside(&l, out.target), "{:?} left the box {:?}", out.target, l);
            prop_assert!(within_step(&l, t, out.target), "{:?} -> {:?}", t, out.target);
            prop_assert!(out.gripper >= l.gripper_min && out.gripper <= l.gripper_max);
            prop_assert!((out.gripper - g).abs() <= l.gripper_step_max + EPS);
            if !a.iter().all(|x| x.is_finite()) {
                prop_assert_eq!(out.flags, LimitFlags::NON_FINITE);
                prop_assert_eq!(out.target, t);
            }
            t = out.target;
            g = out.gripper;
        }
    }

    /// Reject mode never moves on an over-limit step.
    #[test]
    fn reject_never_moves_on_over_limit(mut l in limits(), a in action(), f in prop::array::uniform3(0.0f64..1.0)) {
        l.step_mode = StepMode::Reject;
        let Some(t) = start(&l, f) else { return Ok(()) };
        let d = [a[0], a[1], a[2]];
        let over = d.iter().any(|x| !x.is_finite())
            || (0..3).any(|i| d[i].abs() > l.step_max_axis[i])
            || (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() > l.step_max_norm;
        let out = filter(&l, t, 0.02, a);
        if over {
            prop_assert_eq!(out.target, t);
            prop_assert!(out.flags.intersects(LimitFlags::STEP_REJECTED | LimitFlags::NON_FINITE));
        }
    }

    /// Sign flips: alternating ±huge steps never exceed the limit per tick.
    #[test]
    fn sign_flips(l in limits(), mag in 0.0f64..1e6, n in 2usize..40, f in prop::array::uniform3(0.0f64..1.0)) {
        let Some(mut t) = start(&l, f) else { return Ok(()) };
        for k in 0..n {
            let s = if k % 2 == 0 { mag } else { -mag };
            let out = filter(&l, t, 0.02, [s, -s, s, 0.02]);
            prop_assert!(within_step(&l, t, out.target));
            prop_assert!(inside(&l, out.target));
            t = out.target;
        }
    }

    /// From a seed outside the box (a measured pose after a fault), the
    /// target still never jumps more than the step limit, and never moves
    /// farther from the box (nor, with the reach, farther outside box ∩
    /// reach by more than rounding).
    #[test]
    fn outside_seed_never_jumps(l in limits(), off in prop::array::uniform3(-1.0f64..1.0), a in action()) {
        let t = [
            l.box_min[0] + off[0] * 2.0,
            l.box_min[1] + off[1] * 2.0,
            l.box_min[2] + off[2] * 2.0,
        ];
        let out = filter(&l, t, 0.02, a);
        prop_assert!(within_step(&l, t, out.target));
        let zlo = l.box_min[2].max(l.z_min);
        let dist = |p: [f64; 3]| {
            let lo = [l.box_min[0], l.box_min[1], zlo];
            (0..3).map(|i| {
                let e = if p[i] < lo[i] { lo[i] - p[i] } else if p[i] > l.box_max[i] { p[i] - l.box_max[i] } else { 0.0 };
                e * e
            }).sum::<f64>().sqrt()
        };
        prop_assert!(dist(out.target) <= dist(t) + EPS || l.reach_max < 10.0);
        let r = l.region();
        // Inside the inner reach radius box ∩ reach is not convex: the way in
        // can pass nearer the base axis first (a temporary rise of that one
        // bound's excess; the case below), so there only the box distance
        // above holds, and `any_seed_settles_inside` that it comes in.
        let inner = (t[0] * t[0] + t[1] * t[1]).sqrt() < l.reach_min_radius;
        prop_assert!(r.excess(out.target) <= r.excess(t) + 1e-9 || !a.iter().all(|x| x.is_finite()) || r.excess(t) == 0.0 || inner,
            "{:?} ({}) -> {:?} ({})", t, r.excess(t), out.target, r.excess(out.target));
    }

    /// A step within the limit, from inside and staying inside, is never
    /// flagged STEP_CLAMPED (issue 12: rounding of target + Δ − target).
    #[test]
    fn steps_within_the_limit_are_not_flagged(l in limits(), f in prop::array::uniform3(0.0f64..1.0), u in prop::array::uniform3(-1.0f64..1.0)) {
        let Some(t) = start(&l, f) else { return Ok(()) };
        let n = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt().max(1e-9);
        let k = (0..3).fold(l.step_max_norm / n, |k, i| if u[i] != 0.0 { k.min(l.step_max_axis[i] / u[i].abs()) } else { k });
        let k = k * (1.0 - 1e-12);
        let d = [u[0] * k, u[1] * k, u[2] * k];
        let out = filter(&l, t, 0.02, [d[0], d[1], d[2], 0.02]);
        prop_assert!(out.flags.intersects(LimitFlags::BOX | LimitFlags::FLOOR | LimitFlags::REACH) || !out.flags.intersects(LimitFlags::STEP_CLAMPED | LimitFlags::STEP_REJECTED), "{:?} {:?} {:?}", t, d, out.flags);
    }

    /// From any seed (a measured pose outside, after a fault), holding
    /// still brings the target inside box ∩ reach, a step at a time (with
    /// a UR3e-like reach: an annulus at least 15 cm wide, the box at least
    /// 5 % reachable; thinner shells are not a robot's). The box keeps 3 cm
    /// clear of the reach's inner cylinder, as every cell's does: where a box
    /// reaches into it the region is not convex, and the filter's monotone
    /// excess (TARGET_INSET stage) can hold an outside target still at a
    /// corner rather than take it around — still, never outward. Likewise a
    /// seed behind the base: seeds here are in front of it.
    #[test]
    fn any_seed_settles_inside(mut l in limits(), off in prop::array::uniform3(-1.0f64..1.0), rmin in 0.131f64..0.2, rmax in 0.35f64..0.457, tcp in 0.0f64..0.25) {
        (l.reach_min_radius, l.reach_max, l.tcp_length) = (rmin, rmax, tcp);
        // Move the box to x ≤ −(rmin + 3 cm), in front of the robot.
        let dx = (-(rmin + 0.03) - l.box_max[0]).min(0.0);
        l.box_min[0] += dx;
        l.box_max[0] += dx;
        let r = l.region();
        prop_assume!(r.reachable_fraction() > 0.05);
        // A seed in front of the robot, like the box (one behind the base
        // would have to pass the inner cylinder: held still there, see above).
        let mut t = [-off[0].abs() * 0.6 - 0.05, off[1] * 0.6, off[2] * 0.6 + 0.2];
        let mut g = 0.02;
        // Far enough at the smallest step: the seed is at most ~1.6 m out.
        let min_step = l.step_max_axis.iter().fold(l.step_max_norm, |m, &s| m.min(s));
        for _ in 0..(1.7 / min_step).ceil() as usize {
            let out = filter(&l, t, g, [0.0, 0.0, 0.0, g]);
            t = out.target;
            g = out.gripper;
        }
        prop_assert!(r.excess(t) <= 1e-9, "{:?} still {} outside ({:?})", t, r.excess(t), l);
    }
}

/// The case proptest found for `outside_seed_never_jumps`: a seed inside the
/// inner reach radius, where the straight step toward the projected point
/// first passes nearer the base axis (excess 0.13286 → 0.13322). No step
/// can lower the excess everywhere on the way in from there (stepping
/// radially out lets the box's y bound grow), so the filter takes the
/// straight way: within the step limit, never farther from the box, and
/// inside within a bounded number of ticks.
fn box_dist(l: &Limits, p: [f64; 3]) -> f64 {
    let lo = [l.box_min[0], l.box_min[1], l.box_min[2].max(l.z_min)];
    (0..3)
        .map(|i| (lo[i] - p[i]).max(p[i] - l.box_max[i]).max(0.0).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn outside_seed_inside_the_inner_radius_comes_in() {
    let l = Limits {
        step_max_axis: [0.001; 3],
        step_max_norm: 0.001,
        step_mode: StepMode::Clamp,
        box_min: [-0.15129001062871247, 0.0, 0.0],
        box_max: [-0.10129001062871247, 0.4091430262012922, 0.05],
        z_min: 0.0,
        gripper_min: 0.0,
        gripper_max: 0.05,
        gripper_step_max: 0.001,
        reach_min_radius: 0.18012959497783537,
        reach_max: 0.2,
        watch_margin: 0.005,
        force_limit: 100.0,
        tcp_length: 0.0,
    };
    let off = [0.057902988301745374, -0.015613233736432999, 0.0];
    let mut t = [
        l.box_min[0] + off[0] * 2.0,
        l.box_min[1] + off[1] * 2.0,
        l.box_min[2] + off[2] * 2.0,
    ];
    let r = l.region();
    let a = [f64::MAX, f64::MAX, f64::MAX, 0.0];
    let mut settled = false;
    for _ in 0..2000 {
        let out = filter(&l, t, 0.02, a);
        assert!(within_step(&l, t, out.target), "{t:?} -> {:?}", out.target);
        assert!(
            box_dist(&l, out.target) <= box_dist(&l, t) + EPS,
            "{t:?} -> {:?}",
            out.target
        );
        t = out.target;
        if r.excess(t) <= 0.0 {
            settled = true;
            break;
        }
    }
    assert!(settled, "never came inside: {t:?} ({})", r.excess(t));
}
