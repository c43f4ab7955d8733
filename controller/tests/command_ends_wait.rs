//! A learner command answers the tick's observation: the controller's wait
//! for the action ends when one arrives (the intake notifies the action
//! event), not at the action timeout. Real iceoryx2 between two nodes of
//! this process; no robot.

use iceoryx2::prelude::*;
use s2s_controller::io::Bus;
use s2s_controller::shm_bus::ShmBus;
use s2s_shm::{Command, CommandKind, CommandSource, services};
use std::time::{Duration, Instant};

#[test]
fn a_learner_command_ends_the_wait_for_the_action() {
    set_log_level_from_env_or(LogLevel::Warn);
    let root = std::env::temp_dir().join(format!("s2s-cmd-wait-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let cfg = services::config(Some(&root));
    let ns = format!("cmdwait{}", std::process::id());
    let mut bus = ShmBus::open(&cfg, &ns).unwrap();

    // Nothing sent: the wait runs to its (short) timeout.
    let w = bus.wait_action(1, 50_000_000);
    assert!(w.fresh.is_none() && !w.by_command, "{w:?}");

    // The learner sends ResetEpisode instead of an action, 100 ms in.
    let (c2, ns2) = (cfg.clone(), ns.clone());
    let learner = std::thread::spawn(move || {
        let node = NodeBuilder::new()
            .config(&c2)
            .create::<ipc::Service>()
            .unwrap();
        let publ = services::command(&node, &ns2)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
        publ.send_copy(Command::new(
            7,
            CommandKind::ResetEpisode,
            CommandSource::Learner,
        ))
        .unwrap();
        // Keep the publisher until the controller has it (LAYOUT.md).
        std::thread::sleep(Duration::from_millis(500));
    });
    let timeout = Duration::from_secs(20);
    let t0 = Instant::now();
    let w = bus.wait_action(2, timeout.as_nanos() as u64);
    let took = t0.elapsed();
    assert!(w.by_command, "the wait did not end on the command: {w:?}");
    assert!(w.fresh.is_none(), "{w:?}");
    assert!(took < timeout, "the wait ran to its timeout ({took:?})");
    // The command is there for the next tick, exactly once.
    let c = bus
        .poll_command()
        .expect("the command is queued for the tick");
    assert_eq!((c.seq, c.kind), (7, CommandKind::ResetEpisode as u32));
    assert!(bus.poll_command().is_none());
    // Taken: the next wait is an ordinary one again.
    let w = bus.wait_action(3, 50_000_000);
    assert!(!w.by_command, "{w:?}");
    learner.join().unwrap();
    drop(bus);
    let _ = std::fs::remove_dir_all(&root);
}
