//! Benchmarks of the simulator (numbers, no assertions). See BENCHMARKS.md.
//!
//! ```text
//! cargo build -p s2s-hil-sim --bins --examples
//! target/debug/examples/sim_bench            # all
//! target/debug/examples/sim_bench step       # physics step cost only
//! target/debug/examples/sim_bench scaled     # RTF, --time-scale 1000, one 500 Hz client
//! target/debug/examples/sim_bench lockstep   # RTF, --lockstep, one client ticking
//! target/debug/examples/sim_bench jitter     # RTDE period jitter in real time (client arrival + on the wire)
//! target/debug/examples/sim_bench jitter-rt  # the same with --rt-priority 50
//! ```
//!
//! Options after the benchmark's name: `--sim PATH` (simulator binary;
//! default `target/debug/s2s-hil-sim`), `--csv PATH` (jitter: one arrival
//! interval per line, µs), `--svg PATH` (jitter: a histogram), `--n N`
//! (jitter packets, default 15 000), and after `--` extra simulator
//! arguments (e.g. `-- --spin-us 0`). Each jitter line ends with the load
//! average and the CPU steal time over the run (from /proc).

use s2s_hil_sim::model::Task;
use s2s_hil_sim::program::ServoProgram;
use s2s_hil_sim::sim::{Sim, SimConfig};
use s2s_hil_sim::state::Registers;
use s2s_rtde::client::{ConnectOptions, Connection};
use s2s_rtde::servo_contract as sc;
use s2s_rtde::{InputState, RobotState};
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    v[i]
}

fn bench_step() {
    for task in [
        Task::Empty,
        Task::ButtonPress,
        Task::ToastPress,
        Task::PickPlace,
    ] {
        let mut sim = Sim::new(SimConfig {
            task,
            ..SimConfig::default()
        })
        .unwrap();
        let mut regs = Registers::default();
        let pose = s2s_hil_sim::kin::to_ur_pose(&sim.tcp_pose());
        regs.double[24..30].copy_from_slice(&pose);
        regs.double[37] = 0.02;
        sim.set_inputs(&regs);
        sim.start_program(ServoProgram::parse(sc::SCRIPT).unwrap())
            .unwrap();
        regs.int[25] = 1;
        regs.int[26] = 1;
        let n = 20_000;
        let mut dts = Vec::with_capacity(n);
        let t0 = Instant::now();
        for k in 0..n {
            regs.int[24] = k as i32;
            // Servo in a slow circle (radius 4 cm, inside the reachable
            // workspace) so IK and the servo are exercised.
            let a = k as f64 * 0.002;
            regs.double[24] = pose[0] + 0.04 * a.cos();
            regs.double[25] = pose[1] + 0.04 * a.sin();
            sim.set_inputs(&regs);
            let s = Instant::now();
            sim.step();
            std::hint::black_box(sim.state(0.0));
            dts.push(s.elapsed().as_secs_f64() * 1e6);
        }
        if let Some(c) = sim.stop_cause() {
            println!("  ({task:?}: protective stop during the run: {c})");
        }
        let wall = t0.elapsed().as_secs_f64();
        let mean = dts.iter().sum::<f64>() / n as f64;
        println!(
            "step+snapshot {task:?}: mean {mean:.1} µs, p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; {:.0}x real time (physics alone)",
            pct(&mut dts, 0.5),
            pct(&mut dts, 0.99),
            pct(&mut dts, 1.0),
            n as f64 * 0.002 / wall
        );
    }
}

struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Command-line options (see the crate doc).
#[derive(Default)]
struct Opts {
    sim: Option<std::path::PathBuf>,
    csv: Option<std::path::PathBuf>,
    svg: Option<std::path::PathBuf>,
    n: Option<usize>,
    sim_args: Vec<String>,
}

fn opts() -> &'static Opts {
    static O: std::sync::OnceLock<Opts> = std::sync::OnceLock::new();
    O.get_or_init(|| {
        let mut o = Opts::default();
        let mut it = std::env::args().skip(2);
        while let Some(a) = it.next() {
            match a.as_str() {
                "--sim" => o.sim = it.next().map(Into::into),
                "--csv" => o.csv = it.next().map(Into::into),
                "--svg" => o.svg = it.next().map(Into::into),
                "--n" => o.n = it.next().and_then(|v| v.parse().ok()),
                "--" => o.sim_args = it.by_ref().collect(),
                other => panic!("unknown option {other}"),
            }
        }
        o
    })
}

/// CPU time counters of /proc/stat's first line: (total, steal), in ticks.
fn cpu_ticks() -> (u64, u64) {
    let s = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let v: Vec<u64> = s
        .lines()
        .next()
        .unwrap_or("")
        .split_whitespace()
        .skip(1)
        .take(8)
        .filter_map(|x| x.parse().ok())
        .collect();
    (v.iter().sum(), v.get(7).copied().unwrap_or(0))
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

fn spawn(args: &[&str]) -> (Proc, SocketAddr) {
    let exe = std::env::current_exe().unwrap();
    let bin = opts()
        .sim
        .clone()
        .unwrap_or_else(|| exe.parent().unwrap().parent().unwrap().join("s2s-hil-sim"));
    let mut child = Command::new(&bin)
        .args([
            "--rtde-port",
            "0",
            "--script-port",
            "0",
            "--dashboard-port",
            "0",
            "--gripper-port",
            "0",
            "--no-snapshots",
            "--out-dir",
        ])
        .arg(std::env::temp_dir().join("s2s-hil-sim-bench"))
        .args(args)
        .args(&opts().sim_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e} (cargo build -p s2s-hil-sim first)", bin.display()));
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("rtde="))
        .unwrap()
        .parse()
        .unwrap();
    (Proc(child), addr)
}

const OUTPUTS: &[&str] = &[
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "actual_digital_input_bits",
    "output_int_register_24",
    "output_int_register_25",
    "output_int_register_26",
    "output_double_register_24",
];

fn connect(addr: SocketAddr) -> (Connection, s2s_rtde::OutputRecipe, s2s_rtde::InputRecipe) {
    let mut c = Connection::connect(addr, &ConnectOptions::default()).unwrap();
    c.negotiate_protocol_version().unwrap();
    let _ = c.controller_version().unwrap();
    let out = c.setup_outputs(500.0, OUTPUTS).unwrap();
    let inp = c.setup_inputs(&sc::COMMAND_INPUTS).unwrap();
    c.start().unwrap();
    (c, out, inp)
}

fn bench_scaled() {
    let (_p, addr) = spawn(&["--task", "button-press", "--time-scale", "1000"]);
    let (mut c, out, _inp) = connect(addr);
    let mut s = RobotState::default();
    c.recv_data(&out, &mut s).unwrap();
    let (t0, w0) = (s.timestamp, Instant::now());
    let mut n = 0u64;
    while w0.elapsed() < Duration::from_secs(5) {
        c.recv_data(&out, &mut s).unwrap();
        n += 1;
    }
    let wall = w0.elapsed().as_secs_f64();
    let sim = s.timestamp - t0;
    println!(
        "--time-scale 1000 (as fast as it goes), one client at 500 Hz robot time: {:.1} simulated s per wall s; {n} packets received = {:.0} % of the 500 Hz samples",
        sim / wall,
        100.0 * n as f64 / (sim * 500.0)
    );
}

fn bench_lockstep() {
    for rate in ["7.5", "125"] {
        let (_p, addr) = spawn(&[
            "--task",
            "button-press",
            "--lockstep",
            "--lockstep-rate",
            rate,
        ]);
        let rate_hz: f64 = rate.parse().unwrap();
        let (mut c, out, inp) = connect(addr);
        let mut s = RobotState::default();
        let mut i = InputState::default();
        let period = 1.0 / rate_hz;
        let w0 = Instant::now();
        let mut k = 0;
        let mut t0 = None;
        while w0.elapsed() < Duration::from_secs(5) {
            // Wait until the current period's last sample arrived, then tick.
            let boundary = ((k + 1) as f64 * period / 0.002 - 1e-9).ceil() * 0.002;
            loop {
                if let Err(e) = c.recv_data(&out, &mut s) {
                    panic!(
                        "tick {k}: waiting for t = {boundary}, last sample t = {}: {e}",
                        s.timestamp
                    );
                }
                if s.timestamp >= boundary - 1e-6 {
                    break;
                }
            }
            if t0.is_none() {
                t0 = Some((s.timestamp, Instant::now()));
            }
            k += 1;
            sc::PC_HEARTBEAT.set(&mut i, k);
            sc::CONTROLLER_TICK.set(&mut i, k);
            c.send_inputs(&inp, &i).unwrap();
        }
        let (ts0, wt0) = t0.unwrap();
        let wall = wt0.elapsed().as_secs_f64();
        println!(
            "--lockstep --lockstep-rate {rate}: {:.1} simulated s per wall s ({k} ticks in {wall:.2} s, client waits for each period's last sample)",
            (s.timestamp - ts0) / wall
        );
    }
}

fn bench_jitter(extra: &[&str]) {
    let mut args = vec!["--task", "button-press"];
    args.extend_from_slice(extra);
    let (_p, addr) = spawn(&args);
    if !extra.is_empty() {
        // The measuring client gets the same priority as the simulator.
        let r = s2s_rt::apply(&s2s_rt::Request {
            fifo_priority: 50,
            ..Default::default()
        });
        if !r.fifo {
            println!("(client: SCHED_FIFO not permitted)");
        }
    }
    let (mut c, out, _inp) = connect(addr);
    let mut s = RobotState::default();
    for _ in 0..250 {
        c.recv_data(&out, &mut s).unwrap();
    }
    let n = opts().n.unwrap_or(15_000); // 30 s at 500 Hz
    // The stream itself, as a capture on the wire sees it: kernel transmit
    // timestamps of the simulator's data segments on lo. This leaves out
    // the measuring client's own wake-up, which the arrival numbers carry.
    let wire = WireCapture::start(addr.port(), n);
    let mut arrivals = Vec::with_capacity(n);
    let mut stamps = Vec::with_capacity(n);
    let (load0, (tot0, steal0)) = (loadavg(), cpu_ticks());
    for _ in 0..n {
        c.recv_data(&out, &mut s).unwrap();
        arrivals.push(Instant::now());
        stamps.push(s.timestamp);
    }
    let (tot1, steal1) = cpu_ticks();
    let steal = 100.0 * (steal1 - steal0) as f64 / (tot1 - tot0).max(1) as f64;
    let intervals: Vec<f64> = arrivals
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64() * 1e6)
        .collect();
    let mut dev: Vec<f64> = intervals.iter().map(|i| (i - 2000.0).abs()).collect();
    let gaps = stamps
        .windows(2)
        .filter(|w| ((w[1] - w[0]) / 0.002).round() as i64 != 1)
        .count();
    println!(
        "real time {extra:?} {:?}, one client at 500 Hz, {n} packets: |period − 2 ms| p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs; {gaps} timestamp gaps ≠ 2 ms; load {load0} → {}, steal {steal:.1} %",
        opts().sim_args,
        pct(&mut dev, 0.5),
        pct(&mut dev, 0.99),
        pct(&mut dev, 0.999),
        pct(&mut dev, 1.0),
        loadavg(),
    );
    match wire.map(WireCapture::finish) {
        Some(Ok(t)) if t.len() > 2 => {
            let mut wdev: Vec<f64> = t
                .windows(2)
                .map(|w| ((w[1] - w[0]) as f64 / 1e3 - 2000.0).abs())
                .collect();
            println!(
                "  on the wire (AF_PACKET transmit timestamps on lo, {} data segments): |period − 2 ms| p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs",
                t.len(),
                pct(&mut wdev, 0.5),
                pct(&mut wdev, 0.99),
                pct(&mut wdev, 0.999),
                pct(&mut wdev, 1.0),
            );
            if let Some(p) = &opts().csv {
                let text: String = t
                    .windows(2)
                    .map(|w| format!("{:.2}\n", (w[1] - w[0]) as f64 / 1e3))
                    .collect();
                std::fs::write(p.with_extension("wire.csv"), text).unwrap();
            }
            if let Some(p) = &opts().svg {
                std::fs::write(
                    p.with_extension("wire.svg"),
                    histogram_svg(&wdev, &format!("on the wire, {extra:?}"))
                        .replace("RTDE |arrival interval", "RTDE |send interval"),
                )
                .unwrap();
            }
        }
        Some(Ok(t)) => println!("  on the wire: only {} segments captured", t.len()),
        Some(Err(e)) => println!("  on the wire: capture failed: {e}"),
        None => {}
    }
    if let Some(p) = &opts().csv {
        let text: String = intervals.iter().map(|i| format!("{i:.2}\n")).collect();
        std::fs::write(p, text).unwrap();
    }
    if let Some(p) = &opts().svg {
        std::fs::write(
            p,
            histogram_svg(&dev, &format!("{extra:?} {:?}", opts().sim_args)),
        )
        .unwrap();
    }
}

/// A passive capture of the simulator's outgoing RTDE data segments on the
/// loopback interface (an `AF_PACKET` socket, kernel timestamps), on its own
/// thread. Needs CAP_NET_RAW; without it the bench says so and goes on.
struct WireCapture {
    thread: std::thread::JoinHandle<std::io::Result<Vec<u64>>>,
}

impl WireCapture {
    fn start(port: u16, n: usize) -> Option<WireCapture> {
        // SAFETY: plain socket syscall.
        let fd = unsafe {
            libc::socket(
                libc::AF_PACKET,
                libc::SOCK_DGRAM,
                (libc::ETH_P_ALL as u16).to_be() as i32,
            )
        };
        if fd < 0 {
            println!(
                "  (on-the-wire capture not permitted: {}; arrival numbers only)",
                std::io::Error::last_os_error()
            );
            return None;
        }
        // SAFETY: fd is ours; valid pointers and lengths throughout.
        unsafe {
            let lo = libc::if_nametoindex(c"lo".as_ptr());
            let mut sll: libc::sockaddr_ll = std::mem::zeroed();
            sll.sll_family = libc::AF_PACKET as u16;
            sll.sll_protocol = (libc::ETH_P_ALL as u16).to_be();
            sll.sll_ifindex = lo as i32;
            libc::bind(
                fd,
                &sll as *const _ as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            );
            let on: libc::c_int = 1;
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                libc::SO_TIMESTAMPNS,
                &on as *const _ as *const libc::c_void,
                4,
            );
            let tv = libc::timeval {
                tv_sec: 1,
                tv_usec: 0,
            };
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                libc::SO_RCVTIMEO,
                &tv as *const _ as *const libc::c_void,
                std::mem::size_of::<libc::timeval>() as u32,
            );
        }
        let thread = std::thread::spawn(move || {
            let r = capture(fd, port, n);
            // SAFETY: fd is ours and closed once.
            unsafe { libc::close(fd) };
            r
        });
        Some(WireCapture { thread })
    }

    fn finish(self) -> std::io::Result<Vec<u64>> {
        self.thread
            .join()
            .unwrap_or_else(|_| Err(std::io::Error::other("capture thread panicked")))
    }
}

/// Kernel timestamps (ns, CLOCK_REALTIME) of `n` outgoing TCP segments from
/// `port` on lo whose payload starts an RTDE data package ('U').
fn capture(fd: i32, port: u16, n: usize) -> std::io::Result<Vec<u64>> {
    let mut out = Vec::with_capacity(n);
    let mut buf = vec![0u8; 65_536];
    let mut ctrl = [0u8; 256];
    while out.len() < n {
        // SAFETY: sockaddr_ll is plain data; all-zero is a valid value.
        let mut from: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        let mut iov = libc::iovec {
            iov_base: buf.as_mut_ptr() as *mut libc::c_void,
            iov_len: buf.len(),
        };
        // SAFETY: zeroed msghdr filled with valid pointers below.
        let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
        msg.msg_name = &mut from as *mut _ as *mut libc::c_void;
        msg.msg_namelen = std::mem::size_of::<libc::sockaddr_ll>() as u32;
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = ctrl.as_mut_ptr() as *mut libc::c_void;
        msg.msg_controllen = ctrl.len();
        // SAFETY: msg points at live buffers.
        let len = unsafe { libc::recvmsg(fd, &mut msg, 0) };
        if len < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // Each loopback packet is seen going out and coming in; keep one.
        if from.sll_pkttype != libc::PACKET_OUTGOING {
            continue;
        }
        let b = &buf[..len as usize];
        if b.len() < 20 || b[0] >> 4 != 4 || b[9] != 6 {
            continue;
        }
        let ihl = (b[0] & 0xf) as usize * 4;
        let total = u16::from_be_bytes([b[2], b[3]]) as usize;
        if b.len() < ihl + 20 || u16::from_be_bytes([b[ihl], b[ihl + 1]]) != port {
            continue;
        }
        let doff = (b[ihl + 12] >> 4) as usize * 4;
        let payload = &b[(ihl + doff).min(b.len())..total.min(b.len())];
        if payload.len() < 3 || payload[2] != b'U' {
            continue;
        }
        // SAFETY: walking the control messages recvmsg filled in.
        let mut ts = None;
        unsafe {
            let mut c = libc::CMSG_FIRSTHDR(&msg);
            while !c.is_null() {
                if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SCM_TIMESTAMPNS {
                    let t = std::ptr::read_unaligned(libc::CMSG_DATA(c) as *const libc::timespec);
                    ts = Some(t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64);
                }
                c = libc::CMSG_NXTHDR(&msg, c);
            }
        }
        if let Some(t) = ts {
            out.push(t);
        }
    }
    Ok(out)
}

/// A log-count histogram of |interval − 2 ms| (µs), 10 µs bins to 1 ms and
/// one overflow bin, as a small standalone SVG.
fn histogram_svg(dev: &[f64], title: &str) -> String {
    const BINS: usize = 100;
    let mut counts = [0usize; BINS + 1];
    for d in dev {
        counts[((d / 10.0) as usize).min(BINS)] += 1;
    }
    let (w, h, left, bottom) = (640.0, 300.0, 50.0, 40.0);
    let top = 30.0;
    let max_log = (dev.len().max(1) as f64).log10();
    let bw = (w - left - 10.0) / (BINS + 1) as f64;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{left}\" y=\"18\">RTDE |arrival interval − 2 ms|, {} intervals, {}</text>\n",
        dev.len(),
        title.replace('"', "'")
    );
    let y_of = |c: usize| {
        let l = if c == 0 {
            0.0
        } else {
            (c as f64).log10() + 0.3
        };
        h - bottom - (h - bottom - top) * l / (max_log + 0.3)
    };
    for (i, &c) in counts.iter().enumerate() {
        if c == 0 {
            continue;
        }
        let x = left + i as f64 * bw;
        let y = y_of(c);
        let fill = if i == BINS { "#c33" } else { "#36c" };
        svg += &format!(
            "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{fill}\"/>\n",
            bw.max(1.0) - 0.5,
            h - bottom - y
        );
    }
    for us in [0, 100, 200, 500, 1000] {
        let x = left + us as f64 / 10.0 * bw;
        let label = if us == 1000 {
            "≥1000".to_string()
        } else {
            us.to_string()
        };
        svg += &format!(
            "<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#999\"/><text x=\"{:.1}\" y=\"{:.1}\">{label}</text>\n",
            h - bottom,
            h - bottom + 5.0,
            x - 8.0,
            h - bottom + 18.0
        );
    }
    let mut c = 1usize;
    while c <= dev.len().max(1) {
        let y = y_of(c);
        svg += &format!(
            "<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{left}\" y2=\"{y:.1}\" stroke=\"#999\"/><text x=\"4\" y=\"{:.1}\">{c}</text>\n",
            left - 5.0,
            y + 4.0
        );
        c *= 10;
    }
    svg += &format!(
        "<text x=\"{:.1}\" y=\"{:.1}\">µs (10 µs bins; red: ≥ 1 ms)</text>\n<text x=\"4\" y=\"{top}\">count</text>\n</svg>\n",
        left + 200.0,
        h - 6.0
    );
    svg
}

fn main() {
    let which = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    if which == "all" || which == "step" {
        bench_step();
    }
    if which == "all" || which == "scaled" {
        bench_scaled();
    }
    if which == "all" || which == "lockstep" {
        bench_lockstep();
    }
    if which == "all" || which == "jitter" {
        bench_jitter(&[]);
    }
    if which == "all" || which == "jitter-rt" {
        bench_jitter(&["--rt-priority", "50"]);
    }
}
