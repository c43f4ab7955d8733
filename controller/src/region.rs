//! The safe region: the workspace box (with its floor) intersected with the
//! reach of a UR3e whose tool points down. Pure functions on fixed arrays,
//! used by the safety filter (clamping targets), the pose watch (measured
//! TCP on every RTDE packet), homing (the planned path and the joint move
//! home checked along its length) and config validation.
//!
//! Reach, for the tool pointing down (the contract: the policy does not
//! command orientation): the wrist-1 centre then sits at
//! radial distance √(ρ² − d4²) − d5 from the base axis in the arm's plane and
//! height z + tcp_length + d6 above the TCP, so with the shoulder at height
//! d1 the arm must stretch
//! `stretch = √((√(ρ² − d4²) − d5)² + (z + tcp_length + d6 − d1)²)`,
//! at most a2 + a3 = 0.457 m (straight elbow, singular). The limit keeps
//! `stretch ≤ reach_max` (default 0.43 m: the elbow stays bent by at least
//! about 40°; issue 12's drift happened at 0.448 m) and
//! `ρ ≥ reach_min_radius` (default 0.145 m; the shoulder singularity is at
//! ρ = d4 = 0.131 m), ρ = √(x² + y²).

use s2s_shm::LimitFlags;

use crate::kin::{self, DH_D};

/// Default least TCP distance from the base axis, m.
pub const REACH_MIN_RADIUS: f64 = 0.145;
/// Default most stretch of the arm (shoulder to wrist-1 centre), m.
pub const REACH_MAX: f64 = 0.43;

/// The reach limit (tool pointing down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    /// Least TCP distance from the base axis, m.
    pub min_radius: f64,
    /// Most shoulder-to-wrist-1 distance, m.
    pub max: f64,
    /// TCP length (flange to TCP along the tool axis), m.
    pub tcp_length: f64,
}

impl Default for Reach {
    fn default() -> Self {
        Reach {
            min_radius: REACH_MIN_RADIUS,
            max: REACH_MAX,
            tcp_length: 0.15,
        }
    }
}

#[inline]
fn hypot(a: f64, b: f64) -> f64 {
    (a * a + b * b).sqrt()
}

impl Reach {
    /// Height of the shoulder above the TCP's "wrist plane" offset.
    #[inline]
    fn h_offset(&self) -> f64 {
        self.tcp_length + DH_D[5] - DH_D[0]
    }

    /// The arm's stretch (shoulder to wrist-1 centre) for a TCP at `p`.
    #[inline]
    pub fn stretch(&self, p: [f64; 3]) -> f64 {
        let rho = hypot(p[0], p[1]);
        let ra = (rho * rho - DH_D[3] * DH_D[3]).max(0.0).sqrt();
        hypot(ra - DH_D[4], p[2] + self.h_offset())
    }
}

/// Box ∩ floor ∩ reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    /// Lower corner (z: max(box_min.z, z_min)).
    pub lo: [f64; 3],
    /// Upper corner.
    pub hi: [f64; 3],
    /// Whether the lower z bound is the floor (`z_min`) rather than the box.
    pub floor_binds: bool,
    /// The reach limit.
    pub reach: Reach,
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

impl Region {
    /// The region of a box, a floor and a reach.
    pub fn new(box_min: [f64; 3], box_max: [f64; 3], z_min: f64, reach: Reach) -> Self {
        Region {
            lo: [box_min[0], box_min[1], box_min[2].max(z_min)],
            hi: box_max,
            floor_binds: z_min >= box_min[2],
            reach,
        }
    }

    /// The region shrunk by `d` m on every bound: box faces and floor moved
    /// in, the reach's least radius up and its most stretch down (what the
    /// controller commands targets into, see [`crate::filter::TARGET_INSET`]).
    pub fn inset(&self, d: f64) -> Region {
        Region {
            lo: self.lo.map(|v| v + d),
            hi: self.hi.map(|v| v - d),
            floor_binds: self.floor_binds,
            reach: Reach {
                min_radius: self.reach.min_radius + d,
                max: self.reach.max - d,
                tcp_length: self.reach.tcp_length,
            },
        }
    }

    /// How far `p` is outside, m (negative inside: minus the distance to the
    /// nearest bound; the largest excess over the six
    /// box faces and the two reach bounds; the stretch excess is measured at
    /// the wrist, which moves about as far as the TCP). Non-finite: +inf.
    #[inline]
    pub fn excess(&self, p: [f64; 3]) -> f64 {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            return f64::INFINITY;
        }
        let mut e = f64::NEG_INFINITY;
        for ((&x, &lo), &hi) in p.iter().zip(&self.lo).zip(&self.hi) {
            e = e.max(lo - x).max(x - hi);
        }
        e = e.max(self.reach.min_radius - hypot(p[0], p[1]));
        e.max(self.reach.stretch(p) - self.reach.max)
    }

    /// True when `p` is inside the region grown by `margin`.
    #[inline]
    pub fn contains(&self, p: [f64; 3], margin: f64) -> bool {
        self.excess(p) <= margin
    }

    /// Moves `p` into the region: box and floor clamp, then the reach bounds
    /// (radially, azimuth kept), alternated until inside (at most 64 rounds:
    /// a point near where a box face meets a reach bound needs more than a
    /// few); `toward` (a point inside, e.g.
    /// the previous target) gives the direction when `p` sits on the base
    /// axis. Returns the point and the limits that fired. The result may
    /// still be outside by rounding or in a corner the rounds do not settle;
    /// [`crate::filter::filter`] then falls back to the segment from its
    /// previous target.
    pub fn project(&self, p: [f64; 3], toward: [f64; 3]) -> ([f64; 3], LimitFlags) {
        let mut x = p;
        let mut flags = LimitFlags::EMPTY;
        for _ in 0..64 {
            for i in 0..3 {
                let c = clamp(x[i], self.lo[i], self.hi[i]);
                if c != x[i] {
                    if i == 2 && x[2] < self.lo[2] && self.floor_binds {
                        flags.insert(LimitFlags::FLOOR);
                    } else {
                        flags.insert(LimitFlags::BOX);
                    }
                    x[i] = c;
                }
            }
            if self.contains(x, 0.0) {
                break;
            }
            let r = &self.reach;
            let s = r.stretch(x);
            if s > r.max {
                let rho = hypot(x[0], x[1]);
                let ra = (rho * rho - DH_D[3] * DH_D[3]).max(0.0).sqrt();
                let k = r.max * (1.0 - 1e-12) / s;
                let ra2 = ((ra - DH_D[4]) * k + DH_D[4]).max(0.0);
                let rho2 = hypot(ra2, DH_D[3]);
                if rho > 1e-12 {
                    x[0] *= rho2 / rho;
                    x[1] *= rho2 / rho;
                }
                x[2] = (x[2] + r.h_offset()) * k - r.h_offset();
                flags.insert(LimitFlags::REACH);
            }
            let rho = hypot(x[0], x[1]);
            if rho < r.min_radius {
                // Push out to the circle ρ = m; near the axis the way out
                // is free: of the candidates, the nearest inside (else the
                // least outside).
                let m = r.min_radius * (1.0 + 1e-12);
                let c = [
                    0.5 * (self.lo[0] + self.hi[0]),
                    0.5 * (self.lo[1] + self.hi[1]),
                ];
                let dirs = [
                    [x[0], x[1]],
                    [c[0], c[1]],
                    [self.lo[0], self.lo[1]],
                    [self.lo[0], self.hi[1]],
                    [self.hi[0], self.lo[1]],
                    [self.hi[0], self.hi[1]],
                    [-1.0, 0.0],
                    [1.0, 0.0],
                    [0.0, -1.0],
                    [0.0, 1.0],
                ];
                // The nearest candidate inside, else the least outside.
                let here = x;
                let mut best = x;
                let mut best_key = (1u8, f64::INFINITY);
                let mut consider = |cand: [f64; 3]| {
                    let e = self.excess(cand);
                    let d = (cand[0] - here[0]).powi(2) + (cand[1] - here[1]).powi(2);
                    let key = if e <= 0.0 { (0u8, d) } else { (1u8, e) };
                    // (Near-ties go to the earlier candidate.)
                    if key.0 < best_key.0 || (key.0 == best_key.0 && key.1 < best_key.1 - 1e-12) {
                        best_key = key;
                        best = cand;
                    }
                };
                // Radially toward `toward` first (ties go to the first),
                // then along x or y only (stays on the box's faces: onto the
                // circle ρ = m with the other coordinate kept), then
                // radially along the other directions.
                let t = hypot(toward[0], toward[1]);
                if t > 1e-9 {
                    consider([toward[0] / t * m, toward[1] / t * m, x[2]]);
                }
                for (i, j) in [(0usize, 1usize), (1, 0)] {
                    let rest = m * m - x[j] * x[j];
                    if rest >= 0.0 {
                        for sgn in [1.0, -1.0] {
                            let mut cand = x;
                            cand[i] = sgn * rest.sqrt();
                            consider(cand);
                        }
                    }
                }
                for d in dirs {
                    let n = hypot(d[0], d[1]);
                    if n > 1e-9 {
                        consider([d[0] / n * m, d[1] / n * m, x[2]]);
                    }
                }
                x = best;
                flags.insert(LimitFlags::REACH);
            }
        }
        (x, flags)
    }

    /// Fraction of the box (on a 21³ grid) that is inside the region (cold).
    pub fn reachable_fraction(&self) -> f64 {
        const N: usize = 21;
        let mut inside = 0usize;
        for i in 0..N {
            for j in 0..N {
                for k in 0..N {
                    let f =
                        |a: usize, d: usize| a as f64 / (N - 1) as f64 * (self.hi[d] - self.lo[d]);
                    let p = [
                        self.lo[0] + f(i, 0),
                        self.lo[1] + f(j, 1),
                        self.lo[2] + f(k, 2),
                    ];
                    if self.contains(p, 0.0) {
                        inside += 1;
                    }
                }
            }
        }
        inside as f64 / (N * N * N) as f64
    }

    /// Checks the robot program's joint move from `q0` to `home` (mode 2)
    /// by forward kinematics every 0.005 rad along its path: `Err` with the
    /// first TCP position outside the region shrunk by `margin`.
    pub fn check_home_move(
        &self,
        q0: &[f64; 6],
        home: &[f64; 6],
        margin: f64,
    ) -> Result<(), [f64; 3]> {
        if !q0.iter().all(|v| v.is_finite()) {
            return Err([f64::NAN; 3]);
        }
        let len = kin::home_move_len(q0, home);
        let n = (len / 0.005).ceil().max(1.0) as usize;
        for k in 0..=n {
            let s = len * k as f64 / n as f64;
            let p = kin::tcp_xyz(&kin::home_move_at(q0, home, s), self.reach.tcp_length);
            if !self.contains(p, -margin) {
                return Err(p);
            }
        }
        Ok(())
    }
}

/// The measured-pose watch, like a UR safety plane: fires once when the
/// measured TCP leaves the region grown by `margin` after having been inside
/// it (armed), then re-arms when it is back inside the region grown by half
/// the margin (hysteresis). A TCP that starts
/// outside (before the first time inside) does not fire: the filter moves
/// the target back in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseWatch {
    /// The region.
    pub region: Region,
    /// The margin, m.
    pub margin: f64,
    armed: bool,
    /// Times it fired.
    pub violations: u64,
    /// The measured TCP of the last violation.
    pub last: [f64; 3],
}

impl PoseWatch {
    /// A watch, not armed yet.
    pub fn new(region: Region, margin: f64) -> Self {
        PoseWatch {
            region,
            margin,
            armed: false,
            violations: 0,
            last: [0.0; 3],
        }
    }

    /// Looks at one measured TCP position; true when it just fired.
    #[inline]
    pub fn observe(&mut self, p: [f64; 3]) -> bool {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            return false;
        }
        // Hysteresis: it re-arms only half the margin back inside, so a TCP
        // that rests on the line (pressed against an object there, or the
        // sensor's noise) fires once, not on every crossing.
        if self.region.contains(p, 0.5 * self.margin) {
            self.armed = true;
            return false;
        }
        if self.region.contains(p, self.margin) {
            return false;
        }
        if self.armed {
            self.armed = false;
            self.violations += 1;
            self.last = p;
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim_region() -> Region {
        Region::new(
            [-0.45, -0.30, 0.0],
            [-0.15, 0.15, 0.30],
            0.02,
            Reach::default(),
        )
    }

    #[test]
    fn stretch_of_the_standard_home_matches_its_joints() {
        // q = [0, -90°, 90°, -90°, -90°, 0]: wrist-1 centre at
        // (-0.2132, 0, 0.3954), shoulder at (0, 0, 0.15185).
        let q = [
            0.0,
            -std::f64::consts::FRAC_PI_2,
            std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            0.0,
        ];
        let p = kin::tcp_xyz(&q, 0.15);
        let want = hypot(0.2132, 0.3954 - 0.15185);
        assert!((Reach::default().stretch(p) - want).abs() < 1e-4);
    }

    #[test]
    fn issue_12_drift_target_is_outside_the_reach() {
        // Issue 12: the arm drifted off a target held at (-0.4435, -0.0275, 0.202).
        let r = sim_region();
        assert!(!r.contains([-0.4435, -0.0275, 0.202], 0.0));
        let (p, f) = r.project([-0.4435, -0.0275, 0.202], [-0.3, -0.1, 0.2]);
        assert!(f.contains(LimitFlags::REACH));
        assert!(r.contains(p, 1e-9), "{p:?}");
    }

    #[test]
    fn the_task_area_is_mostly_reachable() {
        let f = sim_region().reachable_fraction();
        assert!(f > 0.75, "{f}");
    }

    #[test]
    fn near_the_base_axis_is_pushed_out() {
        let r = Region::new([-0.5; 3], [0.5; 3], 0.0, Reach::default());
        let (p, f) = r.project([0.01, 0.0, 0.2], [0.3, 0.0, 0.2]);
        assert!(f.contains(LimitFlags::REACH));
        assert!(hypot(p[0], p[1]) >= REACH_MIN_RADIUS, "{p:?} {f:?}");
        let (p, _) = r.project([0.0, 0.0, 0.2], [0.0, -0.3, 0.2]);
        assert!(p[1] < -0.14, "{p:?}");
    }

    #[test]
    fn watch_fires_once_per_excursion_and_only_when_armed() {
        let mut w = PoseWatch::new(sim_region(), 0.005);
        assert!(!w.observe([-0.60, 0.0, 0.2]), "not armed yet");
        assert!(!w.observe([-0.30, -0.10, 0.2]));
        assert!(!w.observe([-0.30, -0.10, 0.016]), "within the margin");
        assert!(w.observe([-0.30, -0.10, 0.01]));
        assert!(!w.observe([-0.30, -0.10, 0.005]));
        assert_eq!(w.violations, 1);
        assert!(!w.observe([-0.30, -0.10, 0.1]));
        assert!(w.observe([-0.46, -0.10, 0.1]));
        assert_eq!(w.violations, 2);
    }

    #[test]
    fn a_tcp_jittering_on_the_watch_line_fires_once() {
        // The floor is z 0.02, the line 5 mm under it: 14.9 mm out, 15.1 in.
        let mut w = PoseWatch::new(sim_region(), 0.005);
        assert!(!w.observe([-0.30, -0.10, 0.1]));
        for k in 0..20 {
            let z = if k % 2 == 0 { 0.0149 } else { 0.0151 };
            w.observe([-0.30, -0.10, z]);
        }
        assert_eq!(w.violations, 1, "fired on every crossing");
        // Half the margin back in (17.5 mm) re-arms it.
        assert!(!w.observe([-0.30, -0.10, 0.018]));
        assert!(w.observe([-0.30, -0.10, 0.0149]));
        assert_eq!(w.violations, 2);
    }

    #[test]
    fn a_joint_move_through_the_floor_is_caught() {
        let r = sim_region();
        let home = [
            0.0,
            -std::f64::consts::FRAC_PI_2,
            std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            0.0,
        ];
        assert_eq!(r.check_home_move(&home, &home, 0.002), Ok(()));
        // Shoulder far down: the TCP starts below the floor.
        let mut q0 = home;
        q0[1] += 0.6;
        assert!(r.check_home_move(&q0, &home, 0.002).is_err());
    }
}
