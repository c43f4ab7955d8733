//! `calibration.json`: pinhole cameras with OpenCV distortion, one type for
//! the writer (the simulator, from its MuJoCo cameras) and the readers (the
//! learner's generator, anchoring, sketch synthesis).
//!
//! The file is an ordered JSON list of cameras (`docs/robot-contract.md`):
//! `{name, width, height, fx, fy, cx, cy, dist: [k1,k2,p1,p2,k3],
//! T_base_from_cam: 4×4 row-major}` plus, for a camera on the flange,
//! `T_flange_from_cam` (its `T_base_from_cam` is then the pose at home).
//! OpenCV camera frame (x right, y down, z forward), metres, robot base
//! frame. Views 0 and 1 are the sketch views. A top-level object
//! `{"cameras": [...]}` is read as well.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a calibration could not be read, written or used.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// File system.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not the contract's JSON.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// Why.
        source: serde_json::Error,
    },
    /// Read, but not a usable calibration (names the camera and the value).
    #[error("calibration: {0}")]
    Invalid(String),
}

/// One calibrated camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Camera name (the simulator's `view0`, `view1`, `wrist`).
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (OpenCV: pixel centres at integers).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// OpenCV distortion `[k1, k2, p1, p2, k3]`.
    pub dist: [f64; 5],
    /// Pose of the camera in the base frame, row-major 4×4 (a flange
    /// camera: at the home configuration).
    #[serde(rename = "T_base_from_cam")]
    pub t_base_from_cam: [[f64; 4]; 4],
    /// A camera on the flange only: its pose in the flange frame.
    #[serde(
        rename = "T_flange_from_cam",
        default,
        skip_serializing_if = "Option::is_none"
    )]
    pub t_flange_from_cam: Option<[[f64; 4]; 4]>,
}

impl Camera {
    /// A camera at `eye` looking at `target` (base frame), with the image
    /// "up" towards base +z. Square image of `size` pixels, focal `f` pixels.
    pub fn look_at(name: &str, eye: [f64; 3], target: [f64; 3], size: u32, f: f64) -> Self {
        let z = normalize(sub(target, eye));
        let x = normalize(cross(z, [0.0, 0.0, 1.0]));
        let y = cross(z, x);
        let mut t = [[0.0; 4]; 4];
        for r in 0..3 {
            t[r][0] = x[r];
            t[r][1] = y[r];
            t[r][2] = z[r];
            t[r][3] = eye[r];
        }
        t[3][3] = 1.0;
        let c = (size as f64 - 1.0) / 2.0;
        Camera {
            name: name.to_string(),
            width: size,
            height: size,
            fx: f,
            fy: f,
            cx: c,
            cy: c,
            dist: [0.0; 5],
            t_base_from_cam: t,
            t_flange_from_cam: None,
        }
    }

    /// A base-frame point in the camera frame.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let t = &self.t_base_from_cam;
        let d = [p[0] - t[0][3], p[1] - t[1][3], p[2] - t[2][3]];
        // R^T d
        [
            t[0][0] * d[0] + t[1][0] * d[1] + t[2][0] * d[2],
            t[0][1] * d[0] + t[1][1] * d[1] + t[2][1] * d[2],
            t[0][2] * d[0] + t[1][2] * d[1] + t[2][2] * d[2],
        ]
    }

    /// Projects a base-frame point to pixel coordinates (OpenCV model with
    /// radial k1,k2,k3 and tangential p1,p2 distortion). `None` when the
    /// point is not in front of the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let c = self.to_camera(p);
        if c[2] <= 1e-6 {
            return None;
        }
        let x = c[0] / c[2];
        let y = c[1] / c[2];
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        Some([self.fx * xd + self.cx, self.fy * yd + self.cy])
    }

    /// Projects into the `size`×`size` sketch raster: both axes scaled,
    /// pixel centres kept at integers: `u_s = (u + 0.5)·S/W − 0.5`.
    pub fn project_sketch(&self, p: [f64; 3], size: usize) -> Option<[f32; 2]> {
        let [u, v] = self.project(p)?;
        Some(image_to_sketch([u, v], self.width, self.height, size))
    }

    fn validate(&self, i: usize) -> Result<(), CalibrationError> {
        let bad = |m: String| {
            Err(CalibrationError::Invalid(format!(
                "camera {i} ({}): {m}",
                self.name
            )))
        };
        if self.name.is_empty() {
            return bad("empty name".into());
        }
        if self.width == 0 || self.height == 0 {
            return bad(format!("image size {}x{}", self.width, self.height));
        }
        if !(self.fx > 0.0 && self.fy > 0.0 && self.fx.is_finite() && self.fy.is_finite()) {
            return bad(format!("focal lengths fx={} fy={}", self.fx, self.fy));
        }
        let poses = std::iter::once(("T_base_from_cam", &self.t_base_from_cam)).chain(
            self.t_flange_from_cam
                .as_ref()
                .map(|t| ("T_flange_from_cam", t)),
        );
        for (what, t) in poses {
            if t[3] != [0.0, 0.0, 0.0, 1.0] {
                return bad(format!("last row of {what} is {:?}, not [0,0,0,1]", t[3]));
            }
            for a in 0..3 {
                for b in 0..3 {
                    let dot: f64 = (0..3).map(|r| t[r][a] * t[r][b]).sum();
                    let want = if a == b { 1.0 } else { 0.0 };
                    if (dot - want).abs() > 1e-4 {
                        return bad(format!("rotation part of {what} is not orthonormal"));
                    }
                }
            }
        }
        Ok(())
    }
}

/// Full-image pixel → sketch-raster pixel (both axes scaled).
pub fn image_to_sketch(uv: [f64; 2], width: u32, height: u32, size: usize) -> [f32; 2] {
    let s = size as f64;
    [
        ((uv[0] + 0.5) * s / width as f64 - 0.5) as f32,
        ((uv[1] + 0.5) * s / height as f64 - 0.5) as f32,
    ]
}

/// Sketch-raster pixel → full-image pixel (inverse of [`image_to_sketch`]).
pub fn sketch_to_image(q: [f32; 2], width: u32, height: u32, size: usize) -> [f64; 2] {
    let s = size as f64;
    [
        (q[0] as f64 + 0.5) * width as f64 / s - 0.5,
        (q[1] as f64 + 0.5) * height as f64 / s - 0.5,
    ]
}

/// The calibration: an ordered list of cameras; 0 and 1 are the sketch views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Calibration {
    /// The cameras, in file order.
    pub cameras: Vec<Camera>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum CalibrationFile {
    List(Vec<Camera>),
    Object { cameras: Vec<Camera> },
}

/// Where [`Calibration::default_ur3e`]'s cameras look: the centre of the
/// learner's default workspace box (x ∈ [−0.42, −0.12], y ∈ [−0.20, 0.20],
/// z ∈ [0.05, 0.30] m; a learner test keeps the two equal).
pub const STAND_IN_TARGET: [f64; 3] = [-0.27, 0.0, 0.175];

impl Calibration {
    /// Reads and validates `calibration.json`.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let file: CalibrationFile =
            serde_json::from_str(&text).map_err(|source| CalibrationError::Json {
                path: path.to_path_buf(),
                source,
            })?;
        let cameras = match file {
            CalibrationFile::List(c) => c,
            CalibrationFile::Object { cameras } => cameras,
        };
        let cal = Calibration { cameras };
        cal.validate()?;
        Ok(cal)
    }

    /// Writes the calibration as a JSON list (the contract's form).
    pub fn save(&self, path: &Path) -> Result<(), CalibrationError> {
        let text = serde_json::to_string_pretty(self).map_err(|source| CalibrationError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        std::fs::write(path, text).map_err(|source| CalibrationError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Checks that there are at least two cameras with distinct names and
    /// sane intrinsics/extrinsics.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        if self.cameras.len() < 2 {
            return Err(CalibrationError::Invalid(format!(
                "{} camera(s); views 0 and 1 are required",
                self.cameras.len()
            )));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            c.validate(i)?;
            if self.cameras[..i].iter().any(|o| o.name == c.name) {
                return Err(CalibrationError::Invalid(format!(
                    "camera name {:?} repeated",
                    c.name
                )));
            }
        }
        Ok(())
    }

    /// A fingerprint of the two sketch views' geometry (image size,
    /// intrinsics, distortion, pose; names left out), FNV-1a 64 over the
    /// values printed to 6 decimals, as `fnv1a64:<16 hex digits>`: equal for
    /// the same cameras whichever program wrote the file.
    pub fn fingerprint(&self) -> String {
        let mut text = String::new();
        for c in self.sketch_views() {
            text.push_str(&format!("{}x{};", c.width, c.height));
            for v in [c.fx, c.fy, c.cx, c.cy].iter().chain(c.dist.iter()) {
                text.push_str(&format!("{v:.6};"));
            }
            for row in &c.t_base_from_cam {
                for v in row {
                    // -0.000000 and 0.000000 are the same number
                    let v = if v.abs() < 5e-7 { 0.0 } else { *v };
                    text.push_str(&format!("{v:.6};"));
                }
            }
        }
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in text.bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        format!("fnv1a64:{h:016x}")
    }

    /// The two sketch views (cameras 0 and 1). Panics on fewer than two
    /// cameras, which [`Self::validate`] refuses.
    pub fn sketch_views(&self) -> [&Camera; 2] {
        [&self.cameras[0], &self.cameras[1]]
    }

    /// Index of the camera with this name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.name == name)
    }

    /// A stand-in calibration for when no simulator or robot wrote one: two
    /// roughly orthogonal 512×512 views of [`STAND_IN_TARGET`], `front` (in
    /// front of the robot, looking along +x) and `side` (from +y, looking
    /// along −y), both 30° above the horizontal, with mild barrel distortion
    /// so that the distortion path is exercised.
    pub fn default_ur3e() -> Self {
        let target = STAND_IN_TARGET;
        let d = 1.0;
        let el = 30f64.to_radians();
        let f = 1000.0;
        let mut front = Camera::look_at(
            "front",
            [
                target[0] - d * el.cos(),
                target[1],
                target[2] + d * el.sin(),
            ],
            target,
            512,
            f,
        );
        let mut side = Camera::look_at(
            "side",
            [
                target[0],
                target[1] + d * el.cos(),
                target[2] + d * el.sin(),
            ],
            target,
            512,
            f,
        );
        front.dist = [-0.05, 0.01, 0.0, 0.0, 0.0];
        side.dist = [-0.04, 0.0, 0.0005, -0.0005, 0.0];
        Calibration {
            cameras: vec![front, side],
        }
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_projects_to_principal_point() {
        let cal = Calibration::default_ur3e();
        for cam in &cal.cameras {
            let [u, v] = cam.project(STAND_IN_TARGET).unwrap();
            assert!((u - cam.cx).abs() < 1e-9 && (v - cam.cy).abs() < 1e-9);
        }
    }

    #[test]
    fn image_axes_follow_opencv_convention() {
        // front camera looks along +x from -x: base -y is image right, +z is image up.
        let cal = Calibration::default_ur3e();
        let cam = &cal.cameras[0];
        let c = STAND_IN_TARGET;
        let [u0, v0] = cam.project(c).unwrap();
        let [u1, _] = cam.project([c[0], c[1] - 0.05, c[2]]).unwrap();
        let [_, v2] = cam.project([c[0], c[1], c[2] + 0.05]).unwrap();
        assert!(u1 > u0, "base -y should be to the right");
        assert!(v2 < v0, "base +z should be up (smaller v)");
        assert!(
            cam.project([c[0] - 2.0, c[1], c[2]]).is_none(),
            "behind the camera"
        );
    }

    #[test]
    fn distortion_matches_hand_computed_value() {
        let mut cam = Camera::look_at("c", [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 100, 100.0);
        cam.dist = [0.1, 0.01, 0.001, 0.002, 0.001];
        // camera frame: z = base x, x = base -y, y = base -z
        let p = [1.0, -0.2, -0.1];
        let (x, y) = (0.2f64, 0.1f64);
        let r2 = x * x + y * y;
        let rad = 1.0 + 0.1 * r2 + 0.01 * r2 * r2 + 0.001 * r2 * r2 * r2;
        let xd = x * rad + 2.0 * 0.001 * x * y + 0.002 * (r2 + 2.0 * x * x);
        let yd = y * rad + 0.001 * (r2 + 2.0 * y * y) + 2.0 * 0.002 * x * y;
        let [u, v] = cam.project(p).unwrap();
        assert!((u - (100.0 * xd + 49.5)).abs() < 1e-9);
        assert!((v - (100.0 * yd + 49.5)).abs() < 1e-9);
    }

    #[test]
    fn sketch_pixels_map_back_to_image_pixels() {
        let q = image_to_sketch([100.0, 300.0], 512, 256, 64);
        let uv = sketch_to_image(q, 512, 256, 64);
        assert!((uv[0] - 100.0).abs() < 1e-4 && (uv[1] - 300.0).abs() < 1e-4);
    }

    #[test]
    fn calibration_roundtrips_and_validates() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("calibration.json");
        let mut cal = Calibration::default_ur3e();
        let mut wrist = cal.cameras[0].clone();
        wrist.name = "wrist".into();
        wrist.t_flange_from_cam = Some(wrist.t_base_from_cam);
        cal.cameras.push(wrist);
        cal.save(&p).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.contains("T_base_from_cam") && text.contains("T_flange_from_cam"));
        assert_eq!(Calibration::load(&p).unwrap(), cal);
        // The object form is read too.
        std::fs::write(&p, format!("{{\"cameras\": {text}}}")).unwrap();
        assert_eq!(Calibration::load(&p).unwrap(), cal);
        let mut one = cal.clone();
        one.cameras.truncate(1);
        one.save(&p).unwrap();
        let e = Calibration::load(&p).unwrap_err().to_string();
        assert!(e.contains("views 0 and 1"), "{e}");
        let mut bad = cal.clone();
        bad.cameras[1].t_base_from_cam[0][0] = 3.0;
        bad.save(&p).unwrap();
        let e = Calibration::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("camera 1 (side)") && e.contains("orthonormal"),
            "{e}"
        );
        let mut bad = cal.clone();
        bad.cameras[2].t_flange_from_cam.as_mut().unwrap()[3][0] = 1.0;
        bad.save(&p).unwrap();
        let e = Calibration::load(&p).unwrap_err().to_string();
        assert!(e.contains("T_flange_from_cam"), "{e}");
        std::fs::write(&p, "[{\"name\": 3}]").unwrap();
        let e = Calibration::load(&p).unwrap_err().to_string();
        assert!(e.contains("calibration.json"), "{e}");
    }
}
