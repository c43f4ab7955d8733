//! Trajectories: the workspace box, random smooth play-like trajectories,
//! projection into the sketch views, and recorded play data.
//!
//! A trajectory is [`N_TP`] base-frame TCP positions (metres) evenly spaced in
//! arc length, start to end.
use crate::generator::bspline;
use crate::generator::raster::SKETCH_SIZE;
use crate::support::camera::Calibration;
use crate::support::error::{LearnerError, Result, io_err};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Points per trajectory (rows of the basis matrix).
pub const N_TP: usize = 100;

/// An axis-aligned box in the base frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    /// Lower corner (x, y, z).
    pub min: [f64; 3],
    /// Upper corner (x, y, z).
    pub max: [f64; 3],
}

impl Default for Workspace {
    /// The table region in front of a UR3e, TCP positions in the base frame:
    /// x ∈ [−0.42, −0.12], y ∈ [−0.20, 0.20], z ∈ [0.05, 0.30] m (30 × 40 ×
    /// 25 cm; horizontal radius ≤ 0.47 m, inside the UR3e's 0.5 m reach with
    /// the tool pointing down). The robot at q = 0 stretches along −x, so −x
    /// is "in front".
    fn default() -> Self {
        Workspace {
            min: [-0.42, -0.20, 0.05],
            max: [-0.12, 0.20, 0.30],
        }
    }
}

impl Workspace {
    /// Box centre.
    pub fn centre(&self) -> [f64; 3] {
        [0, 1, 2].map(|k| 0.5 * (self.min[k] + self.max[k]))
    }
    /// Half extents.
    pub fn half(&self) -> [f64; 3] {
        [0, 1, 2].map(|k| 0.5 * (self.max[k] - self.min[k]))
    }
    /// Whether a point lies in the box (with tolerance `tol` metres).
    pub fn contains(&self, p: [f64; 3], tol: f64) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] - tol && p[k] <= self.max[k] + tol)
    }
    /// Checks min < max on every axis.
    pub fn validate(&self) -> Result<()> {
        if (0..3).all(|k| self.min[k] < self.max[k]) {
            Ok(())
        } else {
            Err(LearnerError::Invalid {
                field: "workspace",
                msg: format!("min {:?} not below max {:?}", self.min, self.max),
            })
        }
    }
}

/// Parameters of the random trajectory generator.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct RandomTrajConfig {
    /// The box the trajectories stay in.
    pub workspace: Workspace,
    /// Fewest spline control points of a random path (fewer = smoother).
    pub min_cp: usize,
    /// Most control points.
    pub max_cp: usize,
    /// Shortest accepted path, metres.
    pub min_length: f64,
    /// Keep only paths whose projection crosses itself in a sketch view.
    pub self_crossing: bool,
    /// Which paths: free curves, task-shaped reaches, or a mix.
    #[serde(default)]
    pub family: Family,
    /// Where task-shaped paths start (the arm's home TCP, m); `None`: the
    /// top of the box's centre.
    #[serde(default)]
    pub home: Option<[f64; 3]>,
}

impl Default for RandomTrajConfig {
    fn default() -> Self {
        RandomTrajConfig {
            workspace: Workspace::default(),
            min_cp: 4,
            max_cp: 7,
            min_length: 0.10,
            self_crossing: false,
            family: Family::Free,
            home: None,
        }
    }
}

/// The shape family of random training trajectories.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// Free-space curves anywhere in the box ([`random_trajectory`]).
    #[default]
    Free,
    /// Task-shaped paths ([`reach_trajectory`]): from near the home pose down
    /// onto one or two low targets, each approached from above.
    Reach,
    /// One free curve in four, the rest task-shaped.
    Mixed,
}

/// One trajectory of the configured [`Family`].
pub fn family_trajectory<R: Rng>(
    rng: &mut R,
    cfg: &RandomTrajConfig,
    cal: &Calibration,
) -> Vec<[f64; 3]> {
    match cfg.family {
        Family::Free => random_trajectory(rng, cfg, cal),
        Family::Reach => reach_trajectory(rng, cfg, cal),
        Family::Mixed => {
            if rng.random_bool(0.25) {
                random_trajectory(rng, cfg, cal)
            } else {
                reach_trajectory(rng, cfg, cal)
            }
        }
    }
}

/// A task-shaped trajectory: the paths a table-top task needs. It starts
/// near the home TCP (±4 cm, 60 %) or anywhere in the top 10 cm of the box,
/// and ends on a low target (1–18 cm above the box floor) reached from
/// straight above (the last control point before the end sits 4–12 cm over
/// it, and one more straight over it, so the spline arrives vertically). One path in three first visits a
/// second low target (grasp shape: down, up, across, down), which the
/// spline passes within millimetres of (a doubled control point). Points are
/// resampled to [`N_TP`] evenly in arc length, and the path must lie in the
/// box and inside both sketch views, like [`random_trajectory`]'s.
pub fn reach_trajectory<R: Rng>(
    rng: &mut R,
    cfg: &RandomTrajConfig,
    cal: &Calibration,
) -> Vec<[f64; 3]> {
    let ws = cfg.workspace;
    let (lo, hi) = (ws.min, ws.max);
    let home = cfg
        .home
        .unwrap_or([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2] - 0.03]);
    let clamp = |p: [f64; 3]| [0, 1, 2].map(|k| p[k].clamp(lo[k], hi[k]));
    let low = |r: &mut R| {
        [
            r.random_range(lo[0] + 0.01..hi[0] - 0.01),
            r.random_range(lo[1] + 0.01..hi[1] - 0.01),
            r.random_range(lo[2] + 0.01..(lo[2] + 0.18).min(hi[2])),
        ]
    };
    let above = |r: &mut R, t: [f64; 3]| {
        clamp([
            t[0] + r.random_range(-0.01..0.01),
            t[1] + r.random_range(-0.01..0.01),
            t[2] + r.random_range(0.04..0.12),
        ])
    };
    loop {
        let start = if rng.random_bool(0.6) {
            clamp(home.map(|v| v + rng.random_range(-0.04..0.04)))
        } else {
            [
                rng.random_range(lo[0]..hi[0]),
                rng.random_range(lo[1]..hi[1]),
                rng.random_range((hi[2] - 0.10).max(lo[2])..hi[2]),
            ]
        };
        let mut cps = vec![start];
        let end = low(rng);
        let two = rng.random_bool(1.0 / 3.0);
        let first = if two { low(rng) } else { end };
        let a1 = above(rng, first);
        if rng.random_bool(0.5) {
            // a via point between the start and the approach, off the line
            let s = rng.random_range(0.3..0.7);
            let via = [0, 1, 2].map(|k| start[k] + s * (a1[k] - start[k]));
            cps.push(clamp([
                via[0] + rng.random_range(-0.05..0.05),
                via[1] + rng.random_range(-0.05..0.05),
                via[2] + rng.random_range(0.0..0.05),
            ]));
        }
        cps.push(a1);
        if two {
            cps.push(first);
            cps.push(first);
            cps.push(above(rng, first));
            cps.push(above(rng, end));
        } else {
            // a second, lower point straight over the target: a cubic needs
            // four control points, and the arrival stays vertical
            let f = rng.random_range(0.2..0.6);
            cps.push([end[0], end[1], end[2] + f * (a1[2] - end[2])]);
        }
        cps.push(end);
        let dense = bspline::evaluate(&cps, 400, 3);
        if bspline::path_length(&dense) < cfg.min_length {
            continue;
        }
        let traj = bspline::resample_uniform(&dense, N_TP);
        if !two && max_turn_deg(&traj) > 60.0 {
            continue;
        }
        if !traj.iter().all(|&p| ws.contains(p, 1e-9)) {
            continue;
        }
        if project_views(&traj, cal, 1.0).is_none() {
            continue;
        }
        return traj;
    }
}

/// A random smooth trajectory: a clamped cubic spline with 4–7 random control
/// points (a random walk with momentum inside the box), resampled to
/// [`N_TP`] points evenly spaced in arc length. Retries until the path is long
/// enough, projects inside both sketch views, and (if asked) self-crosses.
pub fn random_trajectory<R: Rng>(
    rng: &mut R,
    cfg: &RandomTrajConfig,
    cal: &Calibration,
) -> Vec<[f64; 3]> {
    let ws = cfg.workspace;
    loop {
        let n = rng.random_range(cfg.min_cp..=cfg.max_cp.max(cfg.min_cp).max(4));
        let mut cps = Vec::with_capacity(n);
        let mut p = [0, 1, 2].map(|k| rng.random_range(ws.min[k]..ws.max[k]));
        cps.push(p);
        let h = ws.half();
        let mut vel = [0, 1, 2].map(|k| rng.random_range(-0.6..0.6) * h[k]);
        for _ in 1..n {
            for k in 0..3 {
                vel[k] = 0.5 * vel[k] + rng.random_range(-0.7..0.7) * h[k];
                p[k] = (p[k] + vel[k]).clamp(ws.min[k], ws.max[k]);
            }
            cps.push(p);
        }
        let dense = bspline::evaluate(&cps, 400, 3);
        if bspline::path_length(&dense) < cfg.min_length {
            continue;
        }
        let traj = bspline::resample_uniform(&dense, N_TP);
        if max_turn_deg(&traj) > 60.0 {
            continue; // a cusp (coincident control points at the box wall)
        }
        let Some(views) = project_views(&traj, cal, 1.0) else {
            continue;
        };
        if cfg.self_crossing && !views.iter().any(|v| self_crosses(v)) {
            continue;
        }
        return traj;
    }
}

/// Largest turning angle between consecutive chords, degrees.
pub fn max_turn_deg(t: &[[f64; 3]]) -> f64 {
    let mut worst: f64 = 0.0;
    for w in t.windows(3) {
        let a = [0, 1, 2].map(|k| w[1][k] - w[0][k]);
        let b = [0, 1, 2].map(|k| w[2][k] - w[1][k]);
        let na = a.iter().map(|v| v * v).sum::<f64>().sqrt();
        let nb = b.iter().map(|v| v * v).sum::<f64>().sqrt();
        if na > 0.0 && nb > 0.0 {
            let c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb);
            worst = worst.max(c.clamp(-1.0, 1.0).acos().to_degrees());
        }
    }
    worst
}

/// Projects a trajectory into sketch views 0 and 1 (sketch pixels). `None`
/// if any point falls behind a camera or closer than `margin` pixels to the
/// raster border.
pub fn project_views(
    traj: &[[f64; 3]],
    cal: &Calibration,
    margin: f32,
) -> Option<[Vec<[f32; 2]>; 2]> {
    let mut out = [
        Vec::with_capacity(traj.len()),
        Vec::with_capacity(traj.len()),
    ];
    let hi = SKETCH_SIZE as f32 - 1.0 - margin;
    for (v, cam) in cal.sketch_views().into_iter().enumerate() {
        for &p in traj {
            let q = cam.project_sketch(p, SKETCH_SIZE)?;
            if !(q[0] >= margin && q[1] >= margin && q[0] <= hi && q[1] <= hi) {
                return None;
            }
            out[v].push(q);
        }
    }
    Some(out)
}

/// Whether a 2D polyline intersects itself (non-adjacent segments).
pub fn self_crosses(p: &[[f32; 2]]) -> bool {
    let n = p.len();
    for i in 0..n.saturating_sub(1) {
        for j in i + 2..n - 1 {
            if segments_intersect(p[i], p[i + 1], p[j], p[j + 1]) {
                return true;
            }
        }
    }
    false
}

fn segments_intersect(a: [f32; 2], b: [f32; 2], c: [f32; 2], d: [f32; 2]) -> bool {
    let orient = |p: [f32; 2], q: [f32; 2], r: [f32; 2]| {
        (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    };
    let (d1, d2) = (orient(c, d, a), orient(c, d, b));
    let (d3, d4) = (orient(a, b, c), orient(a, b, d));
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// One sample of recorded play data: time (s) and TCP position (m, base frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlaySample {
    /// Seconds, non-decreasing.
    pub t: f64,
    /// TCP x.
    pub x: f64,
    /// TCP y.
    pub y: f64,
    /// TCP z.
    pub z: f64,
}

/// Reads play data: CSV with a header line naming at least `t,x,y,z`
/// (other columns are ignored), one row per recorded TCP position.
pub fn read_play_csv(path: &Path) -> Result<Vec<PlaySample>> {
    let bad = |msg: String| LearnerError::PlayData {
        path: path.to_path_buf(),
        msg,
    };
    let mut rd = csv::Reader::from_path(path).map_err(|e| bad(e.to_string()))?;
    let headers = rd.headers().map_err(|e| bad(e.to_string()))?.clone();
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| bad(format!("no column {name:?} in header {headers:?}")))
    };
    let idx = [col("t")?, col("x")?, col("y")?, col("z")?];
    let mut out: Vec<PlaySample> = Vec::new();
    for (line, rec) in rd.records().enumerate() {
        let rec = rec.map_err(|e| bad(e.to_string()))?;
        let mut v = [0.0; 4];
        for (k, &i) in idx.iter().enumerate() {
            let s = rec
                .get(i)
                .ok_or_else(|| bad(format!("line {}: missing field", line + 2)))?;
            v[k] = s
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("line {}: not a number: {s:?}", line + 2)))?;
        }
        if let Some(prev) = out.last()
            && v[0] < prev.t
        {
            return Err(bad(format!(
                "line {}: time goes backwards ({} < {})",
                line + 2,
                v[0],
                prev.t
            )));
        }
        out.push(PlaySample {
            t: v[0],
            x: v[1],
            y: v[2],
            z: v[3],
        });
    }
    if out.len() < 2 {
        return Err(bad(format!("{} samples; need at least 2", out.len())));
    }
    Ok(out)
}

/// Writes play data in the CSV format of [`read_play_csv`].
pub fn write_play_csv(path: &Path, samples: &[PlaySample]) -> Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(|e| LearnerError::PlayData {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    for s in samples {
        w.serialize(s).map_err(|e| LearnerError::PlayData {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
    }
    w.flush().map_err(io_err(path))
}

/// Cuts a play recording into training trajectories: windows of `window_s`
/// seconds every `stride_s` seconds; windows whose path is shorter than
/// `min_length` (the robot resting) or that leave the sketch views are
/// skipped; each kept window is resampled to [`N_TP`] points evenly spaced in
/// arc length.
pub fn segment_play(
    samples: &[PlaySample],
    window_s: f64,
    stride_s: f64,
    min_length: f64,
    cal: &Calibration,
) -> Vec<Vec<[f64; 3]>> {
    let mut out = Vec::new();
    if samples.is_empty() || window_s <= 0.0 || stride_s <= 0.0 {
        return out;
    }
    let t_end = samples[samples.len() - 1].t;
    let mut t0 = samples[0].t;
    let mut start = 0;
    while t0 + window_s <= t_end + 1e-9 {
        while start < samples.len() && samples[start].t < t0 {
            start += 1;
        }
        let pts: Vec<[f64; 3]> = samples[start..]
            .iter()
            .take_while(|s| s.t <= t0 + window_s + 1e-9)
            .map(|s| [s.x, s.y, s.z])
            .collect();
        if pts.len() >= 2 && bspline::path_length(&pts) >= min_length {
            let traj = bspline::resample_uniform(&pts, N_TP);
            if project_views(&traj, cal, 0.0).is_some() {
                out.push(traj);
            }
        }
        t0 += stride_s;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn stand_in_cameras_look_at_the_default_workspace_centre() {
        let c = Workspace::default().centre();
        let t = crate::support::camera::STAND_IN_TARGET;
        for k in 0..3 {
            assert!((c[k] - t[k]).abs() < 1e-12, "{c:?} vs {t:?}");
        }
    }

    #[test]
    fn random_trajectories_are_smooth_uniform_and_inside() {
        let cal = Calibration::default_ur3e();
        let cfg = RandomTrajConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let t = random_trajectory(&mut rng, &cfg, &cal);
            assert_eq!(t.len(), N_TP);
            assert!(t.iter().all(|&p| cfg.workspace.contains(p, 1e-9)));
            let steps: Vec<f64> = t
                .windows(2)
                .map(|w| {
                    (0..3)
                        .map(|k| (w[1][k] - w[0][k]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .collect();
            let mean = steps.iter().sum::<f64>() / steps.len() as f64;
            // chords of a smooth curve resampled by arc length are near-equal
            assert!(
                steps.iter().all(|s| (s - mean).abs() < 0.1 * mean + 1e-4),
                "{steps:?}"
            );
            assert!(project_views(&t, &cal, 1.0).is_some());
        }
    }

    #[test]
    fn self_crossing_generator_and_detector() {
        assert!(self_crosses(&[
            [0.0, 0.0],
            [2.0, 2.0],
            [2.0, 0.0],
            [0.0, 2.0]
        ]));
        assert!(!self_crosses(&[
            [0.0, 0.0],
            [1.0, 0.0],
            [2.0, 1.0],
            [3.0, 3.0]
        ]));
        let cal = Calibration::default_ur3e();
        let cfg = RandomTrajConfig {
            self_crossing: true,
            min_cp: 6,
            max_cp: 8,
            ..Default::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let t = random_trajectory(&mut rng, &cfg, &cal);
        let v = project_views(&t, &cal, 1.0).unwrap();
        assert!(self_crosses(&v[0]) || self_crosses(&v[1]));
    }

    #[test]
    fn play_csv_roundtrip_segmenting_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("play.csv");
        let c = Workspace::default().centre();
        // 10 s at 10 Hz: 4 s still, then a 6 s circle of radius 8 cm
        let samples: Vec<PlaySample> = (0..100)
            .map(|i| {
                let t = i as f64 * 0.1;
                let a = ((t - 4.0).max(0.0)) * 0.8;
                PlaySample {
                    t,
                    x: c[0] + 0.08 * a.cos(),
                    y: c[1] + 0.08 * a.sin(),
                    z: c[2],
                }
            })
            .collect();
        write_play_csv(&p, &samples).unwrap();
        let back = read_play_csv(&p).unwrap();
        assert_eq!(back.len(), 100);
        assert!((back[50].x - samples[50].x).abs() < 1e-12);
        let segs = segment_play(&back, 2.0, 1.0, 0.05, &Calibration::default_ur3e());
        // windows starting at 0,1,2 lie (mostly) in the still phase; 3..=7 move
        assert!(segs.len() >= 4 && segs.len() <= 6, "{}", segs.len());
        assert!(segs.iter().all(|s| s.len() == N_TP));
        std::fs::write(&p, "t,x,y\n0,1,2\n").unwrap();
        assert!(read_play_csv(&p).unwrap_err().to_string().contains("\"z\""));
        std::fs::write(&p, "t,x,y,z\n1,0,0,0\n0,0,0,0\n").unwrap();
        assert!(
            read_play_csv(&p)
                .unwrap_err()
                .to_string()
                .contains("backwards")
        );
        std::fs::write(&p, "t,x,y,z\n1,0,zz,0\n2,0,0,0\n").unwrap();
        assert!(
            read_play_csv(&p)
                .unwrap_err()
                .to_string()
                .contains("line 2")
        );
    }
}
