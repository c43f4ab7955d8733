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
use crate::camera::{Calibration, image_to_sketch};
use crate::error::{LearnerError, Result, read_json};
use crate::raster::{self, SKETCH_SIZE, Style};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One view of a user sketch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SketchView {
    /// Camera name, as in `calibration.json`.
    pub camera: String,
    /// Width of the image the sketch was drawn on.
    pub width: u32,
    /// Height of the image the sketch was drawn on.
    pub height: u32,
    /// The polyline, image pixels, in drawing order.
    pub points: Vec<[f64; 2]>,
}

/// A user sketch: one polyline per sketch view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SketchFile {
    /// Render with the colour gradient along time.
    #[serde(default)]
    pub gradient: bool,
    /// The views.
    pub views: Vec<SketchView>,
}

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
    /// Reads a sketch JSON file (not yet validated).
    pub fn load(path: &Path) -> Result<Self> {
        read_json(path)
    }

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

#[cfg(test)]
mod tests {
    use super::*;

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
