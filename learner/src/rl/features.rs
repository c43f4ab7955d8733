//! What the policies, critics and the discriminator see: the state-based
//! observation, the normalised action, and the discriminator's (p, Δp, g).
//!
//! * Proprio `p` = measured TCP x, y, z (m, base frame) + gripper opening (m).
//! * Task info `g` = the sketch trajectory's end point (base frame, m): on a
//!   real robot that is what the learner knows about the goal; here it is the
//!   mean end point of the generated trajectories the demos followed.
//! * Observation (7): `(p_xyz − g) / POS_SCALE`, the gripper opening mapped
//!   to [−1, 1] over the controller's gripper range, and `(g − c) / h` with
//!   `c`, `h` the centre and half-extent of the controller's workspace box.
//! * Action (4) in [−1, 1]: Δxyz = a_xyz × the controller's per-axis
//!   `step_max`, gripper opening = the gripper range mapped from [−1, 1].
//! * Discriminator input (9): `(p_xyz − c) / h`, the unit vector of
//!   `p'_xyz − p_xyz` (zero for moves under [`DP_EPS`]), `(g − c) / h`.
pub use crate::formats::policy::{FEATURE_VERSION, Spaces};
use s2s_shm::ControllerStatus;

/// Observation size.
pub const OBS_DIM: usize = 7;
/// Action size (Δx, Δy, Δz, gripper).
pub const ACT_DIM: usize = 4;
/// Discriminator input size.
pub const DISC_DIM: usize = 9;
/// Scale of the TCP-to-goal offset in the observation, m.
pub const POS_SCALE: f64 = 0.1;
/// Moves shorter than this (m) have Δp = 0 in the discriminator input.
pub const DP_EPS: f64 = 1e-4;

/// Proprio: TCP x, y, z (m) and gripper opening (m).
pub type Prop = [f64; 4];

/// A value the spaces cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpacesError {
    /// A published limit is not usable.
    #[error("controller limits: {0}")]
    Limits(String),
    /// The policy produced NaN/inf: the action is not sent.
    #[error("non-finite action from the {0} ({1:?}); not sent")]
    NonFinite(&'static str, [f32; ACT_DIM]),
}

impl Spaces {
    /// From the controller's status; refuses limits it cannot normalise with.
    pub fn from_status(s: &ControllerStatus) -> Result<Self, SpacesError> {
        let sp = Self {
            feature_version: FEATURE_VERSION,
            step_max_axis: s.step_max_axis,
            gripper_min: s.gripper_min,
            gripper_max: s.gripper_max,
            box_min: s.box_min,
            box_max: s.box_max,
        };
        sp.validate()?;
        Ok(sp)
    }

    /// Every limit finite, step limits > 0, ranges non-empty.
    pub fn validate(&self) -> Result<(), SpacesError> {
        let bad = |m: String| Err(SpacesError::Limits(m));
        if self.feature_version != FEATURE_VERSION {
            return bad(format!(
                "feature_version {} (this build: {FEATURE_VERSION})",
                self.feature_version
            ));
        }
        if self
            .step_max_axis
            .iter()
            .any(|v| !v.is_finite() || *v <= 0.0)
        {
            return bad(format!(
                "step_max_axis {:?}: the policy needs a positive per-axis limit",
                self.step_max_axis
            ));
        }
        if !(self.gripper_min.is_finite()
            && self.gripper_max.is_finite()
            && self.gripper_max > self.gripper_min)
        {
            return bad(format!(
                "gripper range {} … {}",
                self.gripper_min, self.gripper_max
            ));
        }
        if (0..3).any(|i| {
            !(self.box_min[i].is_finite()
                && self.box_max[i].is_finite()
                && self.box_max[i] > self.box_min[i])
        }) {
            return bad(format!("box {:?} … {:?}", self.box_min, self.box_max));
        }
        Ok(())
    }

    fn centre_half(&self, i: usize) -> (f64, f64) {
        (
            0.5 * (self.box_min[i] + self.box_max[i]),
            0.5 * (self.box_max[i] - self.box_min[i]),
        )
    }

    fn grip_norm(&self, g: f64) -> f64 {
        2.0 * (g - self.gripper_min) / (self.gripper_max - self.gripper_min) - 1.0
    }

    /// The policy/critic observation of proprio `p` for goal `g`.
    pub fn obs(&self, p: &Prop, g: &[f64; 3]) -> [f32; OBS_DIM] {
        let mut o = [0f32; OBS_DIM];
        for i in 0..3 {
            o[i] = ((p[i] - g[i]) / POS_SCALE) as f32;
            let (c, h) = self.centre_half(i);
            o[4 + i] = ((g[i] - c) / h) as f32;
        }
        o[3] = self.grip_norm(p[3]) as f32;
        o
    }

    /// The robot command (Δxyz m, gripper opening m) of a normalised action.
    /// Values outside [−1, 1] are clipped; NaN/inf is an error (never sent).
    pub fn to_robot(
        &self,
        a: &[f32; ACT_DIM],
        who: &'static str,
    ) -> Result<([f64; 3], f64), SpacesError> {
        if a.iter().any(|v| !v.is_finite()) {
            return Err(SpacesError::NonFinite(who, *a));
        }
        let c = |v: f32| f64::from(v).clamp(-1.0, 1.0);
        let d = [
            c(a[0]) * self.step_max_axis[0],
            c(a[1]) * self.step_max_axis[1],
            c(a[2]) * self.step_max_axis[2],
        ];
        let g = self.gripper_min + (c(a[3]) + 1.0) * 0.5 * (self.gripper_max - self.gripper_min);
        Ok((d, g))
    }

    /// The normalised action of a robot command (clipped to [−1, 1]).
    pub fn from_robot(&self, d: [f64; 3], gripper: f64) -> [f32; ACT_DIM] {
        let mut a = [0f32; ACT_DIM];
        for i in 0..3 {
            a[i] = (d[i] / self.step_max_axis[i]).clamp(-1.0, 1.0) as f32;
        }
        a[3] = self.grip_norm(gripper).clamp(-1.0, 1.0) as f32;
        a
    }

    /// The discriminator input D(p, Δp, g) of one transition `p → p_next`.
    /// Δp uses the TCP position (x, y, z) = `p[0..3]`, never the gripper.
    pub fn disc_features(&self, p: &Prop, p_next: &Prop, g: &[f64; 3]) -> [f32; DISC_DIM] {
        let mut f = [0f32; DISC_DIM];
        let d = [p_next[0] - p[0], p_next[1] - p[1], p_next[2] - p[2]];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        for i in 0..3 {
            let (c, h) = self.centre_half(i);
            f[i] = ((p[i] - c) / h) as f32;
            f[3 + i] = if n >= DP_EPS { (d[i] / n) as f32 } else { 0.0 };
            f[6 + i] = ((g[i] - c) / h) as f32;
        }
        f
    }
}

#[cfg(test)]
pub(crate) fn test_spaces() -> Spaces {
    Spaces {
        feature_version: FEATURE_VERSION,
        step_max_axis: [0.01, 0.01, 0.02],
        gripper_min: 0.0,
        gripper_max: 0.05,
        box_min: [-0.5, -0.5, 0.0],
        box_max: [0.5, 0.5, 0.5],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression test for the authors' bug: the policy-side Δp built from
    /// `prop[:, 1:]` = (y, z, gripper) instead of (x, y, z).
    #[test]
    fn disc_delta_p_uses_xyz_not_yz_gripper() {
        let sp = test_spaces();
        let g = [0.1, -0.1, 0.05];
        // A move only in x, with the gripper opening changing a lot.
        let p = [0.0, 0.2, 0.3, 0.0];
        let q = [0.02, 0.2, 0.3, 0.05];
        let f = sp.disc_features(&p, &q, &g);
        assert_eq!(&f[3..6], &[1.0, 0.0, 0.0], "Δp must be the unit x move");
        // The buggy construction (y, z, gripper) would give (0, 0, 1) here.
        // A move only in z: Δp = (0, 0, -1) whatever the gripper did.
        let q = [0.0, 0.2, 0.25, 0.0];
        let f = sp.disc_features(&p, &q, &g);
        assert_eq!(&f[3..6], &[0.0, 0.0, -1.0]);
        // Only the gripper moves: no TCP motion, Δp = 0.
        let q = [0.0, 0.2, 0.3, 0.04];
        assert_eq!(&sp.disc_features(&p, &q, &g)[3..6], &[0.0, 0.0, 0.0]);
        // p and g normalised by the box: centre (0, 0, 0.25), half (0.5, 0.5, 0.25).
        let f = sp.disc_features(&p, &p, &g);
        assert_eq!(&f[0..3], &[0.0, 0.4, 0.2]);
        assert!(
            (f[6] - 0.2).abs() < 1e-6 && (f[7] + 0.2).abs() < 1e-6 && (f[8] + 0.8).abs() < 1e-6
        );
    }

    #[test]
    fn actions_map_to_step_max_and_back_and_nan_is_refused() {
        let sp = test_spaces();
        let (d, g) = sp.to_robot(&[1.0, -0.5, 2.0, -1.0], "actor").unwrap();
        assert_eq!(d, [0.01, -0.005, 0.02]); // 2.0 clipped to 1
        assert_eq!(g, 0.0);
        assert_eq!(sp.from_robot(d, 0.05), [1.0, -0.5, 1.0, 1.0]);
        assert!(matches!(
            sp.to_robot(&[0.0, f32::NAN, 0.0, 0.0], "actor"),
            Err(SpacesError::NonFinite("actor", _))
        ));
        let o = sp.obs(&[0.1, -0.1, 0.15, 0.025], &[0.1, -0.1, 0.05]);
        assert!((o[2] - 1.0).abs() < 1e-6 && o[0] == 0.0 && o[3] == 0.0);
        let mut bad = sp.clone();
        bad.step_max_axis[1] = 0.0;
        assert!(bad.validate().is_err());
    }
}
