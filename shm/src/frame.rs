//! Camera frames on the bus: one pub-sub service per camera,
//! `<ns>/camera/<name>`, whose samples are the pixels as a `[u8]` slice
//! (zero-copy: a producer renders or decodes straight into the loaned
//! sample, a subscriber reads the pixels in place) with a [`FrameHeader`]
//! as iceoryx2's user header.
//!
//! A subscriber checks every sample with [`FrameHeader::check`] before it
//! reads a pixel: a header that disagrees with its payload size, an unknown
//! pixel format, a zero or oversized image or a camera whose size changed
//! since its first frame is a [`FrameError`] naming the camera.

use iceoryx2::prelude::ZeroCopySend;

/// Longest camera name, bytes (the header carries it NUL-padded).
pub const CAMERA_NAME_MAX: usize = 31;
/// Largest image side, pixels.
pub const FRAME_SIDE_MAX: u32 = 4096;

/// Pixel formats, as `FrameHeader::format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PixelFormat {
    /// 8-bit R, G, B per pixel, rows top to bottom.
    Rgb8 = 1,
    /// 8-bit grey per pixel.
    Gray8 = 2,
}

impl PixelFormat {
    /// From the raw value (None: unknown).
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Rgb8),
            2 => Some(Self::Gray8),
            _ => None,
        }
    }

    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> u32 {
        match self {
            Self::Rgb8 => 3,
            Self::Gray8 => 1,
        }
    }
}

/// The user header of every frame sample (the pixels are the payload).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("s2s::FrameHeader/v1")]
#[repr(C)]
pub struct FrameHeader {
    /// The camera's frame counter, from 1, +1 per published frame (a gap:
    /// frames the producer dropped).
    pub seq: u64,
    /// Capture time on CLOCK_MONOTONIC, ns ([`crate::monotonic_ns`], the
    /// messages' clock; a V4L2 camera: the kernel's buffer timestamp).
    pub mono_ns: u64,
    /// Capture time in robot time, s (the simulator: the state the frame
    /// shows; NaN where the producer cannot know it).
    pub robot_time: f64,
    /// The controller tick (`Observation::tick`) whose observation was
    /// built from the state the frame shows (the simulator in lockstep:
    /// the tick counter the controller sent, input_int 27); 0 where
    /// unknown (a real camera: pair by time).
    pub tick: u64,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Bytes per row (≥ width × bytes per pixel).
    pub stride: u32,
    /// [`PixelFormat`] as u32.
    pub format: u32,
    /// Camera id, the index of the camera in its producer's list.
    pub camera_id: u32,
    /// Always 0.
    pub _pad: u32,
    /// Camera name, UTF-8, NUL-padded (as its service name's last element).
    pub camera: [u8; 32],
}

/// A frame that must not be used, naming the camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// The payload is not `stride × height` bytes.
    #[error(
        "camera {camera}: frame {seq} says {stride} B/row × {height} rows = {want} B, its payload has {got} B"
    )]
    SizeMismatch {
        /// The camera.
        camera: String,
        /// Its frame number.
        seq: u64,
        /// Header stride.
        stride: u32,
        /// Header height.
        height: u32,
        /// stride × height.
        want: usize,
        /// Payload length.
        got: usize,
    },
    /// An unknown `format` value.
    #[error(
        "camera {camera}: frame {seq} has unknown pixel format {format} (known: 1 RGB8, 2 GRAY8)"
    )]
    UnknownFormat {
        /// The camera.
        camera: String,
        /// Its frame number.
        seq: u64,
        /// The raw value.
        format: u32,
    },
    /// Zero or larger than [`FRAME_SIDE_MAX`], or a stride shorter than a row.
    #[error("camera {camera}: frame {seq} has a bad geometry: {width}×{height}, stride {stride}")]
    BadGeometry {
        /// The camera.
        camera: String,
        /// Its frame number.
        seq: u64,
        /// Header width.
        width: u32,
        /// Header height.
        height: u32,
        /// Header stride.
        stride: u32,
    },
    /// The camera's size or format changed since the frames a reader took
    /// first (a restarted camera with another configuration).
    #[error(
        "camera {camera}: frame {seq} is {width}×{height} format {format}, the camera's frames so far were {was_width}×{was_height} format {was_format}"
    )]
    Changed {
        /// The camera.
        camera: String,
        /// Its frame number.
        seq: u64,
        /// Now.
        width: u32,
        /// Now.
        height: u32,
        /// Now.
        format: u32,
        /// Before.
        was_width: u32,
        /// Before.
        was_height: u32,
        /// Before.
        was_format: u32,
    },
}

impl FrameHeader {
    /// A header for `camera` (longer names are cut at [`CAMERA_NAME_MAX`]
    /// bytes) with a tight stride.
    pub fn new(camera: &str, camera_id: u32, width: u32, height: u32, format: PixelFormat) -> Self {
        let mut name = [0u8; 32];
        let n = camera.len().min(CAMERA_NAME_MAX);
        name[..n].copy_from_slice(&camera.as_bytes()[..n]);
        Self {
            width,
            height,
            stride: width * format.bytes_per_pixel(),
            format: format as u32,
            camera_id,
            camera: name,
            robot_time: f64::NAN,
            ..Default::default()
        }
    }

    /// The camera name (up to the first NUL; lossy UTF-8).
    pub fn camera_name(&self) -> String {
        let n = self.camera.iter().position(|&b| b == 0).unwrap_or(32);
        String::from_utf8_lossy(&self.camera[..n]).into_owned()
    }

    /// Payload bytes the header describes (`stride × height`).
    pub fn payload_len(&self) -> usize {
        self.stride as usize * self.height as usize
    }

    /// Checks the header against a payload of `len` bytes.
    pub fn check(&self, len: usize) -> Result<PixelFormat, FrameError> {
        let camera = || self.camera_name();
        let Some(format) = PixelFormat::from_u32(self.format) else {
            return Err(FrameError::UnknownFormat {
                camera: camera(),
                seq: self.seq,
                format: self.format,
            });
        };
        let row = self.width as u64 * format.bytes_per_pixel() as u64;
        if self.width == 0
            || self.height == 0
            || self.width > FRAME_SIDE_MAX
            || self.height > FRAME_SIDE_MAX
            || (self.stride as u64) < row
        {
            return Err(FrameError::BadGeometry {
                camera: camera(),
                seq: self.seq,
                width: self.width,
                height: self.height,
                stride: self.stride,
            });
        }
        if self.payload_len() != len {
            return Err(FrameError::SizeMismatch {
                camera: camera(),
                seq: self.seq,
                stride: self.stride,
                height: self.height,
                want: self.payload_len(),
                got: len,
            });
        }
        Ok(format)
    }

    /// Checks that this frame has the size and format of `first` (the
    /// camera's first frame a reader took).
    pub fn check_same_as(&self, first: &FrameHeader) -> Result<(), FrameError> {
        if (self.width, self.height, self.format) == (first.width, first.height, first.format) {
            return Ok(());
        }
        Err(FrameError::Changed {
            camera: self.camera_name(),
            seq: self.seq,
            width: self.width,
            height: self.height,
            format: self.format,
            was_width: first.width,
            was_height: first.height,
            was_format: first.format,
        })
    }
}

/// Checks a camera name: 1 … [`CAMERA_NAME_MAX`] bytes of ASCII lowercase
/// letters, digits, `-` and `_` (it is a service name's last element).
pub fn validate_camera_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > CAMERA_NAME_MAX {
        return Err(format!("must be 1 … {CAMERA_NAME_MAX} bytes"));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_lowercase() || c.is_ascii_digit() || matches!(c, '-' | '_')))
    {
        return Err(format!("contains {c:?}; use a-z, 0-9, - and _"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_good_header_checks_and_bad_ones_name_the_camera() {
        let h = FrameHeader::new("wrist", 0, 96, 96, PixelFormat::Rgb8);
        assert_eq!(h.stride, 288);
        assert_eq!(h.check(96 * 96 * 3), Ok(PixelFormat::Rgb8));
        let e = h.check(96 * 96).unwrap_err().to_string();
        assert!(e.contains("camera wrist") && e.contains("27648"), "{e}");
        let mut u = h;
        u.format = 7;
        assert!(matches!(
            u.check(27648),
            Err(FrameError::UnknownFormat { format: 7, .. })
        ));
        let mut z = h;
        z.width = 0;
        assert!(matches!(z.check(0), Err(FrameError::BadGeometry { .. })));
        let mut short = h;
        short.stride = 100;
        assert!(matches!(
            short.check(9600),
            Err(FrameError::BadGeometry { .. })
        ));
        let bigger = FrameHeader::new("wrist", 0, 128, 128, PixelFormat::Rgb8);
        let e = bigger.check_same_as(&h).unwrap_err().to_string();
        assert!(e.contains("128×128") && e.contains("96×96"), "{e}");
        assert_eq!(h.check_same_as(&h), Ok(()));
    }

    #[test]
    fn camera_names_are_checked_and_carried() {
        assert!(validate_camera_name("wrist").is_ok());
        assert!(validate_camera_name("view_0").is_ok());
        assert!(validate_camera_name("").is_err());
        assert!(validate_camera_name("Wrist").is_err());
        assert!(validate_camera_name("a/b").is_err());
        assert!(validate_camera_name(&"x".repeat(32)).is_err());
        let h = FrameHeader::new("view-1", 2, 8, 8, PixelFormat::Gray8);
        assert_eq!(h.camera_name(), "view-1");
        assert_eq!(h.camera_id, 2);
    }
}
