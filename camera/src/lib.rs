//! `s2s-camera`: the camera node of a real rig. It reads a V4L2 camera (a
//! RealSense's colour stream is UVC; any webcam works), centre-crops each
//! frame to a square, resizes it to the configured side, converts it to
//! RGB8 straight into the loaned iceoryx2 sample and publishes it on
//! `<ns>/camera/<name>` (`s2s_shm::frame`), stamped with the kernel's
//! capture time on CLOCK_MONOTONIC — the clock of every `mono_ns` on the
//! bus — so the learner pairs each observation with the newest frame
//! captured at or before it.
//!
//! # Layout
//! - [`convert`]: YUYV / RGB3 → RGB8 with centre crop and area-free
//!   nearest-neighbour resize, into a caller's buffer (no allocation).
//! - [`source`]: [`source::Source`] — [`source::V4l2`] (a device) and
//!   [`source::TestPattern`] (`--device test:WxH@FPS`: moving bars, for
//!   tests and commissioning without a camera).
//! - [`node`]: the publish loop.
//!
//! ```no_run
//! let mut src = s2s_camera::source::open("test:320x240@30", 640, 480, 30.0).unwrap();
//! let cfg = s2s_camera::node::NodeConfig { namespace: "s2s".into(), name: "wrist".into(), size: 96, frames: Some(10) };
//! s2s_camera::node::run(&mut *src, &cfg).unwrap();
//! ```
#![warn(missing_docs)]

pub mod convert;
pub mod node;
pub mod source;

/// What went wrong, naming the device or camera.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The device could not be opened or configured.
    #[error("camera device {device}: {reason}")]
    Device {
        /// The device path or spec.
        device: String,
        /// Why.
        reason: String,
    },
    /// A captured frame could not be used.
    #[error("camera device {device}: frame {seq}: {reason}")]
    Frame {
        /// The device.
        device: String,
        /// The driver's frame number.
        seq: u64,
        /// Why.
        reason: String,
    },
    /// The bus refused.
    #[error("camera {camera}: iceoryx2: {reason}")]
    Bus {
        /// The camera name.
        camera: String,
        /// Why.
        reason: String,
    },
}
