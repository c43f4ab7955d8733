//! UR3e kinematics for the controller's own checks: the TCP of `home_q`,
//! and the joint move home sampled along its path. The DH parameters and
//! forward kinematics are the work cell's ([`s2s_cell::ur3e`], one
//! definition shared with the simulator); no allocation.

pub use s2s_cell::ur3e::{ARM_STRETCHED, DH_A, DH_ALPHA, DH_D, fk_tcp, tcp_xyz};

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
