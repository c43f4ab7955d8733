//! The services open with matching QoS on both sides, carry the messages, and
//! refuse a peer whose message type differs.
use iceoryx2::prelude::*;
use s2s_shm::{Action, Observation, services};

fn ns(test: &str) -> String {
    format!("s2s-shm-test-{test}-{}", std::process::id())
}

#[test]
fn observation_and_action_round_trip() {
    let cfg = services::config(None);
    let ns = ns("rt");
    let ctrl = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let lrn = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();

    let obs_pub = services::observation(&ctrl, &ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let obs_sub = services::observation(&lrn, &ns)
        .unwrap()
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .unwrap();
    let act_pub = services::action(&lrn, &ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let act_sub = services::action(&ctrl, &ns)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let evt = services::action_event(&ctrl, &ns)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let notifier = services::action_event(&lrn, &ns)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();

    let o = Observation {
        seq: 7,
        ..Default::default()
    };
    obs_pub.send_copy(o).unwrap();
    let got = obs_sub.receive().unwrap().expect("observation");
    assert_eq!(got.seq, 7);
    act_pub
        .send_copy(Action {
            obs_seq: got.seq,
            policy_version: 3,
            delta_xyz: [0.0, 0.0, 0.001],
            gripper: 0.01,
        })
        .unwrap();
    notifier.notify().unwrap();
    let mut n = 0;
    evt.timed_wait(|_| n += 1, core::time::Duration::from_secs(1))
        .unwrap();
    assert!(n >= 1);
    let a = act_sub.receive().unwrap().expect("action");
    assert_eq!(a.obs_seq, 7);
    assert_eq!(a.policy_version, 3);
}

#[test]
fn second_controller_is_refused_by_max_publishers() {
    let cfg = services::config(None);
    let ns = ns("single");
    let a = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let b = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let _p1 = services::observation(&a, &ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    assert!(
        services::observation(&b, &ns)
            .unwrap()
            .publisher_builder()
            .create()
            .is_err()
    );
}

#[test]
fn mismatched_message_type_refuses_to_connect() {
    #[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
    #[type_name("s2s::Action/v1")]
    #[repr(C)]
    struct WrongAction {
        obs_seq: u64,
        delta: [f32; 3],
    }
    let cfg = services::config(None);
    let ns = ns("mismatch");
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let _svc = services::action(&node, &ns).unwrap();
    let name = services::service_name(&ns, services::Topic::Action).unwrap();
    let wrong = node
        .service_builder(&name)
        .publish_subscribe::<WrongAction>()
        .open();
    assert!(
        wrong.is_err(),
        "a different layout under the same name must not connect"
    );
}

#[test]
fn a_camera_frame_travels_zero_copy_with_its_header() {
    use s2s_shm::{FrameHeader, PixelFormat};
    let cfg = services::config(None);
    let ns = ns("cam");
    let cam = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let lrn = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let (w, h) = (96u32, 96u32);
    let publisher = services::camera(&cam, &ns, "wrist")
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len((w * h * 3) as usize)
        .create()
        .unwrap();
    let sub = services::camera(&lrn, &ns, "wrist")
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let mut s = publisher.loan_slice_uninit((w * h * 3) as usize).unwrap();
    let mut hd = FrameHeader::new("wrist", 0, w, h, PixelFormat::Rgb8);
    hd.seq = 1;
    hd.tick = 42;
    *s.user_header_mut() = hd;
    // The producer writes the pixels into the loaned sample itself.
    let s = s.write_from_fn(|i| (i % 251) as u8);
    s.send().unwrap();
    let got = sub.receive().unwrap().expect("a frame");
    let gh = *got.user_header();
    assert_eq!(gh.check(got.payload().len()), Ok(PixelFormat::Rgb8));
    assert_eq!(
        (gh.seq, gh.tick, gh.camera_name().as_str()),
        (1, 42, "wrist")
    );
    assert!(
        got.payload()
            .iter()
            .enumerate()
            .all(|(i, &b)| b == (i % 251) as u8)
    );
    // A header that lies about its size is caught before a pixel is read.
    let mut s = publisher.loan_slice_uninit(100).unwrap();
    *s.user_header_mut() = hd;
    s.write_from_fn(|_| 0).send().unwrap();
    let got = sub.receive().unwrap().expect("the bad frame");
    let e = got.user_header().check(got.payload().len()).unwrap_err();
    assert!(e.to_string().contains("camera wrist"), "{e}");
}
