//! End-point anchoring (beyond the paper; `generate --anchor`): the start
//! and end dots of a sketch are marked in both views, so they can be
//! triangulated with the calibration; the generated trajectory's ends are
//! then pulled onto those two points with a smooth blend over the first and
//! last part of the path, leaving its middle as the generator made it.
use super::raster::SKETCH_SIZE;
pub use crate::formats::generated::{AnchorInfo, Triangulated};
use crate::support::camera::{Calibration, Camera};

use crate::support::geometry::{dot, sub};

/// Undistorted normalised coordinates of an image pixel (OpenCV model,
/// fixed-point inversion of the distortion; exact without distortion).
fn normalised(cam: &Camera, uv: [f64; 2]) -> [f64; 2] {
    let xd = (uv[0] - cam.cx) / cam.fx;
    let yd = (uv[1] - cam.cy) / cam.fy;
    let [k1, k2, p1, p2, k3] = cam.dist;
    if cam.dist == [0.0; 5] {
        return [xd, yd];
    }
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        x = (xd - dx) / radial;
        y = (yd - dy) / radial;
    }
    [x, y]
}

/// The ray through an image pixel: origin (camera centre) and unit direction,
/// base frame.
pub fn pixel_ray(cam: &Camera, uv: [f64; 2]) -> ([f64; 3], [f64; 3]) {
    let [x, y] = normalised(cam, uv);
    let t = &cam.t_base_from_cam;
    let c = [x, y, 1.0];
    let mut d = [0.0; 3];
    for (r, dr) in d.iter_mut().enumerate() {
        *dr = t[r][0] * c[0] + t[r][1] * c[1] + t[r][2] * c[2];
    }
    let n = dot(d, d).sqrt();
    ([t[0][3], t[1][3], t[2][3]], d.map(|v| v / n))
}

/// Triangulates one point seen at `uv[v]` (image px) in sketch view `v`
/// (calibration cameras 0 and 1). `None` when the rays are parallel or the
/// point would lie behind a camera.
pub fn triangulate(cal: &Calibration, uv: [[f64; 2]; 2]) -> Option<Triangulated> {
    let cams = cal.sketch_views();
    let (o0, d0) = pixel_ray(cams[0], uv[0]);
    let (o1, d1) = pixel_ray(cams[1], uv[1]);
    // closest points o0 + s d0, o1 + t d1
    let w = sub(o0, o1);
    let (b, d, e) = (dot(d0, d1), dot(d0, w), dot(d1, w));
    let den = 1.0 - b * b;
    if den < 1e-9 {
        return None;
    }
    let s = (b * e - d) / den;
    let t = (e - b * d) / den;
    if s <= 0.0 || t <= 0.0 {
        return None;
    }
    let p0 = [0, 1, 2].map(|k| o0[k] + s * d0[k]);
    let p1 = [0, 1, 2].map(|k| o1[k] + t * d1[k]);
    let point = [0, 1, 2].map(|k| 0.5 * (p0[k] + p1[k]));
    let g = sub(p0, p1);
    let mut reproj_px: f64 = 0.0;
    for (v, cam) in cams.iter().enumerate() {
        let q = cam.project(point)?;
        reproj_px = reproj_px.max(((q[0] - uv[v][0]).powi(2) + (q[1] - uv[v][1]).powi(2)).sqrt());
    }
    Some(Triangulated {
        point,
        reproj_px,
        ray_gap_m: dot(g, g).sqrt(),
    })
}

/// The 3D point that best explains two positions in the sketch raster
/// (64×64 px; least-squares reprojection error over both views,
/// Gauss–Newton from `x0`): the evaluation's faithful floor
/// (`eval::faithful_floor_mm`) triangulates every point of deformed sketches
/// with it. [`triangulate`] is the closed form for full-image pixels with
/// no starting point (the sketch's dots).
pub fn triangulate_sketch_px(cams: [&Camera; 2], uv: [[f32; 2]; 2], x0: [f64; 3]) -> [f64; 3] {
    let res = |x: [f64; 3]| -> Option<[f64; 4]> {
        let a = cams[0].project_sketch(x, SKETCH_SIZE)?;
        let b = cams[1].project_sketch(x, SKETCH_SIZE)?;
        Some([
            (a[0] - uv[0][0]) as f64,
            (a[1] - uv[0][1]) as f64,
            (b[0] - uv[1][0]) as f64,
            (b[1] - uv[1][1]) as f64,
        ])
    };
    let mut x = x0;
    for _ in 0..6 {
        let Some(r) = res(x) else { return x };
        let h = 1e-5;
        let mut j = [[0f64; 3]; 4];
        for k in 0..3 {
            let mut xk = x;
            xk[k] += h;
            let Some(rk) = res(xk) else { return x };
            for i in 0..4 {
                j[i][k] = (rk[i] - r[i]) / h;
            }
        }
        // normal equations (JᵀJ) d = −Jᵀr, solved by Cramer's rule
        let mut a = [[0f64; 3]; 3];
        let mut g = [0f64; 3];
        for i in 0..4 {
            for p in 0..3 {
                g[p] -= j[i][p] * r[i];
                for q in 0..3 {
                    a[p][q] += j[i][p] * j[i][q];
                }
            }
        }
        let det = |m: &[[f64; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let d0 = det(&a);
        if d0.abs() < 1e-30 {
            return x;
        }
        for k in 0..3 {
            let mut m = a;
            for i in 0..3 {
                m[i][k] = g[i];
            }
            x[k] += det(&m) / d0;
        }
    }
    x
}

/// Smoothstep on [0, 1].
fn smooth(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Pulls a trajectory's first point onto `start` and its last onto `end`:
/// the start's offset fades out (smoothstep) over the first `blend` of the
/// points, the end's fades in over the last `blend`, so the path passes
/// exactly through both anchors and its middle is untouched when
/// `blend` ≤ 0.5.
pub fn anchor_ends(traj: &mut [[f64; 3]], start: [f64; 3], end: [f64; 3], blend: f64) {
    let n = traj.len();
    if n < 2 {
        return;
    }
    let blend = blend.clamp(1e-6, 1.0);
    let ds = sub(start, traj[0]);
    let de = sub(end, traj[n - 1]);
    for (i, p) in traj.iter_mut().enumerate() {
        let s = i as f64 / (n - 1) as f64;
        let ws = smooth(1.0 - s / blend);
        let we = smooth((s - (1.0 - blend)) / blend);
        for k in 0..3 {
            p[k] += ws * ds[k] + we * de[k];
        }
    }
}

/// Triangulates a sketch's start and end dots from the two views' polylines
/// (image px, drawing order) and anchors every trajectory onto them.
/// Returns what was done, or why not (a dot that does not triangulate).
pub fn anchor_all(
    cal: &Calibration,
    polylines_px: [&[[f64; 2]]; 2],
    trajs: &mut [Vec<[f64; 3]>],
    blend: f64,
) -> Result<AnchorInfo, String> {
    let [a, b] = polylines_px;
    let (Some(a0), Some(b0), Some(a1), Some(b1)) = (a.first(), b.first(), a.last(), b.last())
    else {
        return Err("a view has no points".into());
    };
    let start = triangulate(cal, [*a0, *b0]).ok_or(
        "the start dots of the two views do not triangulate (parallel rays or behind a camera)",
    )?;
    let end = triangulate(cal, [*a1, *b1]).ok_or(
        "the end dots of the two views do not triangulate (parallel rays or behind a camera)",
    )?;
    for t in trajs.iter_mut() {
        anchor_ends(t, start.point, end.point, blend);
    }
    Ok(AnchorInfo { start, end, blend })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cal() -> Calibration {
        Calibration::default_ur3e()
    }

    #[test]
    fn triangulates_projected_points_exactly() {
        let cal = cal();
        let cams = cal.sketch_views();
        for p in [[-0.3, 0.0, 0.1], [-0.2, 0.15, 0.25], [-0.4, -0.18, 0.06]] {
            let uv = [cams[0].project(p).unwrap(), cams[1].project(p).unwrap()];
            let t = triangulate(&cal, uv).unwrap();
            for k in 0..3 {
                assert!((t.point[k] - p[k]).abs() < 1e-6, "{t:?} vs {p:?}");
            }
            assert!(t.reproj_px < 1e-4 && t.ray_gap_m < 1e-6);
        }
    }

    #[test]
    fn disagreeing_views_show_in_the_residuals() {
        let cal = cal();
        let cams = cal.sketch_views();
        let p = [-0.3, 0.0, 0.1];
        let mut uv = [cams[0].project(p).unwrap(), cams[1].project(p).unwrap()];
        uv[1][1] += 10.0;
        let t = triangulate(&cal, uv).unwrap();
        assert!(t.reproj_px > 2.0 && t.ray_gap_m > 1e-3, "{t:?}");
    }

    #[test]
    fn anchoring_moves_the_ends_and_keeps_the_middle() {
        let mut t: Vec<[f64; 3]> = (0..100).map(|i| [i as f64 * 0.01, 0.0, 0.2]).collect();
        let mid = t[50];
        anchor_ends(&mut t, [0.0, 0.05, 0.2], [0.99, 0.0, 0.02], 0.3);
        assert_eq!(t[0], [0.0, 0.05, 0.2]);
        assert!((t[99][2] - 0.02).abs() < 1e-12);
        assert_eq!(t[50], mid);
        // monotone fade: the correction shrinks away from the end
        assert!(t[98][2] < t[90][2] && t[90][2] < t[75][2]);
    }

    #[test]
    fn triangulation_recovers_a_point_from_its_two_projections() {
        let cal = Calibration::default_ur3e();
        let cams = cal.sketch_views();
        let x = [-0.30, -0.05, 0.12];
        let uv = [
            cams[0].project_sketch(x, SKETCH_SIZE).unwrap(),
            cams[1].project_sketch(x, SKETCH_SIZE).unwrap(),
        ];
        let got = triangulate_sketch_px(cams, uv, [x[0] + 0.02, x[1] - 0.03, x[2] + 0.01]);
        let d = (0..3).map(|k| (got[k] - x[k]).powi(2)).sum::<f64>().sqrt();
        assert!(d < 1e-4, "{got:?} vs {x:?}");
        // one view shifted by a pixel moves the answer by millimetres, not 0
        let shifted = [[uv[0][0] + 1.0, uv[0][1]], uv[1]];
        let got = triangulate_sketch_px(cams, shifted, x);
        let d = (0..3).map(|k| (got[k] - x[k]).powi(2)).sum::<f64>().sqrt();
        assert!(d > 1e-3 && d < 2e-2, "1 px moved the point by {d} m");
    }
}
