//! Sketch → the m trajectories, as `s2s-learner generate --sketch` makes them
//! (same options, same seed, end-point anchoring by default), plus what the
//! page shows of them: their projections onto both views, their 3D spread
//! and their start/end error against the sketch's triangulated dots.
use super::PadError;
use crate::formats::generated::GeneratedFile;
use crate::formats::sketch::SketchFile;
use crate::generator::anchor::{self, AnchorInfo};
use crate::generator::eval;
use crate::generator::model::Generator;
use crate::generator::raster::Style;
use crate::support::camera::Calibration;
use serde::Serialize;

/// The generation options (those of `s2s-learner generate`, same defaults).
#[derive(Debug, Clone)]
pub struct GenOptions {
    /// Trajectories per sketch pair.
    pub m: i64,
    /// Latent noise scale (in units of the posterior σ).
    pub noise: f64,
    /// Make trajectory 0 the noise-free mean.
    pub include_mean: bool,
    /// Seed (libtorch's generator is seeded with it before every generation, so a sketch
    /// always gives the trajectories `generate --seed` gives).
    pub seed: i64,
    /// End-point anchoring: `ends` pulls every trajectory's ends onto the sketch's
    /// triangulated start and end dots (as `generate` does); `off` keeps the generator's
    /// output.
    pub anchor: String,
    /// Fraction of the path, from each end, the anchoring blends over.
    pub anchor_blend: f64,
}

impl Default for GenOptions {
    fn default() -> Self {
        Self {
            m: 3,
            noise: 1.0,
            include_mean: false,
            seed: 0,
            anchor: "ends".into(),
            anchor_blend: 0.3,
        }
    }
}

impl GenOptions {
    /// Refuses options `generate` would refuse, naming them.
    pub fn validate(&self) -> Result<(), PadError> {
        if !(1..=64).contains(&self.m) {
            return Err(PadError::Invalid(format!(
                "--m {}: must lie in 1..=64",
                self.m
            )));
        }
        if !(self.noise.is_finite() && self.noise >= 0.0) {
            return Err(PadError::Invalid(format!(
                "--noise {}: must be a finite number ≥ 0",
                self.noise
            )));
        }
        if !(self.anchor_blend > 0.0 && self.anchor_blend <= 0.5) {
            return Err(PadError::Invalid(format!(
                "--anchor-blend {}: must lie in (0, 0.5]",
                self.anchor_blend
            )));
        }
        Ok(())
    }
}

/// How far a trajectory's ends lie from the triangulated dots, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EndErrors {
    /// Largest start error over the trajectories.
    pub start_max_mm: f64,
    /// Largest end error over the trajectories.
    pub end_max_mm: f64,
}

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

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Start/end errors of `trajs` against the dots.
pub fn end_errors(trajs: &[Vec<[f64; 3]>], dots: &AnchorInfo) -> EndErrors {
    let mut e = EndErrors {
        start_max_mm: 0.0,
        end_max_mm: 0.0,
    };
    for t in trajs {
        if let (Some(s), Some(l)) = (t.first(), t.last()) {
            e.start_max_mm = e.start_max_mm.max(1e3 * dist(*s, dots.start.point));
            e.end_max_mm = e.end_max_mm.max(1e3 * dist(*l, dots.end.point));
        }
    }
    e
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

/// Generates for `sketch` as `s2s-learner generate --sketch` does with the
/// same options: validation against the calibration, the model's style,
/// seeding, anchoring. Refuses a model trained for other cameras.
pub fn generate(
    g: &Generator,
    cal: &Calibration,
    cal_name: &str,
    sketch: &SketchFile,
    opts: &GenOptions,
) -> Result<Preview, PadError> {
    opts.validate()?;
    g.cfg.check_calibration(cal, cal_name)?;
    let pair = sketch.validate(cal)?;
    if pair.gradient != g.cfg.gradient {
        return Err(PadError::Invalid(format!(
            "the sketch asks for gradient={} but the model was trained on gradient={}",
            pair.gradient, g.cfg.gradient
        )));
    }
    let imgs = pair.rasterize(&Style::with_gradient(g.cfg.gradient));
    tch::manual_seed(opts.seed);
    let mut file = eval::generate_file(g, &imgs, opts.m, opts.noise, opts.include_mean);
    let [a, b] = &pair.image_px;
    // The dots, triangulated whether or not the trajectories are anchored,
    // so that the page can show the generator's own end errors.
    let dots = anchor::anchor_all(cal, [a, b], &mut [], opts.anchor_blend).ok();
    let raw_errors = dots.as_ref().map(|d| end_errors(&file.trajectories, d));
    if opts.anchor == "ends" {
        let info = anchor::anchor_all(cal, [a, b], &mut file.trajectories, opts.anchor_blend)
            .map_err(|e| PadError::Invalid(format!("end-point anchoring: {e}")))?;
        file.anchor = Some(info);
    }
    let errors = dots.as_ref().map(|d| end_errors(&file.trajectories, d));
    let (spread_mean_mm, spread_max_mm, end_spread_mm) = spread(&file.trajectories);
    Ok(Preview {
        overlays: overlays(cal, &file.trajectories),
        file,
        spread_mean_mm,
        spread_max_mm,
        end_spread_mm,
        dots,
        raw_errors,
        errors,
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
        let tri = |p| anchor::Triangulated {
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
        assert!(o.validate().unwrap_err().to_string().contains("--m 0"));
        let o = GenOptions {
            anchor_blend: 0.9,
            ..Default::default()
        };
        assert!(
            o.validate()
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
