//! `s2s-hil-sim` binary: a MuJoCo UR3e + Hand-E behind the real UR
//! interfaces. See the crate documentation and `hil-sim/README.md`.

use clap::Parser;
use s2s_hil_sim::model::Task;
use s2s_hil_sim::runtime::{self, RunConfig, TimeMode};
use s2s_hil_sim::sim::{DEFAULT_FORCE_LIMIT, SimConfig};
use std::net::IpAddr;
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "s2s-hil-sim",
    about = "MuJoCo UR3e + Hand-E simulator serving RTDE, script, dashboard and gripper ports"
)]
struct Args {
    /// Task scene.
    #[arg(long, value_enum, default_value_t = Task::ButtonPress)]
    task: Task,
    /// Seed of the first scene randomisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    host: IpAddr,
    /// RTDE port.
    #[arg(long, default_value_t = 30004)]
    rtde_port: u16,
    /// Script (secondary interface) port.
    #[arg(long, default_value_t = 30002)]
    script_port: u16,
    /// Dashboard port.
    #[arg(long, default_value_t = 29999)]
    dashboard_port: u16,
    /// Gripper (Robotiq URCap socket) port.
    #[arg(long, default_value_t = 63352)]
    gripper_port: u16,
    /// Run K times faster than wall time (timestamps in simulated time).
    #[arg(long, default_value_t = 1.0, conflicts_with = "lockstep")]
    time_scale: f64,
    /// Advance one control period, then wait for input_int_register_27 to change.
    #[arg(long)]
    lockstep: bool,
    /// Controller rate for --lockstep (Hz): one period = 1/rate of robot
    /// time. Default: the controller's (it sends its rate in
    /// input_double_register_38); a given rate that the controller
    /// contradicts is refused, by both.
    #[arg(long, requires = "lockstep")]
    lockstep_rate: Option<f64>,
    /// Start powered off with brakes engaged (like a real arm after boot);
    /// by default the arm starts powered with brakes released.
    #[arg(long)]
    powered_off: bool,
    /// Protective stop above this external force (N).
    #[arg(long, default_value_t = DEFAULT_FORCE_LIMIT)]
    force_limit: f64,
    /// Folder for calibration.json and snapshots (default: <tmp>/s2s-hil-sim).
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// Do not render snapshots.
    #[arg(long)]
    no_snapshots: bool,
    /// Stop after this much simulated time (s).
    #[arg(long)]
    duration: Option<f64>,
    /// SCHED_FIFO priority for the physics thread in real time (0: off).
    #[arg(long, default_value_t = 0)]
    rt_priority: i32,
    /// Real time only: sleep until this many µs before each 2 ms cycle
    /// boundary, then spin to it (the boundary to ~1 µs instead of the
    /// timer's wake-up lateness; costs that much CPU per cycle). Default:
    /// 200 with a granted --rt-priority, else 0.
    #[arg(long)]
    spin_us: Option<u64>,
    /// Real time only: RTDE packages leave from the streamer threads (woken
    /// by each publish) instead of from the physics thread.
    #[arg(long)]
    no_direct_send: bool,
    /// Publish these cameras' frames on the bus (`<namespace>/camera/<name>`;
    /// comma-separated: `wrist`, and the sketch views `view0`, `view1`).
    /// In lockstep one frame per control period, of the state the tick's
    /// observation is built from; in real time at --camera-rate.
    #[arg(long, value_delimiter = ',')]
    cameras: Vec<String>,
    /// Side of the square camera frames, pixels.
    #[arg(long, default_value_t = 96)]
    camera_size: u32,
    /// Real time: camera frames per second.
    #[arg(long, default_value_t = 7.5)]
    camera_rate: f64,
    /// Render shadows in the camera frames (off: cheaper on software GL).
    #[arg(long)]
    camera_shadows: bool,
    /// iceoryx2 namespace of the camera services (the controller's).
    #[arg(long, default_value = s2s_shm::services::DEFAULT_NAMESPACE)]
    namespace: String,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,mujoco=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let a = Args::parse();
    if !(a.time_scale.is_finite() && a.time_scale > 0.0) {
        anyhow::bail!("--time-scale must be > 0, got {}", a.time_scale);
    }
    if let Some(r) = a.lockstep_rate
        && !(r.is_finite() && r > 0.0 && r <= 500.0)
    {
        anyhow::bail!("--lockstep-rate must be in (0, 500] Hz, got {r}");
    }
    let cfg = RunConfig {
        sim: SimConfig {
            task: a.task,
            seed: a.seed,
            force_limit: a.force_limit,
            powered: !a.powered_off,
            ..SimConfig::default()
        },
        host: a.host,
        rtde_port: a.rtde_port,
        script_port: a.script_port,
        dashboard_port: a.dashboard_port,
        gripper_port: a.gripper_port,
        time: if a.lockstep {
            TimeMode::Lockstep {
                rate_hz: a.lockstep_rate,
            }
        } else {
            TimeMode::Scaled {
                scale: a.time_scale,
            }
        },
        out_dir: a
            .out_dir
            .unwrap_or_else(|| std::env::temp_dir().join("s2s-hil-sim")),
        snapshots: !a.no_snapshots,
        duration: a.duration,
        rt_priority: a.rt_priority,
        spin: a
            .spin_us
            .map(|us| std::time::Duration::from_micros(us.min(2000))),
        direct_send: !a.no_direct_send,
        frames: (!a.cameras.is_empty()).then(|| s2s_hil_sim::frames::FrameConfig {
            namespace: a.namespace.clone(),
            cameras: a.cameras.clone(),
            size: a.camera_size,
            rate_hz: a.camera_rate,
            shadows: a.camera_shadows,
        }),
    };
    runtime::run(cfg)?;
    Ok(())
}
