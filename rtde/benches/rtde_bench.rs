//! Benchmarks (numbers, no assertions). Run:
//!
//! ```text
//! cargo bench -p s2s-rtde --bench rtde_bench
//! RTDE_BENCH_SECONDS=10 cargo bench -p s2s-rtde --bench rtde_bench
//! ```
//!
//! 1. decode of a 58-variable (1176-byte payload, ur_rtde's default recipe)
//!    data package into a
//!    `RobotState`, with and without framing; allocations counted;
//! 2. reference: a raw big-endian decode of 150 doubles;
//! 3. encode of the same package (server side) and of the 18-field command
//!    input package (client side);
//! 4. CPU use of a `Client` receiving the 58-variable recipe at 500 Hz from a
//!    server in a child process, by getrusage(RUSAGE_SELF) over the window
//!    and by the receiver thread's own schedstat.

#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

use s2s_test_support::alloc::CountingAlloc;
use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[path = "../tests/common/mod.rs"]
mod common;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

use s2s_rtde::client::{Client, ClientConfig};
use s2s_rtde::codec::{FrameBuffer, Reply};
use s2s_rtde::server::{Server, ServerConfig, WallClock};
use s2s_rtde::servo_contract as sc;
use s2s_rtde::{InputRecipe, InputState, InputVar, RobotState};

fn time_per_op(iters: u64, mut f: impl FnMut()) -> f64 {
    // best of 5 runs, ns per op
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..iters {
            f();
        }
        best = best.min(t.elapsed().as_nanos() as f64 / iters as f64);
    }
    best
}

fn serve(addr: &str) {
    let cfg = ServerConfig {
        bind: addr.parse().expect("address"),
        ..Default::default()
    };
    let server = Server::bind(cfg, Arc::new(WallClock::default())).expect("bind");
    println!("{}", server.local_addr());
    let t0 = Instant::now();
    loop {
        let t = t0.elapsed().as_secs_f64();
        server.update(|s| {
            *s = common::busy_state();
            s.timestamp = t;
        });
        std::thread::sleep(Duration::from_millis(2));
        // exit when the parent goes away
        if std::os::unix::process::parent_id() == 1 {
            return;
        }
    }
}

fn rusage_cpu() -> Duration {
    // SAFETY: getrusage writes into the zeroed struct we pass.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer to a rusage.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| Duration::new(t.tv_sec as u64, t.tv_usec as u32 * 1000);
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// CPU ns of the thread named `name` in this process (from schedstat).
fn thread_cpu_ns(name: &str) -> Option<u64> {
    for e in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let p = e.path();
        let comm = std::fs::read_to_string(p.join("comm")).ok()?;
        if comm.trim() == name {
            let s = std::fs::read_to_string(p.join("schedstat")).ok()?;
            return s.split_whitespace().next()?.parse().ok();
        }
    }
    None
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--serve") {
        serve(&args[i + 1]);
        return;
    }
    let seconds: f64 = std::env::var("RTDE_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);

    // ---- 1. decode ----
    let recipe = common::recipe_58();
    let mut pkg = vec![0u8; recipe.package_len()];
    recipe
        .encode(&common::busy_state(), &InputState::default(), &mut pkg)
        .expect("encode");
    println!(
        "58-variable recipe: payload {} B, package {} B",
        recipe.payload_len(),
        pkg.len()
    );
    let payload = pkg[4..].to_vec();
    let mut state = RobotState::default();
    let a0 = s2s_test_support::alloc::total();
    let ns = time_per_op(1_000_000, || {
        recipe
            .decode_into(black_box(&payload), black_box(&mut state))
            .expect("decode");
    });
    let a1 = s2s_test_support::alloc::total();
    println!(
        "decode_into (58 vars, 1176 B):           {ns:7.1} ns/package, {} allocations in 5M",
        a1 - a0
    );
    let mut fb = FrameBuffer::new();
    let a0 = s2s_test_support::alloc::total();
    let ns = time_per_op(1_000_000, || {
        fb.extend_from_slice(black_box(&pkg));
        let f = fb.next_frame().expect("frame");
        if let Ok(Reply::Data { payload, .. }) = Reply::from_frame(f) {
            recipe.decode_into(payload, &mut state).expect("decode");
        }
    });
    let a1 = s2s_test_support::alloc::total();
    println!(
        "frame + parse + decode_into:             {ns:7.1} ns/package, {} allocations in 5M",
        a1 - a0
    );

    // ---- 2. reference ----
    let raw = vec![0x3fu8; 150 * 8];
    let mut out = [0f64; 150];
    let ns = time_per_op(1_000_000, || {
        for (o, c) in out.iter_mut().zip(black_box(&raw).chunks_exact(8)) {
            *o = f64::from_be_bytes(c.try_into().expect("8 bytes"));
        }
        black_box(&out);
    });
    println!("reference: raw BE decode of 150 doubles: {ns:7.1} ns");

    // ---- 3. encode ----
    let st = common::busy_state();
    let inputs = InputState::default();
    let mut buf = vec![0u8; 2048];
    let ns = time_per_op(1_000_000, || {
        black_box(
            recipe
                .encode(black_box(&st), &inputs, &mut buf)
                .expect("encode"),
        );
    });
    println!("encode (server side, 58 vars):           {ns:7.1} ns/package");
    let cmd = InputRecipe::new(
        1,
        sc::COMMAND_INPUTS
            .iter()
            .map(|n| InputVar::from_name(n).expect("name"))
            .collect(),
    );
    let ns = time_per_op(1_000_000, || {
        black_box(cmd.encode(black_box(&inputs), &mut buf).expect("encode"));
    });
    println!("encode command inputs (18 fields):       {ns:7.1} ns/package");

    // ---- 4. client CPU at 500 Hz ----
    let exe = std::env::current_exe().expect("exe");
    let mut child = std::process::Command::new(exe)
        .args(["--serve", "127.0.0.1:0"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn server");
    let mut line = String::new();
    {
        use std::io::BufRead;
        let out = child.stdout.take().expect("stdout");
        std::io::BufReader::new(out)
            .read_line(&mut line)
            .expect("addr");
    }
    let addr: std::net::SocketAddr = line.trim().parse().expect("addr");
    let mut cfg = ClientConfig::new(addr.ip().to_string());
    cfg.port = addr.port();
    cfg.outputs = common::OUTPUTS_58.iter().map(|s| s.to_string()).collect();
    let client = Client::connect(cfg).expect("connect");
    std::thread::sleep(Duration::from_millis(500));
    let p0 = client.packets();
    let c0 = rusage_cpu();
    let r0 = thread_cpu_ns("rtde-recv");
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let wall = t0.elapsed();
    let c1 = rusage_cpu();
    let r1 = thread_cpu_ns("rtde-recv");
    let n = client.packets() - p0;
    println!(
        "client receiving at {} Hz for {:.1} s: {} packages ({:.1}/s)",
        client.output_recipe().frequency(),
        wall.as_secs_f64(),
        n,
        n as f64 / wall.as_secs_f64()
    );
    println!(
        "  process CPU (getrusage): {:.3} s = {:.2} % of one core",
        (c1 - c0).as_secs_f64(),
        100.0 * (c1 - c0).as_secs_f64() / wall.as_secs_f64()
    );
    if let (Some(a), Some(b)) = (r0, r1) {
        println!(
            "  receiver thread (schedstat): {:.3} s = {:.2} % of one core, {:.1} µs/package",
            (b - a) as f64 * 1e-9,
            100.0 * (b - a) as f64 * 1e-9 / wall.as_secs_f64(),
            (b - a) as f64 * 1e-3 / n.max(1) as f64
        );
    }
    client.close();
    let _ = child.kill();
    let _ = child.wait();
}
