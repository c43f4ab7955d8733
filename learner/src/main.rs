//! `s2s-learner` binary.
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "s2s-learner", about = "Sketch-to-Skill learner")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print what libtorch this binary runs on.
    Info,
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().cmd {
        Cmd::Info => {
            let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
            println!(
                "libtorch ok: device {:?}, cuda available {}, sum {}",
                s2s_learner::default_device(),
                tch::Cuda::is_available(),
                t.sum(tch::Kind::Float).double_value(&[])
            );
        }
    }
    Ok(())
}
