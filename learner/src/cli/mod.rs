//! The command line of `s2s-learner`, all of it: the clap definitions of
//! every subcommand and their dispatch. Each subcommand's module turns its
//! arguments into the options of the layer that does the work and prints
//! what the work returns; nothing below this layer knows clap's structs.
//!
//! * [`generator`] — `write-calibration`, `build-dataset`, `train`,
//!   `evaluate`, `generate`, `export`.
//! * [`collect`] — `collect run|sketch|report`.
//! * [`bc`] — `bc train|eval`.
//! * [`rl`] — `rl run|plot|bench-update`.
//! * [`pad`] — `pad`.
//! * [`args`] — value parsers the subcommands share.
use clap::{Parser, Subcommand};

pub mod args;
pub mod bc;
pub mod collect;
pub mod generator;
pub mod pad;
pub mod rl;

#[derive(Parser)]
#[command(
    name = "s2s-learner",
    about = "Sketch-to-Skill learner: sketch-to-3D trajectory generator"
)]
/// `s2s-learner`: the command line.
pub struct Cli {
    /// libtorch intra-op threads.
    #[arg(long, global = true, default_value_t = 1)]
    pub threads: i32,
    /// What to do.
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// The subcommands (their docs are the help text: `[1,3,64,64]` is no link).
#[allow(rustdoc::broken_intra_doc_links)]
#[derive(Subcommand)]
pub enum Cmd {
    /// Print what libtorch this binary runs on.
    Info,
    /// Write the stand-in two-view calibration (until the simulator writes one).
    WriteCalibration(generator::WriteCalibrationArgs),
    /// Build a dataset: random smooth trajectories, or windows of recorded play data.
    BuildDataset(generator::BuildDatasetArgs),
    /// Train (or resume) a generator into a run folder.
    Train(generator::TrainArgs),
    /// Evaluate a model: synthetic and hand-drawn-like errors, timing; JSON report.
    Evaluate(generator::EvaluateArgs),
    /// Generate m trajectories for one sketch pair (JSON polylines or two PNGs).
    Generate(generator::GenerateArgs),
    /// Demo collection: execute generated trajectories through the controller and record them.
    Collect(collect::CollectArgs),
    /// Behaviour cloning on demos: train π_IL, evaluate a policy through the controller.
    Bc(bc::BcArgs),
    /// IBRL (TD3 + π_IL + discriminator reward) online through the controller.
    Rl(rl::RlArgs),
    /// The sketch pad: draw on the two camera views in a browser, preview the
    /// trajectories, record the demos (serves on 127.0.0.1:8765).
    Pad(pad::PadArgs),
    /// Export the generator as TorchScript (inputs a, b [1,3,64,64], eps [m,64]).
    Export(generator::ExportArgs),
}

/// Runs the subcommand `cli` names (libtorch's thread count already set).
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Info => {
            let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
            println!(
                "libtorch ok: device {:?}, cuda available {}, sum {}",
                crate::default_device(),
                tch::Cuda::is_available(),
                t.sum(tch::Kind::Float).double_value(&[])
            );
        }
        Cmd::WriteCalibration(a) => generator::write_calibration(a)?,
        Cmd::BuildDataset(a) => generator::build_dataset(a)?,
        Cmd::Train(a) => generator::train(a)?,
        Cmd::Evaluate(a) => generator::evaluate(a)?,
        Cmd::Generate(a) => generator::generate(a)?,
        Cmd::Collect(a) => collect::main(a)?,
        Cmd::Bc(a) => bc::main(a)?,
        Cmd::Rl(a) => rl::main(a)?,
        Cmd::Pad(a) => pad::main(a)?,
        Cmd::Export(a) => generator::export(a)?,
    }
    Ok(())
}
