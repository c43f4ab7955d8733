//! `s2s-camera`: publishes one camera's frames on the bus. See the crate
//! documentation and `camera/README.md`.

use clap::Parser;
use s2s_camera::node::{self, NodeConfig};
use s2s_camera::source;

#[derive(Parser, Debug)]
#[command(
    name = "s2s-camera",
    about = "A V4L2 camera's frames on the s2s bus (<namespace>/camera/<name>)"
)]
struct Args {
    /// V4L2 device (`/dev/video0`), or `test:WxH@FPS` for a test pattern.
    #[arg(long, default_value = "/dev/video0")]
    device: String,
    /// Camera name on the bus.
    #[arg(long, default_value = "wrist")]
    name: String,
    /// iceoryx2 namespace (the controller's).
    #[arg(long, default_value = s2s_shm::services::DEFAULT_NAMESPACE)]
    namespace: String,
    /// Side of the published square frames (centre crop, then resize).
    #[arg(long, default_value_t = 96)]
    size: u32,
    /// Capture size asked of the device, `WxH`.
    #[arg(long, default_value = "640x480")]
    capture: String,
    /// Capture rate asked of the device.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Stop after this many frames (default: run until stopped).
    #[arg(long)]
    frames: Option<u64>,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let a = Args::parse();
    let (w, h) = a
        .capture
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .ok_or_else(|| {
            anyhow::anyhow!("--capture {:?}: want WIDTHxHEIGHT, e.g. 640x480", a.capture)
        })?;
    let mut src = source::open(&a.device, w, h, a.fps)?;
    node::run(
        &mut *src,
        &NodeConfig {
            namespace: a.namespace,
            name: a.name,
            size: a.size,
            frames: a.frames,
        },
    )?;
    Ok(())
}
