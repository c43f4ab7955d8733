//! `s2s-learner collect …`: the demo-collection subcommands' arguments and
//! dispatch.
use super::args::GripperRuleArg;
use crate::client::Waits;
use crate::demo::record::RecordOptions;
use crate::demo::report::ReportOptions;
use crate::demo::sketch::SketchOptions;
use crate::demo::{Outcome, Result, record, report, sketch};
use std::path::PathBuf;

/// `s2s-learner collect …`.
#[derive(Debug, clap::Args)]
pub struct CollectArgs {
    /// What to do.
    #[command(subcommand)]
    pub cmd: CollectCmd,
}

/// The collect subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum CollectCmd {
    /// Execute generated trajectories through a running controller and record demos.
    Run(RunArgs),
    /// Scripted sketch pair for an unattended demo (nobody draws).
    Sketch(SketchArgs),
    /// Summarise demo files and plot generated vs executed paths.
    Report(ReportArgs),
}

/// `collect run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Controller namespace (iceoryx2 services `<ns>/…`).
    #[arg(long)]
    pub namespace: String,
    /// Generated-trajectory JSON (`generate --out`).
    #[arg(long)]
    pub trajectories: PathBuf,
    /// Output folder: `demo-NNN.jsonl` per trajectory, `collect.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Gripper opening held during the demo, m (button/toast press: 0, closed);
    /// with `--gripper-rule pick-place`, the opening while the gripper is open.
    #[arg(long, default_value_t = 0.0)]
    pub gripper: f64,
    /// When the gripper moves during a demo (FORMATS.md, "gripper rule"):
    /// `hold` keeps `--gripper`; `pick-place` opens it, closes it at the
    /// path's first low point (held there `--grip-ticks` ticks while the
    /// fingers close) and opens it again at the end.
    #[arg(long, value_enum, default_value = "hold")]
    pub gripper_rule: GripperRuleArg,
    /// Ticks the pick-place rule waits at the grasp point.
    #[arg(long, default_value_t = 8)]
    pub grip_ticks: usize,
    /// Waypoint spacing, m per tick (default and maximum: 0.9 × the
    /// controller's step_max).
    #[arg(long)]
    pub max_step: Option<f64>,
    /// Ticks to hold the last waypoint before the demo counts as complete.
    #[arg(long, default_value_t = 15)]
    pub settle_ticks: u32,
    /// Wall seconds to wait for the controller's status or next observation.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Wall seconds an episode reset (home + scene reset) may take.
    #[arg(long, default_value_t = 120.0)]
    pub reset_timeout: f64,
    /// Collect at most this many demos (default: one per trajectory).
    #[arg(long)]
    pub limit: Option<usize>,
}

/// `collect sketch`.
#[derive(Debug, Clone, clap::Args)]
pub struct SketchArgs {
    /// calibration.json of the cameras.
    #[arg(long)]
    pub calibration: PathBuf,
    /// Start of the path (the TCP at home), `x,y,z` m.
    #[arg(long, allow_hyphen_values = true)]
    pub start: String,
    /// Press point (end of the path), `x,y,z` m.
    #[arg(long, allow_hyphen_values = true)]
    pub end: String,
    /// Height above the press point the path comes down from, m.
    #[arg(long, default_value_t = 0.08)]
    pub approach: f64,
    /// Points the path visits on the way, `x,y,z` m, each reached from above
    /// and left upwards (e.g. a grasp before the place); repeatable.
    #[arg(long = "via", allow_hyphen_values = true)]
    pub via: Vec<String>,
    /// Draw like a person: pass each view's projected stroke through the
    /// hand-drawn-like family (uneven speed, tremor, a small rotation and
    /// shift; `augment::hand_drawn`) with this seed. Without it the sketch
    /// is the exact projection.
    #[arg(long)]
    pub hand_drawn_seed: Option<u64>,
    /// With --hand-drawn-seed: the person then places the end dot in the
    /// pad's magnifier, enlarged this many times (`sketch::DOT_ZOOM` is the
    /// pad's): the click lands with the family's shift and jitter divided
    /// by the zoom (`augment::placed_dot`), and the stroke's tail follows it
    /// (`sketch::move_dot`). Without it the end dot is where the drawn
    /// stroke ended. The click's draws continue the seed's random stream,
    /// so view 1's stroke is another draw of the family than without it.
    #[arg(long, requires = "hand_drawn_seed")]
    pub end_dot_zoom: Option<f64>,
    /// Output sketch JSON (user-sketch format).
    #[arg(long)]
    pub out: PathBuf,
    /// Output 3D path (generated-trajectory format, one trajectory).
    #[arg(long)]
    pub path_out: PathBuf,
    /// Folder with `<camera>.png` snapshots to draw the sketch over.
    #[arg(long)]
    pub snapshots: Option<PathBuf>,
    /// Where the overlays go (`<camera>-sketch.png`); default: --snapshots.
    #[arg(long)]
    pub overlay_dir: Option<PathBuf>,
}

/// `collect report`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// Folder of demo files (`collect run --out`).
    #[arg(long)]
    pub dir: PathBuf,
    /// Reference 3D path (e.g. `collect sketch --path-out`).
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Write a PNG plot here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Write the summary JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A `bc eval --out` file to summarise in the report.
    #[arg(long)]
    pub bc_eval: Option<PathBuf>,
    /// An `rl run --out` folder (episodes.jsonl, eval.json) to summarise.
    #[arg(long)]
    pub rl_dir: Option<PathBuf>,
    /// The sketch the demos were generated from (with `--calibration`): its
    /// end dots are triangulated, so the end error splits into the
    /// sketch's own offset from `--reference` and the demos' offset from
    /// the sketch.
    #[arg(long, requires = "calibration")]
    pub sketch: Option<PathBuf>,
    /// calibration.json of the cameras the sketch was drawn on.
    #[arg(long, requires = "sketch")]
    pub calibration: Option<PathBuf>,
}

/// Runs a `collect` subcommand.
pub fn main(args: CollectArgs) -> Result<()> {
    match args.cmd {
        CollectCmd::Run(a) => {
            let waits = Waits::new(a.timeout, a.reset_timeout)?;
            let s = record::run(
                &a.namespace,
                &a.trajectories,
                &a.out,
                waits,
                &RecordOptions::from(&a),
            )?;
            for d in &s.demos {
                println!(
                    "demo {}: {} after {} steps (episode {}, reward {})",
                    d.demo, d.outcome, d.steps, d.episode_id, d.reward
                );
            }
            println!(
                "collected {} demos ({} successful) into {}",
                s.demos.len(),
                s.demos
                    .iter()
                    .filter(|d| d.outcome == Outcome::Success)
                    .count(),
                a.out.display()
            );
            Ok(())
        }
        CollectCmd::Sketch(a) => sketch::sketch(&SketchOptions::from(&a)),
        CollectCmd::Report(a) => {
            let r = report::report(&ReportOptions::from(&a))?;
            print!("{}", r.text());
            Ok(())
        }
    }
}

impl From<&RunArgs> for RecordOptions {
    fn from(a: &RunArgs) -> Self {
        Self {
            gripper: a.gripper,
            gripper_rule: a.gripper_rule.into(),
            grip_ticks: a.grip_ticks,
            max_step: a.max_step,
            settle_ticks: a.settle_ticks,
            limit: a.limit,
        }
    }
}

impl From<&SketchArgs> for SketchOptions {
    fn from(a: &SketchArgs) -> Self {
        Self {
            calibration: a.calibration.clone(),
            start: a.start.clone(),
            end: a.end.clone(),
            approach: a.approach,
            via: a.via.clone(),
            hand_drawn_seed: a.hand_drawn_seed,
            end_dot_zoom: a.end_dot_zoom,
            out: a.out.clone(),
            path_out: a.path_out.clone(),
            snapshots: a.snapshots.clone(),
            overlay_dir: a.overlay_dir.clone(),
        }
    }
}

impl From<&ReportArgs> for ReportOptions {
    fn from(a: &ReportArgs) -> Self {
        Self {
            dir: a.dir.clone(),
            reference: a.reference.clone(),
            plot: a.plot.clone(),
            out: a.out.clone(),
            bc_eval: a.bc_eval.clone(),
            rl_dir: a.rl_dir.clone(),
            sketch: a.sketch.clone(),
            calibration: a.calibration.clone(),
        }
    }
}
