//! Where frames come from: a V4L2 device, or a test pattern.

use crate::CameraError;
use crate::convert::{Image, Layout};
use std::time::{Duration, Instant};

/// One captured frame, handed to a callback while the driver's buffer is
/// borrowed (no copy before the conversion into the bus sample).
pub struct Captured<'a> {
    /// The pixels.
    pub image: Image<'a>,
    /// Capture time, CLOCK_MONOTONIC ns (the kernel's buffer timestamp
    /// where the driver stamps monotonic time, else the dequeue time).
    pub mono_ns: u64,
    /// The driver's frame number.
    pub sequence: u64,
}

/// A frame source.
pub trait Source {
    /// Its name in messages (device path or spec).
    fn device(&self) -> &str;
    /// Waits for the next frame and hands it to `f`.
    fn next(
        &mut self,
        f: &mut dyn FnMut(&Captured<'_>) -> Result<(), CameraError>,
    ) -> Result<(), CameraError>;
}

/// Opens `spec`: `test:WxH@FPS` (a test pattern) or a V4L2 device path,
/// asking the device for `width × height` at `fps` (YUYV, else RGB3).
pub fn open(spec: &str, width: u32, height: u32, fps: f64) -> Result<Box<dyn Source>, CameraError> {
    if let Some(rest) = spec.strip_prefix("test:") {
        return Ok(Box::new(TestPattern::parse(spec, rest)?));
    }
    Ok(Box::new(V4l2::open(spec, width, height, fps)?))
}

/// Moving colour bars at a fixed rate: `test:WxH@FPS`.
pub struct TestPattern {
    spec: String,
    width: u32,
    height: u32,
    period: Duration,
    next_at: Instant,
    seq: u64,
    buf: Vec<u8>,
}

impl TestPattern {
    fn parse(spec: &str, rest: &str) -> Result<Self, CameraError> {
        let bad = |why: &str| CameraError::Device {
            device: spec.to_string(),
            reason: format!("{why} (want test:WIDTHxHEIGHT@FPS, e.g. test:320x240@30)"),
        };
        let (size, fps) = rest.split_once('@').ok_or_else(|| bad("no @FPS"))?;
        let (w, h) = size.split_once('x').ok_or_else(|| bad("no WIDTHxHEIGHT"))?;
        let width: u32 = w.parse().map_err(|_| bad("bad width"))?;
        let height: u32 = h.parse().map_err(|_| bad("bad height"))?;
        let fps: f64 = fps.parse().map_err(|_| bad("bad FPS"))?;
        let in_range = (1..=4096).contains(&width)
            && (1..=4096).contains(&height)
            && fps > 0.0
            && fps <= 240.0;
        if !in_range {
            return Err(bad("out of range"));
        }
        Ok(Self {
            spec: spec.to_string(),
            width,
            height,
            period: Duration::from_secs_f64(1.0 / fps),
            next_at: Instant::now(),
            seq: 0,
            buf: vec![0; (width * height * 3) as usize],
        })
    }
}

impl Source for TestPattern {
    fn device(&self) -> &str {
        &self.spec
    }

    fn next(
        &mut self,
        f: &mut dyn FnMut(&Captured<'_>) -> Result<(), CameraError>,
    ) -> Result<(), CameraError> {
        let now = Instant::now();
        if self.next_at > now {
            std::thread::sleep(self.next_at - now);
        }
        self.next_at += self.period;
        self.seq += 1;
        // Bars that move one pixel per frame.
        let (w, h) = (self.width as usize, self.height as usize);
        for y in 0..h {
            for x in 0..w {
                let bar = ((x + self.seq as usize) * 8 / w.max(1)) as u8;
                let i = (y * w + x) * 3;
                self.buf[i] = if bar & 1 != 0 { 255 } else { 0 };
                self.buf[i + 1] = if bar & 2 != 0 { 255 } else { 0 };
                self.buf[i + 2] = if bar & 4 != 0 {
                    255
                } else {
                    (y * 255 / h.max(1)) as u8
                };
            }
        }
        let c = Captured {
            image: Image {
                data: &self.buf,
                width: self.width,
                height: self.height,
                stride: self.width * 3,
                layout: Layout::Rgb3,
            },
            mono_ns: s2s_shm::monotonic_ns(),
            sequence: self.seq,
        };
        f(&c)
    }
}

/// A V4L2 capture device, memory-mapped streaming.
pub struct V4l2 {
    path: String,
    stream: v4l::io::mmap::Stream<'static>,
    width: u32,
    height: u32,
    stride: u32,
    layout: Layout,
    /// The kernel stamps CLOCK_MONOTONIC (V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC).
    warned_clock: bool,
}

impl V4l2 {
    /// Opens and configures `path`.
    pub fn open(path: &str, width: u32, height: u32, fps: f64) -> Result<Self, CameraError> {
        use v4l::video::Capture;
        let err = |reason: String| CameraError::Device {
            device: path.to_string(),
            reason,
        };
        let dev = v4l::Device::with_path(path).map_err(|e| err(format!("cannot open: {e}")))?;
        let caps = dev
            .query_caps()
            .map_err(|e| err(format!("not a V4L2 device: {e}")))?;
        let mut fmt = dev
            .format()
            .map_err(|e| err(format!("reading its format: {e}")))?;
        fmt.width = width;
        fmt.height = height;
        fmt.fourcc = v4l::FourCC::new(b"YUYV");
        let mut got = dev
            .set_format(&fmt)
            .map_err(|e| err(format!("setting {width}×{height} YUYV: {e}")))?;
        if got.fourcc != v4l::FourCC::new(b"YUYV") {
            fmt.fourcc = v4l::FourCC::new(b"RGB3");
            got = dev
                .set_format(&fmt)
                .map_err(|e| err(format!("setting {width}×{height} RGB3: {e}")))?;
        }
        let layout = match &got.fourcc.repr {
            b"YUYV" => Layout::Yuyv,
            b"RGB3" => Layout::Rgb3,
            other => {
                return Err(err(format!(
                    "offers {}, not YUYV or RGB3 (card {:?})",
                    String::from_utf8_lossy(other),
                    caps.card
                )));
            }
        };
        let _ = dev.set_params(&v4l::video::capture::Parameters::with_fps(
            fps.round().max(1.0) as u32,
        ));
        let mut stream =
            v4l::io::mmap::Stream::with_buffers(&dev, v4l::buffer::Type::VideoCapture, 4)
                .map_err(|e| err(format!("mapping its buffers: {e}")))?;
        stream.set_timeout(Duration::from_secs(2));
        tracing::info!(device = path, card = %caps.card, width = got.width, height = got.height, fourcc = %String::from_utf8_lossy(&got.fourcc.repr), "camera open");
        Ok(Self {
            path: path.to_string(),
            stream,
            width: got.width,
            height: got.height,
            stride: got.stride,
            layout,
            warned_clock: false,
        })
    }
}

impl Source for V4l2 {
    fn device(&self) -> &str {
        &self.path
    }

    fn next(
        &mut self,
        f: &mut dyn FnMut(&Captured<'_>) -> Result<(), CameraError>,
    ) -> Result<(), CameraError> {
        use v4l::io::traits::CaptureStream;
        let (buf, meta) =
            CaptureStream::next(&mut self.stream).map_err(|e| CameraError::Device {
                device: self.path.clone(),
                reason: format!("no frame: {e}"),
            })?;
        let monotonic = (meta.flags & v4l::buffer::Flags::TIMESTAMP_MASK)
            == v4l::buffer::Flags::TIMESTAMP_MONOTONIC;
        let mono_ns = if monotonic {
            meta.timestamp.sec as u64 * 1_000_000_000 + meta.timestamp.usec as u64 * 1_000
        } else {
            if !self.warned_clock {
                tracing::warn!(device = %self.path, "the driver does not stamp CLOCK_MONOTONIC: frames are stamped at dequeue");
                self.warned_clock = true;
            }
            s2s_shm::monotonic_ns()
        };
        let c = Captured {
            image: Image {
                data: &buf[..(meta.bytesused as usize).min(buf.len())],
                width: self.width,
                height: self.height,
                stride: self.stride,
                layout: self.layout,
            },
            mono_ns,
            sequence: meta.sequence as u64,
        };
        f(&c)
    }
}
