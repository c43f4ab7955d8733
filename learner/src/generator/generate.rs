//! Sketch → the m trajectories: the one generation behind
//! `s2s-learner generate` and the sketch pad's preview. A JSON sketch is
//! validated against the calibration and rasterised in the model's style; the
//! model is sampled with libtorch's generator seeded with `seed`; with
//! [`AnchorMode::Ends`] every trajectory's ends are pulled onto the sketch's
//! triangulated start and end dots ([`super::anchor`]).
use super::anchor::{self, AnchorInfo};
use super::eval::tensor_to_trajs;
use super::model::Generator;
use super::raster::Style;
use crate::formats::generated::GeneratedFile;
use crate::formats::sketch::SketchFile;
use crate::support::camera::Calibration;
use crate::support::error::{LearnerError, Result};
use crate::support::geometry::dist;
use serde::Serialize;

/// End-point anchoring (`generate --anchor`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AnchorMode {
    /// The generator's trajectories as they are (the paper).
    Off,
    /// Start and end pulled onto the triangulated dots.
    Ends,
}

/// How to generate (the options of `s2s-learner generate`, same defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateOptions {
    /// Trajectories per sketch pair.
    pub m: i64,
    /// Latent noise scale (in units of the posterior σ).
    pub noise: f64,
    /// Make trajectory 0 the noise-free mean.
    pub include_mean: bool,
    /// Seed of libtorch's generator, set before every generation.
    pub seed: i64,
    /// End-point anchoring.
    pub anchor: AnchorMode,
    /// Fraction of the path, from each end, the anchoring blends over.
    pub anchor_blend: f64,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            m: 3,
            noise: 1.0,
            include_mean: false,
            seed: 0,
            anchor: AnchorMode::Ends,
            anchor_blend: 0.3,
        }
    }
}

impl GenerateOptions {
    /// Refuses an anchoring blend outside (0, 0.5], naming the flag.
    pub fn check(&self) -> Result<()> {
        if !(self.anchor_blend > 0.0 && self.anchor_blend <= 0.5) {
            return Err(LearnerError::Refused(format!(
                "--anchor-blend {}: must lie in (0, 0.5]",
                self.anchor_blend
            )));
        }
        Ok(())
    }
}

/// What is generated from.
#[derive(Debug, Clone, Copy)]
pub enum SketchInput<'a> {
    /// A user sketch (its dots can be triangulated and anchored onto).
    Json(&'a SketchFile),
    /// Two rasterised sketches (HWC u8), views 0 and 1: no dots to anchor on.
    Images(&'a [Vec<u8>; 2]),
}

/// How far trajectories' ends lie from the triangulated dots, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EndErrors {
    /// Largest start error over the trajectories.
    pub start_max_mm: f64,
    /// Largest end error over the trajectories.
    pub end_max_mm: f64,
}

/// One generation.
#[derive(Debug, Clone)]
pub struct Generated {
    /// The generated file (anchored with [`AnchorMode::Ends`] and a JSON sketch).
    pub file: GeneratedFile,
    /// The triangulated start/end dots of a JSON sketch (absent for images,
    /// or when they do not triangulate).
    pub dots: Option<AnchorInfo>,
    /// Start/end errors of the generator's own output, before anchoring.
    pub raw_errors: Option<EndErrors>,
    /// Start/end errors of the trajectories as written.
    pub errors: Option<EndErrors>,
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

/// Generates `m` trajectories for a rasterised sketch pair (HWC u8).
pub fn generate_file(
    g: &Generator,
    imgs: &[Vec<u8>; 2],
    m: i64,
    noise: f64,
    include_mean: bool,
) -> GeneratedFile {
    let a = g.sketch_tensor(&imgs[0], 1);
    let b = g.sketch_tensor(&imgs[1], 1);
    let t = g.generate(&a, &b, m, noise, include_mean);
    GeneratedFile {
        frame: "base".into(),
        units: "m".into(),
        n_points: g.cfg.n_tp as usize,
        m: m.max(0) as usize,
        noise,
        gradient: g.cfg.gradient,
        trajectories: tensor_to_trajs(&t),
        anchor: None,
    }
}

/// Generates for `sketch` with `opts`: the options checked, a JSON sketch
/// validated against `cal` and refused when its style is not the model's,
/// libtorch seeded, the model sampled, the ends anchored. The caller checks
/// the model against the calibration first
/// ([`ModelConfig::check_calibration`](super::model::ModelConfig::check_calibration)).
pub fn generate(
    g: &Generator,
    cal: &Calibration,
    sketch: SketchInput<'_>,
    opts: &GenerateOptions,
) -> Result<Generated> {
    opts.check()?;
    let (imgs, image_px) = match sketch {
        SketchInput::Json(f) => {
            let pair = f.validate(cal)?;
            if pair.gradient != g.cfg.gradient {
                return Err(LearnerError::Refused(format!(
                    "the sketch asks for gradient={} but the model was trained on gradient={}",
                    pair.gradient, g.cfg.gradient
                )));
            }
            (
                pair.rasterize(&Style::with_gradient(g.cfg.gradient)),
                Some(pair.image_px),
            )
        }
        SketchInput::Images(imgs) => (imgs.clone(), None),
    };
    tch::manual_seed(opts.seed);
    let mut file = generate_file(g, &imgs, opts.m, opts.noise, opts.include_mean);
    let Some([a, b]) = &image_px else {
        return Ok(Generated {
            file,
            dots: None,
            raw_errors: None,
            errors: None,
        });
    };
    // The dots, triangulated whether or not the trajectories are anchored,
    // so that the generator's own end errors can be shown.
    let dots = anchor::anchor_all(cal, [a, b], &mut [], opts.anchor_blend).ok();
    let raw_errors = dots.as_ref().map(|d| end_errors(&file.trajectories, d));
    if opts.anchor == AnchorMode::Ends {
        let info = anchor::anchor_all(cal, [a, b], &mut file.trajectories, opts.anchor_blend)
            .map_err(|e| LearnerError::Refused(format!("end-point anchoring: {e}")))?;
        file.anchor = Some(info);
    }
    let errors = dots.as_ref().map(|d| end_errors(&file.trajectories, d));
    Ok(Generated {
        file,
        dots,
        raw_errors,
        errors,
    })
}
