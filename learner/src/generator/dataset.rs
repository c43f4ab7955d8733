//! Training datasets on disk.
//!
//! A dataset is a folder:
//! * `meta.json` — [`DatasetMeta`] (count, source, style, workspace, seed);
//! * `calibration.json` — the cameras the sketches were projected with
//!   (needed to re-project augmented trajectories);
//! * `data.safetensors` — three tensors: `traj` f32 `[N, 100, 3]` (TCP
//!   positions, metres, base frame, evenly spaced in arc length), `poly` f32
//!   `[N, 2, 100, 2]` (the same points projected into sketch views 0 and 1,
//!   sketch pixels), `images` u8 `[N, 2, 64, 64, 3]` (the rasterised
//!   sketches, HWC, in the dataset's style).
use crate::generator::raster::{self, SKETCH_SIZE, Style};
use crate::generator::traj::{self, N_TP, PlaySample, RandomTrajConfig, Workspace};
use crate::support::camera::Calibration;
use crate::support::error::{LearnerError, Result, io_err, read_json, write_json};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::{Kind, Tensor};

/// Bytes of one sketch image.
pub const IMG_BYTES: usize = SKETCH_SIZE * SKETCH_SIZE * 3;

/// `meta.json` of a dataset.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Format version (1).
    pub version: u32,
    /// Number of samples.
    pub n: usize,
    /// `"random"` (synthetic) or `"play"` (recorded trajectories).
    pub source: String,
    /// Sketch style of `images`.
    pub style: Style,
    /// The box trajectories were drawn in (also the model's normalisation).
    pub workspace: Workspace,
    /// Seed of the random generator (random datasets).
    pub seed: u64,
    /// Whether only self-crossing paths were kept.
    pub self_crossing: bool,
    /// Shape family of random trajectories (`free` for datasets written
    /// before it existed).
    #[serde(default)]
    pub family: traj::Family,
}

/// A dataset in memory.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Metadata.
    pub meta: DatasetMeta,
    /// The cameras.
    pub calibration: Calibration,
    /// Trajectories, flat `[N, N_TP, 3]`.
    pub traj: Vec<f32>,
    /// Polylines, flat `[N, 2, N_TP, 2]`.
    pub poly: Vec<f32>,
    /// Images, flat `[N, 2, 64, 64, 3]`.
    pub images: Vec<u8>,
}

impl Dataset {
    /// Builds a dataset from trajectories (each [`N_TP`] points inside both
    /// views): projects and rasterises them.
    pub fn from_trajectories(
        trajs: &[Vec<[f64; 3]>],
        calibration: &Calibration,
        style: Style,
        meta: DatasetMeta,
    ) -> Result<Self> {
        let mut d = Dataset {
            meta: DatasetMeta { n: 0, ..meta },
            calibration: calibration.clone(),
            traj: Vec::with_capacity(trajs.len() * N_TP * 3),
            poly: Vec::with_capacity(trajs.len() * N_TP * 4),
            images: Vec::with_capacity(trajs.len() * 2 * IMG_BYTES),
        };
        for (i, t) in trajs.iter().enumerate() {
            if t.len() != N_TP {
                return Err(LearnerError::Invalid {
                    field: "trajectory",
                    msg: format!("trajectory {i} has {} points, not {N_TP}", t.len()),
                });
            }
            let views =
                traj::project_views(t, calibration, 0.0).ok_or_else(|| LearnerError::Invalid {
                    field: "trajectory",
                    msg: format!("trajectory {i} leaves a sketch view"),
                })?;
            d.traj.extend(t.iter().flat_map(|p| p.map(|v| v as f32)));
            for v in &views {
                d.poly.extend(v.iter().flatten());
            }
            for v in &views {
                d.images.extend(raster::rasterize(v, &style, SKETCH_SIZE));
            }
        }
        d.meta.n = trajs.len();
        d.meta.style = style;
        Ok(d)
    }

    /// `n` random smooth trajectories (see [`traj::random_trajectory`]).
    pub fn random(
        n: usize,
        cfg: &RandomTrajConfig,
        calibration: &Calibration,
        style: Style,
        seed: u64,
    ) -> Result<Self> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let trajs: Vec<_> = (0..n)
            .map(|_| traj::family_trajectory(&mut rng, cfg, calibration))
            .collect();
        let meta = DatasetMeta {
            version: 1,
            n,
            source: "random".into(),
            style,
            workspace: cfg.workspace,
            seed,
            self_crossing: cfg.self_crossing,
            family: cfg.family,
        };
        Self::from_trajectories(&trajs, calibration, style, meta)
    }

    /// A dataset from recorded play data (see [`traj::segment_play`]).
    pub fn from_play(
        recordings: &[Vec<PlaySample>],
        window_s: f64,
        stride_s: f64,
        min_length: f64,
        workspace: Workspace,
        calibration: &Calibration,
        style: Style,
    ) -> Result<Self> {
        let trajs: Vec<_> = recordings
            .iter()
            .flat_map(|r| traj::segment_play(r, window_s, stride_s, min_length, calibration))
            .collect();
        let meta = DatasetMeta {
            version: 1,
            n: trajs.len(),
            source: "play".into(),
            style,
            workspace,
            seed: 0,
            self_crossing: false,
            family: traj::Family::Free,
        };
        Self::from_trajectories(&trajs, calibration, style, meta)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.meta.n
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.meta.n == 0
    }

    /// Trajectory `i` as points.
    pub fn trajectory(&self, i: usize) -> Vec<[f64; 3]> {
        self.traj[i * N_TP * 3..(i + 1) * N_TP * 3]
            .chunks(3)
            .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
            .collect()
    }

    /// Polyline of sample `i` in view `v`.
    pub fn polyline(&self, i: usize, v: usize) -> Vec<[f32; 2]> {
        let o = (i * 2 + v) * N_TP * 2;
        self.poly[o..o + N_TP * 2]
            .chunks(2)
            .map(|c| [c[0], c[1]])
            .collect()
    }

    /// Image of sample `i` in view `v` (HWC u8).
    pub fn image(&self, i: usize, v: usize) -> &[u8] {
        let o = (i * 2 + v) * IMG_BYTES;
        &self.images[o..o + IMG_BYTES]
    }

    /// Passes every stored sketch through [`raster::normalize_sketch_u8`]
    /// (for a model with `normalize_sketches`).
    pub fn normalize_sketches(&mut self) {
        for img in self.images.chunks_exact_mut(IMG_BYTES) {
            let n = raster::normalize_sketch_u8(img, SKETCH_SIZE);
            img.copy_from_slice(&n);
        }
    }

    /// A copy with normalised sketches when `normalize`, else borrowed.
    pub fn normalized_if(&self, normalize: bool) -> std::borrow::Cow<'_, Dataset> {
        if normalize {
            let mut d = self.clone();
            d.normalize_sketches();
            std::borrow::Cow::Owned(d)
        } else {
            std::borrow::Cow::Borrowed(self)
        }
    }

    /// Writes the dataset folder.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let n = self.meta.n as i64;
        let t = Tensor::from_slice(&self.traj).view([n, N_TP as i64, 3]);
        let p = Tensor::from_slice(&self.poly).view([n, 2, N_TP as i64, 2]);
        let s = SKETCH_SIZE as i64;
        let im = Tensor::from_slice(&self.images).view([n, 2, s, s, 3]);
        Tensor::write_safetensors(
            &[("traj", &t), ("poly", &p), ("images", &im)],
            dir.join("data.safetensors"),
        )?;
        self.calibration.save(&dir.join("calibration.json"))?;
        write_json(&dir.join("meta.json"), &self.meta)
    }

    /// Reads a dataset folder, checking every tensor's shape and type.
    pub fn load(dir: &Path) -> Result<Self> {
        let bad = |msg: String| LearnerError::Dataset {
            path: dir.to_path_buf(),
            msg,
        };
        let meta: DatasetMeta = read_json(&dir.join("meta.json"))?;
        if meta.version != 1 {
            return Err(bad(format!(
                "format version {} (this build reads 1)",
                meta.version
            )));
        }
        let calibration = Calibration::load(&dir.join("calibration.json"))?;
        let tensors = Tensor::read_safetensors(dir.join("data.safetensors"))?;
        let get = |name: &str, kind: Kind, shape: &[i64]| -> Result<Tensor> {
            let (_, t) = tensors
                .iter()
                .find(|(k, _)| k == name)
                .ok_or_else(|| bad(format!("no tensor {name:?}")))?;
            if t.kind() != kind || t.size() != shape {
                return Err(bad(format!(
                    "{name}: {:?} {:?}, expected {kind:?} {shape:?}",
                    t.kind(),
                    t.size()
                )));
            }
            Ok(t.shallow_clone())
        };
        let n = meta.n as i64;
        let s = SKETCH_SIZE as i64;
        let traj = get("traj", Kind::Float, &[n, N_TP as i64, 3])?;
        let poly = get("poly", Kind::Float, &[n, 2, N_TP as i64, 2])?;
        let images = get("images", Kind::Uint8, &[n, 2, s, s, 3])?;
        let flat = |t: &Tensor| t.flatten(0, -1);
        Ok(Dataset {
            meta,
            calibration,
            traj: Vec::<f32>::try_from(&flat(&traj))?,
            poly: Vec::<f32>::try_from(&flat(&poly))?,
            images: Vec::<u8>::try_from(&flat(&images))?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_load_roundtrip_and_shape_check() {
        let cal = Calibration::default_ur3e();
        let d = Dataset::random(
            5,
            &RandomTrajConfig::default(),
            &cal,
            Style::with_gradient(true),
            9,
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        d.save(dir.path()).unwrap();
        let e = Dataset::load(dir.path()).unwrap();
        assert_eq!(e.len(), 5);
        assert_eq!(e.traj, d.traj);
        assert_eq!(e.images, d.images);
        assert_eq!(e.poly, d.poly);
        assert!(e.meta.style.gradient);
        // the stored polyline is the projection of the stored trajectory
        let t = e.trajectory(3);
        let q = cal.cameras[1].project_sketch(t[10], SKETCH_SIZE).unwrap();
        assert!((q[0] - e.polyline(3, 1)[10][0]).abs() < 1e-4);
        // a wrong count in meta.json is caught by the shape check
        let mut m = e.meta.clone();
        m.n = 6;
        write_json(&dir.path().join("meta.json"), &m).unwrap();
        assert!(
            Dataset::load(dir.path())
                .unwrap_err()
                .to_string()
                .contains("expected")
        );
    }

    #[test]
    fn play_data_becomes_a_dataset() {
        let cal = Calibration::default_ur3e();
        let c = Workspace::default().centre();
        // 12 s figure-eight at 10 Hz, as a controller would record it
        let rec: Vec<PlaySample> = (0..120)
            .map(|i| {
                let t = i as f64 * 0.1;
                let a = t * 0.6;
                PlaySample {
                    t,
                    x: c[0] + 0.08 * a.sin(),
                    y: c[1] + 0.12 * (a * 0.5).sin(),
                    z: c[2] + 0.03 * a.cos(),
                }
            })
            .collect();
        let d = Dataset::from_play(
            &[rec],
            4.0,
            2.0,
            0.05,
            Workspace::default(),
            &cal,
            Style::default(),
        )
        .unwrap();
        assert_eq!(d.meta.source, "play");
        assert_eq!(
            d.len(),
            4,
            "windows at 0, 2, 4, 6 s; 8 s + 4 s passes the end (11.9 s)"
        );
        // each sample starts where its window starts
        let t0 = d.trajectory(1)[0];
        assert!((t0[0] - (c[0] + 0.08 * (2.0f64 * 0.6).sin())).abs() < 1e-6);
    }
}
