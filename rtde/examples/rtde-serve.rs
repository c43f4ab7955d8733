//! A fake UR controller on the RTDE port: serves the full variable table
//! with a slowly moving arm, applies inputs, logs what clients do.
//!
//! ```text
//! cargo run -p s2s-rtde --example rtde-serve -- --bind 127.0.0.1:30004
//! RUST_LOG=s2s_rtde=debug cargo run -p s2s-rtde --example rtde-serve
//! ```

use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;
use s2s_rtde::server::{Server, ServerConfig, WallClock};
use s2s_rtde::servo_contract as sc;

#[derive(Parser, Debug)]
#[command(about = "Fake UR e-Series controller (RTDE server) for tests and demos")]
struct Args {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:30004")]
    bind: std::net::SocketAddr,
    /// State update rate, Hz.
    #[arg(long, default_value_t = 500.0)]
    hz: f64,
    /// Stop after this many seconds (0: run forever).
    #[arg(long, default_value_t = 0.0)]
    seconds: f64,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "s2s_rtde=info".into()),
        )
        .init();
    let args = Args::parse();
    let cfg = ServerConfig {
        bind: args.bind,
        ..Default::default()
    };
    let server = Server::bind(cfg, Arc::new(WallClock::default()))?;
    println!("RTDE server on {}", server.local_addr());
    let t0 = Instant::now();
    let period = Duration::from_secs_f64(1.0 / args.hz);
    let mut next = Instant::now();
    let mut beat = 0;
    loop {
        let t = t0.elapsed().as_secs_f64();
        if args.seconds > 0.0 && t > args.seconds {
            break;
        }
        beat += 1;
        server.update(|s| {
            s.timestamp = t;
            for (j, q) in s.actual_q.iter_mut().enumerate() {
                *q = 0.3 * (t * 0.5 + j as f64).sin();
            }
            s.target_q = s.actual_q;
            s.actual_TCP_pose = [-0.3, -0.2, 0.3 + 0.05 * (t * 0.5).sin(), 3.1, 0.0, 0.0];
            s.runtime_state = 2;
            s.robot_status_bits = 3;
            sc::PROGRAM_HEARTBEAT.set(s, beat);
        });
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    println!("{:?}", server.stats());
    Ok(())
}
