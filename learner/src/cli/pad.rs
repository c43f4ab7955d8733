//! `s2s-learner pad`: the sketch pad's command line.
//!
//! # Example
//! ```no_run
//! # fn main() -> anyhow::Result<()> {
//! use clap::Parser;
//! #[derive(Parser)]
//! struct Cli {
//!     #[command(flatten)]
//!     pad: s2s_learner::cli::pad::PadArgs,
//! }
//! // what `s2s-learner pad --images /tmp/s2s-hil-sim --namespace s2s` does
//! let cli = Cli::parse_from(["pad", "--images", "/tmp/s2s-hil-sim", "--namespace", "s2s"]);
//! s2s_learner::cli::pad::main(cli.pad)?;
//! # Ok(()) }
//! ```
use super::args::SamplingArgs;
use crate::generator::generate::AnchorMode;
use crate::pad::preview::GenOptions;
use crate::pad::record::CollectOptions;
use crate::pad::{PadError, PadOptions};
use std::net::SocketAddr;
use std::path::PathBuf;

/// `s2s-learner pad`.
#[derive(Debug, Clone, clap::Args)]
pub struct PadArgs {
    /// Address to serve the page on. Only loopback by default; another
    /// address (e.g. `0.0.0.0:8765`) opens the pad to the network.
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub listen: SocketAddr,
    /// Folder of the camera images, `<camera>.png` per sketch view (the
    /// simulator's `--out-dir`, or where the real cameras' frames are saved).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// calibration.json (default: `<images>/calibration.json` where it exists,
    /// else the stand-in calibration).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Generator model folder (default: the shipped `learner/models/sim-reach-v1`).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Output folder: `sketch.json`, `generated.json`, `demos-NNN/`.
    #[arg(long, default_value = "runs/pad")]
    pub out: PathBuf,
    /// A sketch JSON to start with (the page's "load" reads `<out>/sketch.json`
    /// once one is saved).
    #[arg(long)]
    pub sketch: Option<PathBuf>,
    /// Generation: options of `s2s-learner generate`.
    #[command(flatten)]
    pub generation: GenArgs,
    /// Controller namespace (iceoryx2 services `<ns>/…`); without it the pad
    /// only draws and previews.
    #[arg(long)]
    pub namespace: Option<String>,
    /// Demo recording: options handed to `s2s-learner collect run`.
    #[command(flatten)]
    pub collect: PadCollectArgs,
}

/// The generation options (those of `s2s-learner generate`, same defaults).
#[derive(Debug, Clone, clap::Args)]
pub struct GenArgs {
    /// How many trajectories, how much latent noise.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Seed (libtorch's generator is seeded with it before every generation,
    /// so a sketch always gives the trajectories `generate --seed` gives).
    #[arg(long, default_value_t = 0)]
    pub seed: i64,
    /// End-point anchoring: `ends` pulls every trajectory's ends onto the
    /// sketch's triangulated start and end dots (as `generate` does); `off`
    /// keeps the generator's output.
    #[arg(long, default_value = "ends", value_parser = ["ends", "off"])]
    pub anchor: String,
    /// Fraction of the path, from each end, the anchoring blends over.
    #[arg(long, default_value_t = 0.3)]
    pub anchor_blend: f64,
}

/// Options handed to `collect run` (same names, same defaults).
#[derive(Debug, Clone, clap::Args)]
pub struct PadCollectArgs {
    /// Gripper opening held during the demo, m (`collect run --gripper`).
    #[arg(long, default_value_t = 0.0)]
    pub gripper: f64,
    /// `collect run --gripper-rule` (`hold` or `pick-place`).
    #[arg(long, default_value = "hold", value_parser = ["hold", "pick-place"])]
    pub gripper_rule: String,
    /// `collect run --settle-ticks`.
    #[arg(long, default_value_t = 15)]
    pub settle_ticks: u32,
    /// `collect run --timeout`, s.
    #[arg(long, default_value_t = 10.0)]
    pub collect_timeout: f64,
    /// `collect run --reset-timeout`, s.
    #[arg(long, default_value_t = 120.0)]
    pub reset_timeout: f64,
}

/// Runs the pad until SIGINT/SIGTERM (Ctrl-C).
pub fn main(a: PadArgs) -> Result<(), PadError> {
    crate::pad::main(PadOptions::from(&a))
}

impl From<&PadArgs> for PadOptions {
    fn from(a: &PadArgs) -> Self {
        Self {
            listen: a.listen,
            images: a.images.clone(),
            calibration: a.calibration.clone(),
            model: a.model.clone(),
            out: a.out.clone(),
            sketch: a.sketch.clone(),
            generation: (&a.generation).into(),
            namespace: a.namespace.clone(),
            collect: (&a.collect).into(),
        }
    }
}

impl From<&GenArgs> for GenOptions {
    fn from(a: &GenArgs) -> Self {
        Self {
            m: a.sampling.m,
            noise: a.sampling.noise,
            include_mean: a.sampling.include_mean,
            seed: a.seed,
            anchor: if a.anchor == "ends" {
                AnchorMode::Ends
            } else {
                AnchorMode::Off
            },
            anchor_blend: a.anchor_blend,
        }
    }
}

impl From<&PadCollectArgs> for CollectOptions {
    fn from(a: &PadCollectArgs) -> Self {
        Self {
            gripper: a.gripper,
            gripper_rule: a.gripper_rule.clone(),
            settle_ticks: a.settle_ticks,
            collect_timeout: a.collect_timeout,
            reset_timeout: a.reset_timeout,
        }
    }
}
