//! A counting global allocator proves that the per-packet paths do not
//! allocate: data package decode, input package encode and send, and the
//! client's receiver thread while streaming at 500 Hz (the server's streamer
//! too, as it shares the process). Runs as a plain binary (`harness =
//! false`) so that nothing else in the process allocates meanwhile.

#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

use s2s_test_support::alloc::{self as counting, CountingAlloc};
use std::sync::Arc;
use std::time::Duration;

mod common;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

fn allocs() -> u64 {
    counting::total()
}

// `harness = false` (see Cargo.toml): no libtest threads that could allocate
// concurrently; this binary's only threads are ours.
fn main() {
    decode_send_and_streaming_do_not_allocate();
    println!("no_alloc: decode, input encode, send and 500 Hz streaming: 0 allocations");
}

fn decode_send_and_streaming_do_not_allocate() {
    use s2s_rtde::client::{Client, ClientConfig};
    use s2s_rtde::codec::{FrameBuffer, Reply};
    use s2s_rtde::server::{Server, ServerConfig, WallClock};
    use s2s_rtde::servo_contract as sc;
    use s2s_rtde::{InputRecipe, InputState, InputVar, RobotState, Value};

    // --- decode of a 58-variable package ---
    let recipe = common::recipe_58();
    let src = common::busy_state();
    let mut pkg = vec![0u8; recipe.package_len()];
    let n = recipe
        .encode(&src, &InputState::default(), &mut pkg)
        .unwrap();
    assert_eq!(n, pkg.len());
    let mut fb = FrameBuffer::new();
    let mut state = RobotState::default();
    let before = allocs();
    for _ in 0..10_000 {
        fb.extend_from_slice(&pkg);
        let f = fb.next_frame().unwrap();
        let Ok(Reply::Data { payload, .. }) = Reply::from_frame(f) else {
            panic!()
        };
        recipe.decode_into(payload, &mut state).unwrap();
    }
    assert_eq!(allocs() - before, 0, "decode allocated");
    assert_eq!(state.actual_q, src.actual_q);

    // --- input encode ---
    let names = sc::COMMAND_INPUTS;
    let inrecipe = InputRecipe::new(
        1,
        names
            .iter()
            .map(|n| InputVar::from_name(n).unwrap())
            .collect(),
    );
    let mut inputs = InputState::default();
    let mut out = [0u8; 512];
    let before = allocs();
    for k in 0..10_000 {
        sc::PC_HEARTBEAT.set(&mut inputs, k);
        inrecipe.encode(&inputs, &mut out).unwrap();
    }
    assert_eq!(allocs() - before, 0, "input encode allocated");

    // --- live client and server ---
    let cfg = ServerConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..Default::default()
    };
    let server = Server::bind(cfg, Arc::new(WallClock::default())).unwrap();
    let mut cc = ClientConfig::new("127.0.0.1");
    cc.port = server.local_addr().port();
    cc.outputs = common::OUTPUTS_58.iter().map(|s| s.to_string()).collect();
    cc.inputs = vec![
        names.iter().map(|s| s.to_string()).collect(),
        vec!["speed_slider_mask".into(), "speed_slider_fraction".into()],
    ];
    let client = Client::connect(cc).unwrap();
    let h = client.input_recipe(0).unwrap();
    let h2 = client.input_recipe(1).unwrap();
    let mut got = RobotState::default();
    // warm up: first packets, lazily initialised thread locals etc.
    let s0 = client
        .wait_newer(0, &mut got, Duration::from_secs(2))
        .unwrap();
    client.send(h, &inputs).unwrap();
    client
        .send_values(h2, &[Value::Uint32(1), Value::Double(0.5)])
        .unwrap();
    std::thread::sleep(Duration::from_millis(200));

    let before = allocs();
    let p0 = client.packets();
    for k in 0..250 {
        sc::PC_HEARTBEAT.set(&mut inputs, k);
        client.send(h, &inputs).unwrap();
        client
            .send_values(h2, &[Value::Uint32(1), Value::Double(0.5)])
            .unwrap();
        client.latest(&mut got).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let during = allocs() - before;
    let streamed = client.packets() - p0;
    assert!(streamed > 100, "only {streamed} packets streamed");
    assert!(s0.seq >= 1);
    assert_eq!(
        during, 0,
        "{during} allocations while sending 500 input packages and receiving {streamed} data packages"
    );
}
