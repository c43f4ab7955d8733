//! Tick wake-up lateness: the controller's clock (`clock_nanosleep`
//! TIMER_ABSTIME to the deadline minus a short spin, then spin; timer slack
//! 1 ns; SCHED_FIFO where permitted) beside a plain loop that
//! `std::thread::sleep`s to the next deadline, at the same rate, same run.
//!
//! ```text
//! cargo run -p s2s-controller --example bench_tick -- [--rate 1000] [--ticks 10000] [--spin-us 200] [--fifo 80] [--out target/bench]
//! ```
//! Prints p50/p99/p99.9/max, drift and the steal time over each run; writes
//! `tick_lateness.csv` (histogram, 1 µs buckets) and `tick_lateness.svg`.
use std::io::Write;
use std::time::{Duration, Instant};

use s2s_controller::clock::{Clock, MonotonicClock, monotonic_ns};
use s2s_controller::config::RealtimeConfig;
use s2s_controller::hist::Histogram;

fn steal_jiffies() -> u64 {
    let s = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let l = s.lines().next().unwrap_or("");
    l.split_whitespace()
        .nth(8)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

struct Run {
    name: &'static str,
    hist: Histogram,
    drift_ns: i64,
    steal_ms: f64,
    wall_s: f64,
}

fn run(name: &'static str, rate: f64, ticks: usize, mut sleep: impl FnMut(u64)) -> Run {
    let period = (1e9 / rate) as u64;
    let mut h = Histogram::new();
    let st0 = steal_jiffies();
    let w0 = Instant::now();
    let start = monotonic_ns() + period;
    let mut first_wake = 0;
    let mut last_wake = 0;
    let mut k = 0u64;
    for i in 0..ticks {
        let d = start + k * period;
        sleep(d);
        let now = monotonic_ns();
        h.record(now.saturating_sub(d));
        if i == 0 {
            first_wake = now;
        }
        last_wake = now;
        // Next deadline; skip whole periods on overrun (as the controller does).
        k += 1;
        let nd = start + k * period;
        if monotonic_ns() >= nd {
            k += (monotonic_ns() - nd) / period + 1;
        }
    }
    let drift = (last_wake as i64 - first_wake as i64) - ((k - 1) * period) as i64;
    // USER_HZ is 100 on Linux.
    let steal_ms = (steal_jiffies() - st0) as f64 * 10.0;
    Run {
        name,
        hist: h,
        drift_ns: drift,
        steal_ms,
        wall_s: w0.elapsed().as_secs_f64(),
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

fn main() {
    let mut rate = 1000.0;
    let mut ticks = 10_000usize;
    let mut spin_us = 200u64;
    let mut fifo = 80;
    let mut out = std::path::PathBuf::from("target/bench");
    let mut a = std::env::args().skip(1);
    while let Some(x) = a.next() {
        let v = a.next().expect("value");
        match x.as_str() {
            "--rate" => rate = v.parse().unwrap(),
            "--ticks" => ticks = v.parse().unwrap(),
            "--spin-us" => spin_us = v.parse().unwrap(),
            "--fifo" => fifo = v.parse().unwrap(),
            "--out" => out = v.into(),
            _ => panic!("unknown {x}"),
        }
    }
    std::fs::create_dir_all(&out).unwrap();
    let period = (1e9 / rate) as u64;
    println!(
        "rate {rate} Hz ({} µs period), {ticks} ticks per loop, spin {spin_us} µs",
        period / 1000
    );

    let plain = run("plain std::thread::sleep", rate, ticks, |d| {
        let now = monotonic_ns();
        if d > now {
            std::thread::sleep(Duration::from_nanos(d - now));
        }
    });
    let rep = s2s_controller::rt::apply(&RealtimeConfig {
        fifo_priority: fifo,
        mlockall: true,
        cpu: None,
        timer_slack_ns: 1,
    });
    for w in &rep.warnings {
        println!("realtime: {w} (continuing without)");
    }
    let mut clock = MonotonicClock {
        spin_ns: spin_us * 1000,
    };
    let ctl = run("controller clock", rate, ticks, |d| clock.sleep_until(d));
    let mut nospin = MonotonicClock { spin_ns: 0 };
    let ns = run("controller clock, no spin", rate, ticks, |d| {
        nospin.sleep_until(d)
    });

    println!(
        "fifo {} mlockall {} timer_slack {}",
        rep.fifo, rep.mlockall, rep.timer_slack
    );
    println!(
        "{:<28} {:>9} {:>9} {:>9} {:>10} {:>10} {:>9} {:>8}",
        "loop", "p50 µs", "p99 µs", "p99.9 µs", "max µs", "drift µs", "steal ms", "wall s"
    );
    for r in [&plain, &ctl, &ns] {
        println!(
            "{:<28} {:>9.1} {:>9.1} {:>9.1} {:>10.1} {:>10.1} {:>9.0} {:>8.1}",
            r.name,
            us(r.hist.percentile(50.0)),
            us(r.hist.percentile(99.0)),
            us(r.hist.percentile(99.9)),
            us(r.hist.max()),
            r.drift_ns as f64 / 1e3,
            r.steal_ms,
            r.wall_s
        );
    }
    println!(
        "p99 ratio controller/plain = {:.3} (target ≤ 0.2)",
        ctl.hist.percentile(99.0) as f64 / plain.hist.percentile(99.0).max(1) as f64
    );

    // CSV: bucket lower edge (µs), counts per loop.
    let mut csv = std::fs::File::create(out.join("tick_lateness.csv")).unwrap();
    writeln!(csv, "bucket_us,plain,controller,controller_nospin").unwrap();
    let mut rows = std::collections::BTreeMap::<u64, [u64; 3]>::new();
    for (i, r) in [&plain, &ctl, &ns].iter().enumerate() {
        for (b, c) in r.hist.buckets() {
            rows.entry(b).or_default()[i] = c;
        }
    }
    for (b, c) in &rows {
        let b = if *b == u64::MAX {
            "overflow".to_string()
        } else {
            (b / 1000).to_string()
        };
        writeln!(csv, "{b},{},{},{}", c[0], c[1], c[2]).unwrap();
    }
    // SVG: log-count histograms, x up to the plain loop's p99.9.
    let xmax_us = (plain.hist.percentile(99.9).max(ctl.hist.percentile(99.9)) / 1000 + 10) as f64;
    let (w, h) = (900.0, 420.0);
    let mut svg = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n<text x='10' y='18'>tick wake-up lateness at {rate} Hz, {ticks} ticks (log count vs µs)</text>\n"
    );
    let colors = ["#d62728", "#1f77b4", "#2ca02c"];
    let ymax = (ticks as f64).log10();
    for (i, r) in [&plain, &ctl, &ns].iter().enumerate() {
        let mut pts = String::new();
        for (b, c) in r.hist.buckets() {
            if b == u64::MAX || (b / 1000) as f64 > xmax_us {
                continue;
            }
            let x = 50.0 + (b as f64 / 1000.0) / xmax_us * (w - 70.0);
            let y = h - 40.0 - ((c as f64).log10() + 0.3) / (ymax + 0.3) * (h - 80.0);
            pts.push_str(&format!("{x:.1},{y:.1} "));
        }
        svg.push_str(&format!(
            "<polyline fill='none' stroke='{}' stroke-width='1.5' points='{pts}'/>\n",
            colors[i]
        ));
        svg.push_str(&format!(
            "<text x='{}' y='{}' fill='{}'>{}: p99 {:.1} µs, max {:.1} µs</text>\n",
            w - 380.0,
            40.0 + 16.0 * i as f64,
            colors[i],
            r.name,
            us(r.hist.percentile(99.0)),
            us(r.hist.max())
        ));
    }
    svg.push_str(&format!(
        "<line x1='50' y1='{0}' x2='{1}' y2='{0}' stroke='black'/><text x='50' y='{2}'>0</text><text x='{3}' y='{2}'>{xmax_us:.0} µs</text>\n</svg>\n",
        h - 40.0,
        w - 20.0,
        h - 22.0,
        w - 80.0
    ));
    std::fs::write(out.join("tick_lateness.svg"), svg).unwrap();
    println!("wrote {}/tick_lateness.csv and .svg", out.display());
}
