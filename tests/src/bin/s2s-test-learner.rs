//! `s2s-test-learner`: a scripted learner for cross-process tests and
//! benchmarks. It answers every observation over iceoryx2 with a step toward
//! a goal (absolute, or relative to the first observed TCP position).
//!
//! ```text
//! s2s-test-learner --namespace NS [--offset dx,dy,dz | --goal x,y,z]
//!                  [--gripper m] [--step m] [--clear-faults] [--reset-first]
//!                  [--echo]   # answer with a zero step (round-trip benchmark)
//!                  [--reset-on-end]  # send ResetEpisode when terminal/truncated
//! ```
//! It prints `learner ready` once its ports exist, then one line per 100
//! observations.
use std::time::Duration;

use iceoryx2::prelude::*;
use s2s_shm::{Action, Command, CommandKind, CommandSource, StatusFlags, services};

fn parse3(s: &str) -> [f64; 3] {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse().expect("number"))
        .collect();
    assert_eq!(v.len(), 3, "expected x,y,z");
    [v[0], v[1], v[2]]
}

fn main() {
    set_log_level_from_env_or(LogLevel::Warn);
    let mut ns = services::DEFAULT_NAMESPACE.to_string();
    let mut offset: Option<[f64; 3]> = None;
    let mut goal: Option<[f64; 3]> = None;
    let mut gripper = 0.02;
    let mut step = 0.01;
    let mut clear_faults = false;
    let mut reset_first = false;
    let mut echo = false;
    let mut reset_on_end = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--namespace" => ns = args.next().expect("--namespace NS"),
            "--offset" => offset = Some(parse3(&args.next().expect("--offset dx,dy,dz"))),
            "--goal" => goal = Some(parse3(&args.next().expect("--goal x,y,z"))),
            "--gripper" => gripper = args.next().expect("--gripper m").parse().expect("number"),
            "--step" => step = args.next().expect("--step m").parse().expect("number"),
            "--clear-faults" => clear_faults = true,
            "--reset-first" => reset_first = true,
            "--echo" => echo = true,
            "--reset-on-end" => reset_on_end = true,
            other => panic!("unknown argument {other}"),
        }
    }
    let cfg = services::config(None);
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .expect("node");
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
    let cmd_pub = services::command(&node, &ns)
        .expect("command service")
        .publisher_builder()
        .create()
        .expect("command publisher");
    println!("learner ready");
    let mut cmd_seq = 0u64;
    if reset_first {
        cmd_seq += 1;
        let _ = cmd_pub.send_copy(Command::new(
            cmd_seq,
            CommandKind::ResetEpisode,
            CommandSource::Learner,
        ));
    }
    let mut n = 0u64;
    let mut last_clear_tick = 0u64;
    let mut reset_sent_for = 0u64;
    loop {
        match obs_listener.timed_wait(|_| {}, Duration::from_millis(200)) {
            Ok(_) => {}
            Err(e) => {
                eprintln!("learner: wait failed: {e:?}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        let mut latest = None;
        while let Ok(Some(s)) = obs_sub.receive() {
            latest = Some(*s);
        }
        let Some(o) = latest else { continue };
        n += 1;
        let p = [o.tcp_pose[0], o.tcp_pose[1], o.tcp_pose[2]];
        if goal.is_none()
            && !echo
            && let Some(off) = offset
        {
            goal = Some([p[0] + off[0], p[1] + off[1], p[2] + off[2]]);
            println!("learner goal {:?}", goal.unwrap());
        }
        if clear_faults
            && o.status().contains(StatusFlags::FAULT)
            && o.status().contains(StatusFlags::LEARNER_MAY_CLEAR)
            && o.tick > last_clear_tick + 10
        {
            last_clear_tick = o.tick;
            cmd_seq += 1;
            let _ = cmd_pub.send_copy(Command::new(
                cmd_seq,
                CommandKind::ClearFault,
                CommandSource::Learner,
            ));
        }
        if reset_on_end && (o.terminal == 1 || o.truncated == 1) && reset_sent_for != o.episode_id {
            reset_sent_for = o.episode_id;
            cmd_seq += 1;
            let _ = cmd_pub.send_copy(Command::new(
                cmd_seq,
                CommandKind::ResetEpisode,
                CommandSource::Learner,
            ));
        }
        let mut d = [0.0; 3];
        if let (Some(g), false) = (goal, echo) {
            for i in 0..3 {
                d[i] = (g[i] - p[i]).clamp(-step, step);
            }
        }
        let a = Action {
            obs_seq: o.seq,
            policy_version: 1,
            delta_xyz: d,
            gripper,
        };
        if act_pub.send_copy(a).is_ok() {
            let _ = act_notifier.notify();
        }
        if n.is_multiple_of(100) {
            println!(
                "learner obs {} seq {} pos {:.4?} state {}",
                n, o.seq, p, o.state
            );
        }
    }
}
