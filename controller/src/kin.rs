//! UR3e forward kinematics (published DH parameters, `shared/docs/ur3e.md`),
//! for the controller's own checks: the TCP of `home_q`, and the joint move
//! home sampled along its path. Written independently of the simulator's
//! kinematics (a cross-process test compares the two); no allocation.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// DH `d` (m) of the UR3e.
pub const DH_D: [f64; 6] = [0.15185, 0.0, 0.0, 0.13105, 0.08535, 0.0921];
/// DH `a` (m).
pub const DH_A: [f64; 6] = [0.0, -0.24355, -0.2132, 0.0, 0.0, 0.0];
/// DH `alpha` (rad).
pub const DH_ALPHA: [f64; 6] = [
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];
/// Length of the stretched arm (shoulder to wrist-1 centre), m: |a2| + |a3|.
pub const ARM_STRETCHED: f64 = 0.24355 + 0.2132;

fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    Isometry3::from_parts(Translation3::from(rz * Vector3::new(a, 0.0, d)), rz * rx)
}

/// TCP pose (flange plus `tcp_length` along flange z) in the base frame.
pub fn fk_tcp(q: &[f64; 6], tcp_length: f64) -> Isometry3<f64> {
    let mut t = Isometry3::identity();
    for i in 0..6 {
        t *= dh(q[i], DH_D[i], DH_A[i], DH_ALPHA[i]);
    }
    t * Translation3::new(0.0, 0.0, tcp_length)
}

/// TCP position of `q`.
pub fn tcp_xyz(q: &[f64; 6], tcp_length: f64) -> [f64; 3] {
    let p = fk_tcp(q, tcp_length).translation.vector;
    [p.x, p.y, p.z]
}

/// The joint configuration at `s` (rad) along the robot program's home
/// move from `q0` to `home`: every joint steps toward home at the same
/// rate, each stopping when it arrives (`s2s-servo` mode 2: per-joint
/// clamped steps), so the path is this function of `s` for
/// `s ∈ [0, max |home − q0|]`, whatever the speed.
pub fn home_move_at(q0: &[f64; 6], home: &[f64; 6], s: f64) -> [f64; 6] {
    let mut q = *q0;
    for i in 0..6 {
        q[i] += (home[i] - q0[i]).clamp(-s, s);
    }
    q
}

/// Length of the home move in `s` (rad): the largest joint difference.
pub fn home_move_len(q0: &[f64; 6], home: &[f64; 6]) -> f64 {
    (0..6).fold(0.0, |m, i| m.max((home[i] - q0[i]).abs()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flange_at_zero_is_the_published_position() {
        let p = tcp_xyz(&[0.0; 6], 0.0);
        let want = [-0.45675, -0.22315, 0.0665];
        for i in 0..3 {
            assert!((p[i] - want[i]).abs() < 1e-12, "{p:?}");
        }
    }

    #[test]
    fn standard_home_points_the_tool_down() {
        let q = [
            0.0,
            -std::f64::consts::FRAC_PI_2,
            std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            0.0,
        ];
        let t = fk_tcp(&q, 0.15);
        let z = t.rotation * Vector3::z();
        assert!((z.z + 1.0).abs() < 1e-9, "{z}");
        let p = tcp_xyz(&q, 0.15);
        assert!(
            (p[0] + 0.2986).abs() < 1e-3 && (p[1] + 0.1311).abs() < 1e-3,
            "{p:?}"
        );
        assert!((p[2] - 0.1533).abs() < 1e-3, "{p:?}");
    }

    #[test]
    fn home_move_ends_at_home_and_moves_every_joint_at_one_rate() {
        let q0 = [0.1, -1.0, 1.2, -1.5, -1.6, 0.3];
        let home = [0.0, -1.5, 1.5, -1.5, -1.5, 0.0];
        let n = home_move_len(&q0, &home);
        assert!((n - 0.5).abs() < 1e-12);
        assert_eq!(home_move_at(&q0, &home, n), home);
        let mid = home_move_at(&q0, &home, 0.2);
        assert!((mid[1] + 1.2).abs() < 1e-12 && (mid[0] - 0.0).abs() < 1e-12);
    }
}
