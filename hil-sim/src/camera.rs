//! Cameras: calibration.json ([`s2s_cell::Calibration`], OpenCV convention)
//! and offscreen PNG snapshots of the two sketch views through EGL.
//!
//! MuJoCo cameras look down their −z axis with +y up; OpenCV cameras look
//! down +z with +y down. So `R_base_from_cv = R_base_from_mj · diag(1, −1, −1)`.
//! Intrinsics of a square W×W image with vertical field of view `fovy`:
//! `f = (W/2) / tan(fovy/2)`, `cx = cy = (W − 1)/2` (OpenCV pixel centres at
//! integers; OpenGL's viewport spans the full pixels), no distortion.
//! The wrist camera's `T_base_from_cam` is given at the home configuration;
//! it moves with the flange (`T_flange_from_cam` is added for it).

use crate::model::{FIXED_CAMERAS, FIXED_FOVY_DEG, IMAGE_SIZE, WRIST_CAMERA_POS, WRIST_FOVY_DEG};
use crate::sim::Sim;
use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Matrix4, Vector3};
use s2s_cell::{Calibration, CalibrationError, Camera};
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn focal(fovy_deg: f64) -> f64 {
    (IMAGE_SIZE as f64 / 2.0) / (fovy_deg.to_radians() / 2.0).tan()
}

fn rows(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for r in 0..4 {
        for c in 0..4 {
            out[r][c] = m[(r, c)];
        }
    }
    out
}

fn pose(rot_mj: &Matrix3<f64>, pos: &Vector3<f64>) -> Matrix4<f64> {
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let r = rot_mj * flip;
    let mut t = Matrix4::identity();
    t.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    t.fixed_view_mut::<3, 1>(0, 3).copy_from(pos);
    t
}

/// The calibration of the sim's cameras (views 0 and 1, then the wrist),
/// in the work cell's one type ([`s2s_cell::Calibration`], which the
/// learner reads).
pub fn calibration(sim: &Sim) -> Calibration {
    let model = sim.model();
    let data = sim.data();
    let c = (IMAGE_SIZE as f64 - 1.0) / 2.0;
    let mut out = Vec::new();
    let names: Vec<&str> = FIXED_CAMERAS
        .iter()
        .map(|c| c.name)
        .chain(["wrist"])
        .collect();
    for name in names {
        let Some(id) = model.name_to_id(MjtObjBase::mjOBJ_CAMERA, name) else {
            continue;
        };
        let p = data.cam_xpos()[id];
        let m = data.cam_xmat()[id];
        let rot = Matrix3::from_row_slice(&m);
        let t = pose(&rot, &Vector3::new(p[0], p[1], p[2]));
        let (f, flange) = if name == "wrist" {
            // xyaxes="1 0 0 0 -1 0" in the gripper (= flange) frame.
            let r = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
            let local = pose(&r, &Vector3::from(WRIST_CAMERA_POS));
            (focal(WRIST_FOVY_DEG), Some(rows(&local)))
        } else {
            (focal(FIXED_FOVY_DEG), None)
        };
        out.push(Camera {
            name: name.to_string(),
            width: IMAGE_SIZE as u32,
            height: IMAGE_SIZE as u32,
            fx: f,
            fy: f,
            cx: c,
            cy: c,
            dist: [0.0; 5],
            t_base_from_cam: rows(&t),
            t_flange_from_cam: flange,
        });
    }
    Calibration { cameras: out }
}

/// Writes `calibration.json` (a JSON list, contract format).
pub fn write_calibration(sim: &Sim, path: &Path) -> Result<(), CalibrationError> {
    calibration(sim).save(path)
}

/// What a render needs of the simulation state (copied off the physics
/// thread).
#[derive(Debug, Clone, Default)]
pub struct SceneState {
    /// Joint positions.
    pub qpos: Vec<f64>,
    /// Mocap body positions.
    pub mocap_pos: Vec<[f64; 3]>,
    /// Mocap body orientations.
    pub mocap_quat: Vec<[f64; 4]>,
}

impl SceneState {
    /// Overwrites this copy with the state of `sim` (no allocation when it
    /// came from the same model).
    pub fn copy_from(&mut self, sim: &Sim) {
        let d = sim.data();
        if self.qpos.len() != d.qpos().len() || self.mocap_pos.len() != d.mocap_pos().len() {
            *self = Self::of(sim);
            return;
        }
        self.qpos.copy_from_slice(d.qpos());
        self.mocap_pos.copy_from_slice(d.mocap_pos());
        self.mocap_quat.copy_from_slice(d.mocap_quat());
    }

    /// Copies the state of `sim`.
    pub fn of(sim: &Sim) -> Self {
        Self {
            qpos: sim.data().qpos().to_vec(),
            mocap_pos: sim.data().mocap_pos().to_vec(),
            mocap_quat: sim.data().mocap_quat().to_vec(),
        }
    }
}

/// Renders snapshots on a thread of its own (the EGL context lives there),
/// so a snapshot never stalls the 2 ms physics cycle.
pub struct SnapshotThread {
    tx: std::sync::mpsc::Sender<(SceneState, PathBuf)>,
}

impl SnapshotThread {
    /// Starts the thread and its renderer; `Err` (with why) where EGL does
    /// not work.
    pub fn start(model: Arc<MjModel>) -> Result<Self, String> {
        let (tx, rx) = std::sync::mpsc::channel::<(SceneState, PathBuf)>();
        let (ok_tx, ok_rx) = std::sync::mpsc::sync_channel::<Result<(), String>>(1);
        std::thread::Builder::new()
            .name("snapshots".into())
            .spawn(move || {
                let mut snap = match Snapshotter::new(&model) {
                    Ok(s) => {
                        let _ = ok_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = ok_tx.send(Err(e));
                        return;
                    }
                };
                while let Ok((mut state, mut dir)) = rx.recv() {
                    // Only the newest request matters.
                    while let Ok(newer) = rx.try_recv() {
                        (state, dir) = newer;
                    }
                    match snap.save_views_of(&state, &dir) {
                        Ok(p) => tracing::info!(paths = ?p, "wrote snapshots"),
                        Err(e) => tracing::warn!("snapshot failed: {e}"),
                    }
                }
            })
            .map_err(|e| e.to_string())?;
        ok_rx
            .recv()
            .map_err(|_| "the snapshot thread ended".to_string())??;
        Ok(Self { tx })
    }

    /// Queues snapshots of the sketch views of `sim` into `dir`; returns
    /// the paths the PNGs will have (each replaced atomically).
    pub fn request(&self, sim: &Sim, dir: &Path) -> Vec<PathBuf> {
        let _ = self.tx.send((SceneState::of(sim), dir.to_path_buf()));
        FIXED_CAMERAS
            .iter()
            .map(|c| dir.join(format!("{}.png", c.name)))
            .collect()
    }
}

#[cfg(feature = "render")]
mod render {
    use super::*;
    use mujoco_rs::renderer::MjRenderer;

    /// Offscreen renderer of the sketch views (EGL). Lives on the thread
    /// that created it.
    pub struct Snapshotter {
        renderer: MjRenderer,
        data: MjData<Arc<MjModel>>,
        cams: Vec<(String, usize)>,
    }

    impl Snapshotter {
        /// Creates the EGL context; fails where EGL is missing.
        pub fn new(model: &Arc<MjModel>) -> Result<Self, String> {
            let renderer = MjRenderer::builder()
                .width(IMAGE_SIZE as u32)
                .height(IMAGE_SIZE as u32)
                .rgb(true)
                .depth(false)
                .build(model)
                .map_err(|e| format!("{e:?}"))?;
            let cams = FIXED_CAMERAS
                .iter()
                .filter_map(|c| {
                    model
                        .name_to_id(MjtObjBase::mjOBJ_CAMERA, c.name)
                        .map(|id| (c.name.to_string(), id))
                })
                .collect();
            Ok(Self {
                renderer,
                data: MjData::new(model.clone()),
                cams,
            })
        }

        /// Renders camera `name` of the sim's current state; RGB rows top-down.
        pub fn render(&mut self, sim: &Sim, name: &str) -> Result<Vec<u8>, String> {
            self.render_state(&SceneState::of(sim), name)
        }

        /// Renders camera `name` of a copied state; RGB rows top-down.
        pub fn render_state(&mut self, st: &SceneState, name: &str) -> Result<Vec<u8>, String> {
            let model = self.data.model();
            let id = self
                .cams
                .iter()
                .find(|(n, _)| n == name)
                .map(|c| c.1)
                .or_else(|| model.name_to_id(MjtObjBase::mjOBJ_CAMERA, name))
                .ok_or_else(|| format!("no camera {name:?}"))?;
            if st.qpos.len() != self.data.qpos().len()
                || st.mocap_pos.len() != self.data.mocap_pos().len()
            {
                return Err("state does not match the model".into());
            }
            self.data.qpos_mut().copy_from_slice(&st.qpos);
            self.data.mocap_pos_mut().copy_from_slice(&st.mocap_pos);
            self.data.mocap_quat_mut().copy_from_slice(&st.mocap_quat);
            self.data.forward();
            self.renderer.set_camera(MjvCamera::new_fixed(id));
            self.renderer
                .sync_data(&mut self.data)
                .map_err(|e| format!("{e:?}"))?;
            self.renderer.render().map_err(|e| format!("{e:?}"))?;
            self.renderer
                .rgb_flat()
                .map(|s| s.to_vec())
                .ok_or_else(|| "no RGB buffer".to_string())
        }

        /// Renders both sketch views into `dir/<name>.png`.
        pub fn save_views(&mut self, sim: &Sim, dir: &Path) -> Result<Vec<PathBuf>, String> {
            self.save_views_of(&SceneState::of(sim), dir)
        }

        /// Renders both sketch views of a copied state into `dir/<name>.png`
        /// (written to a temporary name, then renamed: readers never see a
        /// partial file).
        pub fn save_views_of(
            &mut self,
            st: &SceneState,
            dir: &Path,
        ) -> Result<Vec<PathBuf>, String> {
            let mut paths = Vec::new();
            let names: Vec<String> = self.cams.iter().map(|c| c.0.clone()).collect();
            for name in names {
                let rgb = self.render_state(st, &name)?;
                let path = dir.join(format!("{name}.png"));
                let tmp = dir.join(format!(".{name}.png.tmp"));
                write_png(&tmp, &rgb)?;
                std::fs::rename(&tmp, &path).map_err(|e| format!("{}: {e}", path.display()))?;
                paths.push(path);
            }
            Ok(paths)
        }
    }

    fn write_png(path: &Path, rgb: &[u8]) -> Result<(), String> {
        let f = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut enc = mujoco_rs::renderer::png::Encoder::new(
            std::io::BufWriter::new(f),
            IMAGE_SIZE as u32,
            IMAGE_SIZE as u32,
        );
        enc.set_color(mujoco_rs::renderer::png::ColorType::Rgb);
        enc.set_depth(mujoco_rs::renderer::png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(rgb).map_err(|e| e.to_string())
    }
}

#[cfg(feature = "render")]
pub use render::Snapshotter;

/// Stand-in when built without the `render` feature: snapshots are off.
#[cfg(not(feature = "render"))]
pub struct Snapshotter;

#[cfg(not(feature = "render"))]
impl Snapshotter {
    /// Always fails: built without the `render` feature.
    pub fn new(_model: &Arc<MjModel>) -> Result<Self, String> {
        Err("built without the `render` feature".into())
    }
    /// Never called.
    pub fn save_views(&mut self, _sim: &Sim, _dir: &Path) -> Result<Vec<PathBuf>, String> {
        Err("built without the `render` feature".into())
    }
    /// Never called.
    pub fn save_views_of(&mut self, _st: &SceneState, _dir: &Path) -> Result<Vec<PathBuf>, String> {
        Err("built without the `render` feature".into())
    }
}
