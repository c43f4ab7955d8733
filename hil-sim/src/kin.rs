//! UR3e kinematics on the work cell's DH parameters and forward kinematics
//! ([`s2s_cell::ur3e`], shared with the controller): the geometric Jacobian and a
//! damped-least-squares inverse kinematics seeded with `q_near`, like the
//! controller's `get_inverse_kin(pose, qnear)`.
//!
//! Nothing here touches MuJoCo; the model test compares MuJoCo's kinematics
//! against this module.

use nalgebra::{Isometry3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};

pub use s2s_cell::ur3e::{
    DH_A, DH_ALPHA, DH_D, Q_LIMIT, QD_LIMIT, TAU_LIMIT, fk_flange, fk_tcp, frames,
};

/// Geometric Jacobian of the TCP (rows: linear xyz, angular xyz; base frame).
pub fn jacobian(q: &[f64; 6], tcp_length: f64) -> Matrix6<f64> {
    let f = frames(q);
    let p = (f[6] * Translation3::new(0.0, 0.0, tcp_length))
        .translation
        .vector;
    let mut j = Matrix6::zeros();
    for i in 0..6 {
        let z = f[i].rotation * Vector3::z();
        let o = f[i].translation.vector;
        let lin = z.cross(&(p - o));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    j
}

/// UR pose `[x, y, z, rx, ry, rz]` (rotation vector) of an isometry.
pub fn to_ur_pose(t: &Isometry3<f64>) -> [f64; 6] {
    let p = t.translation.vector;
    let r = t.rotation.scaled_axis();
    [p.x, p.y, p.z, r.x, r.y, r.z]
}

/// Isometry of a UR pose `[x, y, z, rx, ry, rz]`.
pub fn from_ur_pose(p: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])),
    )
}

/// 6-D pose error `target ⊖ current` (position, rotation vector), base frame.
pub fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Why an inverse-kinematics solve failed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    /// A non-finite number in the target or seed.
    #[error("target or seed is not finite")]
    NotFinite,
    /// No solution within tolerance near the seed (unreachable or singular).
    #[error("no solution near the seed: residual {pos_err:.4} m / {rot_err:.4} rad")]
    Unreachable {
        /// Remaining position error (m).
        pos_err: f64,
        /// Remaining rotation error (rad).
        rot_err: f64,
    },
    /// The solution leaves the joint range.
    #[error("solution leaves the range of joint {0}")]
    JointLimit(usize),
}

/// Position residual (m) below which an IK solution is accepted.
pub const IK_POS_TOL: f64 = 1e-4;
/// Rotation residual (rad) below which an IK solution is accepted.
pub const IK_ROT_TOL: f64 = 1e-3;

/// Damped least squares IK for the TCP pose, seeded at `q_near` (the
/// solution stays on the seed's branch). Iterates to 1e-7 m / 1e-7 rad (at
/// most 200 iterations); near a singularity convergence slows, so a solution
/// within [`IK_POS_TOL`] / [`IK_ROT_TOL`] is accepted, anything worse is
/// [`IkError::Unreachable`].
pub fn ik(
    target: &Isometry3<f64>,
    q_near: &[f64; 6],
    tcp_length: f64,
) -> Result<[f64; 6], IkError> {
    let finite = q_near.iter().all(|v| v.is_finite())
        && target.translation.vector.iter().all(|v| v.is_finite())
        && target.rotation.coords.iter().all(|v| v.is_finite());
    if !finite {
        return Err(IkError::NotFinite);
    }
    let mut q = Vector6::from_column_slice(q_near);
    let mut err = Vector6::zeros();
    for _ in 0..200 {
        let qa: [f64; 6] = q.into();
        err = pose_error(target, &fk_tcp(&qa, tcp_length));
        if err.fixed_rows::<3>(0).norm() < 1e-7 && err.fixed_rows::<3>(3).norm() < 1e-7 {
            break;
        }
        let j = jacobian(&qa, tcp_length);
        // Damping grows near singularities (smallest singular value small).
        let lambda2 = 1e-6;
        let jjt = j * j.transpose() + Matrix6::identity() * lambda2;
        let Some(chol) = jjt.cholesky() else {
            break;
        };
        let mut dq = j.transpose() * chol.solve(&err);
        // Keep each iteration small so we stay on the seed's branch.
        let n = dq.amax();
        if n > 0.3 {
            dq *= 0.3 / n;
        }
        q += dq;
    }
    let pos_err = err.fixed_rows::<3>(0).norm();
    let rot_err = err.fixed_rows::<3>(3).norm();
    if pos_err > IK_POS_TOL || rot_err > IK_ROT_TOL {
        return Err(IkError::Unreachable { pos_err, rot_err });
    }
    let out: [f64; 6] = q.into();
    for (i, v) in out.iter().enumerate() {
        if v.abs() > Q_LIMIT[i] {
            return Err(IkError::JointLimit(i));
        }
    }
    Ok(out)
}

/// Rotation matrix of a row-major 3×3 array (as MuJoCo stores `xmat`).
pub fn rot_from_rowmajor(m: &[f64; 9]) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_row_slice(m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flange_at_zero_is_published_position() {
        let t = fk_flange(&[0.0; 6]).translation.vector;
        assert!(
            (t - Vector3::new(-0.45675, -0.22315, 0.0665)).norm() < 1e-12,
            "{t}"
        );
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let q = [0.3, -1.2, 1.1, -1.4, -1.6, 0.4];
        let j = jacobian(&q, 0.15);
        let h = 1e-7;
        for i in 0..6 {
            let mut qp = q;
            qp[i] += h;
            let e = pose_error(&fk_tcp(&qp, 0.15), &fk_tcp(&q, 0.15)) / h;
            assert!((e - j.column(i)).norm() < 1e-5, "column {i}");
        }
    }

    #[test]
    fn ik_recovers_nearby_configuration() {
        let q = [0.3, -1.2, 1.1, -1.4, -1.6, 0.4];
        let target = fk_tcp(&q, 0.15);
        let seed = [0.32, -1.18, 1.05, -1.45, -1.58, 0.38];
        let sol = ik(&target, &seed, 0.15).expect("solves");
        let err = pose_error(&target, &fk_tcp(&sol, 0.15)).norm();
        assert!(err < 1e-6);
        for i in 0..6 {
            assert!((sol[i] - q[i]).abs() < 1e-5);
        }
    }

    #[test]
    fn ik_refuses_unreachable_and_nan() {
        let q = [0.3, -1.2, 1.1, -1.4, -1.6, 0.4];
        let mut target = fk_tcp(&q, 0.15);
        target.translation.vector.x = 2.0;
        assert!(matches!(
            ik(&target, &q, 0.15),
            Err(IkError::Unreachable { .. })
        ));
        target.translation.vector.x = f64::NAN;
        assert_eq!(ik(&target, &q, 0.15), Err(IkError::NotFinite));
    }
}
