//! Sketch → the m trajectories, as `s2s-learner generate --sketch` makes them
//! (same options, same seed, end-point anchoring by default), plus what the
//! page shows of them: their projections onto both views, their 3D spread
//! and their start/end error against the sketch's triangulated dots.
use super::PadError;
use crate::formats::generated::GeneratedFile;
use crate::formats::sketch::SketchFile;
use crate::generator::anchor::AnchorInfo;
use crate::generator::generate::{self, SketchInput};
pub use crate::generator::generate::{EndErrors, GenerateOptions as GenOptions, end_errors};
use crate::generator::model::Generator;
use crate::support::camera::Calibration;
use crate::support::geometry::dist;
use serde::Serialize;

/// What the page shows of one generation.
#[derive(Debug, Clone, Serialize)]
pub struct Preview {
    /// The generated file (written to `generated.json`).
    pub file: GeneratedFile,
    /// Per view (0, 1), per trajectory, the projected points in image px
    /// (`null` for a point behind the camera).
    pub overlays: [Vec<Vec<Option<[f64; 2]>>>; 2],
    /// Mean distance of the trajectories' points from the mean trajectory
    /// (same index), mm.
    pub spread_mean_mm: f64,
    /// Largest such distance, mm.
    pub spread_max_mm: f64,
    /// Largest distance between two trajectories' end points, mm.
    pub end_spread_mm: f64,
    /// The triangulated start/end dots (absent when they do not triangulate).
    pub dots: Option<AnchorInfo>,
    /// Start/end errors of the generator's own output, before anchoring.
    pub raw_errors: Option<EndErrors>,
    /// Start/end errors of the trajectories as written (after anchoring, if on).
    pub errors: Option<EndErrors>,
}

/// (mean, max) distance of the points from the mean trajectory, and the
/// largest distance between two end points, all mm.
pub fn spread(trajs: &[Vec<[f64; 3]>]) -> (f64, f64, f64) {
    let n = trajs.iter().map(Vec::len).min().unwrap_or(0);
    if trajs.is_empty() || n == 0 {
        return (0.0, 0.0, 0.0);
    }
    let (mut sum, mut max, mut count) = (0.0, 0.0f64, 0usize);
    for k in 0..n {
        let mut c = [0.0; 3];
        for t in trajs {
            for (ci, v) in c.iter_mut().zip(t[k]) {
                *ci += v / trajs.len() as f64;
            }
        }
        for t in trajs {
            let d = dist(t[k], c);
            sum += d;
            max = max.max(d);
            count += 1;
        }
    }
    let mut ends = 0.0f64;
    for a in trajs {
        for b in trajs {
            ends = ends.max(dist(a[n - 1], b[n - 1]));
        }
    }
    (1e3 * sum / count as f64, 1e3 * max, 1e3 * ends)
}

/// Projects every trajectory into both sketch views (image px).
pub fn overlays(cal: &Calibration, trajs: &[Vec<[f64; 3]>]) -> [Vec<Vec<Option<[f64; 2]>>>; 2] {
    let views = cal.sketch_views();
    [0, 1].map(|v| {
        trajs
            .iter()
            .map(|t| t.iter().map(|p| views[v].project(*p)).collect())
            .collect()
    })
}

/// Refuses options `generate` would refuse, naming them.
pub fn validate(o: &GenOptions) -> Result<(), PadError> {
    if !(1..=64).contains(&o.m) {
        return Err(PadError::Invalid(format!(
            "--m {}: must lie in 1..=64",
            o.m
        )));
    }
    if !(o.noise.is_finite() && o.noise >= 0.0) {
        return Err(PadError::Invalid(format!(
            "--noise {}: must be a finite number ≥ 0",
            o.noise
        )));
    }
    Ok(o.check()?)
}

/// Generates for `sketch` as `s2s-learner generate --sketch` does with the
/// same options ([`generate::generate`]: validation against the
/// calibration, the model's style, seeding, anchoring), and what the page
/// shows of it. Refuses a model trained for other cameras.
pub fn generate(
    g: &Generator,
    cal: &Calibration,
    cal_name: &str,
    sketch: &SketchFile,
    opts: &GenOptions,
) -> Result<Preview, PadError> {
    validate(opts)?;
    g.cfg.check_calibration(cal, cal_name)?;
    let out = generate::generate(g, cal, SketchInput::Json(sketch), opts)?;
    let (spread_mean_mm, spread_max_mm, end_spread_mm) = spread(&out.file.trajectories);
    Ok(Preview {
        overlays: overlays(cal, &out.file.trajectories),
        file: out.file,
        spread_mean_mm,
        spread_max_mm,
        end_spread_mm,
        dots: out.dots,
        raw_errors: out.raw_errors,
        errors: out.errors,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_of_identical_trajectories_is_zero_and_grows_with_offset() {
        let t: Vec<[f64; 3]> = (0..10).map(|i| [i as f64 * 0.01, 0.0, 0.1]).collect();
        assert_eq!(spread(&[t.clone(), t.clone()]), (0.0, 0.0, 0.0));
        let mut u = t.clone();
        for p in &mut u {
            p[2] += 0.002; // 2 mm above
        }
        let (mean, max, ends) = spread(&[t, u]);
        assert!((mean - 1.0).abs() < 1e-9, "{mean}");
        assert!((max - 1.0).abs() < 1e-9, "{max}");
        assert!((ends - 2.0).abs() < 1e-9, "{ends}");
    }

    #[test]
    fn end_errors_take_the_worst_trajectory() {
        let tri = |p| crate::generator::anchor::Triangulated {
            point: p,
            reproj_px: 0.0,
            ray_gap_m: 0.0,
        };
        let dots = AnchorInfo {
            start: tri([0.0, 0.0, 0.0]),
            end: tri([0.1, 0.0, 0.0]),
            blend: 0.3,
        };
        let a = vec![[0.0, 0.0, 0.001], [0.1, 0.0, 0.0]];
        let b = vec![[0.0, 0.0, 0.0], [0.1, 0.003, 0.0]];
        let e = end_errors(&[a, b], &dots);
        assert!((e.start_max_mm - 1.0).abs() < 1e-9);
        assert!((e.end_max_mm - 3.0).abs() < 1e-9);
    }

    #[test]
    fn bad_options_are_named() {
        let o = GenOptions {
            m: 0,
            ..Default::default()
        };
        assert!(validate(&o).unwrap_err().to_string().contains("--m 0"));
        let o = GenOptions {
            anchor_blend: 0.9,
            ..Default::default()
        };
        assert!(
            validate(&o)
                .unwrap_err()
                .to_string()
                .contains("--anchor-blend 0.9")
        );
    }

    #[test]
    fn a_model_for_other_cameras_is_refused_naming_both_fingerprints() {
        // The shipped model is trained for the simulator's cameras; the
        // stand-in calibration is another pair.
        let (_vs, g) = Generator::load(&super::super::shipped_model()).unwrap();
        let cal = Calibration::default_ur3e();
        let sketch = SketchFile {
            gradient: false,
            views: vec![],
        };
        let e = generate(&g, &cal, "the stand-in", &sketch, &GenOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("fnv1a64:edae8c389f363a61"), "{e}");
        assert!(e.contains(&cal.fingerprint()), "{e}");
    }
}
