//! Records chosen RTDE outputs of a robot (or the simulator) to CSV.
//!
//! ```text
//! cargo run -p s2s-rtde --example rtde-record -- \
//!     --host 127.0.0.1 --freq 125 --vars timestamp,actual_q --out x.csv --seconds 5
//! ```
//! Without `--out` the rows go to stdout. Vector variables become one column
//! per element (`actual_q_0` … `actual_q_5`). The first column,
//! `recv_time_s`, is the PC's receive time since the recorder started.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use s2s_rtde::client::{Client, ClientConfig};
use s2s_rtde::{OutputVar, RobotState, Value};

#[derive(Parser, Debug)]
#[command(about = "Record RTDE outputs to CSV")]
struct Args {
    /// Robot or simulator host.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// RTDE port.
    #[arg(long, default_value_t = 30004)]
    port: u16,
    /// Output frequency in Hz (default: the controller's maximum).
    #[arg(long)]
    freq: Option<f64>,
    /// Comma-separated output variable names.
    #[arg(long, default_value = "timestamp,actual_q")]
    vars: String,
    /// CSV file (default: stdout).
    #[arg(long)]
    out: Option<std::path::PathBuf>,
    /// Stop after this many seconds (0: until Ctrl-C).
    #[arg(long, default_value_t = 0.0)]
    seconds: f64,
    /// Stop after this many rows (0: no limit).
    #[arg(long, default_value_t = 0)]
    count: u64,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "s2s_rtde=warn".into()),
        )
        .init();
    let args = Args::parse();
    let names: Vec<String> = args
        .vars
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    let vars: Vec<OutputVar> = names
        .iter()
        .map(|n| OutputVar::from_name(n).with_context(|| format!("unknown output variable {n:?}")))
        .collect::<anyhow::Result<_>>()?;
    let t0 = Instant::now();
    let mut cfg = ClientConfig::new(args.host.clone());
    cfg.port = args.port;
    cfg.frequency = args.freq;
    cfg.outputs = names.clone();
    let client = Client::connect(cfg)
        .with_context(|| format!("connecting to {}:{}", args.host, args.port))?;
    eprintln!(
        "connected to controller {} at {} Hz",
        client.controller_version(),
        client.output_recipe().frequency()
    );

    let sink: Box<dyn Write> = match &args.out {
        Some(p) => {
            Box::new(std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?)
        }
        None => Box::new(std::io::stdout().lock()),
    };
    let mut w = csv::Writer::from_writer(sink);
    let mut header = vec!["recv_time_s".to_string()];
    for (n, v) in names.iter().zip(&vars) {
        let len = match v.get(&RobotState::default()) {
            Value::Vector3d(_) => 3,
            Value::Vector6d(_) | Value::Vector6Int32(_) | Value::Vector6Uint32(_) => 6,
            _ => 1,
        };
        if len == 1 {
            header.push(n.clone());
        } else {
            header.extend((0..len).map(|i| format!("{n}_{i}")));
        }
    }
    w.write_record(&header)?;

    let mut state = RobotState::default();
    let mut last = 0;
    let mut rows = 0u64;
    let mut row: Vec<String> = Vec::with_capacity(header.len());
    loop {
        if args.seconds > 0.0 && t0.elapsed().as_secs_f64() >= args.seconds {
            break;
        }
        if args.count > 0 && rows >= args.count {
            break;
        }
        let Some(sample) = client.wait_newer(last, &mut state, Duration::from_millis(500)) else {
            eprintln!("no data ({:?})", client.link_state());
            continue;
        };
        if sample.seq > last + 1 && last > 0 {
            eprintln!("skipped {} packages", sample.seq - last - 1);
        }
        last = sample.seq;
        row.clear();
        row.push(format!(
            "{:.6}",
            sample.received.duration_since(t0).as_secs_f64()
        ));
        for v in &vars {
            match v.get(&state) {
                Value::Vector3d(a) => row.extend(a.iter().map(|x| x.to_string())),
                Value::Vector6d(a) => row.extend(a.iter().map(|x| x.to_string())),
                Value::Vector6Int32(a) => row.extend(a.iter().map(|x| x.to_string())),
                Value::Vector6Uint32(a) => row.extend(a.iter().map(|x| x.to_string())),
                other => row.push(other.to_string()),
            }
        }
        w.write_record(&row)?;
        rows += 1;
    }
    w.flush()?;
    eprintln!("{rows} rows; {:?}", client.stats());
    Ok(())
}
