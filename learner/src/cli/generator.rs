//! The generator's subcommands: `write-calibration`, `build-dataset`,
//! `train`, `evaluate`, `generate`, `export`.
use super::args::{FamilyArg, SamplingArgs, parse_xyz};
use crate::formats::generated::Triangulated;
use crate::formats::sketch::SketchFile;
use crate::generator::dataset::Dataset;
use crate::generator::generate::{self, GenerateOptions, SketchInput};
use crate::generator::raster::Style;
use crate::generator::train::{RunOptions, TrainConfig};
use crate::generator::traj::{self, RandomTrajConfig, Workspace};
use crate::generator::{eval, model::Generator, sketch};
use crate::support::camera::Calibration;
use anyhow::{Context, bail};
use std::path::PathBuf;

/// `s2s-learner build-dataset`.
#[derive(clap::Args)]
pub struct BuildDatasetArgs {
    /// Output dataset folder.
    #[arg(long)]
    pub out: PathBuf,
    /// calibration.json (default: the stand-in calibration).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Number of random trajectories (ignored with --play).
    #[arg(long, default_value_t = 1000)]
    pub n: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Colour-gradient sketches.
    #[arg(long)]
    pub gradient: bool,
    /// Keep only paths that cross themselves in a sketch view.
    #[arg(long)]
    pub self_crossing: bool,
    /// Shape family of the random trajectories: `free` curves, task-shaped
    /// `reach`es (home → down onto targets, approached from above), or
    /// `mixed` (1 free in 4).
    #[arg(long, value_enum, default_value = "free")]
    pub family: FamilyArg,
    /// Home TCP x,y,z (m) task-shaped paths start near (default: the top
    /// of the box's centre).
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    pub home: Option<[f64; 3]>,
    /// Workspace box min x,y,z (m), e.g. `--box-min=-0.42,-0.2,0.02`.
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    pub box_min: Option<[f64; 3]>,
    /// Workspace box max x,y,z (m).
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    pub box_max: Option<[f64; 3]>,
    /// Play-data CSV files (t,x,y,z) instead of random trajectories.
    #[arg(long, num_args = 1..)]
    pub play: Vec<PathBuf>,
    /// Play-data window, s.
    #[arg(long, default_value_t = 4.0)]
    pub window_s: f64,
    /// Play-data window stride, s.
    #[arg(long, default_value_t = 2.0)]
    pub stride_s: f64,
    /// Shortest play window path kept, m.
    #[arg(long, default_value_t = 0.05)]
    pub min_length: f64,
}

/// `s2s-learner train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Run folder (checkpoints, metrics.csv, model/).
    #[arg(long)]
    pub out: PathBuf,
    /// Dataset folder (required unless --resume).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Resume from the run folder's latest checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Epochs (paper: 200).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Batch size.
    #[arg(long, default_value_t = 128)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// KL weight.
    #[arg(long, default_value_t = 1e-4)]
    pub kl_weight: f64,
    /// Train the "without VAE" ablation (same encoder, no decoder/KL).
    #[arg(long)]
    pub no_vae: bool,
    /// Encoder conv widths a,b,c,d (decoder mirrors them).
    #[arg(long, value_parser = crate::generator::model::parse_widths, default_value = "32,64,128,256")]
    pub widths: [i64; 4],
    /// CoordConv: append normalised x/y coordinate channels to the encoder input.
    #[arg(long)]
    pub coordconv: bool,
    /// Redraw every sketch's stroke and dots at the default sizes before
    /// encoding (training and use; recorded in model.json).
    #[arg(long)]
    pub normalize_sketches: bool,
    /// Fraction of each view's batch images the decoder reconstructs per
    /// step (augmentation-(a) images always).
    #[arg(long, default_value_t = 1.0)]
    pub recon_frac: f64,
    /// Stop after this many training seconds (writes model/ anyway; for
    /// equal-compute A/B runs).
    #[arg(long)]
    pub max_train_seconds: Option<f64>,
    /// Validation fraction (the dataset's last samples).
    #[arg(long, default_value_t = 0.2)]
    pub val_frac: f64,
    /// Probability of the paired augmentation per sample.
    #[arg(long, default_value_t = 0.5)]
    pub paired_aug_p: f64,
    /// Image-only augmentation images per step, fraction of the batch.
    #[arg(long, default_value_t = 0.5)]
    pub image_aug_frac: f64,
    /// Checkpoint every N steps.
    #[arg(long, default_value_t = 50)]
    pub ckpt_every: usize,
    /// Validate every N steps.
    #[arg(long, default_value_t = 100)]
    pub eval_every: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Learning-rate schedule: linear warm-up steps, then (with --cosine)
    /// cosine decay to lr·--lr-min-frac; the authors' extra loss weights.
    #[command(flatten)]
    pub sched: Sched,
}

/// `s2s-learner evaluate`.
#[derive(clap::Args)]
pub struct EvaluateArgs {
    /// Model folder (model.json + model.safetensors).
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Which samples: the validation split (last --val-frac) or all.
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Validation fraction used for --split val.
    #[arg(long, default_value_t = 0.2)]
    pub val_frac: f64,
    /// Seed of the hand-drawn-like deformations.
    #[arg(long, default_value_t = 123)]
    pub seed: u64,
    /// Write the report here (JSON).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write PNG plots into this folder.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// Sketch normalisation before encoding: as the model was trained
    /// (`model`), or forced `on`/`off` (to measure what it does).
    #[arg(long, default_value = "model")]
    pub normalize_sketches: String,
}

/// `s2s-learner generate`.
#[derive(clap::Args)]
pub struct GenerateArgs {
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// calibration.json (default: the stand-in calibration).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Sketch JSON file (per-view polylines).
    #[arg(long, conflicts_with = "png")]
    pub sketch: Option<PathBuf>,
    /// Two PNG sketches, views 0 and 1.
    #[arg(long, num_args = 2)]
    pub png: Vec<PathBuf>,
    /// How many trajectories, how much latent noise.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: i64,
    /// End-point anchoring: `ends` triangulates the sketch's start and
    /// end dots (JSON sketches) and pulls every trajectory's ends onto
    /// them; `off` keeps the generator's output as it is (the paper).
    #[arg(long, value_enum, default_value = "ends")]
    pub anchor: AnchorMode,
    /// Fraction of the path, from each end, the anchoring blends over.
    #[arg(long, default_value_t = 0.3)]
    pub anchor_blend: f64,
    /// Output JSON.
    #[arg(long)]
    pub out: PathBuf,
}

/// `s2s-learner export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// Output .pt file.
    #[arg(long)]
    pub out: PathBuf,
}

/// `s2s-learner write-calibration`.
#[derive(clap::Args)]
pub struct WriteCalibrationArgs {
    /// Output file.
    #[arg(long, default_value = "calibration.json")]
    pub out: PathBuf,
}

#[derive(clap::Args)]
/// The learning-rate schedule and the authors' extra loss weights.
pub struct Sched {
    /// Linear learning-rate warm-up steps.
    #[arg(long, default_value_t = 0)]
    pub warmup_steps: usize,
    /// Cosine learning-rate decay after the warm-up.
    #[arg(long)]
    pub cosine: bool,
    /// Final cosine learning rate as a fraction of --lr.
    #[arg(long, default_value_t = 0.01)]
    pub lr_min_frac: f64,
    /// Fraction of the run (its last steps) the cosine decay spans.
    #[arg(long, default_value_t = 1.0)]
    pub decay_frac: f64,
    /// Weight of the authors' control-point MSE term (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub cp_weight: f64,
    /// Weight of the authors' Euclidean trajectory distance term (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub eucl_weight: f64,
    /// Weight of the sketch reconstruction term (1: the loss).
    #[arg(long, default_value_t = 1.0)]
    pub recon_weight: f64,
}

/// `generate --anchor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AnchorMode {
    /// The generator's trajectories as they are.
    Off,
    /// Start and end pulled onto the triangulated dots.
    Ends,
}

fn load_cal(p: &Option<PathBuf>) -> anyhow::Result<Calibration> {
    Ok(match p {
        Some(p) => Calibration::load(p)?,
        None => Calibration::default_ur3e(),
    })
}

/// Runs `s2s-learner write-calibration`.
pub fn write_calibration(a: WriteCalibrationArgs) -> anyhow::Result<()> {
    let WriteCalibrationArgs { out } = a;
    Calibration::default_ur3e().save(&out)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// Runs `s2s-learner build-dataset`.
pub fn build_dataset(a: BuildDatasetArgs) -> anyhow::Result<()> {
    let BuildDatasetArgs {
        out,
        calibration,
        n,
        seed,
        gradient,
        self_crossing,
        family,
        home,
        box_min,
        box_max,
        play,
        window_s,
        stride_s,
        min_length,
    } = a;
    let cal = load_cal(&calibration)?;
    let mut ws = Workspace::default();
    if let Some(v) = box_min {
        ws.min = v;
    }
    if let Some(v) = box_max {
        ws.max = v;
    }
    ws.validate()?;
    let style = Style::with_gradient(gradient);
    let ds = if play.is_empty() {
        let cfg = RandomTrajConfig {
            workspace: ws,
            self_crossing,
            min_cp: if self_crossing { 6 } else { 4 },
            max_cp: if self_crossing { 8 } else { 7 },
            family: family.into(),
            home,
            ..Default::default()
        };
        Dataset::random(n, &cfg, &cal, style, seed)?
    } else {
        let recs = play
            .iter()
            .map(|p| traj::read_play_csv(p))
            .collect::<Result<Vec<_>, _>>()?;
        Dataset::from_play(&recs, window_s, stride_s, min_length, ws, &cal, style)?
    };
    if ds.is_empty() {
        bail!("no trajectories: nothing to write");
    }
    ds.save(&out)?;
    println!("wrote {} samples to {}", ds.len(), out.display());
    Ok(())
}

/// Runs `s2s-learner train`.
pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    let TrainArgs {
        out,
        dataset,
        resume,
        epochs,
        batch,
        lr,
        kl_weight,
        no_vae,
        widths,
        coordconv,
        normalize_sketches,
        recon_frac,
        max_train_seconds,
        val_frac,
        paired_aug_p,
        image_aug_frac,
        ckpt_every,
        eval_every,
        seed,
        quiet,
        sched,
    } = a;
    let cfg = if resume {
        None
    } else {
        Some(TrainConfig {
            dataset: dataset.context("--dataset is required for a new run")?,
            val_frac,
            epochs: epochs.unwrap_or(200),
            batch,
            lr,
            kl_weight,
            paired_aug_p,
            image_aug_frac,
            ckpt_every,
            eval_every,
            seed,
            vae: !no_vae,
            warmup_steps: sched.warmup_steps,
            cosine: sched.cosine,
            lr_min_frac: sched.lr_min_frac,
            decay_frac: sched.decay_frac,
            cp_weight: sched.cp_weight,
            eucl_weight: sched.eucl_weight,
            recon_weight: sched.recon_weight,
            widths,
            coordconv,
            normalize_sketches,
            recon_frac,
        })
    };
    let opts = RunOptions {
        resume,
        stop_at_step: None,
        progress: !quiet,
        epochs: if resume { epochs } else { None },
        max_train_seconds,
    };
    let o = crate::generator::train::train(&out, cfg, &opts)?;
    println!(
        "{} steps of {} done; {:.1} training samples/s this session; {}",
        o.state.step,
        o.total_steps,
        o.samples_per_s,
        match o.val {
            Some(v) => format!("val mean {:.2} mm, max {:.1} mm", v.mean_mm, v.max_mm),
            None => "no validation".into(),
        }
    );
    Ok(())
}

/// Runs `s2s-learner evaluate`.
pub fn evaluate(a: EvaluateArgs) -> anyhow::Result<()> {
    let EvaluateArgs {
        model,
        dataset,
        split,
        val_frac,
        seed,
        out,
        plots,
        normalize_sketches,
    } = a;
    let (_vs, mut g) = Generator::load(&model)?;
    match normalize_sketches.as_str() {
        "model" => {}
        "on" => g.cfg.normalize_sketches = true,
        "off" => g.cfg.normalize_sketches = false,
        other => bail!("--normalize-sketches {other}: use model, on or off"),
    }
    let ds = Dataset::load(&dataset)?;
    let idx: Vec<usize> = match split.as_str() {
        "val" => crate::generator::train::split(ds.len(), val_frac).1,
        "all" => (0..ds.len()).collect(),
        other => bail!("--split {other}: use val or all"),
    };
    if idx.is_empty() {
        bail!("no samples to evaluate");
    }
    let rep = eval::evaluate(&g, &ds, &idx, seed);
    let text = serde_json::to_string_pretty(&rep)?;
    println!("{text}");
    if let Some(o) = out {
        std::fs::write(&o, &text).with_context(|| o.display().to_string())?;
    }
    if let Some(dir) = plots {
        eval::plots(&g, &ds, &idx, &dir, seed)?;
        println!("plots in {}", dir.display());
    }
    Ok(())
}

/// Runs `s2s-learner generate`.
pub fn generate(a: GenerateArgs) -> anyhow::Result<()> {
    let GenerateArgs {
        model,
        calibration,
        sketch,
        png,
        sampling:
            SamplingArgs {
                m,
                noise,
                include_mean,
            },
        seed,
        anchor,
        anchor_blend,
        out,
    } = a;
    let cal = load_cal(&calibration)?;
    let (_vs, g) = Generator::load(&model)?;
    let cal_name = calibration
        .as_ref()
        .map_or("the stand-in calibration".to_string(), |p| {
            p.display().to_string()
        });
    g.cfg
        .check_calibration(&cal, &cal_name)
        .with_context(|| format!("model {}", model.display()))?;
    let opts = GenerateOptions {
        m,
        noise,
        include_mean,
        seed,
        anchor: match anchor {
            AnchorMode::Off => generate::AnchorMode::Off,
            AnchorMode::Ends => generate::AnchorMode::Ends,
        },
        anchor_blend,
    };
    opts.check()?;
    let sketch_file;
    let imgs;
    let input = match (sketch, png.as_slice()) {
        (Some(s), _) => {
            sketch_file = SketchFile::load(&s)?;
            SketchInput::Json(&sketch_file)
        }
        (None, [a, b]) => {
            imgs = sketch::load_png_pair([a, b], &cal)?;
            SketchInput::Images(&imgs)
        }
        _ => bail!("give --sketch FILE or --png VIEW0 VIEW1"),
    };
    let generated = generate::generate(&g, &cal, input, &opts)?;
    let file = generated.file;
    match (anchor, &file.anchor) {
        (AnchorMode::Ends, None) => println!(
            "end-point anchoring needs the dots of a JSON sketch; PNG sketches are generated unanchored"
        ),
        (AnchorMode::Ends, Some(info)) => {
            let p = |t: &Triangulated| {
                format!(
                    "({:.4}, {:.4}, {:.4}) m, views agree to {:.1} px",
                    t.point[0], t.point[1], t.point[2], t.reproj_px
                )
            };
            println!("anchored: start {}; end {}", p(&info.start), p(&info.end));
        }
        (AnchorMode::Off, _) => {}
    }
    file.save(&out)?;
    println!("wrote {} trajectories to {}", m, out.display());
    Ok(())
}

/// Runs `s2s-learner export`.
pub fn export(a: ExportArgs) -> anyhow::Result<()> {
    let ExportArgs { model, out } = a;
    let (mut vs, g) = Generator::load(&model)?;
    g.export_torchscript(&mut vs, &out)?;
    println!("wrote {}", out.display());
    Ok(())
}
