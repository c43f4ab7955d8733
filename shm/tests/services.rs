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
