//! Training: batches with both augmentation kinds, the loss, Adam
//! ([`crate::support::optim::Adam`], shared with the RL trainers), periodic
//! checkpoints and resumption after a kill.
//!
//! Run folder layout:
//! * `train.json` — the [`TrainConfig`] (written at the start; a resumed run
//!   reads it back);
//! * `ckpt-<step>/` — `model.safetensors`, `adam.safetensors` (moments
//!   `m.<var>`, `v.<var>`), `state.json` ([`TrainState`]); written to a
//!   temporary folder and renamed, then `latest` (the folder's name) is
//!   replaced atomically, so a kill at any moment leaves a usable checkpoint;
//! * `metrics.csv` — one row per validation: step, epoch, losses, errors (mm);
//! * `model/` — the final `model.json` + `model.safetensors`.
//!
//! Determinism: the batch order depends only on (seed, epoch) and the
//! augmentation randomness only on (seed, step), so a resumed run continues
//! exactly as the uninterrupted one would.
use crate::generator::augment;
use crate::generator::dataset::{Dataset, IMG_BYTES};
use crate::generator::model::{Generator, ModelConfig, images_f32_to_tensor, images_to_tensor};
use crate::generator::traj::N_TP;
use crate::support::checkpoint::{self, Checkpoint};
use crate::support::error::{LearnerError, Result, io_err, read_json, write_json};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn};

/// Training settings (`train.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainConfig {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// Fraction of the dataset (its last samples) held out for validation.
    pub val_frac: f64,
    /// Epochs.
    pub epochs: usize,
    /// Batch size.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// KL weight.
    pub kl_weight: f64,
    /// Probability that a sample of the main batch gets the paired augmentation (b).
    pub paired_aug_p: f64,
    /// Images of augmentation (a) per step, as a fraction of the batch.
    pub image_aug_frac: f64,
    /// Checkpoint every this many steps.
    pub ckpt_every: usize,
    /// Validate (metrics.csv) every this many steps (and at the end).
    pub eval_every: usize,
    /// Seed.
    pub seed: u64,
    /// Use the VAE (false: the Table I "without VAE" ablation).
    pub vae: bool,
    /// Linear learning-rate warm-up over this many steps (0: none).
    #[serde(default)]
    pub warmup_steps: usize,
    /// Cosine decay of the learning rate from `lr` to `lr · lr_min_frac`
    /// over the steps after the warm-up (false: constant `lr`).
    #[serde(default)]
    pub cosine: bool,
    /// Final learning rate of the cosine schedule, as a fraction of `lr`.
    #[serde(default = "default_lr_min_frac")]
    pub lr_min_frac: f64,
    /// Fraction of the steps (the last ones) the cosine decay spans; the
    /// learning rate is constant before it (1: decay over the whole run
    /// after the warm-up).
    #[serde(default = "default_decay_frac")]
    pub decay_frac: f64,
    /// Weight of the authors' extra control-point MSE (predicted control
    /// points vs the least-squares fit `W⁺ · ξ` of the ground truth; 0: off).
    #[serde(default)]
    pub cp_weight: f64,
    /// Weight of the authors' extra Euclidean trajectory distance (mean over
    /// points of the point distance, in units of the mean half-extent of the
    /// workspace box; 0: off).
    #[serde(default)]
    pub eucl_weight: f64,
    /// Weight of the sketch reconstruction term (1: the issue's loss).
    #[serde(default = "default_recon_weight")]
    pub recon_weight: f64,
    /// Encoder widths (decoder mirrors them; absent in older files: the
    /// issue's 32-64-128-256).
    #[serde(default = "default_widths")]
    pub widths: [i64; 4],
    /// CoordConv input channels (see [`ModelConfig::coordconv`]).
    #[serde(default)]
    pub coordconv: bool,
    /// Normalise every sketch's stroke and dots before encoding (see
    /// [`ModelConfig::normalize_sketches`]; absent in older files: false).
    #[serde(default)]
    pub normalize_sketches: bool,
    /// Fraction of each view's main-batch images the decoder reconstructs in
    /// a training step (1: all; the augmentation-(a) images are always
    /// reconstructed; KL covers every image). Saves decoder compute.
    #[serde(default = "default_recon_frac")]
    pub recon_frac: f64,
}

fn default_widths() -> [i64; 4] {
    crate::generator::model::DEFAULT_WIDTHS
}

fn default_recon_frac() -> f64 {
    1.0
}

fn default_recon_weight() -> f64 {
    1.0
}

fn default_lr_min_frac() -> f64 {
    0.01
}

fn default_decay_frac() -> f64 {
    1.0
}

impl TrainConfig {
    /// The learning rate of step `step` (0-based) of a `total`-step run.
    pub fn lr_at(&self, step: usize, total: usize) -> f64 {
        if self.warmup_steps > 0 && step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        if !self.cosine {
            return self.lr;
        }
        let decay = (self.decay_frac.clamp(0.0, 1.0) * total as f64).round() as usize;
        let start = self.warmup_steps.max(total.saturating_sub(decay));
        let span = total.saturating_sub(start).max(1) as f64;
        let x = (step.saturating_sub(start) as f64 / span).clamp(0.0, 1.0);
        let lo = self.lr * self.lr_min_frac;
        lo + 0.5 * (self.lr - lo) * (1.0 + (std::f64::consts::PI * x).cos())
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            dataset: PathBuf::new(),
            val_frac: 0.2,
            epochs: 200,
            batch: 128,
            lr: 1e-3,
            kl_weight: 1e-4,
            paired_aug_p: 0.5,
            image_aug_frac: 0.5,
            ckpt_every: 50,
            eval_every: 100,
            seed: 0,
            vae: true,
            warmup_steps: 0,
            cosine: false,
            lr_min_frac: default_lr_min_frac(),
            decay_frac: default_decay_frac(),
            cp_weight: 0.0,
            eucl_weight: 0.0,
            recon_weight: default_recon_weight(),
            widths: default_widths(),
            coordconv: false,
            normalize_sketches: false,
            recon_frac: default_recon_frac(),
        }
    }
}

/// Progress saved in each checkpoint.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimiser steps done.
    pub step: usize,
    /// Adam's step counter (equals `step`).
    pub adam_t: i64,
    /// Training samples processed (main batch, not counting augmentation (a)).
    pub samples: u64,
    /// Seconds spent in training steps, summed over sessions.
    pub train_seconds: f64,
}

pub use crate::support::optim::Adam;

/// Loss terms of one batch.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Losses {
    /// Total (what is optimised).
    pub total: f64,
    /// Sketch reconstruction MSE, summed over the two views.
    pub recon: f64,
    /// KL divergence, summed over latent dims and views, mean over samples.
    pub kl: f64,
    /// Trajectory MSE in normalised coordinates.
    pub traj: f64,
    /// Control-point MSE vs the least-squares fit of the ground truth
    /// (normalised; computed always, optimised only with `cp_weight > 0`).
    #[serde(default)]
    pub cp: f64,
    /// Mean Euclidean point distance (units of the mean half-extent;
    /// computed always, optimised only with `eucl_weight > 0`).
    #[serde(default)]
    pub eucl: f64,
}

/// Weights of the loss terms.
#[derive(Debug, Clone, Copy)]
pub struct LossWeights {
    /// KL weight.
    pub kl: f64,
    /// Control-point MSE weight.
    pub cp: f64,
    /// Euclidean distance weight.
    pub eucl: f64,
    /// Sketch reconstruction weight.
    pub recon: f64,
}

impl LossWeights {
    /// The issue's loss: recon + `kl`·KL + trajectory MSE.
    pub fn plain(kl: f64) -> Self {
        LossWeights {
            kl,
            cp: 0.0,
            eucl: 0.0,
            recon: 1.0,
        }
    }
    /// The weights of a training configuration.
    pub fn of(cfg: &TrainConfig) -> Self {
        LossWeights {
            kl: cfg.kl_weight,
            cp: cfg.cp_weight,
            eucl: cfg.eucl_weight,
            recon: cfg.recon_weight,
        }
    }
}

/// The loss: recon + w.kl·KL + trajectory MSE (+ w.cp·control-point MSE
/// + w.eucl·Euclidean distance, the authors' extra terms; each as in [`Losses`]).
pub fn loss(
    g: &Generator,
    f: &crate::generator::model::Forward,
    targets: Option<&Tensor>,
    gt_traj_n: &Tensor,
    w: LossWeights,
) -> (Tensor, Losses) {
    let kl_weight = w.kl;
    let traj = f.traj.mse_loss(gt_traj_n, tch::Reduction::Mean);
    let mut total = traj.shallow_clone();
    let cp_gt = tch::no_grad(|| g.fit_control_points(gt_traj_n));
    let cp = f.cp.mse_loss(&cp_gt, tch::Reduction::Mean);
    let eucl = g.euclidean_distance(&f.traj, gt_traj_n);
    let mut l = Losses {
        traj: traj.double_value(&[]),
        cp: cp.double_value(&[]),
        eucl: eucl.double_value(&[]),
        ..Default::default()
    };
    if w.cp > 0.0 {
        total = &total + cp * w.cp;
    }
    if w.eucl > 0.0 {
        total = &total + eucl * w.eucl;
    }
    if let (Some(lv), Some(tg)) = (&f.logvar, targets) {
        let n_img = f.mu.size()[0] as f64;
        let kl = ((lv + 1.0 - f.mu.pow_tensor_scalar(2) - lv.exp()).sum(Kind::Float) * (-0.5))
            * (2.0 / n_img);
        l.kl = kl.double_value(&[]);
        total = &total + kl * kl_weight;
        if let Some(recon) = &f.recon {
            let rec = match &f.recon_rows {
                Some(rows) => recon.mse_loss(&tg.index_select(0, rows), tch::Reduction::Mean),
                None => recon.mse_loss(tg, tch::Reduction::Mean),
            } * 2.0;
            l.recon = rec.double_value(&[]);
            total = &total + rec * w.recon;
        }
    }
    let _ = g;
    l.total = total.double_value(&[]);
    (total, l)
}

/// Validation/evaluation errors.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Errors {
    /// Samples evaluated.
    pub n: usize,
    /// Mean over samples of the mean point distance, mm.
    pub mean_mm: f64,
    /// Median over samples of the mean point distance, mm.
    pub median_mm: f64,
    /// Largest point distance over all samples, mm.
    pub max_mm: f64,
    /// Mean over samples of the per-sample largest point distance, mm.
    pub mean_max_mm: f64,
    /// Loss terms (eval mode, no augmentation).
    pub losses: Losses,
}

/// Point errors of predicted vs ground-truth trajectories `[B, N, 3]` (metres):
/// per-sample mean and max distance, mm.
pub fn point_errors_mm(pred: &Tensor, gt: &Tensor) -> Vec<(f64, f64)> {
    let d = (pred - gt)
        .square()
        .sum_dim_intlist([2i64].as_slice(), false, Kind::Float)
        .sqrt()
        * 1000.0;
    let rows: Vec<Vec<f32>> = Vec::<Vec<f32>>::try_from(&d).unwrap_or_default();
    rows.iter()
        .map(|r| {
            let mean = r.iter().map(|&v| v as f64).sum::<f64>() / r.len().max(1) as f64;
            let max = r.iter().cloned().fold(0.0f32, f32::max) as f64;
            (mean, max)
        })
        .collect()
}

/// Summarises per-sample (mean, max) errors.
pub fn summarise(per: &[(f64, f64)], losses: Losses) -> Errors {
    let n = per.len();
    let mut means: Vec<f64> = per.iter().map(|p| p.0).collect();
    means.sort_by(f64::total_cmp);
    Errors {
        n,
        mean_mm: means.iter().sum::<f64>() / n.max(1) as f64,
        median_mm: if n > 0 { means[n / 2] } else { 0.0 },
        max_mm: per.iter().map(|p| p.1).fold(0.0, f64::max),
        mean_max_mm: per.iter().map(|p| p.1).sum::<f64>() / n.max(1) as f64,
        losses,
    }
}

/// Evaluates on given images `[N,3,64,64]` ×2 against trajectories `[N,100,3]`
/// (metres), eval mode, in chunks.
pub fn evaluate_tensors(
    g: &Generator,
    a: &Tensor,
    b: &Tensor,
    gt: &Tensor,
    w: LossWeights,
) -> Errors {
    let n = a.size()[0];
    let mut per = Vec::new();
    let mut acc = Losses::default();
    let chunk = 256;
    tch::no_grad(|| {
        let mut s = 0;
        while s < n {
            let k = chunk.min(n - s);
            let (aa, bb, gg) = (a.narrow(0, s, k), b.narrow(0, s, k), gt.narrow(0, s, k));
            let f = g.forward_t(&aa, &bb, None, false);
            let tg = Tensor::cat(&[&aa, &bb], 0);
            let (_, l) = loss(g, &f, Some(&tg), &g.normalise(&gg), w);
            let w = k as f64 / n as f64;
            acc.total += l.total * w;
            acc.recon += l.recon * w;
            acc.kl += l.kl * w;
            acc.traj += l.traj * w;
            acc.cp += l.cp * w;
            acc.eucl += l.eucl * w;
            per.extend(point_errors_mm(&g.denormalise(&f.traj), &gg));
            s += k;
        }
    });
    summarise(&per, acc)
}

/// Evaluates on samples `idx` of a dataset (stored sketches, no augmentation).
/// The sketches are normalised first when the model says so.
pub fn evaluate_dataset(g: &Generator, ds: &Dataset, idx: &[usize], w: LossWeights) -> Errors {
    let (a, b, gt) = batch_tensors(&ds.normalized_if(g.cfg.normalize_sketches), idx);
    evaluate_tensors(g, &a, &b, &gt, w)
}

/// Stored images (views 0, 1) and trajectories of samples `idx`.
pub fn batch_tensors(ds: &Dataset, idx: &[usize]) -> (Tensor, Tensor, Tensor) {
    let mut ia = Vec::with_capacity(idx.len() * IMG_BYTES);
    let mut ib = Vec::with_capacity(idx.len() * IMG_BYTES);
    let mut tr = Vec::with_capacity(idx.len() * N_TP * 3);
    for &i in idx {
        ia.extend_from_slice(ds.image(i, 0));
        ib.extend_from_slice(ds.image(i, 1));
        tr.extend_from_slice(&ds.traj[i * N_TP * 3..(i + 1) * N_TP * 3]);
    }
    let n = idx.len();
    (
        images_to_tensor(&ia, n),
        images_to_tensor(&ib, n),
        Tensor::from_slice(&tr).view([n as i64, N_TP as i64, 3]),
    )
}

/// Train/validation split: the last `val_frac` of the samples are validation.
pub fn split(n: usize, val_frac: f64) -> (Vec<usize>, Vec<usize>) {
    let n_val = ((n as f64) * val_frac).round() as usize;
    let n_train = n - n_val.min(n);
    ((0..n_train).collect(), (n_train..n).collect())
}

/// A training batch built with augmentation.
struct Batch {
    a: Tensor,
    b: Tensor,
    extra: Option<Tensor>,
    targets: Tensor,
    gt: Tensor,
}

fn make_batch(
    ds: &Dataset,
    idx: &[usize],
    train_idx: &[usize],
    cfg: &TrainConfig,
    rng: &mut impl Rng,
) -> Batch {
    let n = idx.len();
    let style = ds.meta.style;
    let mut ia = vec![0f32; n * IMG_BYTES];
    let mut ib = vec![0f32; n * IMG_BYTES];
    let mut ca = vec![0f32; n * IMG_BYTES];
    let mut cb = vec![0f32; n * IMG_BYTES];
    let mut tr = Vec::with_capacity(n * N_TP * 3);
    for (j, &i) in idx.iter().enumerate() {
        let o = j * IMG_BYTES..(j + 1) * IMG_BYTES;
        let mut done = false;
        if cfg.paired_aug_p > 0.0 && rng.random_bool(cfg.paired_aug_p.min(1.0)) {
            let t = ds.trajectory(i);
            if let Some((new, imgs)) =
                augment::paired_aug(&t, &ds.calibration, &style, cfg.normalize_sketches, rng)
            {
                ia[o.clone()].copy_from_slice(&imgs[0]);
                ib[o.clone()].copy_from_slice(&imgs[1]);
                tr.extend(new.iter().flat_map(|p| p.map(|v| v as f32)));
                done = true;
            }
        }
        if !done {
            for (k, &v) in ds.image(i, 0).iter().enumerate() {
                ia[o.start + k] = v as f32 / 255.0;
            }
            for (k, &v) in ds.image(i, 1).iter().enumerate() {
                ib[o.start + k] = v as f32 / 255.0;
            }
            tr.extend_from_slice(&ds.traj[i * N_TP * 3..(i + 1) * N_TP * 3]);
        }
        // reconstruction targets: the (possibly noisy) inputs; the clean
        // rendering would need a second rasterisation — the noise is small
        ca[o.clone()].copy_from_slice(&ia[o.clone()]);
        cb[o.clone()].copy_from_slice(&ib[o]);
    }
    let a = images_f32_to_tensor(&ia, n);
    let b = images_f32_to_tensor(&ib, n);
    let mut targets = vec![images_f32_to_tensor(&ca, n), images_f32_to_tensor(&cb, n)];
    let n_extra = if cfg.vae {
        (cfg.batch as f64 * cfg.image_aug_frac).round() as usize
    } else {
        0
    };
    let extra = (n_extra > 0).then(|| {
        let mut inp = Vec::with_capacity(n_extra * IMG_BYTES);
        let mut tgt = Vec::with_capacity(n_extra * IMG_BYTES);
        for _ in 0..n_extra {
            let i = train_idx[rng.random_range(0..train_idx.len())];
            let v = rng.random_range(0..2);
            let (x, y) =
                augment::image_aug(&ds.polyline(i, v), &style, cfg.normalize_sketches, rng);
            inp.extend(x);
            tgt.extend(y);
        }
        targets.push(images_f32_to_tensor(&tgt, n_extra));
        images_f32_to_tensor(&inp, n_extra)
    });
    Batch {
        a,
        b,
        extra,
        targets: Tensor::cat(&targets, 0),
        gt: Tensor::from_slice(&tr).view([n as i64, N_TP as i64, 3]),
    }
}

fn permutation(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ (0xA5A5_0000 + epoch as u64));
    p.shuffle(&mut rng);
    p
}

fn step_rng(seed: u64, step: usize) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step as u64)
}

/// Options of one training session (not saved).
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Resume from the run folder's latest checkpoint.
    pub resume: bool,
    /// Stop (after checkpointing) once this many steps are done — used by
    /// tests to simulate an interrupted run.
    pub stop_at_step: Option<usize>,
    /// Show a progress bar.
    pub progress: bool,
    /// Override the epoch count of a resumed run.
    pub epochs: Option<usize>,
    /// Stop (after a validation, a checkpoint and writing `model/`) once
    /// this many training seconds (summed over sessions) are spent — for
    /// equal-compute A/B runs; the learning-rate schedule still refers to
    /// the full step count.
    pub max_train_seconds: Option<f64>,
}

/// What a training session ended with.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// Progress at the end.
    pub state: TrainState,
    /// Total steps of the schedule.
    pub total_steps: usize,
    /// Last validation errors.
    pub val: Option<Errors>,
    /// Training samples per second over this session.
    pub samples_per_s: f64,
}

fn ckpt_dir(out: &Path, step: usize) -> PathBuf {
    out.join(format!("ckpt-{step:07}"))
}

/// Writes a checkpoint by the crash-safe protocol
/// ([`crate::support::checkpoint`]): `ckpt-<step>/`, then `latest`; the two
/// newest checkpoints stay.
fn save_checkpoint(out: &Path, vs: &nn::VarStore, adam: &Adam, state: &TrainState) -> Result<()> {
    let dst = ckpt_dir(out, state.step);
    let name = dst
        .file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .to_string();
    let c = Checkpoint {
        out,
        name: &name,
        tmp: &format!(".tmp-ckpt-{:07}", state.step),
        latest: "latest",
        latest_tmp: ".latest.tmp",
        latest_text: &name,
        keep: 2,
    };
    checkpoint::write(&c, |tmp| -> Result<()> {
        vs.save(tmp.join("model.safetensors"))?;
        adam.save(&tmp.join("adam.safetensors"))?;
        write_json(&tmp.join("state.json"), state)
    })
}

/// The latest checkpoint folder of a run, if any.
pub fn latest_checkpoint(out: &Path) -> Option<PathBuf> {
    let name = std::fs::read_to_string(out.join("latest")).ok()?;
    let p = out.join(name.trim());
    p.join("state.json").exists().then_some(p)
}

fn append_metrics(
    path: &Path,
    lr: f64,
    epoch: usize,
    state: &TrainState,
    train: &Losses,
    val: &Errors,
) -> Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io_err(path))?;
    if new {
        writeln!(f, "step,epoch,samples,train_total,train_recon,train_kl,train_traj,val_total,val_recon,val_kl,val_traj,val_mean_mm,val_max_mm,lr,train_cp,train_eucl,val_cp,val_eucl,train_s")
            .map_err(io_err(path))?;
    }
    let l = &val.losses;
    writeln!(
        f,
        "{},{},{},{:.6},{:.6},{:.4},{:.6},{:.6},{:.6},{:.4},{:.6},{:.3},{:.3},{:.3e},{:.6},{:.6},{:.6},{:.6},{:.1}",
        state.step,
        epoch,
        state.samples,
        train.total,
        train.recon,
        train.kl,
        train.traj,
        l.total,
        l.recon,
        l.kl,
        l.traj,
        val.mean_mm,
        val.max_mm,
        lr,
        train.cp,
        train.eucl,
        l.cp,
        l.eucl,
        state.train_seconds
    )
    .map_err(io_err(path))
}

/// Drops metrics rows past `step` (written after the checkpoint a resumed
/// run restarts from).
fn truncate_metrics(path: &Path, step: usize) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .enumerate()
        .filter(|(i, l)| {
            *i == 0
                || l.split(',')
                    .next()
                    .and_then(|s| s.parse::<usize>().ok())
                    .is_some_and(|s| s <= step)
        })
        .map(|(_, l)| l)
        .collect();
    std::fs::write(path, kept.join("\n") + "\n").map_err(io_err(path))
}

/// Trains (or resumes) a generator into the run folder `out`.
pub fn train(out: &Path, cfg: Option<TrainConfig>, opts: &RunOptions) -> Result<TrainOutcome> {
    let cfg = run_config(out, cfg, opts)?;
    let (ds, train_idx, val_idx) = load_data(&cfg)?;
    let (mut vs, g, mut adam) = build_model(&cfg, &ds);
    let mut state = if opts.resume {
        resume(out, &mut vs, &mut adam)?
    } else {
        TrainState::default()
    };
    let spe = train_idx.len().div_ceil(cfg.batch);
    let total = cfg.epochs * spe;
    let run = Session {
        out,
        cfg: &cfg,
        ds: &ds,
        train_idx: &train_idx,
        val_idx: &val_idx,
        total,
    };
    let bar = progress_bar(opts.progress, total, state.step);
    let mut perm_epoch = usize::MAX;
    let mut perm = Vec::new();
    let mut last_val = None;
    let mut running = RunningLoss::default();
    let mut session_samples = 0u64;
    let mut session_secs = 0.0;
    while state.step < total {
        if opts.stop_at_step.is_some_and(|s| state.step >= s) {
            break;
        }
        let epoch = state.step / spe;
        if epoch != perm_epoch {
            perm = permutation(train_idx.len(), cfg.seed, epoch);
            perm_epoch = epoch;
        }
        let k = state.step % spe;
        let idx: Vec<usize> = perm[k * cfg.batch..((k + 1) * cfg.batch).min(perm.len())]
            .iter()
            .map(|&j| train_idx[j])
            .collect();
        let t0 = Instant::now();
        let l = run.step(&g, &mut adam, &idx, state.step)?;
        let dt = t0.elapsed().as_secs_f64();
        state.step += 1;
        state.adam_t = adam.t;
        state.samples += idx.len() as u64;
        state.train_seconds += dt;
        session_samples += idx.len() as u64;
        session_secs += dt;
        running.add(&l);
        bar.set_position(state.step as u64);
        bar.set_message(format!("loss {:.4} traj {:.5}", l.total, l.traj));
        let out_of_time = opts
            .max_train_seconds
            .is_some_and(|m| state.train_seconds >= m);
        let end = state.step == total
            || opts.stop_at_step.is_some_and(|s| state.step >= s)
            || out_of_time;
        if (state.step.is_multiple_of(cfg.eval_every) || state.step == total || out_of_time)
            && !val_idx.is_empty()
        {
            last_val = Some(run.validate(&g, &state, epoch, running.take_mean(), &bar)?);
        }
        if state.step.is_multiple_of(cfg.ckpt_every) || end {
            save_checkpoint(out, &vs, &adam, &state)?;
        }
        if out_of_time {
            break;
        }
    }
    bar.finish_and_clear();
    let timed_out = opts
        .max_train_seconds
        .is_some_and(|m| state.train_seconds >= m);
    if state.step >= total || timed_out {
        g.save(&vs, &out.join("model"))?;
    }
    Ok(TrainOutcome {
        samples_per_s: if session_secs > 0.0 {
            session_samples as f64 / session_secs
        } else {
            0.0
        },
        state,
        total_steps: total,
        val: last_val,
    })
}

/// The run's configuration: `train.json` written for a new run, read back
/// for a resumed one (with `opts.epochs` overriding its epochs), checked.
fn run_config(out: &Path, cfg: Option<TrainConfig>, opts: &RunOptions) -> Result<TrainConfig> {
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let cfg_path = out.join("train.json");
    let mut cfg = if opts.resume {
        read_json::<TrainConfig>(&cfg_path)?
    } else {
        let c = cfg.ok_or(LearnerError::Invalid {
            field: "config",
            msg: "a new run needs a TrainConfig".into(),
        })?;
        write_json(&cfg_path, &c)?;
        c
    };
    if let Some(e) = opts.epochs {
        cfg.epochs = e;
        write_json(&cfg_path, &cfg)?;
    }
    if cfg.batch == 0 || cfg.ckpt_every == 0 || cfg.eval_every == 0 {
        return Err(LearnerError::Invalid {
            field: "batch/ckpt_every/eval_every",
            msg: "must be positive".into(),
        });
    }
    Ok(cfg)
}

/// The dataset (sketches redrawn when the run normalises them) and its
/// training and validation indices.
fn load_data(cfg: &TrainConfig) -> Result<(Dataset, Vec<usize>, Vec<usize>)> {
    let mut ds = Dataset::load(&cfg.dataset)?;
    if cfg.normalize_sketches {
        ds.normalize_sketches();
    }
    let (train_idx, val_idx) = split(ds.len(), cfg.val_frac);
    if train_idx.is_empty() {
        return Err(LearnerError::Invalid {
            field: "dataset",
            msg: "no training samples".into(),
        });
    }
    Ok((ds, train_idx, val_idx))
}

/// The generator for `cfg` and `ds` (libtorch seeded with the run's seed
/// first) and its Adam.
fn build_model(cfg: &TrainConfig, ds: &Dataset) -> (nn::VarStore, Generator, Adam) {
    let mcfg = ModelConfig {
        vae: cfg.vae,
        widths: cfg.widths,
        coordconv: cfg.coordconv,
        normalize_sketches: cfg.normalize_sketches,
        gradient: ds.meta.style.gradient,
        workspace: ds.meta.workspace,
        calibration: Some(ds.calibration.fingerprint()),
        ..Default::default()
    };
    let vs = nn::VarStore::new(Device::Cpu);
    tch::manual_seed(cfg.seed as i64);
    let g = Generator::new(&vs, mcfg);
    let adam = Adam::new(&vs, cfg.lr);
    (vs, g, adam)
}

/// Loads the latest checkpoint of `out` into the weights and Adam, cuts
/// `metrics.csv` back to it; its state.
fn resume(out: &Path, vs: &mut nn::VarStore, adam: &mut Adam) -> Result<TrainState> {
    let ck = latest_checkpoint(out).ok_or_else(|| LearnerError::Checkpoint {
        path: out.to_path_buf(),
        msg: "no checkpoint to resume from".into(),
    })?;
    let state: TrainState = read_json(&ck.join("state.json"))?;
    vs.load(ck.join("model.safetensors"))?;
    adam.load(&ck.join("adam.safetensors"), state.adam_t)?;
    truncate_metrics(&out.join("metrics.csv"), state.step)?;
    tracing::info!("resumed from {} at step {}", ck.display(), state.step);
    Ok(state)
}

/// The progress bar (hidden without `progress`), at `step` of `total`.
fn progress_bar(progress: bool, total: usize, step: usize) -> indicatif::ProgressBar {
    if !progress {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new(total as u64);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} steps {elapsed_precise} eta {eta} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b.set_position(step as u64);
    b
}

/// The training losses since the last validation.
#[derive(Default)]
struct RunningLoss {
    sum: Losses,
    n: usize,
}

impl RunningLoss {
    fn add(&mut self, l: &Losses) {
        self.sum.total += l.total;
        self.sum.recon += l.recon;
        self.sum.kl += l.kl;
        self.sum.traj += l.traj;
        self.sum.cp += l.cp;
        self.sum.eucl += l.eucl;
        self.n += 1;
    }

    /// Their mean, and a fresh start.
    fn take_mean(&mut self) -> Losses {
        let m = self.n.max(1) as f64;
        let s = std::mem::take(self).sum;
        Losses {
            total: s.total / m,
            recon: s.recon / m,
            kl: s.kl / m,
            traj: s.traj / m,
            cp: s.cp / m,
            eucl: s.eucl / m,
        }
    }
}

/// What one training session works on.
struct Session<'a> {
    out: &'a Path,
    cfg: &'a TrainConfig,
    ds: &'a Dataset,
    train_idx: &'a [usize],
    val_idx: &'a [usize],
    /// Steps of the whole schedule.
    total: usize,
}

impl Session<'_> {
    /// One optimiser step on the samples `idx` at step `step` (its
    /// randomness depends on (seed, step) only); its losses.
    fn step(&self, g: &Generator, adam: &mut Adam, idx: &[usize], step: usize) -> Result<Losses> {
        let cfg = self.cfg;
        let mut rng = step_rng(cfg.seed, step);
        tch::manual_seed(
            (cfg.seed as i64)
                .wrapping_mul(1_000_003)
                .wrapping_add(step as i64),
        );
        let batch = make_batch(self.ds, idx, self.train_idx, cfg, &mut rng);
        adam.set_lr(cfg.lr_at(step, self.total));
        let recon_n = (cfg.recon_frac.clamp(0.0, 1.0) * idx.len() as f64).round() as i64;
        let f = g.forward_sub(&batch.a, &batch.b, batch.extra.as_ref(), true, recon_n);
        let (total_loss, l) = loss(
            g,
            &f,
            Some(&batch.targets),
            &g.normalise(&batch.gt),
            LossWeights::of(cfg),
        );
        adam.zero_grad();
        total_loss.backward();
        adam.step()?;
        Ok(l)
    }

    /// Validates, appends the row of `metrics.csv` (with `avg`, the mean
    /// training losses since the last one) and prints it.
    fn validate(
        &self,
        g: &Generator,
        state: &TrainState,
        epoch: usize,
        avg: Losses,
        bar: &indicatif::ProgressBar,
    ) -> Result<Errors> {
        let v = evaluate_dataset(g, self.ds, self.val_idx, LossWeights::of(self.cfg));
        append_metrics(
            &self.out.join("metrics.csv"),
            self.cfg.lr_at(state.step - 1, self.total),
            epoch,
            state,
            &avg,
            &v,
        )?;
        bar.println(format!(
            "step {} epoch {} train {:.4} (traj {:.5}) val {:.4} (traj {:.5}) val mean {:.2} mm max {:.1} mm",
            state.step, epoch, avg.total, avg.traj, v.losses.total, v.losses.traj, v.mean_mm, v.max_mm
        ));
        Ok(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::raster::Style;
    use crate::generator::traj::RandomTrajConfig;
    use crate::support::camera::Calibration;

    fn tiny_dataset(dir: &Path) -> PathBuf {
        let p = dir.join("ds");
        let cal = Calibration::default_ur3e();
        Dataset::random(40, &RandomTrajConfig::default(), &cal, Style::default(), 1)
            .unwrap()
            .save(&p)
            .unwrap();
        p
    }

    fn cfg(ds: PathBuf) -> TrainConfig {
        TrainConfig {
            dataset: ds,
            val_frac: 0.25,
            epochs: 3,
            batch: 8,
            ckpt_every: 2,
            eval_every: 4,
            seed: 7,
            // the schedule and the extra terms must survive a resume too
            warmup_steps: 2,
            cosine: true,
            cp_weight: 1.0,
            eucl_weight: 0.2,
            // and the architecture options and the decoder subset
            widths: [8, 16, 16, 32],
            coordconv: true,
            recon_frac: 0.5,
            ..Default::default()
        }
    }

    #[test]
    fn old_train_json_reads_with_the_issue_defaults() {
        let c = TrainConfig::default();
        let mut j = serde_json::to_value(&c).unwrap();
        for k in ["widths", "coordconv", "recon_frac"] {
            j.as_object_mut().unwrap().remove(k);
        }
        let old: TrainConfig = serde_json::from_value(j).unwrap();
        assert_eq!(old.widths, [32, 64, 128, 256]);
        assert!(!old.coordconv);
        assert_eq!(old.recon_frac, 1.0);
    }

    #[test]
    fn time_budget_stops_early_and_writes_the_model() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let ds = tiny_dataset(dir.path());
        tch::set_num_threads(1);
        let out = dir.path().join("t");
        let o = train(
            &out,
            Some(cfg(ds)),
            &RunOptions {
                max_train_seconds: Some(0.0),
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(o.state.step, 1);
        assert!(o.val.is_some(), "validated at the stop");
        let (_vs, g) = Generator::load(&out.join("model")).unwrap();
        assert_eq!(g.cfg.widths, [8, 16, 16, 32]);
        assert!(g.cfg.coordconv);
        let m = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        assert!(m.lines().next().unwrap().ends_with(",train_s"));
        assert_eq!(m.lines().count(), 2);
    }

    #[test]
    fn adam_matches_the_closed_form_first_step() {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[3], nn::Init::Const(1.0));
        let mut adam = Adam::new(&vs, 0.1);
        let l = (&x * Tensor::from_slice(&[1.0f32, -2.0, 0.5])).sum(Kind::Float);
        adam.zero_grad();
        l.backward();
        adam.step().unwrap();
        // first Adam step moves every coordinate by lr against the gradient sign
        let v = Vec::<f32>::try_from(&x.detach()).unwrap();
        assert!(
            (v[0] - 0.9).abs() < 1e-5 && (v[1] - 1.1).abs() < 1e-5 && (v[2] - 0.9).abs() < 1e-5,
            "{v:?}"
        );
    }

    #[test]
    fn lr_schedule_warms_up_then_decays_to_the_floor() {
        let c = TrainConfig {
            lr: 1e-3,
            warmup_steps: 10,
            cosine: true,
            lr_min_frac: 0.01,
            ..Default::default()
        };
        assert!((c.lr_at(0, 110) - 1e-4).abs() < 1e-12);
        assert!((c.lr_at(9, 110) - 1e-3).abs() < 1e-12);
        assert!((c.lr_at(10, 110) - 1e-3).abs() < 1e-12);
        // half-way through the decay: the mean of lr and the floor
        assert!((c.lr_at(60, 110) - 0.5 * (1e-3 + 1e-5)).abs() < 1e-9);
        assert!((c.lr_at(110, 110) - 1e-5).abs() < 1e-12);
        let mut prev = f64::INFINITY;
        for s in 10..110 {
            let l = c.lr_at(s, 110);
            assert!(l <= prev && l >= 1e-5, "step {s}: {l}");
            prev = l;
        }
        // decay over the last quarter only: constant before it
        let q = TrainConfig {
            decay_frac: 0.25,
            warmup_steps: 0,
            ..c.clone()
        };
        assert_eq!(q.lr_at(0, 100), 1e-3);
        assert_eq!(q.lr_at(75, 100), 1e-3);
        assert!(q.lr_at(76, 100) < 1e-3);
        assert!((q.lr_at(100, 100) - 1e-5).abs() < 1e-12);
        // the issue's default: constant
        let d = TrainConfig::default();
        assert_eq!(d.lr_at(0, 100), d.lr);
        assert_eq!(d.lr_at(99, 100), d.lr);
    }

    #[test]
    fn extra_loss_terms_vanish_at_the_ground_truth() {
        let _rng = crate::torch_rng_lock();
        let vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(&vs, crate::generator::model::ModelConfig::default());
        // a trajectory that is exactly a spline: its fit gives back the control points
        let cp = Tensor::randn([2, 20, 3], (Kind::Float, Device::Cpu));
        let traj = g.basis().matmul(&cp);
        let fit = g.fit_control_points(&traj);
        let d = (&fit - &cp).abs().max().double_value(&[]);
        assert!(d < 1e-3, "refit differs by {d}");
        assert!(g.euclidean_distance(&traj, &traj).double_value(&[]) < 1e-5);
        // a constant offset of 0.1 along x (normalised) is 0.1·half_x/mean(half)
        let off = Tensor::from_slice(&[0.1f32, 0.0, 0.0]);
        let h = g.cfg.workspace.half();
        let want = 0.1 * h[0] / ((h[0] + h[1] + h[2]) / 3.0);
        let got = g
            .euclidean_distance(&(&traj + off), &traj)
            .double_value(&[]);
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn loss_weights_scale_their_terms() {
        let _rng = crate::torch_rng_lock();
        let vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(&vs, crate::generator::model::ModelConfig::default());
        let a = Tensor::rand([3, 3, 64, 64], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([3, 3, 64, 64], (Kind::Float, Device::Cpu));
        let gt = Tensor::rand([3, 100, 3], (Kind::Float, Device::Cpu));
        let tg = Tensor::cat(&[&a, &b], 0);
        let f = tch::no_grad(|| g.forward_t(&a, &b, None, false));
        let (_, plain) = loss(&g, &f, Some(&tg), &gt, LossWeights::plain(1e-4));
        let want = plain.recon + 1e-4 * plain.kl + plain.traj;
        assert!(
            (plain.total - want).abs() < 1e-5 * want.max(1.0),
            "{plain:?}"
        );
        let w = LossWeights {
            kl: 1e-4,
            cp: 1.0,
            eucl: 0.2,
            recon: 0.1,
        };
        let (_, l) = loss(&g, &f, Some(&tg), &gt, w);
        let want = 0.1 * l.recon + 1e-4 * l.kl + l.traj + l.cp + 0.2 * l.eucl;
        assert!((l.total - want).abs() < 1e-5 * want.max(1.0), "{l:?}");
        assert!(l.cp > 0.0 && l.eucl > 0.0);
    }

    #[test]
    fn interrupted_training_resumes_where_it_stopped() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let ds = tiny_dataset(dir.path());
        tch::set_num_threads(1);
        // straight through: 3 epochs × 4 steps = 12 steps
        let a = dir.path().join("a");
        let full = train(&a, Some(cfg(ds.clone())), &RunOptions::default()).unwrap();
        assert_eq!(full.state.step, 12);
        assert_eq!(full.total_steps, 12);
        assert!(a.join("model/model.safetensors").exists());
        // interrupted after 5 steps (checkpoint at 5), then resumed
        let b = dir.path().join("b");
        let part = train(
            &b,
            Some(cfg(ds.clone())),
            &RunOptions {
                stop_at_step: Some(5),
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(part.state.step, 5);
        assert!(!b.join("model").exists());
        let ck = latest_checkpoint(&b).unwrap();
        let st: TrainState = read_json(&ck.join("state.json")).unwrap();
        assert_eq!((st.step, st.adam_t), (5, 5));
        let rest = train(
            &b,
            None,
            &RunOptions {
                resume: true,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(rest.state.step, 12);
        assert_eq!(rest.state.adam_t, 12, "Adam's step counter continues");
        assert_eq!(rest.state.samples, full.state.samples);
        // same weights as the uninterrupted run (deterministic batches/augmentation)
        let (_va, ga) = Generator::load(&a.join("model")).unwrap();
        let (_vb, gb) = Generator::load(&b.join("model")).unwrap();
        let va = _va.variables();
        let vb = _vb.variables();
        let mut worst = 0.0f64;
        for (k, t) in &va {
            worst = worst.max((t - &vb[k]).abs().max().double_value(&[]));
        }
        assert!(worst < 1e-4, "resumed weights differ by {worst}");
        let _ = (ga, gb);
        // metrics rows are not duplicated by the resume
        let m = std::fs::read_to_string(b.join("metrics.csv")).unwrap();
        let steps: Vec<&str> = m
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap())
            .collect();
        assert_eq!(steps, ["4", "8", "12"]);
    }
}
