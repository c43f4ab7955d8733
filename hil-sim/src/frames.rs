//! The simulator as the cell's cameras: it renders the wrist camera (and,
//! on request, the two fixed sketch views) offscreen through EGL and
//! publishes each frame on `<ns>/camera/<name>` (`s2s_shm::frame`), the
//! pixels written straight into the loaned shared-memory sample.
//!
//! When: in lockstep, once per control period, of the state at the period's
//! end — the state the controller builds that tick's observation from — so
//! a frame's `robot_time` equals the observation's `robot_time_s` and the
//! run stays byte-reproducible (rendering reads a copy of the state, on a
//! thread of its own, and never touches the physics); in real time at
//! `rate_hz`, stamped with the capture time.
//!
//! The physics thread hands the render thread a copy of the scene state
//! through a queue of one (in real time a full queue drops the frame and
//! counts it, the physics cycle never waits; in lockstep the period's end
//! waits until the render thread took the previous frame, so no tick is
//! without its frame) and gets the buffers back for the next one: after the
//! first frames nothing is allocated per frame on either thread.

use crate::camera::SceneState;
use crate::sim::Sim;
use mujoco_rs::wrappers::MjModel;
use std::sync::Arc;
use std::sync::mpsc;

/// Which cameras, how large, how often.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameConfig {
    /// iceoryx2 namespace (the controller's).
    pub namespace: String,
    /// Camera names of the model (`wrist`, `view0`, `view1`).
    pub cameras: Vec<String>,
    /// Side of the square frames, pixels.
    pub size: u32,
    /// Real time: frames per second (lockstep: one per control period).
    pub rate_hz: f64,
    /// Render the lights' shadows (the sketch views' look; off by default:
    /// on this machine's software GL the two shadow-map passes cost most of
    /// a frame, `examples/frames_bench.rs`).
    pub shadows: bool,
}

impl Default for FrameConfig {
    fn default() -> Self {
        Self {
            namespace: s2s_shm::services::DEFAULT_NAMESPACE.into(),
            cameras: vec!["wrist".into()],
            size: 96,
            rate_hz: 7.5,
            shadows: false,
        }
    }
}

/// One frame to render: the scene and when it was.
struct Job {
    state: SceneState,
    robot_time: f64,
    mono_ns: u64,
}

/// The render-and-publish thread, fed by the physics thread.
pub struct FrameThread {
    tx: mpsc::SyncSender<Job>,
    back: mpsc::Receiver<SceneState>,
    /// Frames dropped because the render thread was still busy.
    pub dropped: u64,
    /// Frames queued.
    pub queued: u64,
    /// Real time: the robot time of the last capture.
    last_capture: f64,
    period: f64,
    /// Scene-state buffers made so far (at most [`BUFFERS`]).
    buffers: usize,
}

/// Scene-state buffers in flight at most: one queued, one rendering, one
/// on its way back.
const BUFFERS: usize = 3;

impl FrameThread {
    /// Starts the thread: its EGL renderer and one publisher per camera.
    /// `Err` says why (no EGL, an unknown camera, a bad name, iceoryx2).
    pub fn start(model: Arc<MjModel>, cfg: &FrameConfig) -> Result<Self, String> {
        if !(16..=1024).contains(&cfg.size) {
            return Err(format!("frame size {}: must be 16 … 1024 pixels", cfg.size));
        }
        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0 && cfg.rate_hz <= 60.0) {
            return Err(format!("frame rate {} Hz: must be in (0, 60]", cfg.rate_hz));
        }
        for c in &cfg.cameras {
            s2s_shm::frame::validate_camera_name(c).map_err(|e| format!("camera {c:?}: {e}"))?;
        }
        let (tx, rx) = mpsc::sync_channel::<Job>(1);
        let (back_tx, back) = mpsc::channel::<SceneState>();
        let (ok_tx, ok_rx) = mpsc::sync_channel::<Result<(), String>>(1);
        let cfg2 = cfg.clone();
        std::thread::Builder::new()
            .name("frames".into())
            .spawn(move || render::serve(model, cfg2, rx, back_tx, ok_tx))
            .map_err(|e| e.to_string())?;
        ok_rx
            .recv()
            .map_err(|_| "the frame thread ended".to_string())??;
        Ok(Self {
            tx,
            back,
            dropped: 0,
            queued: 0,
            last_capture: f64::NEG_INFINITY,
            period: 1.0 / cfg.rate_hz,
            buffers: 0,
        })
    }

    /// Queues a frame of `sim`'s current state; `wait`: until the render
    /// thread takes it (lockstep: every period's frame exists, the physics
    /// waits at most one render), else drops it when the thread is busy.
    pub fn capture(&mut self, sim: &Sim, wait: bool) {
        // A buffer back from the render thread; a new one only while fewer
        // than BUFFERS exist (the warm-up); else wait for one, or drop.
        let state = match self.back.try_recv() {
            Ok(s) => Some(s),
            Err(_) if self.buffers < BUFFERS => {
                self.buffers += 1;
                Some(SceneState::of(sim))
            }
            Err(_) if wait => self.back.recv().ok(),
            Err(_) => None,
        };
        let Some(mut state) = state else {
            self.dropped += 1;
            return;
        };
        state.copy_from(sim);
        self.last_capture = sim.time();
        let job = Job {
            state,
            robot_time: sim.time(),
            mono_ns: s2s_shm::monotonic_ns(),
        };
        let sent = if wait {
            self.tx.send(job).is_ok()
        } else {
            self.tx.try_send(job).is_ok()
        };
        if sent {
            self.queued += 1;
        } else {
            self.dropped += 1;
        }
    }

    /// Real time: queues a frame when one is due at the configured rate.
    pub fn capture_if_due(&mut self, sim: &Sim) {
        if sim.time() - self.last_capture >= self.period - 1e-9 {
            self.capture(sim, false);
        }
    }
}

#[cfg(feature = "render")]
mod render {
    use super::*;
    use iceoryx2::prelude::*;
    use mujoco_rs::prelude::*;
    use mujoco_rs::renderer::MjRenderer;
    use s2s_shm::{FrameHeader, PixelFormat, services};

    pub(super) fn serve(
        model: Arc<MjModel>,
        cfg: FrameConfig,
        rx: mpsc::Receiver<Job>,
        back: mpsc::Sender<SceneState>,
        ok: mpsc::SyncSender<Result<(), String>>,
    ) {
        // The frames' own copy of the model: an offscreen buffer of the
        // frame's size, shadows as configured (the physics never sees it).
        let mut model = (*model).clone();
        // SAFETY: visual-only fields (offscreen size, shadow flags); sizes
        // and address tables are untouched.
        unsafe {
            let m = model.ffi_mut();
            m.vis.global.offwidth = cfg.size as i32;
            m.vis.global.offheight = cfg.size as i32;
            if !cfg.shadows {
                for i in 0..m.nlight as usize {
                    *m.light_castshadow.add(i) = false;
                }
            }
        }
        let model = Arc::new(model);
        let setup = || -> Result<_, String> {
            let renderer = MjRenderer::builder()
                .width(cfg.size)
                .height(cfg.size)
                .rgb(true)
                .depth(false)
                .build(&model)
                .map_err(|e| format!("offscreen rendering (EGL): {e:?}"))?;
            let node = NodeBuilder::new()
                .config(&services::config(None))
                .create::<ipc::Service>()
                .map_err(|e| format!("iceoryx2 node: {e:?}"))?;
            let bytes = (cfg.size * cfg.size * 3) as usize;
            let mut cams = Vec::new();
            for (i, name) in cfg.cameras.iter().enumerate() {
                let id = model
                    .name_to_id(MjtObjBase::mjOBJ_CAMERA, name)
                    .ok_or_else(|| format!("the scene has no camera {name:?}"))?;
                let publisher = services::camera(&node, &cfg.namespace, name)
                    .map_err(|e| e.to_string())?
                    .publisher_builder()
                    .initial_max_slice_len(bytes)
                    .create()
                    .map_err(|e| format!("camera {name}: publisher: {e:?}"))?;
                let header =
                    FrameHeader::new(name, i as u32, cfg.size, cfg.size, PixelFormat::Rgb8);
                cams.push((id, publisher, header));
            }
            Ok((renderer, node, cams))
        };
        let (mut renderer, _node, mut cams) = match setup() {
            Ok(s) => {
                let _ = ok.send(Ok(()));
                s
            }
            Err(e) => {
                let _ = ok.send(Err(e));
                return;
            }
        };
        let mut data = MjData::new(model.clone());
        while let Ok(job) = rx.recv() {
            data.qpos_mut().copy_from_slice(&job.state.qpos);
            data.mocap_pos_mut().copy_from_slice(&job.state.mocap_pos);
            data.mocap_quat_mut().copy_from_slice(&job.state.mocap_quat);
            data.forward();
            for (id, publisher, header) in cams.iter_mut() {
                // The name only on the error paths (no allocation per frame).
                let name = |h: &FrameHeader| h.camera_name();
                renderer.set_camera(MjvCamera::new_fixed(*id));
                let rendered = renderer
                    .sync_data(&mut data)
                    .map_err(|e| format!("{e:?}"))
                    .and_then(|_| renderer.render().map_err(|e| format!("{e:?}")));
                if let Err(e) = rendered {
                    tracing::warn!("camera {}: render failed: {e}", name(header));
                    continue;
                }
                let Some(rgb) = renderer.rgb_flat() else {
                    tracing::warn!("camera {}: no RGB buffer", name(header));
                    continue;
                };
                header.seq += 1;
                header.mono_ns = job.mono_ns;
                header.robot_time = job.robot_time;
                let sent = publisher
                    .loan_slice_uninit(rgb.len())
                    .map_err(|e| format!("{e:?}"))
                    .and_then(|mut s| {
                        *s.user_header_mut() = *header;
                        s.write_from_slice(rgb).send().map_err(|e| format!("{e:?}"))
                    });
                if let Err(e) = sent {
                    tracing::warn!("camera {}: publish failed: {e}", name(header));
                }
            }
            let _ = back.send(job.state);
        }
    }
}

#[cfg(not(feature = "render"))]
mod render {
    use super::*;
    pub(super) fn serve(
        _model: Arc<MjModel>,
        _cfg: FrameConfig,
        _rx: mpsc::Receiver<Job>,
        _back: mpsc::Sender<SceneState>,
        ok: mpsc::SyncSender<Result<(), String>>,
    ) {
        let _ = ok.send(Err("built without the `render` feature".into()));
    }
}
