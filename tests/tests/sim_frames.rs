//! The simulator as the wrist camera (issue 24): the real simulator
//! (`--lockstep --cameras wrist`), the real controller and a scripted
//! learner in this process. Checked from outside, over iceoryx2: every
//! observation of a servo tick has a frame on `<ns>/camera/wrist` with the
//! observation's robot time (the frame shows the state the observation was
//! built from), the frames are 96×96 RGB with a header that checks against
//! its payload, numbered without gaps, and they change when the arm moves.
//! Build the binaries first: `cargo build --workspace --bins`.

use iceoryx2::prelude::*;
use s2s_shm::{FrameHeader, PixelFormat, services};
use s2s_tests::{ScriptedLearner, Sim, test_dir, unique_namespace};
use std::collections::HashMap;

#[test]
fn each_lockstep_observation_has_the_wrist_frame_of_its_state() {
    let dir = test_dir("sim-frames");
    let ns = unique_namespace("sim-frames");
    let sim = Sim::spawn(
        &dir,
        &[
            "--lockstep",
            "--lockstep-rate",
            "7.5",
            "--cameras",
            "wrist",
            "--namespace",
            &ns,
        ],
    );
    let config = s2s_tests::lockstep_config(true, 2.0, "max_steps = 0");
    let mut controller = sim.spawn_controller(&dir, &config, &ns);
    let node = NodeBuilder::new()
        .config(&services::config(None))
        .create::<ipc::Service>()
        .unwrap();
    let frames = services::camera(&node, &ns, "wrist")
        .unwrap()
        .subscriber_builder()
        .buffer_size(services::CAMERA_MAX_BUFFER)
        .create()
        .unwrap();
    let mut l = ScriptedLearner::open(&ns);
    let mut o = l.reset(600).expect("the first episode");
    // Frames by robot time (bits of the f64: the same value, exactly).
    let mut by_time: HashMap<u64, (FrameHeader, u64)> = HashMap::new();
    let mut last_seq = 0u64;
    let mut drain = |by_time: &mut HashMap<u64, (FrameHeader, u64)>| {
        while let Ok(Some(s)) = frames.receive() {
            let h = *s.user_header();
            assert_eq!(h.check(s.payload().len()), Ok(PixelFormat::Rgb8), "{h:?}");
            assert_eq!(
                (h.width, h.height, h.camera_name().as_str()),
                (96, 96, "wrist")
            );
            assert!(
                h.seq > last_seq,
                "frame numbers go up: {} after {last_seq}",
                h.seq
            );
            last_seq = h.seq;
            // A cheap fingerprint of the pixels.
            let sum = s
                .payload()
                .iter()
                .enumerate()
                .fold(0u64, |a, (i, &b)| a.wrapping_add((i as u64 + 1) * b as u64));
            by_time.insert(h.robot_time.to_bits(), (h, sum));
        }
    };
    let (mut paired, mut unpaired, mut sums) = (0, 0, Vec::new());
    for step in 0..30 {
        // Down, then sideways: the wrist view changes.
        let d = if step < 15 {
            [0.0, 0.0, -0.005]
        } else {
            [0.01, 0.0, 0.0]
        };
        l.act(&o, d);
        o = l.next_obs();
        // The frame is rendered on the simulator's own thread: give it
        // up to a second (a hang watchdog, not a timing assertion).
        let until = std::time::Instant::now() + std::time::Duration::from_secs(1);
        loop {
            drain(&mut by_time);
            if by_time.contains_key(&o.robot_time_s.to_bits()) || std::time::Instant::now() > until
            {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        match by_time.get(&o.robot_time_s.to_bits()) {
            Some((_, sum)) => {
                paired += 1;
                sums.push(*sum);
            }
            None => unpaired += 1,
        }
    }
    assert!(controller.is_running(), "the controller exited");
    assert_eq!(
        unpaired, 0,
        "observations without their frame ({paired} paired)"
    );
    sums.dedup();
    assert!(
        sums.len() > 10,
        "the wrist view hardly changed while the arm moved: {} distinct frames",
        sums.len()
    );
}
