//! `collect sketch`: the scripted "person who draws" of the simulator
//! demo — a smooth 3D path from the TCP to a press point (optionally via
//! grasp points), projected with `calibration.json` into both sketch views
//! (user-sketch JSON), optionally hand-drawn-like, drawn over the camera
//! snapshots.
use super::plan::dist;
use super::{DemoError, Result, io, json_err};
use crate::formats::generated::GeneratedFile;
use crate::formats::sketch::{SketchFile, SketchView};
use crate::generator::raster;
use crate::support::camera::Calibration;
use crate::support::error::LearnerError;
use std::path::PathBuf;

/// The scripted path: a quadratic Bézier from `start` via the point
/// `approach` m above `end` to `end` (arrives vertically), `n` points.
pub fn scripted_path(start: [f64; 3], end: [f64; 3], approach: f64, n: usize) -> Vec<[f64; 3]> {
    let c = [end[0], end[1], end[2] + approach.max(start[2] - end[2])];
    (0..n)
        .map(|i| {
            let t = i as f64 / (n.max(2) - 1) as f64;
            let (a, b, cc) = ((1.0 - t) * (1.0 - t), 2.0 * (1.0 - t) * t, t * t);
            [
                a * start[0] + b * c[0] + cc * end[0],
                a * start[1] + b * c[1] + cc * end[1],
                a * start[2] + b * c[2] + cc * end[2],
            ]
        })
        .collect()
}

fn draw_disc(rgb: &mut [u8], w: usize, h: usize, c: [f64; 2], r: f64, col: [u8; 3]) {
    let ri = r.ceil() as i64;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            if ((dx * dx + dy * dy) as f64) > r * r {
                continue;
            }
            let (x, y) = (c[0].round() as i64 + dx, c[1].round() as i64 + dy);
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                let i = (y as usize * w + x as usize) * 3;
                rgb[i..i + 3].copy_from_slice(&col);
            }
        }
    }
}

/// Draws the polyline (yellow, green start, red end) over an RGB image.
pub fn overlay(rgb: &mut [u8], w: usize, h: usize, pts: &[[f64; 2]]) {
    for s in pts.windows(2) {
        let n = (dist([s[0][0], s[0][1], 0.0], [s[1][0], s[1][1], 0.0]).ceil() as usize).max(1);
        for j in 0..=n {
            let t = j as f64 / n as f64;
            let p = [
                s[0][0] + (s[1][0] - s[0][0]) * t,
                s[0][1] + (s[1][1] - s[0][1]) * t,
            ];
            draw_disc(rgb, w, h, p, 2.0, [255, 230, 0]);
        }
    }
    if let (Some(a), Some(b)) = (pts.first(), pts.last()) {
        draw_disc(rgb, w, h, *a, 6.0, [0, 200, 0]);
        draw_disc(rgb, w, h, *b, 6.0, [230, 0, 0]);
    }
}

fn vec3(v: &str, what: &str) -> Result<[f64; 3]> {
    let p: Vec<f64> = v
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| DemoError::Invalid(format!("{what} {v:?}: {e}")))?;
    match p[..] {
        [x, y, z] if p.iter().all(|x| x.is_finite()) => Ok([x, y, z]),
        _ => Err(DemoError::Invalid(format!("{what} {v:?}: need x,y,z"))),
    }
}

/// The scripted path through waypoints: from `start` down onto each of
/// `vias` in turn (reached from `approach` m above it and left upwards) and
/// then onto `end` (arrives vertically): a clamped cubic B-spline whose
/// control points are the start, a point above each target and each via
/// twice (so the spline passes within millimetres of it), resampled to `n`
/// points evenly in arc length. Without vias, [`scripted_path`].
pub fn scripted_path_via(
    start: [f64; 3],
    vias: &[[f64; 3]],
    end: [f64; 3],
    approach: f64,
    n: usize,
) -> Vec<[f64; 3]> {
    if vias.is_empty() {
        return scripted_path(start, end, approach, n);
    }
    let up = |p: [f64; 3]| [p[0], p[1], p[2] + approach];
    let mut cps = vec![start];
    for v in vias {
        cps.extend([up(*v), *v, *v, up(*v)]);
    }
    cps.extend([up(end), end]);
    let dense = crate::generator::bspline::evaluate(&cps, 800, 3);
    crate::generator::bspline::resample_uniform(&dense, n)
}

/// What `collect sketch` draws and where it writes (see `s2s-learner collect sketch --help`).
#[derive(Debug, Clone)]
pub struct SketchOptions {
    /// calibration.json of the cameras.
    pub calibration: PathBuf,
    /// Start of the path (the TCP at home), `x,y,z` m.
    pub start: String,
    /// Press point (end of the path), `x,y,z` m.
    pub end: String,
    /// Height above the press point the path comes down from, m.
    pub approach: f64,
    /// Points the path visits on the way, `x,y,z` m, each reached from above and left
    /// upwards.
    pub via: Vec<String>,
    /// Draw like a person: pass each view's projected stroke through the hand-drawn-like
    /// family (uneven speed, tremor, a small rotation and shift; `augment::hand_drawn`).
    pub hand_drawn_seed: Option<u64>,
    /// With --hand-drawn-seed: the person then places the end dot in the pad's magnifier,
    /// enlarged this many times (`sketch::DOT_ZOOM` is the pad's): the click lands with the
    /// family's shift and jitter divided by the zoom (`augment::placed_dot`), and the
    /// stroke's tail follows it (`sketch::move_dot`).
    pub end_dot_zoom: Option<f64>,
    /// Output sketch JSON (user-sketch format).
    pub out: PathBuf,
    /// Output 3D path (generated-trajectory format, one trajectory).
    pub path_out: PathBuf,
    /// Folder with `<camera>.png` snapshots to draw the sketch over.
    pub snapshots: Option<PathBuf>,
    /// Where the overlays go (`<camera>-sketch.png`); default: --snapshots.
    pub overlay_dir: Option<PathBuf>,
}

/// `collect sketch`.
pub fn sketch(a: &SketchOptions) -> Result<()> {
    let cal = Calibration::load(&a.calibration).map_err(LearnerError::from)?;
    let start = vec3(&a.start, "--start")?;
    let end = vec3(&a.end, "--end")?;
    let vias = a
        .via
        .iter()
        .map(|v| vec3(v, "--via"))
        .collect::<Result<Vec<_>>>()?;
    let path = scripted_path_via(start, &vias, end, a.approach, 100);
    let mut rng = a
        .hand_drawn_seed
        .map(<rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64);
    let mut views = Vec::new();
    for cam in cal.sketch_views() {
        let mut pts: Vec<[f64; 2]> = path
            .iter()
            .map(|p| {
                cam.project(*p).ok_or_else(|| {
                    DemoError::Invalid(format!("{p:?} is behind camera {}", cam.name))
                })
            })
            .collect::<Result<_>>()?;
        if let Some(rng) = rng.as_mut() {
            // The family works in sketch pixels (it is the one the
            // generator is evaluated on); back to image pixels after, kept
            // inside the image.
            let poly: Vec<[f32; 2]> = pts
                .iter()
                .map(|p| {
                    crate::support::camera::image_to_sketch(
                        *p,
                        cam.width,
                        cam.height,
                        raster::SKETCH_SIZE,
                    )
                })
                .collect();
            let (drawn, _style) = crate::generator::augment::hand_drawn(&poly, false, rng);
            let (w, h) = (cam.width as f64 - 0.5, cam.height as f64 - 0.5);
            let to_image = |q: [f32; 2]| {
                let p = crate::support::camera::sketch_to_image(
                    q,
                    cam.width,
                    cam.height,
                    raster::SKETCH_SIZE,
                );
                [p[0].clamp(-0.5, w), p[1].clamp(-0.5, h)]
            };
            pts = drawn.iter().map(|q| to_image(*q)).collect();
            if let Some(zoom) = a.end_dot_zoom {
                if !(zoom.is_finite() && zoom >= 1.0) {
                    return Err(DemoError::Invalid(format!(
                        "--end-dot-zoom {zoom}: need a finite zoom ≥ 1"
                    )));
                }
                let meant = *poly
                    .last()
                    .ok_or_else(|| DemoError::Invalid("the scripted path has no points".into()))?;
                let click = crate::generator::augment::placed_dot(meant, zoom as f32, rng);
                crate::generator::sketch::move_dot(
                    &mut pts,
                    crate::generator::sketch::Dot::End,
                    to_image(click),
                );
            }
        }
        views.push(SketchView {
            camera: cam.name.clone(),
            width: cam.width,
            height: cam.height,
            points: pts,
        });
    }
    let file = SketchFile {
        gradient: false,
        views,
    };
    // The learner's own validation: in both images, right sizes.
    file.validate(&cal)?;
    let text = serde_json::to_string_pretty(&file).map_err(json_err(&a.out))?;
    std::fs::write(&a.out, text).map_err(io(&a.out))?;
    let g = GeneratedFile {
        frame: "base".into(),
        units: "m".into(),
        n_points: path.len(),
        m: 1,
        noise: 0.0,
        gradient: false,
        trajectories: vec![path],
        anchor: None,
    };
    g.save(&a.path_out)?;
    println!("wrote {} and {}", a.out.display(), a.path_out.display());
    if let Some(dir) = &a.snapshots {
        let out_dir = a.overlay_dir.as_ref().unwrap_or(dir);
        std::fs::create_dir_all(out_dir).map_err(io(out_dir))?;
        for v in &file.views {
            let src = dir.join(format!("{}.png", v.camera));
            if !src.is_file() {
                println!("no snapshot {} (EGL off?): no overlay", src.display());
                continue;
            }
            let (w, h, mut rgb) = raster::read_png(&src)?;
            overlay(&mut rgb, w, h, &v.points);
            let dst = out_dir.join(format!("{}-sketch.png", v.camera));
            raster::write_png(&dst, &rgb, w, h, 1)?;
            println!("wrote {}", dst.display());
        }
    }
    Ok(())
}

/// Test set-up: `collect sketch` arguments for a path from the home TCP
/// (−0.30, −0.10, 0.25) down to `end`, written as `<dir>/<name>.json` and
/// `<dir>/<name>-path.json`.
#[cfg(test)]
pub(super) fn test_args(
    calibration: &std::path::Path,
    end: [f64; 3],
    hand_drawn_seed: Option<u64>,
    end_dot_zoom: Option<f64>,
    dir: &std::path::Path,
    name: &str,
) -> SketchOptions {
    SketchOptions {
        calibration: calibration.to_path_buf(),
        start: "-0.30,-0.10,0.25".into(),
        end: format!("{},{},{}", end[0], end[1], end[2]),
        approach: 0.08,
        via: vec![],
        hand_drawn_seed,
        end_dot_zoom,
        out: dir.join(format!("{name}.json")),
        path_out: dir.join(format!("{name}-path.json")),
        snapshots: None,
        overlay_dir: None,
    }
}

#[cfg(test)]
mod tests {
    use super::super::plan::{first_low_point, sub};
    use super::*;

    #[test]
    fn the_end_dot_placed_in_the_magnifier_is_near_the_meant_end() {
        let dir = tempfile::tempdir().unwrap();
        let cal = dir.path().join("calibration.json");
        Calibration::default_ur3e().save(&cal).unwrap();
        let end = [-0.25, -0.05, 0.03];
        let run = |seed: u64, zoom: Option<f64>| {
            let a = test_args(&cal, end, Some(seed), zoom, dir.path(), "s");
            sketch(&a).unwrap();
            SketchFile::load(&a.out).unwrap()
        };
        let c = Calibration::load(&cal).unwrap();
        let views = c.sketch_views();
        let mut worst_zoomed = 0.0f64;
        let mut worst_drawn = 0.0f64;
        for seed in 1..=12 {
            let (drawn, zoomed) = (run(seed, None), run(seed, Some(4.0)));
            for (i, cam) in views.iter().enumerate() {
                let meant = cam.project(end).unwrap();
                let off = |f: &SketchFile| {
                    let q = f.views[i].points.last().unwrap();
                    (q[0] - meant[0]).hypot(q[1] - meant[1])
                };
                worst_zoomed = worst_zoomed.max(off(&zoomed));
                worst_drawn = worst_drawn.max(off(&drawn));
                // view 0's stroke is the drawn one up to its tail (the
                // dot's draws then continue the seed's stream, so view 1's
                // stroke is another draw of the family)
                if i == 0 {
                    assert_eq!(zoomed.views[0].points[0], drawn.views[0].points[0]);
                }
            }
        }
        // image px per sketch px
        let k = f64::from(views[0].width) / crate::generator::raster::SKETCH_SIZE as f64;
        let bound = k * f64::from(
            crate::generator::augment::HAND_SHIFT_PX
                + 5.0 * crate::generator::augment::HAND_JITTER_PX,
        );
        assert!(
            worst_zoomed < bound / 4.0 * 2f64.sqrt(),
            "{worst_zoomed} px"
        );
        assert!(
            worst_drawn > 2.0 * worst_zoomed,
            "{worst_drawn} vs {worst_zoomed}"
        );
    }

    #[test]
    fn scripted_path_via_visits_the_grasp_and_ends_on_the_place() {
        let (start, via, end) = ([-0.3, -0.1, 0.25], [-0.33, -0.2, 0.14], [-0.3, 0.06, 0.1]);
        let p = scripted_path_via(start, &[via], end, 0.1, 100);
        assert_eq!(p.len(), 100);
        assert!(dist(p[0], start) < 1e-9 && dist(p[99], end) < 1e-9);
        let near = p
            .iter()
            .map(|q| dist(*q, via))
            .fold(f64::INFINITY, f64::min);
        assert!(near < 0.01, "passes {near} m from the via point");
        // the rule finds the grasp at the via point
        let g = first_low_point(&p).unwrap();
        assert!(dist(p[g], via) < 0.01);
        // it comes down onto the place from above
        assert!(p[95][2] > p[99][2] && (p[95][0] - end[0]).abs() < 0.01);
    }

    #[test]
    fn collect_scripted_path_goes_from_start_down_onto_the_end() {
        let p = scripted_path([-0.3, -0.2, 0.2], [-0.3, -0.05, 0.025], 0.08, 100);
        assert_eq!(p.len(), 100);
        assert_eq!(p[0], [-0.3, -0.2, 0.2]);
        assert!(dist(p[99], [-0.3, -0.05, 0.025]) < 1e-12);
        // Arrives (nearly) vertically: the last 10 points move mostly in z.
        let d = sub(p[99], p[90]);
        assert!(d[2].abs() > 2.0 * (d[0].abs() + d[1].abs()), "{d:?}");
    }
}
