//! The camera node as a separate process: `s2s-camera --device
//! test:320x240@30` (the test pattern: this machine has no V4L2 device and
//! cannot load `vivid` or `v4l2loopback`) publishes on `<ns>/camera/wrist`;
//! a subscriber here checks the frames (size, header, numbering, capture
//! time on the messages' clock, the pattern moving), and a device that does
//! not exist fails with an error naming it.

use iceoryx2::prelude::*;
use s2s_shm::{PixelFormat, services};
use std::process::Command;
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_s2s-camera")
}

#[test]
fn the_test_pattern_arrives_as_checked_frames_stamped_on_the_monotonic_clock() {
    let ns = format!("s2s-camera-test-{}", std::process::id());
    let node = NodeBuilder::new()
        .config(&services::config(None))
        .create::<ipc::Service>()
        .unwrap();
    let sub = services::camera(&node, &ns, "wrist")
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let mut child = Command::new(bin())
        .args([
            "--device",
            "test:320x240@30",
            "--name",
            "wrist",
            "--size",
            "96",
            "--frames",
            "40",
        ])
        .args(["--namespace", &ns])
        .spawn()
        .expect("spawn s2s-camera");
    let (mut got, mut last_seq, mut sums) = (0, 0u64, Vec::new());
    let until = Instant::now() + Duration::from_secs(20);
    while got < 20 && Instant::now() < until {
        match sub.receive().unwrap() {
            Some(s) => {
                let h = *s.user_header();
                assert_eq!(h.check(s.payload().len()), Ok(PixelFormat::Rgb8));
                assert_eq!(
                    (h.width, h.height, h.camera_name().as_str()),
                    (96, 96, "wrist")
                );
                assert!(h.seq > last_seq, "{} after {last_seq}", h.seq);
                last_seq = h.seq;
                let age = s2s_shm::monotonic_ns().saturating_sub(h.mono_ns);
                assert!(
                    age < 5_000_000_000,
                    "capture time {} ns ago: not the messages' clock",
                    age
                );
                assert!(
                    h.robot_time.is_nan(),
                    "a real camera does not know robot time"
                );
                sums.push(s.payload().iter().map(|&b| b as u64).sum::<u64>());
                got += 1;
            }
            None => std::thread::sleep(Duration::from_millis(2)),
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success(), "s2s-camera exited with {status}");
    assert!(got >= 20, "{got} frames");
    sums.dedup();
    assert!(sums.len() > 5, "the pattern did not move: {sums:?}");
}

#[test]
fn a_missing_device_is_an_error_naming_it() {
    let out = Command::new(bin())
        .args(["--device", "/dev/video-none", "--frames", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("camera device /dev/video-none"), "{err}");
    let out = Command::new(bin())
        .args(["--device", "test:320@30", "--frames", "1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("test:WIDTHxHEIGHT@FPS"),
        "{err}"
    );
}
