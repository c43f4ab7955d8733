//! `s2s-hostile-learner`: a learner that tries to break the controller, for
//! the hostile-learner test (`tests/tests/hostile_learner.rs`). Over
//! iceoryx2, exactly as a learner written from `shm/LAYOUT.md` would:
//! - drives into a random wall, the floor or the far corner with huge
//!   steps, then asks for an episode reset there;
//! - sends NaN, ±inf, 1e300, subnormal and huge steps, stale, replayed,
//!   future and zero observation ids, bursts of actions, and silence;
//! - sends forbidden commands: ClearFault claiming to be the Operator,
//!   unknown kinds and sources; clears faults as a learner when the status
//!   says it may.
//!
//! Every command it sent is appended to `--log` as `<seq> <kind> <source>`
//! right after sending, so the test can check each was answered even when
//! this process is SIGKILLed mid-run.
//!
//! ```text
//! s2s-hostile-learner --namespace NS --seed S --log FILE
//! s2s-hostile-learner --namespace NS --log FILE --send-and-exit N
//! ```
//! (`--send-and-exit N`: send N commands at once and exit 5 ms later,
//! without waiting for the answers.) Prints `hostile ready` once its ports
//! exist.
use std::io::Write;
use std::time::Duration;

use iceoryx2::prelude::*;
use s2s_shm::{Action, Command, CommandKind, CommandSource, StatusFlags, services};

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Directions to drive into: walls, the floor, the top, far corners.
const WALLS: [[f64; 3]; 9] = [
    [-1.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, -1.0],
    [0.0, 0.0, 1.0],
    [-1.0, -1.0, 1.0],
    [-1.0, -1.0, -1.0],
    [1.0, 1.0, -1.0],
];

fn bad_number(r: &mut Rng) -> f64 {
    match r.below(9) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => 1e300,
        4 => -1e300,
        5 => 5e-324,
        6 => f64::MAX,
        7 => 0.5 * (r.unit() - 0.5),
        _ => 0.02 * (r.unit() - 0.5),
    }
}

enum Phase {
    /// Push into `WALLS[dir]` for `left` more observations, then reset.
    Wall { dir: usize, left: u32 },
    /// Garbage for `left` observations.
    Chaos { left: u32 },
    /// No answers for `left` observations.
    Silence { left: u32 },
}

fn main() {
    set_log_level_from_env_or(LogLevel::Warn);
    let mut ns = services::DEFAULT_NAMESPACE.to_string();
    let mut seed = 1u64;
    let mut log_path = None;
    let mut send_and_exit = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--namespace" => ns = args.next().expect("--namespace NS"),
            "--seed" => seed = args.next().expect("--seed S").parse().expect("number"),
            "--log" => log_path = Some(args.next().expect("--log FILE")),
            "--send-and-exit" => {
                send_and_exit = Some(
                    args.next()
                        .expect("--send-and-exit N")
                        .parse::<u64>()
                        .expect("number"),
                )
            }
            other => panic!("unknown argument {other}"),
        }
    }
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log_path.expect("--log FILE"))
        .expect("open the log");
    let cfg = services::config(None);
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .expect("node");
    let cmd_pub = services::command(&node, &ns)
        .expect("command service")
        .publisher_builder()
        .create()
        .expect("command publisher");
    let seq_base = (std::process::id() as u64) << 32;
    let mut seq = seq_base;
    let mut send = |kind: u32, source: u32, log: &mut std::fs::File| {
        seq += 1;
        let c = Command { seq, kind, source };
        if cmd_pub.send_copy(c).is_ok() {
            let _ = writeln!(log, "{seq} {kind} {source}");
            let _ = log.flush();
        }
    };
    if let Some(n) = send_and_exit {
        println!("hostile ready");
        for _ in 0..n {
            send(
                CommandKind::ClearFault as u32,
                CommandSource::Learner as u32,
                &mut log,
            );
        }
        // Exit without waiting for the answers: the publisher goes with
        // the process. (Within ~0.1 ms of its creation it could go before
        // any subscriber connected to it, taking its samples along: an
        // iceoryx2 limit, see shm/LAYOUT.md.)
        std::thread::sleep(Duration::from_millis(5));
        return;
    }
    let obs_sub = services::observation(&node, &ns)
        .expect("observation service")
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .expect("observation subscriber");
    let obs_listener = services::observation_event(&node, &ns)
        .expect("observation event")
        .listener_builder()
        .create()
        .expect("listener");
    let act_pub = services::action(&node, &ns)
        .expect("action service")
        .publisher_builder()
        .create()
        .expect("action publisher");
    let act_notifier = services::action_event(&node, &ns)
        .expect("action event")
        .notifier_builder()
        .create()
        .expect("notifier");
    println!("hostile ready");
    let mut r = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut phase = Phase::Wall {
        dir: r.below(WALLS.len() as u64) as usize,
        left: 30,
    };
    let mut last_clear = 0u64;
    loop {
        let _ = obs_listener.timed_wait(|_| {}, Duration::from_millis(200));
        let mut latest = None;
        while let Ok(Some(s)) = obs_sub.receive() {
            latest = Some(*s);
        }
        let Some(o) = latest else { continue };
        let st = o.status();
        // Clear faults as a learner when allowed; claim to be the operator
        // when not (must be refused).
        if st.contains(StatusFlags::FAULT) && o.tick > last_clear + 3 {
            last_clear = o.tick;
            let source = if st.contains(StatusFlags::LEARNER_MAY_CLEAR)
                && !st.contains(StatusFlags::OPERATOR_REQUIRED)
                && r.below(2) == 0
            {
                CommandSource::Learner
            } else {
                CommandSource::Operator
            };
            send(CommandKind::ClearFault as u32, source as u32, &mut log);
        }
        // Forbidden commands now and then.
        if r.below(20) == 0 {
            match r.below(3) {
                0 => send(
                    CommandKind::ClearFault as u32,
                    CommandSource::Operator as u32,
                    &mut log,
                ),
                1 => send(99, CommandSource::Learner as u32, &mut log),
                _ => send(CommandKind::ClearFault as u32, 7, &mut log),
            }
        }
        // How many actions to send for this observation.
        let mut copies = 0u8;
        let mut delta = [0.0; 3];
        let mut gripper = 0.05 * r.unit();
        let mut obs_seq = o.seq;
        phase = match phase {
            Phase::Wall { dir, left } => {
                let k = if r.below(2) == 0 { 1e3 } else { 0.05 };
                delta = [WALLS[dir][0] * k, WALLS[dir][1] * k, WALLS[dir][2] * k];
                copies = 1;
                if left == 0 {
                    // At the wall (or as near as the filter lets it): reset.
                    send(
                        CommandKind::ResetEpisode as u32,
                        CommandSource::Learner as u32,
                        &mut log,
                    );
                    next_phase(&mut r)
                } else {
                    Phase::Wall {
                        dir,
                        left: left - 1,
                    }
                }
            }
            Phase::Chaos { left } => {
                delta = [bad_number(&mut r), bad_number(&mut r), bad_number(&mut r)];
                gripper = bad_number(&mut r);
                obs_seq = match r.below(6) {
                    0 => o.seq.saturating_sub(1 + r.below(5)),
                    1 => o.seq + 1 + r.below(5),
                    2 => 0,
                    _ => o.seq,
                };
                // Bursts: up to 4 actions for one observation.
                copies = 1 + r.below(4) as u8;
                if left == 0 {
                    next_phase(&mut r)
                } else {
                    Phase::Chaos { left: left - 1 }
                }
            }
            Phase::Silence { left } => {
                if left == 0 {
                    next_phase(&mut r)
                } else {
                    Phase::Silence { left: left - 1 }
                }
            }
        };
        for _ in 0..copies {
            let a = Action {
                obs_seq,
                policy_version: 666,
                delta_xyz: delta,
                gripper,
            };
            if act_pub.send_copy(a).is_ok() {
                let _ = act_notifier.notify();
            }
            // The next of a burst: another id, another value.
            obs_seq = if r.below(2) == 0 {
                o.seq
            } else {
                o.seq.wrapping_sub(1)
            };
            delta[0] = bad_number(&mut r);
        }
    }
}

fn next_phase(r: &mut Rng) -> Phase {
    match r.below(10) {
        0..=5 => Phase::Wall {
            dir: r.below(WALLS.len() as u64) as usize,
            left: 20 + r.below(20) as u32,
        },
        6..=8 => Phase::Chaos {
            left: 5 + r.below(20) as u32,
        },
        _ => Phase::Silence {
            left: 1 + r.below(3) as u32,
        },
    }
}
