//! The UR3e (e-Series) from its published DH parameters
//! (`shared/docs/ur3e.md`): frames, forward kinematics, joint limits. The
//! controller (region and home checks) and the simulator (model, inverse
//! kinematics) both use these; no allocation.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// DH `d` (m).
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
/// Joint position limits (rad): ±360° except the elbow (±180°).
pub const Q_LIMIT: [f64; 6] = [
    2.0 * std::f64::consts::PI,
    2.0 * std::f64::consts::PI,
    std::f64::consts::PI,
    2.0 * std::f64::consts::PI,
    2.0 * std::f64::consts::PI,
    2.0 * std::f64::consts::PI,
];
/// Joint speed limits (rad/s): 180°/s base/shoulder/elbow, 360°/s wrists.
pub const QD_LIMIT: [f64; 6] = [
    std::f64::consts::PI,
    std::f64::consts::PI,
    std::f64::consts::PI,
    2.0 * std::f64::consts::PI,
    2.0 * std::f64::consts::PI,
    2.0 * std::f64::consts::PI,
];
/// Joint torque limits (N·m).
pub const TAU_LIMIT: [f64; 6] = [56.0, 56.0, 28.0, 12.0, 12.0, 12.0];

/// One DH transform `Rz(θ) Tz(d) Tx(a) Rx(α)`.
pub fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    Isometry3::from_parts(Translation3::from(rz * Vector3::new(a, 0.0, d)), rz * rx)
}

/// Pose of DH frame `i` (0 = base, 6 = flange) for all `i`.
pub fn frames(q: &[f64; 6]) -> [Isometry3<f64>; 7] {
    let mut out = [Isometry3::identity(); 7];
    for i in 0..6 {
        out[i + 1] = out[i] * dh(q[i], DH_D[i], DH_A[i], DH_ALPHA[i]);
    }
    out
}

/// Flange pose in the base frame.
pub fn fk_flange(q: &[f64; 6]) -> Isometry3<f64> {
    frames(q)[6]
}

/// TCP pose: flange plus a pure +z offset `tcp_length`.
pub fn fk_tcp(q: &[f64; 6], tcp_length: f64) -> Isometry3<f64> {
    fk_flange(q) * Translation3::new(0.0, 0.0, tcp_length)
}

/// TCP position of `q`.
pub fn tcp_xyz(q: &[f64; 6], tcp_length: f64) -> [f64; 3] {
    let p = fk_tcp(q, tcp_length).translation.vector;
    [p.x, p.y, p.z]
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
        use std::f64::consts::FRAC_PI_2;
        let q = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];
        let z = fk_tcp(&q, 0.15).rotation * Vector3::z();
        assert!((z.z + 1.0).abs() < 1e-9, "{z}");
        let p = tcp_xyz(&q, 0.15);
        assert!(
            (p[0] + 0.2986).abs() < 1e-3 && (p[1] + 0.1311).abs() < 1e-3,
            "{p:?}"
        );
        assert!((p[2] - 0.1533).abs() < 1e-3, "{p:?}");
    }
}
