//! Training augmentation (the paper's two kinds) and the evaluation-only
//! "hand-drawn-like" deformation family.
//!
//! * (a) image-only: random rotation (±15°), scale (0.85–1.15), shear
//!   (±0.15) and shift (±4 px) of the 2D polyline, re-rasterised, plus
//!   Gaussian pixel noise on the input (σ 0.05). Used for the VAE loss only
//!   (reconstruct the clean augmented image); the trajectory head never sees it.
//! * (b) paired: a smooth random 3D displacement of the trajectory (three
//!   sine modes per axis, ≈ 4 mm) plus 1 mm point noise, refitted with the
//!   20-point B-spline and resampled; both sketches are re-projected from
//!   the new trajectory (so sketch and trajectory stay consistent: the sketch
//!   moves by the projected elastic deformation) and get pixel noise (σ 0.03).
//!   Updates the whole model.
//! * hand-drawn-like (evaluation only, never in training): per view
//!   independently, hand tremor (high-frequency wobble 0.35 px + 0.15 px
//!   jitter), uneven drawing speed (time warp, speed ×0.5…1.5), stroke width
//!   (line radius 0.5–1.5 px, dots 1.5–2.8 px), and a small global rotation
//!   (±3°) and shift (±1.5 px) of the whole sketch. The views are deformed
//!   independently, so they no longer agree on one 3D path — unlike (b).
use crate::generator::bspline;
use crate::generator::raster::{self, SKETCH_SIZE, Style};
use crate::generator::traj::{self, N_TP};
use crate::support::camera::Calibration;
use rand::Rng;
use rand_distr::{Distribution, Normal, StandardNormal};

/// A 2D affine map `p ↦ A (p − c) + c + t` about the raster centre.
fn affine(points: &[[f32; 2]], a: [[f32; 2]; 2], t: [f32; 2]) -> Vec<[f32; 2]> {
    let c = (SKETCH_SIZE as f32 - 1.0) / 2.0;
    points
        .iter()
        .map(|p| {
            let (x, y) = (p[0] - c, p[1] - c);
            [
                a[0][0] * x + a[0][1] * y + c + t[0],
                a[1][0] * x + a[1][1] * y + c + t[1],
            ]
        })
        .collect()
}

/// One draw of N(0, σ²): the draw and the arithmetic of
/// `rand_distr::Normal::new(0, σ)`'s `sample`, without its refusal of a
/// non-finite σ (every σ here is a constant).
fn normal<R: Rng>(sigma: f32, rng: &mut R) -> f32 {
    let z: f32 = rng.sample(StandardNormal);
    0.0 + sigma * z
}

fn add_noise<R: Rng>(img: &mut [f32], sigma: f32, rng: &mut R) {
    for v in img.iter_mut() {
        *v = (*v + normal(sigma, rng)).clamp(0.0, 1.0);
    }
}

fn render(poly: &[[f32; 2]], style: &Style, normalize: bool) -> Vec<f32> {
    let img = raster::rasterize_f32(poly, style, SKETCH_SIZE);
    if normalize {
        raster::normalize_sketch(&img, SKETCH_SIZE)
    } else {
        img
    }
}

/// Augmentation (a): returns (noisy input, clean target), HWC f32.
/// With `normalize`, the rendering goes through [`raster::normalize_sketch`]
/// before the noise (as every sketch of a model trained that way).
pub fn image_aug<R: Rng>(
    poly: &[[f32; 2]],
    style: &Style,
    normalize: bool,
    rng: &mut R,
) -> (Vec<f32>, Vec<f32>) {
    let th = rng.random_range(-15f32..15.0).to_radians();
    let s = rng.random_range(0.85f32..1.15);
    let sh = rng.random_range(-0.15f32..0.15);
    let (c, si) = (th.cos(), th.sin());
    let a = [[s * c, s * (c * sh - si)], [s * si, s * (si * sh + c)]];
    let t = [rng.random_range(-4f32..4.0), rng.random_range(-4f32..4.0)];
    let target = render(&affine(poly, a, t), style, normalize);
    let mut input = target.clone();
    add_noise(&mut input, 0.05, rng);
    (input, target)
}

/// A refitted trajectory and its two sketches (HWC f32).
pub type PairedSample = (Vec<[f64; 3]>, [Vec<f32>; 2]);

/// Augmentation (b): a deformed, refitted trajectory and its two sketches
/// (HWC f32, with pixel noise). `None` when the deformed path leaves a view.
/// `normalize` as in [`image_aug`].
pub fn paired_aug<R: Rng>(
    traj: &[[f64; 3]],
    cal: &Calibration,
    style: &Style,
    normalize: bool,
    rng: &mut R,
) -> Option<PairedSample> {
    let n = traj.len();
    let mut modes = [[(0.0f64, 0.0f64); 3]; 3];
    for (k, axis) in modes.iter_mut().enumerate() {
        for (j, m) in axis.iter_mut().enumerate() {
            let _ = k;
            *m = (
                Normal::new(0.0, 0.004 / (j + 1) as f64).ok()?.sample(rng),
                rng.random_range(0.0..std::f64::consts::TAU),
            );
        }
    }
    let jitter = Normal::new(0.0, 0.001).ok()?;
    let noisy: Vec<[f64; 3]> = traj
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let s = i as f64 / (n - 1) as f64;
            let mut q = *p;
            for k in 0..3 {
                for (j, (a, ph)) in modes[k].iter().enumerate() {
                    q[k] += a * ((j + 1) as f64 * std::f64::consts::PI * s + ph).sin();
                }
                q[k] += jitter.sample(rng);
            }
            q
        })
        .collect();
    let cp = bspline::fit(&noisy, 20, 3);
    let dense = bspline::evaluate(&cp, 400, 3);
    let new = bspline::resample_uniform(&dense, N_TP);
    let views = traj::project_views(&new, cal, 0.0)?;
    let mut imgs = [
        render(&views[0], style, normalize),
        render(&views[1], style, normalize),
    ];
    for im in imgs.iter_mut() {
        add_noise(im, 0.03, rng);
    }
    Some((new, imgs))
}

/// The hand-drawn-like family's global shift: up to this many sketch pixels
/// per axis, uniform.
pub const HAND_SHIFT_PX: f32 = 1.5;
/// The hand-drawn-like family's per-point jitter (σ, sketch pixels).
pub const HAND_JITTER_PX: f32 = 0.15;

/// Where a person's click lands when they place a dot meant for `at`
/// (sketch pixels) in a magnifier that enlarges the view `zoom` times (the
/// pad's "Place end dot"): the family's shift and jitter, but in the
/// magnifier's pixels, so `zoom` times smaller on the sketch. A click is
/// one point, so the family's rotation, speed and tremor do not apply.
pub fn placed_dot<R: Rng>(at: [f32; 2], zoom: f32, rng: &mut R) -> [f32; 2] {
    let mut p = at;
    for v in p.iter_mut() {
        let e = rng.random_range(-HAND_SHIFT_PX..HAND_SHIFT_PX) + normal(HAND_JITTER_PX, rng);
        *v += e / zoom.max(1.0);
    }
    p
}

/// Which parts of the hand-drawn-like family to apply. The random draws are
/// the same whichever parts are on, so each part alone deforms a sketch
/// exactly as it does inside the full family (for the per-part breakdown).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HandDrawnParts {
    /// Uneven drawing speed (time warp).
    pub speed: bool,
    /// Hand tremor (wobble and jitter).
    pub tremor: bool,
    /// Stroke width.
    pub line: bool,
    /// Start/end dot size.
    pub dots: bool,
    /// Global rotation and shift of the whole sketch.
    pub rigid: bool,
}

impl HandDrawnParts {
    /// The whole family.
    pub const ALL: Self = Self {
        speed: true,
        tremor: true,
        line: true,
        dots: true,
        rigid: true,
    };
    const NONE: Self = Self {
        speed: false,
        tremor: false,
        line: false,
        dots: false,
        rigid: false,
    };
    /// Each part alone, with its name (the breakdown in the evaluation report).
    pub const EACH: [(&'static str, Self); 5] = [
        (
            "speed",
            Self {
                speed: true,
                ..Self::NONE
            },
        ),
        (
            "tremor",
            Self {
                tremor: true,
                ..Self::NONE
            },
        ),
        (
            "line",
            Self {
                line: true,
                ..Self::NONE
            },
        ),
        (
            "dots",
            Self {
                dots: true,
                ..Self::NONE
            },
        ),
        (
            "rigid",
            Self {
                rigid: true,
                ..Self::NONE
            },
        ),
    ];
}

/// The hand-drawn-like deformation of one view's polyline: returns the
/// deformed polyline and the stroke style to draw it with.
pub fn hand_drawn<R: Rng>(
    poly: &[[f32; 2]],
    gradient: bool,
    rng: &mut R,
) -> (Vec<[f32; 2]>, Style) {
    hand_drawn_parts(poly, gradient, HandDrawnParts::ALL, rng)
}

/// [`hand_drawn`] with only `parts` applied (the same random draws).
pub fn hand_drawn_parts<R: Rng>(
    poly: &[[f32; 2]],
    gradient: bool,
    parts: HandDrawnParts,
    rng: &mut R,
) -> (Vec<[f32; 2]>, Style) {
    let n = poly.len();
    // uneven speed: time warp w(s) = s + A sin(2π f s)/(2π f), f ∈ {1, 2}
    let f = rng.random_range(1..=2) as f64;
    let amp = rng.random_range(0.3..0.5) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let dense: Vec<[f64; 2]> = poly.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
    // without the speed part the points keep their own timing (index i is
    // still the trajectory's point i, which the error floor relies on)
    let uni = if parts.speed {
        bspline::resample_uniform(&dense, 400)
    } else {
        Vec::new()
    };
    let warped: Vec<[f64; 2]> = if !parts.speed {
        dense
    } else {
        (0..n)
            .map(|i| {
                let s = i as f64 / (n - 1) as f64;
                let w = (s + amp * (std::f64::consts::TAU * f * s).sin()
                    / (std::f64::consts::TAU * f))
                    .clamp(0.0, 1.0);
                let x = w * 399.0;
                let (i0, a) = (x.floor() as usize, x - x.floor());
                let i1 = (i0 + 1).min(399);
                [
                    uni[i0][0] * (1.0 - a) + uni[i1][0] * a,
                    uni[i0][1] * (1.0 - a) + uni[i1][1] * a,
                ]
            })
            .collect()
    };
    // tremor: a few high-frequency modes along the path plus jitter
    let mut out: Vec<[f32; 2]> = warped.iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
    let modes: Vec<(f32, f32, f32, f32)> = (0..3)
        .map(|_| {
            (
                rng.random_range(8.0f32..20.0),
                rng.random_range(0.0f32..std::f32::consts::TAU),
                rng.random_range(0.0f32..std::f32::consts::TAU),
                0.35 / 3f32.sqrt(),
            )
        })
        .collect();
    let tremor = if parts.tremor { 1.0 } else { 0.0 };
    for (i, p) in out.iter_mut().enumerate() {
        let s = i as f32 / (n - 1) as f32;
        for &(fr, px, py, a) in &modes {
            let a = a * tremor;
            p[0] += a * (std::f32::consts::TAU * fr * s + px).sin();
            p[1] += a * (std::f32::consts::TAU * fr * s + py).sin();
        }
        p[0] += tremor * normal(HAND_JITTER_PX, rng);
        p[1] += tremor * normal(HAND_JITTER_PX, rng);
    }
    // small global rotation and shift
    let th = rng.random_range(-3f32..3.0).to_radians();
    let a = [[th.cos(), -th.sin()], [th.sin(), th.cos()]];
    let t = [
        rng.random_range(-HAND_SHIFT_PX..HAND_SHIFT_PX),
        rng.random_range(-HAND_SHIFT_PX..HAND_SHIFT_PX),
    ];
    let out = if parts.rigid { affine(&out, a, t) } else { out };
    let (line_radius, dot_radius) = (rng.random_range(0.5..1.5), rng.random_range(1.5..2.8));
    let d = Style::default();
    let style = Style {
        gradient,
        line_radius: if parts.line {
            line_radius
        } else {
            d.line_radius
        },
        dot_radius: if parts.dots { dot_radius } else { d.dot_radius },
    };
    (out, style)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::traj::{RandomTrajConfig, random_trajectory};
    use rand::SeedableRng;

    #[test]
    fn paired_aug_keeps_sketch_and_trajectory_consistent() {
        let cal = Calibration::default_ur3e();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let t = random_trajectory(&mut rng, &RandomTrajConfig::default(), &cal);
        let (new, _imgs) =
            paired_aug(&t, &cal, &Style::default(), false, &mut rng).expect("inside");
        let d: Vec<f64> = t
            .iter()
            .zip(&new)
            .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt())
            .collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        assert!(mean > 0.0005 && mean < 0.02, "mean displacement {mean}");
    }

    #[test]
    fn image_aug_changes_image_and_keeps_convention() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let poly: Vec<[f32; 2]> = (0..50)
            .map(|i| [10.0 + i as f32, 20.0 + 0.3 * i as f32])
            .collect();
        let (inp, tgt) = image_aug(&poly, &Style::default(), false, &mut rng);
        let clean = raster::rasterize_f32(&poly, &Style::default(), SKETCH_SIZE);
        assert_ne!(tgt, clean);
        assert_ne!(inp, tgt);
        let q: Vec<u8> = tgt.iter().map(|v| (v * 255.0) as u8).collect();
        raster::check_colour_convention(&q, "aug").unwrap();
    }

    #[test]
    fn hand_drawn_parts_use_the_same_draws_as_the_family() {
        let poly: Vec<[f32; 2]> = (0..100)
            .map(|i| [10.0 + 0.4 * i as f32, 20.0 + 0.2 * i as f32])
            .collect();
        let run = |parts| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
            hand_drawn_parts(&poly, false, parts, &mut rng)
        };
        let (full, full_style) = run(HandDrawnParts::ALL);
        let each: Vec<_> = HandDrawnParts::EACH.iter().map(|&(_, p)| run(p)).collect();
        // line / dots alone: the family's stroke / dots, the original path (resampled)
        let (w_pts, w_style) = &each[2];
        assert_eq!(w_style.line_radius, full_style.line_radius);
        assert_eq!(w_style.dot_radius, Style::default().dot_radius);
        assert!((w_pts[50][0] - poly[50][0]).abs() < 0.05, "{:?}", w_pts[50]);
        assert_eq!(each[3].1.dot_radius, full_style.dot_radius);
        assert_eq!(each[3].1.line_radius, Style::default().line_radius);
        // the other parts keep the default stroke and each moves the path
        for (k, (pts, style)) in each.iter().enumerate() {
            if k != 2 && k != 3 {
                assert_eq!(style.line_radius, Style::default().line_radius);
                let moved = pts
                    .iter()
                    .zip(&poly)
                    .any(|(a, b)| (a[0] - b[0]).abs() > 0.05);
                assert!(moved, "part {k} moved nothing");
            }
        }
        // rigid alone: an exact rotation + shift of the undeformed path, i.e.
        // the family's rigid motion (its end point differs from the full
        // family's by the tremor and warp only, a fraction of a pixel at the end)
        let (r_pts, _) = &each[4];
        let e = r_pts.last().unwrap();
        let f = full.last().unwrap();
        assert!(((e[0] - f[0]).powi(2) + (e[1] - f[1]).powi(2)).sqrt() < 1.0);
    }

    #[test]
    fn hand_drawn_moves_points_by_a_few_pixels() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let poly: Vec<[f32; 2]> = (0..100)
            .map(|i| [10.0 + 0.4 * i as f32, 20.0 + 0.2 * i as f32])
            .collect();
        let (out, style) = hand_drawn(&poly, false, &mut rng);
        assert_eq!(out.len(), 100);
        let d0 = ((out[0][0] - poly[0][0]).powi(2) + (out[0][1] - poly[0][1]).powi(2)).sqrt();
        assert!(d0 < 4.0, "start moved {d0}");
        assert!(style.line_radius >= 0.5 && style.line_radius <= 1.5);
        // uneven speed: step lengths vary clearly
        let steps: Vec<f32> = out
            .windows(2)
            .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
            .collect();
        let max = steps.iter().cloned().fold(0.0, f32::max);
        let min = steps.iter().cloned().fold(f32::MAX, f32::min);
        assert!(max > 1.5 * min);
    }

    #[test]
    fn a_dot_placed_in_the_magnifier_lands_zoom_times_closer() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let at = [30.0f32, 40.0];
        let err = |zoom: f32, rng: &mut rand_chacha::ChaCha8Rng| -> (f32, f32) {
            let (mut worst, mut sum) = (0.0f32, 0.0f32);
            for _ in 0..2000 {
                let p = placed_dot(at, zoom, rng);
                let e = (p[0] - at[0]).abs().max((p[1] - at[1]).abs());
                worst = worst.max(e);
                sum += e;
            }
            (worst, sum / 2000.0)
        };
        let (w1, m1) = err(1.0, &mut rng);
        let (w4, m4) = err(4.0, &mut rng);
        // the family's shift (±1.5 px) plus jitter (σ 0.15 px, < 5σ here)
        assert!(
            w1 > 1.2 && w1 < HAND_SHIFT_PX + 5.0 * HAND_JITTER_PX,
            "{w1}"
        );
        assert!(w4 < (HAND_SHIFT_PX + 5.0 * HAND_JITTER_PX) / 4.0, "{w4}");
        assert!((m1 / m4 - 4.0).abs() < 0.4, "mean {m1} vs {m4}");
    }
}
