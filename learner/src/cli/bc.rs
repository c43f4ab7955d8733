//! `s2s-learner bc …`: behaviour cloning's command line.
use super::args::parse_xyz;
use crate::rl::RlError;
use crate::rl::run::{self, BcTrainOptions, ControllerOptions, print_eval};
use crate::support::error::write_json;
use std::path::PathBuf;

/// `s2s-learner bc …`.
#[derive(Debug, clap::Args)]
pub struct BcArgs {
    /// What to do.
    #[command(subcommand)]
    pub cmd: BcCmd,
}

/// The bc subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum BcCmd {
    /// Train π_IL by MSE on demo files.
    Train(BcTrainArgs),
    /// Roll a policy folder out through the controller; success rate.
    Eval(BcEvalArgs),
}

/// `bc train`.
#[derive(Debug, Clone, clap::Args)]
pub struct BcTrainArgs {
    /// Folder of demo files (`collect run --out`).
    #[arg(long)]
    pub demos: PathBuf,
    /// Output policy folder (policy.json, policy.safetensors, bc.json, bc.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Task info g, `x,y,z` m (default: mean end point of the demos' trajectories).
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    pub goal: Option<[f64; 3]>,
    /// Optimiser steps.
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Batch size.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Dropout (paper's actor: 0.5).
    #[arg(long, default_value_t = 0.5)]
    pub dropout: f64,
    /// Hidden widths.
    #[arg(long, value_delimiter = ',', default_value = "256,256")]
    pub hidden: Vec<i64>,
    /// Held-out fraction.
    #[arg(long, default_value_t = 0.2)]
    pub val_frac: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Where the controller is and how long to wait for it.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    /// Controller namespace.
    #[arg(long)]
    pub namespace: String,
    /// Wall seconds to wait for a status or the next observation.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Wall seconds an episode reset may take.
    #[arg(long, default_value_t = 120.0)]
    pub reset_timeout: f64,
    /// Learner-side episode step limit (0: only the controller's).
    #[arg(long, default_value_t = 0)]
    pub max_steps: u32,
}

/// `bc eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct BcEvalArgs {
    /// Policy folder (`bc train --out`, or `rl run`'s `actor/`).
    #[arg(long)]
    pub policy: PathBuf,
    /// The controller.
    #[command(flatten)]
    pub ctl: ControllerArgs,
    /// Episodes.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Write the result JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs a `bc` subcommand.
pub fn main(a: BcArgs) -> Result<(), RlError> {
    match a.cmd {
        BcCmd::Train(a) => {
            let (demos, rep) = run::bc_train(&BcTrainOptions::from(&a))?;
            println!(
                "BC on {} demos ({} successful), {} pairs ({} held out), goal g = ({:.4}, {:.4}, {:.4}) m",
                demos.files.len(),
                demos.successes,
                rep.train_pairs + rep.val_pairs,
                rep.val_pairs,
                demos.goal[0],
                demos.goal[1],
                demos.goal[2]
            );
            println!(
                "train MSE {:.5} (start {:.5}), val MSE {:.5}, {:.1} s; wrote {}",
                rep.train_loss,
                rep.train_loss_start,
                rep.val_loss,
                rep.seconds,
                a.out.display()
            );
            Ok(())
        }
        BcCmd::Eval(a) => {
            let r = run::bc_eval(&a.policy, &ControllerOptions::from(&a.ctl), a.episodes)?;
            print_eval(&r);
            if let Some(o) = &a.out {
                write_json(o, &r)?;
            }
            Ok(())
        }
    }
}

impl From<&BcTrainArgs> for BcTrainOptions {
    fn from(a: &BcTrainArgs) -> Self {
        Self {
            demos: a.demos.clone(),
            out: a.out.clone(),
            goal: a.goal,
            steps: a.steps,
            batch: a.batch,
            lr: a.lr,
            dropout: a.dropout,
            hidden: a.hidden.clone(),
            val_frac: a.val_frac,
            seed: a.seed,
        }
    }
}

impl From<&ControllerArgs> for ControllerOptions {
    fn from(a: &ControllerArgs) -> Self {
        Self {
            namespace: a.namespace.clone(),
            timeout: a.timeout,
            reset_timeout: a.reset_timeout,
            max_steps: a.max_steps,
        }
    }
}
