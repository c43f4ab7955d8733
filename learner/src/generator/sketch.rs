//! User sketch input: a JSON file of per-view polylines, or two PNG sketches.
//!
//! JSON format (image pixels of the full camera image, OpenCV convention:
//! x right, y down, pixel centres at integers):
//! ```json
//! { "gradient": false,
//!   "views": [
//!     { "camera": "front", "width": 512, "height": 512,
//!       "points": [[100.5, 200.0], [110.0, 205.5], ...] },
//!     { "camera": "side",  "width": 512, "height": 512,
//!       "points": [[...], ...] } ] }
//! ```
//! One view per sketch camera (calibration views 0 and 1, matched by name, in
//! any order); points in drawing order, start first. `gradient` (optional,
//! default false) asks for the colour-gradient rendering; it must match the
//! style the model was trained with.
use crate::formats::sketch::SketchFile;
#[cfg(test)]
use crate::formats::sketch::SketchView;
use crate::generator::raster::{self, SKETCH_SIZE, Style};
use crate::support::camera::{Calibration, image_to_sketch};
use crate::support::error::{LearnerError, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A validated sketch pair, in sketch-raster pixels, ordered as views 0, 1.
#[derive(Debug, Clone, PartialEq)]
pub struct SketchPair {
    /// Polylines in sketch pixels for views 0 and 1.
    pub polylines: [Vec<[f32; 2]>; 2],
    /// Whether the gradient style was asked for.
    pub gradient: bool,
    /// The same polylines in full-image pixels, as drawn (for triangulating
    /// the start and end dots).
    pub image_px: [Vec<[f64; 2]>; 2],
}

impl SketchFile {
    /// Validates against the calibration and maps to sketch pixels.
    pub fn validate(&self, cal: &Calibration) -> Result<SketchPair> {
        let refuse = |m: String| Err(LearnerError::Sketch(m));
        let views = cal.sketch_views();
        let mut out: [Option<Vec<[f32; 2]>>; 2] = [None, None];
        let mut raw: [Vec<[f64; 2]>; 2] = [Vec::new(), Vec::new()];
        for v in &self.views {
            let Some(ci) = cal.index_of(&v.camera) else {
                let names: Vec<&str> = cal.cameras.iter().map(|c| c.name.as_str()).collect();
                return refuse(format!(
                    "unknown camera {:?}; the calibration has {names:?}",
                    v.camera
                ));
            };
            if ci > 1 {
                return refuse(format!(
                    "camera {:?} is not a sketch view (views are {:?} and {:?})",
                    v.camera, views[0].name, views[1].name
                ));
            }
            if out[ci].is_some() {
                return refuse(format!("view {:?} given twice", v.camera));
            }
            let cam = views[ci];
            if (v.width, v.height) != (cam.width, cam.height) {
                return refuse(format!(
                    "view {:?} drawn on a {}x{} image, but the camera image is {}x{}",
                    v.camera, v.width, v.height, cam.width, cam.height
                ));
            }
            if v.points.is_empty() {
                return refuse(format!("view {:?}: empty path", v.camera));
            }
            if v.points.len() < 2 {
                return refuse(format!(
                    "view {:?}: a path needs at least 2 points",
                    v.camera
                ));
            }
            let (w, h) = (v.width as f64 - 0.5, v.height as f64 - 0.5);
            let mut pts = Vec::with_capacity(v.points.len());
            for (i, p) in v.points.iter().enumerate() {
                if !(p[0].is_finite()
                    && p[1].is_finite()
                    && p[0] >= -0.5
                    && p[1] >= -0.5
                    && p[0] <= w
                    && p[1] <= h)
                {
                    return refuse(format!(
                        "view {:?}: point {i} ({}, {}) lies outside the {}x{} image",
                        v.camera, p[0], p[1], v.width, v.height
                    ));
                }
                pts.push(image_to_sketch(*p, v.width, v.height, SKETCH_SIZE));
            }
            out[ci] = Some(pts);
            raw[ci] = v.points.clone();
        }
        match out {
            [Some(a), Some(b)] => Ok(SketchPair {
                polylines: [a, b],
                gradient: self.gradient,
                image_px: raw,
            }),
            [a, _] => {
                let missing = if a.is_none() {
                    &views[0].name
                } else {
                    &views[1].name
                };
                refuse(format!(
                    "view {missing:?} is missing; a sketch needs views 0 and 1"
                ))
            }
        }
    }
}

impl SketchPair {
    /// Rasterises both views (64×64 HWC u8) in the given style.
    pub fn rasterize(&self, style: &Style) -> [Vec<u8>; 2] {
        [
            raster::rasterize(&self.polylines[0], style, SKETCH_SIZE),
            raster::rasterize(&self.polylines[1], style, SKETCH_SIZE),
        ]
    }
}

/// Loads two PNG sketches (views 0 and 1). Each must be the size of its
/// camera image (it is then resampled to 64×64, per-channel block max) or
/// already 64×64, and must follow the colour convention.
pub fn load_png_pair(paths: [&Path; 2], cal: &Calibration) -> Result<[Vec<u8>; 2]> {
    let views = cal.sketch_views();
    let mut out: [Vec<u8>; 2] = [Vec::new(), Vec::new()];
    for v in 0..2 {
        let (w, h, rgb) = raster::read_png(paths[v])?;
        let cam = views[v];
        let img = if (w, h) == (cam.width as usize, cam.height as usize) {
            raster::downsample_max(&rgb, w, h, SKETCH_SIZE)
        } else if (w, h) == (SKETCH_SIZE, SKETCH_SIZE) {
            rgb
        } else {
            return Err(LearnerError::Sketch(format!(
                "{}: a {w}x{h} image; view {v} ({:?}) needs {}x{} (the camera image) or {SKETCH_SIZE}x{SKETCH_SIZE}",
                paths[v].display(),
                cam.name,
                cam.width,
                cam.height
            )));
        };
        raster::check_colour_convention(&img, &paths[v].display().to_string())?;
        out[v] = img;
    }
    Ok(out)
}

/// How many times the pad's magnifier enlarges the camera image when a
/// person places a start or end dot ("Place end dot" in the pad; the
/// scripted person's `collect sketch --end-dot-zoom`). A click in the
/// magnifier lands `DOT_ZOOM` times more finely than one on the view.
pub const DOT_ZOOM: f64 = 4.0;

/// The part of a stroke (fraction of its arc length, from the moved end)
/// that follows a moved dot.
pub const DOT_BLEND: f64 = 0.25;

/// Which dot of a stroke.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dot {
    /// The first point (green).
    Start,
    /// The last point (red).
    End,
}

/// Moves a stroke's start or end dot onto `to` (the same pixels as the
/// points), pulling the stroke along: each point moves by the dot's
/// displacement times a smoothstep weight that is 1 at the dot and falls to
/// 0 at [`DOT_BLEND`] of the arc length away, so the rest of the stroke
/// keeps its shape. One definition for the pad (`POST /api/dot`) and the
/// scripted person. A stroke of fewer than 2 points, or one of zero length,
/// only has its dot moved.
pub fn move_dot(points: &mut [[f64; 2]], which: Dot, to: [f64; 2]) {
    let n = points.len();
    if n == 0 {
        return;
    }
    let k = match which {
        Dot::Start => 0,
        Dot::End => n - 1,
    };
    let d = [to[0] - points[k][0], to[1] - points[k][1]];
    // arc length from the moved dot
    let mut s = vec![0.0f64; n];
    let order: Vec<usize> = match which {
        Dot::Start => (0..n).collect(),
        Dot::End => (0..n).rev().collect(),
    };
    for w in 1..n {
        let (a, b) = (points[order[w - 1]], points[order[w]]);
        s[order[w]] = s[order[w - 1]] + (b[0] - a[0]).hypot(b[1] - a[1]);
    }
    let total = s[order[n - 1]];
    for (i, p) in points.iter_mut().enumerate() {
        let w = if i == k {
            1.0
        } else if total <= 0.0 {
            0.0
        } else {
            let x = (1.0 - s[i] / (DOT_BLEND * total)).clamp(0.0, 1.0);
            x * x * (3.0 - 2.0 * x)
        };
        p[0] += w * d[0];
        p[1] += w * d[1];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn move_dot_puts_the_end_on_the_click_and_keeps_the_first_three_quarters() {
        let pts: Vec<[f64; 2]> = (0..101).map(|i| [i as f64, 0.0]).collect();
        let mut moved = pts.clone();
        move_dot(&mut moved, Dot::End, [100.0, 8.0]);
        assert_eq!(moved[100], [100.0, 8.0]);
        // untouched before the last quarter, smooth and monotone within it
        for i in 0..=75 {
            assert_eq!(moved[i], pts[i], "point {i}");
        }
        for i in 76..=100 {
            assert!(moved[i][1] >= moved[i - 1][1], "point {i} {:?}", moved[i]);
            assert_eq!(moved[i][0], pts[i][0]);
        }
        assert!((moved[88][1] - 4.0).abs() < 0.5, "{:?}", moved[88]);
        let mut start = pts.clone();
        move_dot(&mut start, Dot::Start, [-2.0, -3.0]);
        assert_eq!(start[0], [-2.0, -3.0]);
        assert_eq!(start[30], pts[30]);
        assert_eq!(start[100], pts[100]);
        // degenerate strokes: only the dot moves
        let mut one = vec![[5.0, 5.0]];
        move_dot(&mut one, Dot::End, [6.0, 7.0]);
        assert_eq!(one, vec![[6.0, 7.0]]);
        let mut still = vec![[5.0, 5.0]; 3];
        move_dot(&mut still, Dot::Start, [6.0, 7.0]);
        assert_eq!(still, vec![[6.0, 7.0], [5.0, 5.0], [5.0, 5.0]]);
    }

    fn good() -> SketchFile {
        let line = |a: f64| {
            (0..20)
                .map(|i| [100.0 + 10.0 * i as f64, 200.0 + a * i as f64])
                .collect()
        };
        SketchFile {
            gradient: false,
            views: vec![
                SketchView {
                    camera: "side".into(),
                    width: 512,
                    height: 512,
                    points: line(3.0),
                },
                SketchView {
                    camera: "front".into(),
                    width: 512,
                    height: 512,
                    points: line(-2.0),
                },
            ],
        }
    }

    fn err(f: &SketchFile) -> String {
        f.validate(&Calibration::default_ur3e())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn valid_sketch_maps_views_by_name_and_scales() {
        let cal = Calibration::default_ur3e();
        let pair = good().validate(&cal).unwrap();
        // view 0 is "front" (given second)
        assert!((pair.polylines[0][1][1] - ((198.0 + 0.5) * 64.0 / 512.0 - 0.5)).abs() < 1e-5);
        assert!((pair.polylines[0][0][0] - ((100.0 + 0.5) / 8.0 - 0.5)).abs() < 1e-5);
        let imgs = pair.rasterize(&Style::default());
        raster::check_colour_convention(&imgs[0], "v0").unwrap();
    }

    #[test]
    fn bad_sketches_are_refused_with_a_reason() {
        let mut f = good();
        f.views.pop();
        assert!(err(&f).contains("\"front\" is missing"));
        let mut f = good();
        f.views[0].points.clear();
        assert!(err(&f).contains("empty path"));
        let mut f = good();
        f.views[1].points[3] = [600.0, 10.0];
        assert!(err(&f).contains("point 3") && err(&f).contains("outside"));
        let mut f = good();
        f.views[0].width = 640;
        assert!(err(&f).contains("640x512"));
        let mut f = good();
        f.views[0].camera = "top".into();
        assert!(err(&f).contains("unknown camera \"top\""));
        let mut f = good();
        f.views[0].camera = "front".into();
        assert!(err(&f).contains("twice"));
        let mut cal = Calibration::default_ur3e();
        let mut wrist = cal.cameras[0].clone();
        wrist.name = "wrist".into();
        cal.cameras.push(wrist);
        let mut f = good();
        f.views[0].camera = "wrist".into();
        assert!(
            f.validate(&cal)
                .unwrap_err()
                .to_string()
                .contains("not a sketch view")
        );
    }

    #[test]
    fn json_parses_and_unknown_fields_are_refused() {
        let text =
            r#"{"views":[{"camera":"front","width":512,"height":512,"points":[[1,2],[3,4]]}]}"#;
        let f: SketchFile = serde_json::from_str(text).unwrap();
        assert!(!f.gradient);
        assert!(serde_json::from_str::<SketchFile>(r#"{"views":[],"colour":1}"#).is_err());
    }

    #[test]
    fn png_pairs_check_size_and_convention() {
        let dir = tempfile::tempdir().unwrap();
        let cal = Calibration::default_ur3e();
        let pair = good().validate(&cal).unwrap();
        let imgs = pair.rasterize(&Style::default());
        let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
        raster::write_png(&a, &imgs[0], 64, 64, 8).unwrap(); // 512x512 = camera size
        raster::write_png(&b, &imgs[1], 64, 64, 1).unwrap(); // 64x64
        let got = load_png_pair([&a, &b], &cal).unwrap();
        assert_eq!(got[0], imgs[0]);
        assert_eq!(got[1], imgs[1]);
        raster::write_png(&b, &imgs[1], 64, 64, 2).unwrap(); // 128x128: wrong size
        assert!(
            load_png_pair([&a, &b], &cal)
                .unwrap_err()
                .to_string()
                .contains("128x128")
        );
        raster::write_png(&b, &vec![0u8; 64 * 64 * 3], 64, 64, 1).unwrap();
        assert!(
            load_png_pair([&a, &b], &cal)
                .unwrap_err()
                .to_string()
                .contains("green")
        );
    }
}
