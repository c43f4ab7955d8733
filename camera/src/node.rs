//! The publish loop: each captured frame converted straight into a loaned
//! sample of `<ns>/camera/<name>`.

use crate::CameraError;
use crate::convert::crop_resize_rgb;
use crate::source::{Captured, Source};
use iceoryx2::prelude::*;
use s2s_shm::{FrameHeader, PixelFormat, services};

/// What to publish.
#[derive(Debug, Clone)]
pub struct NodeConfig {
    /// iceoryx2 namespace (the controller's).
    pub namespace: String,
    /// Camera name (`<ns>/camera/<name>`).
    pub name: String,
    /// Side of the published square frames, pixels.
    pub size: u32,
    /// Stop after this many frames (None: run until killed).
    pub frames: Option<u64>,
}

/// Publishes `src`'s frames until `cfg.frames` or an error. Frames the
/// source marks bad are skipped and counted; returns the frames published.
pub fn run(src: &mut dyn Source, cfg: &NodeConfig) -> Result<u64, CameraError> {
    let bus = |reason: String| CameraError::Bus {
        camera: cfg.name.clone(),
        reason,
    };
    s2s_shm::frame::validate_camera_name(&cfg.name)
        .map_err(|e| bus(format!("camera name: {e}")))?;
    if !(16..=1024).contains(&cfg.size) {
        return Err(bus(format!("size {}: must be 16 … 1024", cfg.size)));
    }
    let node = NodeBuilder::new()
        .config(&services::config(None))
        .create::<ipc::Service>()
        .map_err(|e| bus(format!("node: {e:?}")))?;
    let bytes = (cfg.size * cfg.size * 3) as usize;
    let publisher = services::camera(&node, &cfg.namespace, &cfg.name)
        .map_err(|e| bus(e.to_string()))?
        .publisher_builder()
        .initial_max_slice_len(bytes)
        .create()
        .map_err(|e| bus(format!("publisher: {e:?}")))?;
    let mut header = FrameHeader::new(&cfg.name, 0, cfg.size, cfg.size, PixelFormat::Rgb8);
    let (mut sent, mut bad) = (0u64, 0u64);
    let device = src.device().to_string();
    while cfg.frames.is_none_or(|n| sent < n) {
        src.next(&mut |c: &Captured<'_>| {
            if let Err(reason) = c.image.check() {
                bad += 1;
                tracing::warn!(
                    "{}",
                    CameraError::Frame {
                        device: device.clone(),
                        seq: c.sequence,
                        reason
                    }
                );
                return Ok(());
            }
            // An initialised sample (a 27 KB memset at 96 px): the pixels
            // are then written in place, without unsafe.
            let mut s = publisher
                .loan_slice(bytes)
                .map_err(|e| bus(format!("loan: {e:?}")))?;
            header.seq += 1;
            header.mono_ns = c.mono_ns;
            header.robot_time = f64::NAN;
            *s.user_header_mut() = header;
            crop_resize_rgb(&c.image, cfg.size, s.payload_mut());
            s.send().map_err(|e| bus(format!("send: {e:?}")))?;
            sent += 1;
            Ok(())
        })?;
    }
    tracing::info!(camera = %cfg.name, sent, bad, "camera node done");
    Ok(sent)
}
