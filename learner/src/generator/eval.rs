//! Evaluation (synthetic and hand-drawn-like errors, timing), generated
//! trajectory files, and PNG plots.
//!
//! Generated-trajectory file (`generate`): JSON
//! `{"frame": "base", "units": "m", "n_points": 100, "m": 3, "noise": 1.0,
//! "gradient": false, "trajectories": [[[x, y, z], ...], ...]}` — `m`
//! trajectories of `n_points` TCP positions, base frame, metres, evenly spaced
//! in the spline parameter, start first.
use crate::generator::dataset::{Dataset, IMG_BYTES};
use crate::generator::model::{Generator, images_f32_to_tensor};
use crate::generator::raster::{self, SKETCH_SIZE};
use crate::generator::train::{self, Errors};
use crate::generator::traj::N_TP;
use crate::generator::{anchor, augment};
use crate::support::error::{LearnerError, Result, io_err};
use plotters::prelude::*;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;
use tch::{Kind, Tensor};

pub(crate) fn tensor_to_trajs(t: &Tensor) -> Vec<Vec<[f64; 3]>> {
    let v: Vec<Vec<Vec<f32>>> = Vec::try_from(&t.to_kind(Kind::Float)).unwrap_or_default();
    v.into_iter()
        .map(|tr| {
            tr.into_iter()
                .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
                .collect()
        })
        .collect()
}

/// Timing of pair → m = 3 trajectories.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Timing {
    /// libtorch threads.
    pub threads: i32,
    /// Repetitions.
    pub reps: usize,
    /// Median ms (u8 images → 3 trajectories, incl. tensor conversion).
    pub median_ms: f64,
    /// 90th percentile ms.
    pub p90_ms: f64,
}

/// The evaluation report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalReport {
    /// Model trained with the VAE.
    pub vae: bool,
    /// Model trained on gradient sketches.
    pub gradient: bool,
    /// Errors on the stored (synthetic) sketches.
    pub synthetic: Errors,
    /// Errors on hand-drawn-like deformations of the same sketches.
    pub hand_drawn: Errors,
    /// Errors with one part of the hand-drawn-like family at a time (speed,
    /// tremor, width, rigid), the same draws as in `hand_drawn`.
    #[serde(default)]
    pub hand_drawn_parts: Vec<(String, Errors)>,
    /// The same parts' geometric error floor: what a model that follows
    /// the deformed sketches exactly would score (mm; [`faithful_floor_mm`]).
    #[serde(default)]
    pub hand_drawn_floor_mm: Vec<(String, f64)>,
    /// Generation timing.
    pub timing: Timing,
    /// End-point anchoring on and off, synthetic and hand-drawn-like
    /// sketches ([`anchoring_ablation`]).
    #[serde(default)]
    pub anchoring: Vec<AnchorRow>,
}

/// One row of the anchoring ablation (noise-free mean trajectories).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AnchorRow {
    /// `synthetic` or `hand-drawn`.
    pub sketches: String,
    /// Anchoring applied.
    pub anchored: bool,
    /// Mean distance of the trajectory's last point to the true end, mm.
    pub end_mm: f64,
    /// Mean distance of the first point to the true start, mm.
    pub start_mm: f64,
    /// Mean point error over the whole path, mm.
    pub mean_mm: f64,
}

/// End-point anchoring's effect: each sample's noise-free trajectory, with
/// and without its ends pulled onto the start/end dots triangulated from
/// the sketch polylines (the stored ones, and the hand-drawn-like deformed
/// ones of [`hand_drawn_tensors`], same seed), against the ground truth.
pub fn anchoring_ablation(g: &Generator, ds: &Dataset, idx: &[usize], seed: u64) -> Vec<AnchorRow> {
    let norm = g.cfg.normalize_sketches;
    let cams = ds.calibration.sketch_views();
    // the deformed polylines, drawn with the same random sequence as the images
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut drawn: Vec<[Vec<[f32; 2]>; 2]> = Vec::with_capacity(idx.len());
    for &i in idx {
        let a = augment::hand_drawn(&ds.polyline(i, 0), ds.meta.style.gradient, &mut rng).0;
        let b = augment::hand_drawn(&ds.polyline(i, 1), ds.meta.style.gradient, &mut rng).0;
        drawn.push([a, b]);
    }
    let stored: Vec<[Vec<[f32; 2]>; 2]> = idx
        .iter()
        .map(|&i| [ds.polyline(i, 0), ds.polyline(i, 1)])
        .collect();
    let (sa, sb, _) = train::batch_tensors(&ds.normalized_if(norm), idx);
    let (ha, hb) = hand_drawn_tensors(ds, idx, seed, norm);
    let mut rows = Vec::new();
    for (name, a, b, polys) in [
        ("synthetic", &sa, &sb, &stored),
        ("hand-drawn", &ha, &hb, &drawn),
    ] {
        let pred: Vec<Vec<[f64; 3]>> = tch::no_grad(|| {
            let mut out = Vec::new();
            let n = a.size()[0];
            let mut s = 0;
            while s < n {
                let k = 256.min(n - s);
                let f = g.forward_t(&a.narrow(0, s, k), &b.narrow(0, s, k), None, false);
                out.extend(tensor_to_trajs(&g.denormalise(&f.traj)));
                s += k;
            }
            out
        });
        for anchored in [false, true] {
            let (mut end, mut start, mut mean) = (0.0, 0.0, 0.0);
            for (j, &i) in idx.iter().enumerate() {
                let gt = ds.trajectory(i);
                let mut t = pred[j].clone();
                if anchored {
                    let px: [Vec<[f64; 2]>; 2] = [0, 1].map(|v| {
                        polys[j][v]
                            .iter()
                            .map(|q| {
                                crate::support::camera::sketch_to_image(
                                    *q,
                                    cams[v].width,
                                    cams[v].height,
                                    SKETCH_SIZE,
                                )
                            })
                            .collect()
                    });
                    let _ = crate::generator::anchor::anchor_all(
                        &ds.calibration,
                        [&px[0], &px[1]],
                        std::slice::from_mut(&mut t),
                        0.3,
                    );
                }
                let d = |p: [f64; 3], q: [f64; 3]| {
                    (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>().sqrt() * 1e3
                };
                end += d(t[t.len() - 1], gt[gt.len() - 1]);
                start += d(t[0], gt[0]);
                mean += t.iter().zip(&gt).map(|(p, q)| d(*p, *q)).sum::<f64>() / gt.len() as f64;
            }
            let n = idx.len().max(1) as f64;
            rows.push(AnchorRow {
                sketches: name.into(),
                anchored,
                end_mm: end / n,
                start_mm: start / n,
                mean_mm: mean / n,
            });
        }
    }
    rows
}

/// The hand-drawn-like versions of samples `idx` (views 0, 1 as `[N,3,64,64]`).
pub fn hand_drawn_tensors(
    ds: &Dataset,
    idx: &[usize],
    seed: u64,
    normalize: bool,
) -> (Tensor, Tensor) {
    hand_drawn_parts_tensors(ds, idx, seed, augment::HandDrawnParts::ALL, normalize)
}

/// [`hand_drawn_tensors`] with only `parts` of the family applied, the
/// sketches normalised when `normalize` (the model's
/// `normalize_sketches`).
pub fn hand_drawn_parts_tensors(
    ds: &Dataset,
    idx: &[usize],
    seed: u64,
    parts: augment::HandDrawnParts,
    normalize: bool,
) -> (Tensor, Tensor) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut v = [
        Vec::with_capacity(idx.len() * IMG_BYTES),
        Vec::with_capacity(idx.len() * IMG_BYTES),
    ];
    for &i in idx {
        for (k, out) in v.iter_mut().enumerate() {
            let (pts, style) = augment::hand_drawn_parts(
                &ds.polyline(i, k),
                ds.meta.style.gradient,
                parts,
                &mut rng,
            );
            let img = raster::rasterize_f32(&pts, &style, SKETCH_SIZE);
            if normalize {
                out.extend(raster::normalize_sketch(&img, SKETCH_SIZE));
            } else {
                out.extend(img);
            }
        }
    }
    (
        images_f32_to_tensor(&v[0], idx.len()),
        images_f32_to_tensor(&v[1], idx.len()),
    )
}

/// What a perfectly faithful model would score on the geometric parts of
/// the hand-drawn-like family: each view's stored polyline is deformed (the
/// same draws as [`hand_drawn_parts_tensors`]), every point is triangulated
/// back from the two deformed views, and the mean point distance to the
/// ground truth is returned in mm, per part (`tremor`, `rigid`, and both
/// `tremor+rigid`). Speed and stroke width are left out: on plain sketches
/// they change the image but not the drawn geometry.
pub fn faithful_floor_mm(ds: &Dataset, idx: &[usize], seed: u64) -> Vec<(String, f64)> {
    let none = augment::HandDrawnParts {
        speed: false,
        tremor: false,
        line: false,
        dots: false,
        rigid: false,
    };
    let parts = [
        (
            "tremor",
            augment::HandDrawnParts {
                tremor: true,
                ..none
            },
        ),
        (
            "rigid",
            augment::HandDrawnParts {
                rigid: true,
                ..none
            },
        ),
        (
            "tremor+rigid",
            augment::HandDrawnParts {
                tremor: true,
                rigid: true,
                ..none
            },
        ),
    ];
    let cams = ds.calibration.sketch_views();
    parts
        .iter()
        .map(|&(name, p)| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut sum = 0.0;
            for &i in idx {
                let v: Vec<Vec<[f32; 2]>> = (0..2)
                    .map(|k| augment::hand_drawn_parts(&ds.polyline(i, k), false, p, &mut rng).0)
                    .collect();
                let gt = ds.trajectory(i);
                let mut e = 0.0;
                for (t, g) in gt.iter().enumerate() {
                    let x = anchor::triangulate_sketch_px(cams, [v[0][t], v[1][t]], *g);
                    e += (0..3).map(|k| (x[k] - g[k]).powi(2)).sum::<f64>().sqrt();
                }
                sum += e / gt.len() as f64;
            }
            (name.to_string(), 1000.0 * sum / idx.len().max(1) as f64)
        })
        .collect()
}

/// Measures pair → m = 3 generation on the first sample of `idx`.
pub fn time_generation(g: &Generator, ds: &Dataset, i: usize, reps: usize) -> Timing {
    let (ia, ib) = (ds.image(i, 0).to_vec(), ds.image(i, 1).to_vec());
    let mut ms = Vec::with_capacity(reps);
    for r in 0..reps + 5 {
        let t0 = Instant::now();
        let a = g.sketch_tensor(&ia, 1);
        let b = g.sketch_tensor(&ib, 1);
        let t = g.generate(&a, &b, 3, 1.0, false);
        let _ = t.double_value(&[0, 0, 0]);
        if r >= 5 {
            ms.push(t0.elapsed().as_secs_f64() * 1000.0);
        }
    }
    ms.sort_by(f64::total_cmp);
    Timing {
        threads: tch::get_num_threads(),
        reps,
        median_ms: ms[ms.len() / 2],
        p90_ms: ms[(ms.len() * 9) / 10],
    }
}

/// Full evaluation on samples `idx`.
pub fn evaluate(g: &Generator, ds: &Dataset, idx: &[usize], seed: u64) -> EvalReport {
    let kl = train::LossWeights::plain(1e-4);
    let synthetic = train::evaluate_dataset(g, ds, idx, kl);
    let norm = g.cfg.normalize_sketches;
    let (a, b) = hand_drawn_tensors(ds, idx, seed, norm);
    let (_, _, gt) = train::batch_tensors(ds, idx);
    let hand_drawn = train::evaluate_tensors(g, &a, &b, &gt, kl);
    let hand_drawn_parts = augment::HandDrawnParts::EACH
        .iter()
        .map(|&(name, parts)| {
            let (a, b) = hand_drawn_parts_tensors(ds, idx, seed, parts, norm);
            (
                name.to_string(),
                train::evaluate_tensors(g, &a, &b, &gt, kl),
            )
        })
        .collect();
    EvalReport {
        vae: g.cfg.vae,
        gradient: g.cfg.gradient,
        synthetic,
        hand_drawn,
        hand_drawn_parts,
        hand_drawn_floor_mm: faithful_floor_mm(ds, idx, seed),
        timing: time_generation(g, ds, idx[0], 200),
        anchoring: anchoring_ablation(g, ds, idx, seed),
    }
}

fn plot_err(path: &Path) -> impl Fn(String) -> LearnerError + '_ {
    move |msg| LearnerError::Plot {
        path: path.to_path_buf(),
        msg,
    }
}

type Traj = Vec<[f64; 3]>;

/// One 3D panel: ground truth (black, optional) and predictions (colours).
struct Panel {
    title: String,
    gt: Option<Traj>,
    preds: Vec<(Traj, RGBColor)>,
}

fn plot_panels(
    path: &Path,
    ds: &Dataset,
    panels: &[Panel],
    grid: (usize, usize),
    size: (u32, u32),
) -> Result<()> {
    let e = plot_err(path);
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
        let ws = ds.meta.workspace;
        let areas = root.split_evenly(grid);
        for (area, p) in areas.iter().zip(panels) {
            // plotters' y is up: plot (x, z, y) of the base frame
            let mut chart = ChartBuilder::on(area)
                .caption(&p.title, ("sans-serif", 16))
                .margin(4)
                .build_cartesian_3d(
                    ws.min[0]..ws.max[0],
                    ws.min[2]..ws.max[2],
                    ws.min[1]..ws.max[1],
                )
                .map_err(|x| e(x.to_string()))?;
            chart.with_projection(|mut pb| {
                pb.yaw = 0.7;
                pb.pitch = 0.35;
                pb.scale = 0.8;
                pb.into_matrix()
            });
            chart
                .configure_axes()
                .light_grid_style(BLACK.mix(0.08))
                .max_light_lines(2)
                .label_style(("sans-serif", 10))
                .draw()
                .map_err(|x| e(x.to_string()))?;
            let xyz = |q: &[f64; 3]| (q[0], q[2], q[1]);
            if let Some(gt) = &p.gt {
                chart
                    .draw_series(
                        gt.iter()
                            .step_by(3)
                            .map(|q| Circle::new(xyz(q), 2, BLACK.filled())),
                    )
                    .map_err(|x| e(x.to_string()))?;
            }
            for (t, c) in &p.preds {
                chart
                    .draw_series(LineSeries::new(t.iter().map(xyz), c.stroke_width(2)))
                    .map_err(|x| e(x.to_string()))?;
                if let Some(s) = t.first() {
                    chart
                        .draw_series(std::iter::once(Circle::new(xyz(s), 4, GREEN.filled())))
                        .map_err(|x| e(x.to_string()))?;
                }
            }
        }
        root.present().map_err(|x| e(x.to_string()))?;
    }
    raster::write_png(path, &buf, size.0 as usize, size.1 as usize, 1)
}

/// Tiles HWC u8 images (64×64) in a grid, upscaled ×`scale`, 2-px grey gaps.
fn tile_png(path: &Path, rows: &[Vec<Vec<u8>>], scale: usize) -> Result<()> {
    let s = SKETCH_SIZE;
    let cols = rows.iter().map(|r| r.len()).max().unwrap_or(0);
    let gap = 1;
    let (w, h) = (cols * (s + gap), rows.len() * (s + gap));
    let mut img = vec![96u8; w * h * 3];
    for (r, row) in rows.iter().enumerate() {
        for (c, tile) in row.iter().enumerate() {
            for y in 0..s {
                let o = ((r * (s + gap) + y) * w + c * (s + gap)) * 3;
                img[o..o + s * 3].copy_from_slice(&tile[y * s * 3..(y + 1) * s * 3]);
            }
        }
    }
    raster::write_png(path, &img, w, h, scale)
}

fn tensor_images_u8(t: &Tensor) -> Vec<Vec<u8>> {
    // [N,3,64,64] float → N × HWC u8
    let hwc = (t.permute([0, 2, 3, 1]).contiguous() * 255.0)
        .clamp(0.0, 255.0)
        .to_kind(Kind::Uint8);
    let n = hwc.size()[0];
    (0..n)
        .map(|i| Vec::<u8>::try_from(&hwc.get(i).flatten(0, -1)).unwrap_or_default())
        .collect()
}

/// Writes the PNG plots into `dir`:
/// `traj_vs_gt.png` (6 samples: ground truth dots, generated line),
/// `hand_drawn_vs_gt.png` (the same from hand-drawn-like sketches),
/// `sketches.png` (rows = samples; columns: view 0, view 1, hand-drawn view
/// 0, view 1, VAE reconstruction view 0, view 1),
/// `latent_interp.png` + `latent_interp_sketches.png` (linear interpolation
/// of the latents between two samples: trajectories and decoded sketches),
/// `spread.png` (m = 10 samples by latent noise, σ-scaled 1.0 and 3.0).
pub fn plots(g: &Generator, ds: &Dataset, idx: &[usize], dir: &Path, seed: u64) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let pick: Vec<usize> = idx.iter().copied().take(6).collect();
    let norm = g.cfg.normalize_sketches;
    let (a, b, gt) = train::batch_tensors(&ds.normalized_if(norm), &pick);
    let (ha, hb) = hand_drawn_tensors(ds, &pick, seed, norm);
    let colours = [
        RED,
        BLUE,
        MAGENTA,
        CYAN,
        RGBColor(255, 140, 0),
        RGBColor(0, 150, 0),
    ];
    let (pred, hpred, rec) = tch::no_grad(|| {
        let f = g.forward_t(&a, &b, None, false);
        let h = g.forward_t(&ha, &hb, None, false);
        (g.denormalise(&f.traj), g.denormalise(&h.traj), f.recon)
    });
    let gts = tensor_to_trajs(&gt);
    for (name, p, what) in [
        ("traj_vs_gt.png", &pred, "synthetic"),
        ("hand_drawn_vs_gt.png", &hpred, "hand-drawn-like"),
    ] {
        let ps = tensor_to_trajs(p);
        let errs = train::point_errors_mm(p, &gt);
        let panels: Vec<Panel> = (0..pick.len())
            .map(|k| Panel {
                title: format!("{what} #{}: mean {:.1} mm", pick[k], errs[k].0),
                gt: Some(gts[k].clone()),
                preds: vec![(ps[k].clone(), RED)],
            })
            .collect();
        plot_panels(&dir.join(name), ds, &panels, (2, 3), (1050, 700))?;
    }
    // sketches
    let ha_u8 = tensor_images_u8(&ha);
    let hb_u8 = tensor_images_u8(&hb);
    let (ra, rb) = match &rec {
        Some(r) => {
            let n = pick.len() as i64;
            (
                tensor_images_u8(&r.narrow(0, 0, n)),
                tensor_images_u8(&r.narrow(0, n, n)),
            )
        }
        None => (vec![], vec![]),
    };
    let rows: Vec<Vec<Vec<u8>>> = (0..pick.len().min(4))
        .map(|k| {
            let mut row = vec![
                ds.image(pick[k], 0).to_vec(),
                ds.image(pick[k], 1).to_vec(),
                ha_u8[k].clone(),
                hb_u8[k].clone(),
            ];
            if !ra.is_empty() {
                row.push(ra[k].clone());
                row.push(rb[k].clone());
            }
            row
        })
        .collect();
    tile_png(&dir.join("sketches.png"), &rows, 3)?;
    // latent interpolation between pick[0] and pick[1]
    let (mu0, _) = g.encode_pair(&a.narrow(0, 0, 1), &b.narrow(0, 0, 1));
    let (mu1, _) = g.encode_pair(&a.narrow(0, 1, 1), &b.narrow(0, 1, 1));
    let alphas = [0.0, 0.25, 0.5, 0.75, 1.0];
    let z = Tensor::cat(&alphas.map(|al| &mu0 * (1.0 - al) + &mu1 * al), 0);
    let (trajs, dec) = tch::no_grad(|| {
        let (_, t) = g.decode_traj(&z);
        let l = g.cfg.latent;
        let dec = g.decoder.as_ref().map(|d| {
            (
                d.forward_t(&z.narrow(1, 0, l), false),
                d.forward_t(&z.narrow(1, l, l), false),
            )
        });
        (tensor_to_trajs(&g.denormalise(&t)), dec)
    });
    let panels = vec![Panel {
        title: format!(
            "latent interpolation #{} -> #{} (red -> blue)",
            pick[0],
            pick[1.min(pick.len() - 1)]
        ),
        gt: None,
        preds: trajs
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let al = alphas[k];
                (
                    t.clone(),
                    RGBColor((255.0 * (1.0 - al)) as u8, 0, (255.0 * al) as u8),
                )
            })
            .collect(),
    }];
    plot_panels(
        &dir.join("latent_interp.png"),
        ds,
        &panels,
        (1, 1),
        (800, 700),
    )?;
    if let Some((d0, d1)) = dec {
        let rows = vec![tensor_images_u8(&d0), tensor_images_u8(&d1)];
        tile_png(&dir.join("latent_interp_sketches.png"), &rows, 3)?;
    }
    // spread of m samples
    let mut panels = Vec::new();
    for k in 0..pick.len().min(2) {
        for noise in [1.0, 3.0] {
            tch::manual_seed(seed as i64 + k as i64);
            let t = g.generate(
                &a.narrow(0, k as i64, 1),
                &b.narrow(0, k as i64, 1),
                10,
                noise,
                false,
            );
            let ts = tensor_to_trajs(&t);
            panels.push(Panel {
                title: format!("#{}: m = 10, noise {noise} sigma", pick[k]),
                gt: Some(gts[k].clone()),
                preds: ts
                    .into_iter()
                    .enumerate()
                    .map(|(j, t)| (t, colours[j % colours.len()]))
                    .collect(),
            });
        }
    }
    plot_panels(&dir.join("spread.png"), ds, &panels, (2, 2), (840, 760))?;
    let _ = N_TP;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::traj::RandomTrajConfig;
    use crate::support::camera::Calibration;

    #[test]
    fn the_faithful_floor_grows_with_the_rigid_part_and_is_small_for_tremor() {
        let cal = Calibration::default_ur3e();
        let ds = Dataset::random(
            12,
            &RandomTrajConfig::default(),
            &cal,
            raster::Style::default(),
            9,
        )
        .expect("dataset");
        let idx: Vec<usize> = (0..ds.len()).collect();
        let f: std::collections::HashMap<String, f64> =
            faithful_floor_mm(&ds, &idx, 1).into_iter().collect();
        assert!(f["tremor"] > 0.5 && f["tremor"] < 8.0, "{f:?}");
        assert!(f["rigid"] > f["tremor"], "{f:?}");
        assert!(f["tremor+rigid"] >= f["rigid"] * 0.9, "{f:?}");
    }
}
