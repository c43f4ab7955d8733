//! The steady-state tick with the **real** I/O: the real [`ShmBus`]
//! (iceoryx2, a learner answering from its own thread with its own node) and
//! the real [`RtdeRobot`] (s2s-rtde client, heartbeat thread) against a real
//! `s2s_rtde::server::Server` in-process, which a small robot emulation
//! thread updates at 500 Hz (program heartbeat, modes, the pose following
//! the servo target).
//!
//! The counting allocator counts per thread role (a thread-local set on the
//! loop thread and on the learner thread), so the RTDE server's and the
//! test's own threads do not blur the answer.
//!
//! Finding: iceoryx2 0.10 allocates once per *send*. `Publisher::send_copy`
//! → `loan_uninit` → `ChunkMutSharedState::new` (iceoryx2
//! `src/port/details/chunk_mut_shared_state.rs`) →
//! `ArcThreadSafetyPolicy::new`, which for `ipc::Service`
//! (`SingleThreaded`, iceoryx2-cal `src/arc_sync_policy/single_threaded.rs`)
//! is an `Rc::new` of the sample's shared state, freed when the sample is
//! sent. Receiving (an `Rc` clone), notifying, the listener wait, the
//! RTDE read and write allocate nothing. The tick sends three messages
//! (Observation, StepRecord, ControllerStatus), so it makes exactly three
//! allocations, each a same-size malloc/free pair (glibc's per-thread cache
//! serves it without locks). Asserted: the RTDE and receive/wait paths make
//! zero; each send exactly one; the whole tick exactly three, i.e. nothing
//! of ours allocates. With `S2S_ALLOC_BACKTRACE=1` the first counted
//! allocation prints its backtrace.
use s2s_test_support::alloc::{self, CountingAlloc};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use s2s_controller::clock::MonotonicClock;
use s2s_controller::core::CoreParams;
use s2s_controller::io::{Bus, RobotIo, RobotSnapshot};
use s2s_controller::rtde_io::RtdeRobot;
use s2s_controller::runner::{Runner, RunnerParams};
use s2s_controller::shm_bus::ShmBus;
mod common;

use s2s_shm::{Action, ControllerState, ControllerStatus, Observation, StepRecord, services};

const NONE: u8 = alloc::NO_ROLE;
const LOOP: u8 = 1;
const LEARNER: u8 = 2;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

fn counts() -> [u64; 3] {
    [0, 1, 2].map(alloc::role_count)
}

/// The learner: answers each observation with a small oscillating step,
/// skipping every 7th (so the loop holds), from its own node.
fn learner(
    cfg: iceoryx2::config::Config,
    ns: String,
    stop: Arc<AtomicBool>,
    ready: Arc<AtomicBool>,
) {
    let node = NodeBuilder::new()
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let sub = services::observation(&node, &ns)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let lis = services::observation_event(&node, &ns)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let publ = services::action(&node, &ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let noti = services::action_event(&node, &ns)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    ready.store(true, Ordering::SeqCst);
    alloc::set_role(LEARNER);
    let mut k = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let _ = lis.timed_wait(|_| {}, Duration::from_millis(20));
        let mut last = None;
        while let Ok(Some(s)) = sub.receive() {
            last = Some(s.seq);
        }
        let Some(seq) = last else { continue };
        k += 1;
        if k.is_multiple_of(7) {
            continue;
        }
        let dx = 0.002 * ((k % 5) as f64 - 2.0);
        let _ = publ.send_copy(Action {
            obs_seq: seq,
            policy_version: 1,
            delta_xyz: [dx, 0.0, 0.0],
            gripper: 0.02,
        });
        let _ = noti.notify();
    }
    alloc::set_role(NONE);
}

#[test]
fn steady_state_tick_with_real_shm_and_rtde_allocates_only_in_iceoryx2_sends() {
    set_log_level_from_env_or(LogLevel::Warn);
    if std::env::var_os("S2S_ALLOC_BACKTRACE").is_some() {
        alloc::backtrace_next();
    }
    let root = std::env::temp_dir().join(format!("s2s-no-alloc-real-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let shm_cfg = services::config(Some(&root));
    let ns = format!("noalloc{}", std::process::id());

    let server = common::server();
    let stop = Arc::new(AtomicBool::new(false));
    let emu = {
        let (s, st) = (server.clone(), stop.clone());
        std::thread::spawn(move || common::robot_emulation(s, st))
    };

    let c = common::fast_config(&server, |c| c.namespace = ns.clone());

    let bus = ShmBus::open(&shm_cfg, &ns).unwrap();
    let ready = Arc::new(AtomicBool::new(false));
    let peer = {
        let (cfg, ns, st, rd) = (shm_cfg.clone(), ns.clone(), stop.clone(), ready.clone());
        std::thread::spawn(move || learner(cfg, ns, st, rd))
    };
    while !ready.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let robot = RtdeRobot::connect(&c).unwrap();
    let mut r = Runner::new(
        CoreParams::from_config(&c),
        RunnerParams::from_config(&c),
        robot,
        bus,
        MonotonicClock { spin_ns: 0 },
    );

    // Warm-up: Starting → Hold → Servo, every path touched once.
    let mut servo_ticks_warm = 0;
    for _ in 0..200 {
        r.tick();
        if r.core.state() == ControllerState::Servo {
            servo_ticks_warm += 1;
        }
    }
    assert!(
        servo_ticks_warm > 0,
        "never reached Servo in warm-up (state {:?}, fault {:?})",
        r.core.state(),
        r.core.fault()
    );

    let holds0 = r.core.counters().holds;
    let before = counts();
    alloc::set_role(LOOP);
    let mut servo = 0;
    for _ in 0..TICKS {
        r.tick();
        if r.core.state() == ControllerState::Servo {
            servo += 1;
        }
    }
    alloc::set_role(NONE);
    let after = counts();
    let holds = r.core.counters().holds - holds0;
    let faults = r.core.counters().faults;
    let loop_allocs = after[LOOP as usize] - before[LOOP as usize];
    let learner_allocs = after[LEARNER as usize] - before[LEARNER as usize];

    // Attribution: allocations per call of each I/O operation of the tick.
    let mut snap = RobotSnapshot::default();
    let cmd = r.last_cmd;
    let obs = Observation::default();
    let rec = StepRecord::default();
    let st = ControllerStatus::default();
    let robot_read = per_call(|| r.robot.read(&mut snap));
    let robot_write = per_call(|| {
        let _ = r.robot.write(&cmd);
    });
    let wait = per_call(|| {
        let _ = r.bus.wait_action(u64::MAX, 0);
    });
    let poll_cmd = per_call(|| {
        let _ = r.bus.poll_command();
    });
    let drain = per_call(|| r.bus.drain_actions());
    let pub_obs = per_call(|| r.bus.publish_observation(&obs));
    let pub_step = per_call(|| r.bus.publish_step(&rec));
    let pub_status = per_call(|| r.bus.publish_status(&st));

    stop.store(true, Ordering::SeqCst);
    drop(r);
    let _ = peer.join();
    let _ = emu.join();
    let _ = std::fs::remove_dir_all(&root);

    eprintln!(
        "{TICKS} ticks: {servo} servo, {holds} held, {faults} faults; allocations: loop {loop_allocs} \
         ({:.2}/tick), learner {learner_allocs}; per call: robot read {robot_read}, write {robot_write}, \
         wait_action {wait}, poll_command {poll_cmd}, drain_actions {drain}, publish observation \
         {pub_obs}, step {pub_step}, status {pub_status}",
        loop_allocs as f64 / TICKS as f64
    );
    assert!(servo > 0, "no servo ticks in the measured window");
    assert!(holds > 0, "no held ticks in the measured window");
    assert_eq!(
        (robot_read, robot_write),
        (0.0, 0.0),
        "the RTDE read/write allocated"
    );
    assert_eq!(
        (wait, poll_cmd, drain),
        (0.0, 0.0, 0.0),
        "an iceoryx2 receive or wait allocated"
    );
    // One Rc per iceoryx2 loan (see the crate doc above); the observation's
    // notify adds nothing.
    assert_eq!(
        (pub_obs, pub_step, pub_status),
        (1.0, 1.0, 1.0),
        "iceoryx2 0.10's per-send allocation changed: update this test and BENCHMARKS.md"
    );
    assert_eq!(
        loop_allocs,
        3 * TICKS,
        "the tick allocated beyond iceoryx2's one per send (3 sends per tick)"
    );
}

const TICKS: u64 = 500;

/// Allocations per call of `f` on the loop role, over 100 calls.
fn per_call(mut f: impl FnMut()) -> f64 {
    let b = counts()[LOOP as usize];
    alloc::set_role(LOOP);
    for _ in 0..100 {
        f();
    }
    alloc::set_role(NONE);
    (counts()[LOOP as usize] - b) as f64 / 100.0
}
