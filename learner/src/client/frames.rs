//! [`Frames`]: the learner's camera readers. Each [`Observation`] is paired
//! with one frame per camera (`<ns>/camera/<name>`, `s2s_shm::frame`):
//!
//! * exactly by robot time while the camera renders observation states
//!   (the simulator in lockstep: `FrameHeader::robot_time ==
//!   Observation::robot_time_s`), waiting for that frame up to `wait`;
//! * once a camera showed it does not (a real or free-running camera), the
//!   newest frame captured at or before the observation's robot time
//!   (`mono_ns` where robot time is unknown), waiting at most 20 ms so the
//!   action keeps its deadline.
//!
//! Each frame is checked (`FrameHeader::check`, and against the camera's
//! first frame) and copied once out of shared memory into a buffer this
//! reader keeps (no allocation after the first frames). A frame missing or
//! older than `max_age` is reported by camera name ([`FrameError`]); the
//! controller never reads frames, so a silent camera cannot touch the arm.
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use s2s_shm::{FrameHeader, Observation, services};
use std::time::{Duration, Instant};

/// What went wrong with a camera, naming it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// The camera service could not be opened.
    #[error("camera {camera}: {reason}")]
    Open {
        /// The camera.
        camera: String,
        /// Why.
        reason: String,
    },
    /// No usable frame for an observation.
    #[error(
        "camera {camera}: no frame for observation {obs_seq} (robot time {robot_time:.3} s){why}"
    )]
    Missing {
        /// The camera.
        camera: String,
        /// The observation.
        obs_seq: u64,
        /// Its robot time.
        robot_time: f64,
        /// Detail (too old, none at all).
        why: String,
    },
    /// A frame whose header disagrees with its payload or with the
    /// camera's first frame.
    #[error(transparent)]
    Bad(#[from] s2s_shm::FrameError),
}

/// One camera's frame as paired with an observation.
#[derive(Debug, Clone)]
pub struct Paired {
    /// The frame's header.
    pub header: FrameHeader,
    /// Observation robot time − capture robot time, s (0 for an exact pair).
    pub age_s: f64,
    /// Whether it was the frame of the observation's own state.
    pub exact: bool,
}

struct Camera {
    name: String,
    sub: Subscriber<ipc::Service, [u8], FrameHeader>,
    first: Option<FrameHeader>,
    exact: bool,
    /// The last frames: (header, pixels), newest last, buffers reused.
    ring: Vec<(FrameHeader, Vec<u8>)>,
    next: usize,
    paired: Option<usize>,
}

/// Ring slots per camera.
const RING: usize = 4;

/// The learner's camera readers on one namespace.
pub struct Frames {
    cams: Vec<Camera>,
    /// Wait for an exact pair, per observation.
    pub wait: Duration,
    /// Older frames are reported missing, s.
    pub max_age: f64,
    _node: Node<ipc::Service>,
}

impl Frames {
    /// Opens `cameras` on namespace `ns`.
    pub fn open(
        ns: &str,
        cameras: &[&str],
        wait: Duration,
        max_age: f64,
    ) -> Result<Self, FrameError> {
        let node = NodeBuilder::new()
            .config(&services::config(None))
            .create::<ipc::Service>()
            .map_err(|e| FrameError::Open {
                camera: cameras.join(","),
                reason: format!("iceoryx2 node: {e:?}"),
            })?;
        let mut cams = Vec::new();
        for &name in cameras {
            let open = |reason: String| FrameError::Open {
                camera: name.to_string(),
                reason,
            };
            let sub = services::camera(&node, ns, name)
                .map_err(|e| open(e.to_string()))?
                .subscriber_builder()
                .buffer_size(services::CAMERA_MAX_BUFFER)
                .create()
                .map_err(|e| open(format!("subscriber: {e:?}")))?;
            cams.push(Camera {
                name: name.to_string(),
                sub,
                first: None,
                exact: true,
                ring: Vec::with_capacity(RING),
                next: 0,
                paired: None,
            });
        }
        Ok(Self {
            cams,
            wait,
            max_age,
            _node: node,
        })
    }

    /// Pairs `o` with each camera's frame (in the order opened).
    pub fn pair(&mut self, o: &Observation) -> Result<Vec<Paired>, FrameError> {
        let t0 = Instant::now();
        let mut out = Vec::with_capacity(self.cams.len());
        for c in &mut self.cams {
            let limit = if c.exact {
                self.wait
            } else {
                self.wait.min(Duration::from_millis(20))
            };
            let pick = loop {
                c.take()?;
                let exact = c.find(|h| h.robot_time == o.robot_time_s);
                let before = c.find(|h| {
                    h.robot_time <= o.robot_time_s
                        || (h.robot_time.is_nan() && h.mono_ns <= o.mono_ns)
                });
                if let Some(i) = exact {
                    break Some((i, true));
                }
                if !c.exact && before.is_some() {
                    break before.map(|i| (i, false));
                }
                if t0.elapsed() >= limit {
                    if before.is_some() {
                        c.exact = false;
                    }
                    break before.map(|i| (i, false));
                }
                std::thread::sleep(Duration::from_micros(500));
            };
            let missing = |why: String| FrameError::Missing {
                camera: c.name.clone(),
                obs_seq: o.seq,
                robot_time: o.robot_time_s,
                why,
            };
            let Some((i, exact)) = pick else {
                c.paired = None;
                return Err(missing(format!(" within {:.3} s", limit.as_secs_f64())));
            };
            let h = c.ring[i].0;
            let age_s = if h.robot_time.is_nan() {
                o.mono_ns.saturating_sub(h.mono_ns) as f64 * 1e-9
            } else {
                o.robot_time_s - h.robot_time
            };
            if age_s > self.max_age {
                c.paired = None;
                return Err(missing(format!(
                    ": the newest is {age_s:.3} s old (max {:.3} s)",
                    self.max_age
                )));
            }
            c.paired = Some(i);
            out.push(Paired {
                header: h,
                age_s,
                exact,
            });
        }
        Ok(out)
    }

    /// The pixels of camera `k`'s frame from the last [`Frames::pair`]
    /// (RGB8, `stride × height` bytes).
    pub fn pixels(&self, k: usize) -> Option<&[u8]> {
        let c = self.cams.get(k)?;
        c.paired.map(|i| c.ring[i].1.as_slice())
    }
}

impl Camera {
    /// Copies every waiting frame into the ring (checked).
    fn take(&mut self) -> Result<(), FrameError> {
        while let Ok(Some(s)) = self.sub.receive() {
            let h = *s.user_header();
            h.check(s.payload().len())?;
            match &self.first {
                Some(f) => h.check_same_as(f)?,
                None => self.first = Some(h),
            }
            if self.ring.len() < RING {
                self.ring.push((h, s.payload().to_vec()));
                self.next = self.ring.len() % RING;
            } else {
                // Reuse a slot that is not the one paired last.
                if Some(self.next) == self.paired {
                    self.next = (self.next + 1) % RING;
                }
                let slot = &mut self.ring[self.next];
                slot.0 = h;
                slot.1.clear();
                slot.1.extend_from_slice(s.payload());
                self.next = (self.next + 1) % RING;
            }
        }
        Ok(())
    }

    /// The newest frame in the ring satisfying `f`.
    fn find(&self, f: impl Fn(&FrameHeader) -> bool) -> Option<usize> {
        (0..self.ring.len())
            .filter(|&i| f(&self.ring[i].0))
            .max_by_key(|&i| self.ring[i].0.seq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use s2s_shm::PixelFormat;

    fn publisher(
        ns: &str,
    ) -> (
        Node<ipc::Service>,
        iceoryx2::port::publisher::Publisher<ipc::Service, [u8], FrameHeader>,
    ) {
        let node = NodeBuilder::new()
            .config(&services::config(None))
            .create::<ipc::Service>()
            .unwrap();
        let p = services::camera(&node, ns, "wrist")
            .unwrap()
            .publisher_builder()
            .initial_max_slice_len(64 * 64 * 3)
            .create()
            .unwrap();
        (node, p)
    }

    fn send(
        p: &iceoryx2::port::publisher::Publisher<ipc::Service, [u8], FrameHeader>,
        seq: u64,
        t: f64,
        side: u32,
        fill: u8,
    ) {
        let mut h = FrameHeader::new("wrist", 0, side, side, PixelFormat::Rgb8);
        h.seq = seq;
        h.robot_time = t;
        let mut s = p.loan_slice_uninit((side * side * 3) as usize).unwrap();
        *s.user_header_mut() = h;
        s.write_from_fn(|_| fill).send().unwrap();
    }

    fn obs(seq: u64, t: f64) -> Observation {
        Observation {
            seq,
            robot_time_s: t,
            ..Default::default()
        }
    }

    #[test]
    fn exact_pairs_then_latest_and_a_silent_or_resized_camera_is_named() {
        let ns = format!("s2s-learner-frames-{}", std::process::id());
        let (_n, p) = publisher(&ns);
        let mut f = Frames::open(&ns, &["wrist"], Duration::from_millis(200), 0.2).unwrap();
        // Lockstep-like: the frame of the observation's own state.
        send(&p, 1, 0.5, 64, 7);
        let got = f.pair(&obs(10, 0.5)).unwrap();
        assert!(got[0].exact && got[0].age_s == 0.0);
        assert!(f.pixels(0).unwrap().iter().all(|&b| b == 7));
        // Free-running: no exact frame; the newest at or before is taken
        // and the camera is "latest" from then on.
        send(&p, 2, 0.52, 64, 8);
        let got = f.pair(&obs(11, 0.6)).unwrap();
        assert!(!got[0].exact);
        assert!((got[0].age_s - 0.08).abs() < 1e-9, "{}", got[0].age_s);
        assert!(f.pixels(0).unwrap().iter().all(|&b| b == 8));
        // Too old: named.
        let e = f.pair(&obs(12, 1.0)).unwrap_err().to_string();
        assert!(
            e.contains("camera wrist") && e.contains("0.480 s old"),
            "{e}"
        );
        // A camera that restarts with another size: named, not used.
        send(&p, 3, 1.0, 32, 9);
        let e = f.pair(&obs(13, 1.0)).unwrap_err().to_string();
        assert!(e.contains("camera wrist") && e.contains("32×32"), "{e}");
        // Nobody publishes: named.
        let mut quiet = Frames::open(&ns, &["view9"], Duration::from_millis(50), 0.2).unwrap();
        let e = quiet.pair(&obs(14, 1.0)).unwrap_err().to_string();
        assert!(e.contains("camera view9") && e.contains("no frame"), "{e}");
    }
}
