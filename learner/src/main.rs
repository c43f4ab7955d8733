//! `s2s-learner` binary: dataset building, training, evaluation, generation.
use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use s2s_learner::args::parse_xyz;
use s2s_learner::support::camera::Calibration;
use s2s_learner::generator::dataset::Dataset;
use s2s_learner::generator::raster::Style;
use s2s_learner::generator::train::{RunOptions, TrainConfig};
use s2s_learner::generator::traj::{self, RandomTrajConfig, Workspace};
use s2s_learner::generator::{eval, model::Generator, sketch};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "s2s-learner",
    about = "Sketch-to-Skill learner: sketch-to-3D trajectory generator"
)]
struct Cli {
    /// libtorch intra-op threads.
    #[arg(long, global = true, default_value_t = 1)]
    threads: i32,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print what libtorch this binary runs on.
    Info,
    /// Write the stand-in two-view calibration (until the simulator writes one).
    WriteCalibration {
        /// Output file.
        #[arg(long, default_value = "calibration.json")]
        out: PathBuf,
    },
    /// Build a dataset: random smooth trajectories, or windows of recorded play data.
    BuildDataset {
        /// Output dataset folder.
        #[arg(long)]
        out: PathBuf,
        /// calibration.json (default: the stand-in calibration).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Number of random trajectories (ignored with --play).
        #[arg(long, default_value_t = 1000)]
        n: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Colour-gradient sketches.
        #[arg(long)]
        gradient: bool,
        /// Keep only paths that cross themselves in a sketch view.
        #[arg(long)]
        self_crossing: bool,
        /// Shape family of the random trajectories: `free` curves, task-shaped
        /// `reach`es (home → down onto targets, approached from above), or
        /// `mixed` (1 free in 4).
        #[arg(long, value_enum, default_value = "free")]
        family: s2s_learner::generator::traj::Family,
        /// Home TCP x,y,z (m) task-shaped paths start near (default: the top
        /// of the box's centre).
        #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
        home: Option<[f64; 3]>,
        /// Workspace box min x,y,z (m), e.g. `--box-min=-0.42,-0.2,0.02`.
        #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
        box_min: Option<[f64; 3]>,
        /// Workspace box max x,y,z (m).
        #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
        box_max: Option<[f64; 3]>,
        /// Play-data CSV files (t,x,y,z) instead of random trajectories.
        #[arg(long, num_args = 1..)]
        play: Vec<PathBuf>,
        /// Play-data window, s.
        #[arg(long, default_value_t = 4.0)]
        window_s: f64,
        /// Play-data window stride, s.
        #[arg(long, default_value_t = 2.0)]
        stride_s: f64,
        /// Shortest play window path kept, m.
        #[arg(long, default_value_t = 0.05)]
        min_length: f64,
    },
    /// Train (or resume) a generator into a run folder.
    Train {
        /// Run folder (checkpoints, metrics.csv, model/).
        #[arg(long)]
        out: PathBuf,
        /// Dataset folder (required unless --resume).
        #[arg(long)]
        dataset: Option<PathBuf>,
        /// Resume from the run folder's latest checkpoint.
        #[arg(long)]
        resume: bool,
        /// Epochs (paper: 200).
        #[arg(long)]
        epochs: Option<usize>,
        /// Batch size.
        #[arg(long, default_value_t = 128)]
        batch: usize,
        /// Adam learning rate.
        #[arg(long, default_value_t = 1e-3)]
        lr: f64,
        /// KL weight.
        #[arg(long, default_value_t = 1e-4)]
        kl_weight: f64,
        /// Train the "without VAE" ablation (same encoder, no decoder/KL).
        #[arg(long)]
        no_vae: bool,
        /// Encoder conv widths a,b,c,d (decoder mirrors them).
        #[arg(long, value_parser = s2s_learner::generator::model::parse_widths, default_value = "32,64,128,256")]
        widths: [i64; 4],
        /// CoordConv: append normalised x/y coordinate channels to the encoder input.
        #[arg(long)]
        coordconv: bool,
        /// Redraw every sketch's stroke and dots at the default sizes before
        /// encoding (training and use; recorded in model.json).
        #[arg(long)]
        normalize_sketches: bool,
        /// Fraction of each view's batch images the decoder reconstructs per
        /// step (augmentation-(a) images always).
        #[arg(long, default_value_t = 1.0)]
        recon_frac: f64,
        /// Stop after this many training seconds (writes model/ anyway; for
        /// equal-compute A/B runs).
        #[arg(long)]
        max_train_seconds: Option<f64>,
        /// Validation fraction (the dataset's last samples).
        #[arg(long, default_value_t = 0.2)]
        val_frac: f64,
        /// Probability of the paired augmentation per sample.
        #[arg(long, default_value_t = 0.5)]
        paired_aug_p: f64,
        /// Image-only augmentation images per step, fraction of the batch.
        #[arg(long, default_value_t = 0.5)]
        image_aug_frac: f64,
        /// Checkpoint every N steps.
        #[arg(long, default_value_t = 50)]
        ckpt_every: usize,
        /// Validate every N steps.
        #[arg(long, default_value_t = 100)]
        eval_every: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Learning-rate schedule: linear warm-up steps, then (with --cosine)
        /// cosine decay to lr·--lr-min-frac; the authors' extra loss weights.
        #[command(flatten)]
        sched: Sched,
    },
    /// Evaluate a model: synthetic and hand-drawn-like errors, timing; JSON report.
    Evaluate {
        /// Model folder (model.json + model.safetensors).
        #[arg(long)]
        model: PathBuf,
        /// Dataset folder.
        #[arg(long)]
        dataset: PathBuf,
        /// Which samples: the validation split (last --val-frac) or all.
        #[arg(long, default_value = "val")]
        split: String,
        /// Validation fraction used for --split val.
        #[arg(long, default_value_t = 0.2)]
        val_frac: f64,
        /// Seed of the hand-drawn-like deformations.
        #[arg(long, default_value_t = 123)]
        seed: u64,
        /// Write the report here (JSON).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write PNG plots into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Sketch normalisation before encoding: as the model was trained
        /// (`model`), or forced `on`/`off` (to measure what it does).
        #[arg(long, default_value = "model")]
        normalize_sketches: String,
    },
    /// Generate m trajectories for one sketch pair (JSON polylines or two PNGs).
    Generate {
        /// Model folder.
        #[arg(long)]
        model: PathBuf,
        /// calibration.json (default: the stand-in calibration).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Sketch JSON file (per-view polylines).
        #[arg(long, conflicts_with = "png")]
        sketch: Option<PathBuf>,
        /// Two PNG sketches, views 0 and 1.
        #[arg(long, num_args = 2)]
        png: Vec<PathBuf>,
        /// Trajectories per sketch pair.
        #[arg(long, default_value_t = 3)]
        m: i64,
        /// Latent noise scale (in units of the posterior σ).
        #[arg(long, default_value_t = 1.0)]
        noise: f64,
        /// Make trajectory 0 the noise-free mean.
        #[arg(long)]
        include_mean: bool,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: i64,
        /// End-point anchoring: `ends` triangulates the sketch's start and
        /// end dots (JSON sketches) and pulls every trajectory's ends onto
        /// them; `off` keeps the generator's output as it is (the paper).
        #[arg(long, value_enum, default_value = "ends")]
        anchor: AnchorMode,
        /// Fraction of the path, from each end, the anchoring blends over.
        #[arg(long, default_value_t = 0.3)]
        anchor_blend: f64,
        /// Output JSON.
        #[arg(long)]
        out: PathBuf,
    },
    /// Demo collection: execute generated trajectories through the controller and record them.
    Collect(s2s_learner::demo::CollectArgs),
    /// Behaviour cloning on demos: train π_IL, evaluate a policy through the controller.
    Bc(s2s_learner::rl::run::BcArgs),
    /// IBRL (TD3 + π_IL + discriminator reward) online through the controller.
    Rl(s2s_learner::rl::run::RlArgs),
    /// The sketch pad: draw on the two camera views in a browser, preview the
    /// trajectories, record the demos (serves on 127.0.0.1:8765).
    Pad(s2s_learner::pad::PadArgs),
    /// Export the generator as TorchScript (inputs a, b [1,3,64,64], eps [m,64]).
    Export {
        /// Model folder.
        #[arg(long)]
        model: PathBuf,
        /// Output .pt file.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(clap::Args)]
struct Sched {
    /// Linear learning-rate warm-up steps.
    #[arg(long, default_value_t = 0)]
    warmup_steps: usize,
    /// Cosine learning-rate decay after the warm-up.
    #[arg(long)]
    cosine: bool,
    /// Final cosine learning rate as a fraction of --lr.
    #[arg(long, default_value_t = 0.01)]
    lr_min_frac: f64,
    /// Fraction of the run (its last steps) the cosine decay spans.
    #[arg(long, default_value_t = 1.0)]
    decay_frac: f64,
    /// Weight of the authors' control-point MSE term (0: off).
    #[arg(long, default_value_t = 0.0)]
    cp_weight: f64,
    /// Weight of the authors' Euclidean trajectory distance term (0: off).
    #[arg(long, default_value_t = 0.0)]
    eucl_weight: f64,
    /// Weight of the sketch reconstruction term (1: the loss).
    #[arg(long, default_value_t = 1.0)]
    recon_weight: f64,
}

fn load_cal(p: &Option<PathBuf>) -> anyhow::Result<Calibration> {
    Ok(match p {
        Some(p) => Calibration::load(p)?,
        None => Calibration::default_ur3e(),
    })
}

fn main() -> anyhow::Result<()> {
    let refused = s2s_learner::support::heap::tune_for_tensors();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if !refused.is_empty() {
        tracing::debug!(
            ?refused,
            "the allocator refused these settings (see heap.rs)"
        );
    }
    let cli = Cli::parse();
    tch::set_num_threads(cli.threads);
    match cli.cmd {
        Cmd::Info => {
            let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
            println!(
                "libtorch ok: device {:?}, cuda available {}, sum {}",
                s2s_learner::default_device(),
                tch::Cuda::is_available(),
                t.sum(tch::Kind::Float).double_value(&[])
            );
        }
        Cmd::WriteCalibration { out } => {
            Calibration::default_ur3e().save(&out)?;
            println!("wrote {}", out.display());
        }
        Cmd::BuildDataset {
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
        } => {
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
                    family,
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
        }
        Cmd::Train {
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
        } => {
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
            let o = s2s_learner::generator::train::train(&out, cfg, &opts)?;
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
        }
        Cmd::Evaluate {
            model,
            dataset,
            split,
            val_frac,
            seed,
            out,
            plots,
            normalize_sketches,
        } => {
            let (_vs, mut g) = Generator::load(&model)?;
            match normalize_sketches.as_str() {
                "model" => {}
                "on" => g.cfg.normalize_sketches = true,
                "off" => g.cfg.normalize_sketches = false,
                other => bail!("--normalize-sketches {other}: use model, on or off"),
            }
            let ds = Dataset::load(&dataset)?;
            let idx: Vec<usize> = match split.as_str() {
                "val" => s2s_learner::generator::train::split(ds.len(), val_frac).1,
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
        }
        Cmd::Generate {
            model,
            calibration,
            sketch,
            png,
            m,
            noise,
            include_mean,
            seed,
            anchor,
            anchor_blend,
            out,
        } => {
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
            if !(anchor_blend > 0.0 && anchor_blend <= 0.5) {
                bail!("--anchor-blend {anchor_blend}: must lie in (0, 0.5]");
            }
            let mut dots: Option<[Vec<[f64; 2]>; 2]> = None;
            let imgs = match (sketch, png.as_slice()) {
                (Some(s), _) => {
                    let f = sketch::SketchFile::load(&s)?;
                    let pair = f.validate(&cal)?;
                    dots = Some(pair.image_px.clone());
                    if pair.gradient != g.cfg.gradient {
                        bail!(
                            "the sketch asks for gradient={} but the model was trained on gradient={}",
                            pair.gradient,
                            g.cfg.gradient
                        );
                    }
                    pair.rasterize(&Style::with_gradient(g.cfg.gradient))
                }
                (None, [a, b]) => sketch::load_png_pair([a, b], &cal)?,
                _ => bail!("give --sketch FILE or --png VIEW0 VIEW1"),
            };
            tch::manual_seed(seed);
            let mut file = eval::generate_file(&g, &imgs, m, noise, include_mean);
            match (anchor, &dots) {
                (AnchorMode::Off, _) => {}
                (AnchorMode::Ends, None) => println!(
                    "end-point anchoring needs the dots of a JSON sketch; PNG sketches are generated unanchored"
                ),
                (AnchorMode::Ends, Some([a, b])) => {
                    let info = s2s_learner::generator::anchor::anchor_all(
                        &cal,
                        [a, b],
                        &mut file.trajectories,
                        anchor_blend,
                    )
                    .map_err(|e| anyhow::anyhow!("end-point anchoring: {e}"))?;
                    let p = |t: &s2s_learner::generator::anchor::Triangulated| {
                        format!(
                            "({:.4}, {:.4}, {:.4}) m, views agree to {:.1} px",
                            t.point[0], t.point[1], t.point[2], t.reproj_px
                        )
                    };
                    println!("anchored: start {}; end {}", p(&info.start), p(&info.end));
                    file.anchor = Some(info);
                }
            }
            file.save(&out)?;
            println!("wrote {} trajectories to {}", m, out.display());
        }
        Cmd::Collect(a) => s2s_learner::demo::main(a)?,
        Cmd::Bc(a) => s2s_learner::rl::run::bc_main(a)?,
        Cmd::Rl(a) => s2s_learner::rl::run::rl_main(a)?,
        Cmd::Pad(a) => s2s_learner::pad::main(a)?,
        Cmd::Export { model, out } => {
            let (mut vs, g) = Generator::load(&model)?;
            g.export_torchscript(&mut vs, &out)?;
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

/// `generate --anchor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum AnchorMode {
    /// The generator's trajectories as they are.
    Off,
    /// Start and end pulled onto the triangulated dots.
    Ends,
}
