//! The Sketch-to-3D trajectory generator in tch.
//!
//! * Shared encoder for both views: four stride-2 4×4 convolutions
//!   3→w0→w1→w2→w3 (64→32→16→8→4 px; `widths`, default 32-64-128-256), each
//!   with BatchNorm and LeakyReLU (slope 0.01), flattened (16·w3) to linear
//!   heads μ and log σ² (latent 32). With `coordconv` two coordinate channels
//!   (x and y, −1…1 across the image) are appended to the 3 RGB channels of
//!   the input (CoordConv), so the first convolution sees 5 channels.
//! * Mirrored decoder: linear 32→16·w3, four stride-2 4×4 transposed
//!   convolutions w3→w2→w1→w0→3 (BatchNorm + LeakyReLU between, sigmoid out).
//! * MLP on the concatenated latents (64) → [1024, 512, 256] (ReLU) → 20×3
//!   control points, in coordinates normalised by the workspace box
//!   (`(p − centre) / half_extent`).
//! * Trajectory = `W · C` with the precomputed 100×20 cubic clamped-uniform
//!   B-spline basis `W` (see [`crate::generator::bspline`]).
//! * Without VAE (`vae = false`, the Table I ablation): same encoder, z = μ,
//!   no decoder, no reconstruction or KL loss.
//! * Xavier-uniform weights, zero biases.
use crate::generator::bspline;
use crate::generator::raster::SKETCH_SIZE;
use crate::generator::traj::{N_TP, Workspace};
use crate::support::error::{Result, io_err, read_json, write_json};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::nn::{self, Module, ModuleT};
use tch::{Device, Kind, Tensor};

/// The example encoder widths.
pub const DEFAULT_WIDTHS: [i64; 4] = [32, 64, 128, 256];

/// Parses encoder widths `"a,b,c,d"` (or `a-b-c-d`): four positive channel counts.
pub fn parse_widths(s: &str) -> std::result::Result<[i64; 4], String> {
    let v: Vec<i64> = s
        .split([',', '-'])
        .map(|t| t.trim().parse::<i64>().map_err(|e| format!("{t:?}: {e}")))
        .collect::<std::result::Result<_, _>>()?;
    match <[i64; 4]>::try_from(v) {
        Ok(w) if w.iter().all(|&c| c > 0) => Ok(w),
        Ok(w) => Err(format!("widths must be positive, got {w:?}")),
        Err(v) => Err(format!(
            "four widths expected (e.g. 16,32,64,128), got {}",
            v.len()
        )),
    }
}

/// Appends the two CoordConv channels to `x` `[B, C, H, W]`: channel C is
/// x = −1 + 2·col/(W−1), channel C+1 is y = −1 + 2·row/(H−1). The batch
/// size is taken from `x` at run time (also in a traced module).
pub fn add_coord_channels(x: &Tensor) -> Tensor {
    let s = x.size();
    let (h, w) = (s[2], s[3]);
    let opt = (Kind::Float, x.device());
    let xs = Tensor::linspace(-1.0, 1.0, w, opt).view([1, 1, 1, w]);
    let ys = Tensor::linspace(-1.0, 1.0, h, opt).view([1, 1, h, 1]);
    let base = x.narrow(1, 0, 1).zeros_like();
    Tensor::cat(&[x, &(&base + xs), &(&base + ys)], 1)
}

/// Architecture and normalisation, saved beside the weights as `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Latent size per view.
    pub latent: i64,
    /// Encoder channel widths (decoder mirrors them).
    pub widths: [i64; 4],
    /// CoordConv: two normalised x/y coordinate channels appended to the
    /// encoder input (absent in older `model.json` files: false).
    #[serde(default)]
    pub coordconv: bool,
    /// MLP hidden sizes.
    pub mlp_hidden: Vec<i64>,
    /// B-spline control points.
    pub n_cp: i64,
    /// Trajectory points.
    pub n_tp: i64,
    /// B-spline degree.
    pub degree: i64,
    /// VAE (true) or plain CNN encoder (false).
    pub vae: bool,
    /// Sketch style the model was trained on (gradient or plain).
    pub gradient: bool,
    /// Every sketch is passed through [`crate::generator::raster::normalize_sketch`]
    /// (stroke and dots redrawn at the default sizes) before it is encoded,
    /// in training and at use alike (absent in older files: false).
    #[serde(default)]
    pub normalize_sketches: bool,
    /// Normalisation box.
    pub workspace: Workspace,
    /// Fingerprint of the sketch cameras the model was trained for
    /// ([`crate::support::camera::Calibration::fingerprint`]); a model is only valid
    /// for those cameras, and `generate` refuses others. Absent in files
    /// written before it was recorded (then nothing is checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<String>,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            latent: 32,
            widths: DEFAULT_WIDTHS,
            coordconv: false,
            mlp_hidden: vec![1024, 512, 256],
            n_cp: 20,
            n_tp: N_TP as i64,
            degree: 3,
            vae: true,
            gradient: false,
            normalize_sketches: false,
            workspace: Workspace::default(),
            calibration: None,
        }
    }
}

impl ModelConfig {
    /// Reads `model.json`.
    pub fn load(path: &Path) -> Result<Self> {
        read_json(path)
    }
    /// Writes `model.json`.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }

    /// Refuses a calibration other than the one the model was trained for,
    /// naming both fingerprints (`what` names the calibration's source).
    pub fn check_calibration(
        &self,
        cal: &crate::support::camera::Calibration,
        what: &str,
    ) -> Result<()> {
        let Some(want) = &self.calibration else {
            return Ok(());
        };
        let got = cal.fingerprint();
        if &got == want {
            return Ok(());
        }
        Err(crate::support::error::LearnerError::Calibration(format!(
            "the model was trained for the cameras with fingerprint {want}, but {what} has {got}: \
             its sketches would be read through the wrong cameras (train a model on this \
             calibration, or pass the calibration the model was trained on)"
        )))
    }
}

fn xavier(fan_in: i64, fan_out: i64) -> nn::Init {
    let a = (6.0 / (fan_in + fan_out) as f64).sqrt();
    nn::Init::Uniform { lo: -a, up: a }
}

fn linear(p: nn::Path, i: i64, o: i64) -> nn::Linear {
    nn::linear(
        p,
        i,
        o,
        nn::LinearConfig {
            ws_init: xavier(i, o),
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    )
}

const K: i64 = 4;

/// The shared per-view encoder.
#[derive(Debug)]
pub struct Encoder {
    convs: Vec<(nn::Conv2D, nn::BatchNorm)>,
    coordconv: bool,
    mu: nn::Linear,
    logvar: Option<nn::Linear>,
}

impl Encoder {
    fn new(p: &nn::Path, cfg: &ModelConfig) -> Self {
        let mut convs = Vec::new();
        let mut c_in = if cfg.coordconv { 5 } else { 3 };
        for (i, &c) in cfg.widths.iter().enumerate() {
            let conv = nn::conv2d(
                p / format!("conv{i}"),
                c_in,
                c,
                K,
                nn::ConvConfig {
                    stride: 2,
                    padding: 1,
                    ws_init: xavier(c_in * K * K, c * K * K),
                    bs_init: nn::Init::Const(0.0),
                    ..Default::default()
                },
            );
            let bn = nn::batch_norm2d(p / format!("bn{i}"), c, Default::default());
            convs.push((conv, bn));
            c_in = c;
        }
        let flat = c_in * 16;
        Encoder {
            convs,
            coordconv: cfg.coordconv,
            mu: linear(p / "mu", flat, cfg.latent),
            logvar: cfg.vae.then(|| linear(p / "logvar", flat, cfg.latent)),
        }
    }

    /// `x`: `[B, 3, 64, 64]` in `[0,1]` → (μ, log σ²) `[B, latent]`
    /// (log σ² is `None` without VAE).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> (Tensor, Option<Tensor>) {
        let mut h = if self.coordconv {
            add_coord_channels(x)
        } else {
            x.shallow_clone()
        };
        for (c, bn) in &self.convs {
            h = bn.forward_t(&h.apply(c), train).leaky_relu();
        }
        let h = h.flatten(1, -1);
        let mu = h.apply(&self.mu);
        let lv = self.logvar.as_ref().map(|l| h.apply(l));
        (mu, lv)
    }
}

/// The mirrored sketch decoder.
#[derive(Debug)]
pub struct Decoder {
    fc: nn::Linear,
    deconvs: Vec<(nn::ConvTranspose2D, Option<nn::BatchNorm>)>,
    top: i64,
}

impl Decoder {
    fn new(p: &nn::Path, cfg: &ModelConfig) -> Self {
        let top = cfg.widths[3];
        let fc = linear(p / "fc", cfg.latent, top * 16);
        let chans = [
            cfg.widths[3],
            cfg.widths[2],
            cfg.widths[1],
            cfg.widths[0],
            3,
        ];
        let mut deconvs = Vec::new();
        for i in 0..4 {
            let (ci, co) = (chans[i], chans[i + 1]);
            let d = nn::conv_transpose2d(
                p / format!("deconv{i}"),
                ci,
                co,
                K,
                nn::ConvTransposeConfig {
                    stride: 2,
                    padding: 1,
                    ws_init: xavier(co * K * K, ci * K * K),
                    bs_init: nn::Init::Const(0.0),
                    ..Default::default()
                },
            );
            let bn =
                (i < 3).then(|| nn::batch_norm2d(p / format!("bn{i}"), co, Default::default()));
            deconvs.push((d, bn));
        }
        Decoder { fc, deconvs, top }
    }

    /// `z` `[B, latent]` → image `[B, 3, 64, 64]` in `[0, 1]`.
    pub fn forward_t(&self, z: &Tensor, train: bool) -> Tensor {
        let mut h = z.apply(&self.fc).leaky_relu().view([-1, self.top, 4, 4]);
        for (d, bn) in &self.deconvs {
            h = h.apply(d);
            h = match bn {
                Some(bn) => bn.forward_t(&h, train).leaky_relu(),
                None => h.sigmoid(),
            };
        }
        h
    }
}

/// Outputs of a training forward pass.
#[derive(Debug)]
pub struct Forward {
    /// μ for every encoded image `[M, latent]` (M = 2B + extra images).
    pub mu: Tensor,
    /// log σ² `[M, latent]` (VAE only).
    pub logvar: Option<Tensor>,
    /// Reconstructions `[R, 3, 64, 64]` (VAE only) of the rows
    /// `recon_rows` of the encoded images (all M rows when `None`).
    pub recon: Option<Tensor>,
    /// Indices (into the M encoded images) of the reconstructed rows, when
    /// only a subset was decoded.
    pub recon_rows: Option<Tensor>,
    /// Control points, normalised `[B, n_cp, 3]`.
    pub cp: Tensor,
    /// Trajectory, normalised `[B, n_tp, 3]`.
    pub traj: Tensor,
}

/// The generator: encoder, decoder, MLP and the B-spline basis.
#[derive(Debug)]
pub struct Generator {
    /// The configuration.
    pub cfg: ModelConfig,
    /// The shared encoder.
    pub encoder: Encoder,
    /// The decoder (VAE only).
    pub decoder: Option<Decoder>,
    mlp: Vec<nn::Linear>,
    w: Tensor,
    centre: Tensor,
    half: Tensor,
}

impl Generator {
    /// Builds the model's variables in `vs`.
    pub fn new(vs: &nn::VarStore, cfg: ModelConfig) -> Self {
        let root = vs.root();
        let encoder = Encoder::new(&(&root / "enc"), &cfg);
        let decoder = cfg.vae.then(|| Decoder::new(&(&root / "dec"), &cfg));
        let mut mlp = Vec::new();
        let mut d = 2 * cfg.latent;
        for (i, &h) in cfg.mlp_hidden.iter().enumerate() {
            mlp.push(linear(&root / "mlp" / format!("l{i}"), d, h));
            d = h;
        }
        mlp.push(linear(&root / "mlp" / "out", d, cfg.n_cp * 3));
        let wv = bspline::basis_matrix(cfg.n_tp as usize, cfg.n_cp as usize, cfg.degree as usize);
        let dev = vs.device();
        let w = Tensor::from_slice(&wv.iter().map(|&v| v as f32).collect::<Vec<_>>())
            .view([cfg.n_tp, cfg.n_cp])
            .to_device(dev);
        let c = cfg.workspace.centre().map(|v| v as f32);
        let h = cfg.workspace.half().map(|v| v as f32);
        Generator {
            centre: Tensor::from_slice(&c).to_device(dev),
            half: Tensor::from_slice(&h).to_device(dev),
            cfg,
            encoder,
            decoder,
            mlp,
            w,
        }
    }

    /// Loads `model.json` + `model.safetensors` from a folder (CPU).
    pub fn load(dir: &Path) -> Result<(nn::VarStore, Generator)> {
        let cfg = ModelConfig::load(&dir.join("model.json"))?;
        let mut vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(&vs, cfg);
        vs.load(dir.join("model.safetensors"))?;
        Ok((vs, g))
    }

    /// Writes `model.json` + `model.safetensors` into a folder.
    pub fn save(&self, vs: &nn::VarStore, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        self.cfg.save(&dir.join("model.json"))?;
        vs.save(dir.join("model.safetensors"))?;
        Ok(())
    }

    /// The basis matrix `W` `[n_tp, n_cp]`.
    pub fn basis(&self) -> &Tensor {
        &self.w
    }

    /// MLP + spline: latents `[B, 2·latent]` → (control points, trajectory),
    /// both normalised.
    pub fn decode_traj(&self, z: &Tensor) -> (Tensor, Tensor) {
        let mut h = z.shallow_clone();
        let last = self.mlp.len() - 1;
        for (i, l) in self.mlp.iter().enumerate() {
            h = l.forward(&h);
            if i < last {
                h = h.relu();
            }
        }
        let cp = h.view([-1, self.cfg.n_cp, 3]);
        let traj = self.w.matmul(&cp);
        (cp, traj)
    }

    /// Training/validation pass. `a`, `b`: the two views `[B, 3, 64, 64]`;
    /// `extra`: more images `[E, 3, 64, 64]` for the VAE-only augmentation
    /// (encoded and reconstructed, not fed to the MLP). With `train` the
    /// latent is sampled by the reparameterisation trick, else z = μ.
    pub fn forward_t(
        &self,
        a: &Tensor,
        b: &Tensor,
        extra: Option<&Tensor>,
        train: bool,
    ) -> Forward {
        self.forward_sub(a, b, extra, train, a.size()[0])
    }

    /// As [`Self::forward_t`], but the decoder reconstructs only the first
    /// `recon_per_view` samples of each view (plus all `extra` images); the
    /// KL term still covers every encoded image. With a shuffled batch the
    /// first rows are a random subset.
    pub fn forward_sub(
        &self,
        a: &Tensor,
        b: &Tensor,
        extra: Option<&Tensor>,
        train: bool,
        recon_per_view: i64,
    ) -> Forward {
        let bsz = a.size()[0];
        let r = recon_per_view.clamp(0, bsz);
        let x = match extra {
            Some(e) => Tensor::cat(&[a, b, e], 0),
            None => Tensor::cat(&[a, b], 0),
        };
        let (mu, logvar) = self.encoder.forward_t(&x, train);
        let z = match (&logvar, train) {
            (Some(lv), true) => &mu + (lv * 0.5).exp() * mu.randn_like(),
            _ => mu.shallow_clone(),
        };
        let m = z.size()[0];
        let recon_rows = (r < bsz).then(|| {
            let i64opt = (Kind::Int64, z.device());
            Tensor::cat(
                &[
                    Tensor::arange(r, i64opt),
                    Tensor::arange_start(bsz, bsz + r, i64opt),
                    Tensor::arange_start(2 * bsz, m, i64opt),
                ],
                0,
            )
        });
        let recon = self.decoder.as_ref().and_then(|d| match &recon_rows {
            Some(rows) if rows.size()[0] == 0 => None,
            Some(rows) => Some(d.forward_t(&z.index_select(0, rows), train)),
            None => Some(d.forward_t(&z, train)),
        });
        let za = z.narrow(0, 0, bsz);
        let zb = z.narrow(0, bsz, bsz);
        let (cp, traj) = self.decode_traj(&Tensor::cat(&[za, zb], 1));
        Forward {
            mu,
            logvar,
            recon,
            recon_rows,
            cp,
            traj,
        }
    }

    /// Least-squares control points `W⁺ · ξ` `[B, n_cp, 3]` of
    /// trajectories `ξ` `[B, n_tp, 3]` (any coordinates; the target of the
    /// authors' control-point MSE).
    pub fn fit_control_points(&self, traj: &Tensor) -> Tensor {
        self.w.pinverse(1e-10).matmul(traj)
    }

    /// Mean Euclidean point distance between two normalised trajectories
    /// `[B, n_tp, 3]`, measured in metres and divided by the mean
    /// half-extent of the box (so it is isotropic in the workspace).
    pub fn euclidean_distance(&self, a: &Tensor, b: &Tensor) -> Tensor {
        let scale = &self.half / self.half.mean(Kind::Float);
        ((a - b) * scale)
            .square()
            .sum_dim_intlist([2i64].as_slice(), false, Kind::Float)
            .clamp_min(1e-12)
            .sqrt()
            .mean(Kind::Float)
    }

    /// Normalised → metres.
    pub fn denormalise(&self, t: &Tensor) -> Tensor {
        t * &self.half + &self.centre
    }

    /// Metres → normalised.
    pub fn normalise(&self, t: &Tensor) -> Tensor {
        (t - &self.centre) / &self.half
    }

    /// Latents of a sketch pair (eval mode): (μ `[1, 2·latent]`, σ
    /// `[1, 2·latent]`; σ = 1 without VAE). `a`, `b`: `[1, 3, 64, 64]`.
    pub fn encode_pair(&self, a: &Tensor, b: &Tensor) -> (Tensor, Tensor) {
        let (mu, lv) = self.encoder.forward_t(&Tensor::cat(&[a, b], 0), false);
        let sigma = match lv {
            Some(lv) => (lv * 0.5).exp(),
            None => mu.ones_like(),
        };
        let n = mu.size()[0] / 2;
        let cat = |t: &Tensor| Tensor::cat(&[t.narrow(0, 0, n), t.narrow(0, n, n)], 1);
        (cat(&mu), cat(&sigma))
    }

    /// The exported function: `z = μ + σ ⊙ eps` (eps `[m, 2·latent]`),
    /// trajectories `[m, n_tp, 3]` in metres. eps = 0 gives the mean.
    pub fn generate_with_eps(&self, a: &Tensor, b: &Tensor, eps: &Tensor) -> Tensor {
        let (mu, sigma) = self.encode_pair(a, b);
        let z = mu + sigma * eps;
        let (_, traj) = self.decode_traj(&z);
        self.denormalise(&traj)
    }

    /// `m` trajectories for one sketch pair by latent noise of scale
    /// `noise` (sample 0 is the mean when `include_mean`). Returns `[m, n_tp, 3]` metres.
    pub fn generate(
        &self,
        a: &Tensor,
        b: &Tensor,
        m: i64,
        noise: f64,
        include_mean: bool,
    ) -> Tensor {
        tch::no_grad(|| {
            let eps = Tensor::randn([m, 2 * self.cfg.latent], (Kind::Float, a.device())) * noise;
            if include_mean && m > 0 {
                let _ = eps.get(0).zero_();
            }
            self.generate_with_eps(a, b, &eps)
        })
    }

    /// Exports a TorchScript module by tracing [`Self::generate_with_eps`]
    /// (inputs `a [1,3,64,64]`, `b [1,3,64,64]`, `eps [m, 64]`; output
    /// `[m, n_tp, 3]` metres). Freezes `vs` first.
    pub fn export_torchscript(&self, vs: &mut nn::VarStore, path: &Path) -> Result<()> {
        vs.freeze();
        let s = SKETCH_SIZE as i64;
        let a = Tensor::zeros([1, 3, s, s], (Kind::Float, vs.device()));
        let b = a.zeros_like();
        let eps = Tensor::zeros([3, 2 * self.cfg.latent], (Kind::Float, vs.device()));
        let mut f = |x: &[Tensor]| vec![self.generate_with_eps(&x[0], &x[1], &x[2])];
        let m = tch::CModule::create_by_tracing("S2SGenerator", "forward", &[a, b, eps], &mut f)?;
        m.save(path)?;
        Ok(())
    }
}

/// Converts HWC u8 images (`[N, 64, 64, 3]` flat) to a `[N, 3, 64, 64]`
/// float tensor in `[0, 1]`.
pub fn images_to_tensor(hwc: &[u8], n: usize) -> Tensor {
    let s = SKETCH_SIZE as i64;
    Tensor::from_slice(hwc)
        .view([n as i64, s, s, 3])
        .permute([0, 3, 1, 2])
        .to_kind(Kind::Float)
        / 255.0
}

impl Generator {
    /// `n` HWC `u8` sketches as the model's input `[N, 3, 64, 64]`:
    /// normalised first ([`crate::generator::raster::normalize_sketch_u8`]) when the
    /// model was trained with `normalize_sketches`.
    pub fn sketch_tensor(&self, hwc: &[u8], n: usize) -> Tensor {
        if self.cfg.normalize_sketches {
            let v: Vec<u8> = hwc
                .chunks_exact(SKETCH_SIZE * SKETCH_SIZE * 3)
                .flat_map(|img| crate::generator::raster::normalize_sketch_u8(img, SKETCH_SIZE))
                .collect();
            images_to_tensor(&v, n)
        } else {
            images_to_tensor(hwc, n)
        }
    }
}

/// Converts HWC f32 images (flat) to `[N, 3, 64, 64]`.
pub fn images_f32_to_tensor(hwc: &[f32], n: usize) -> Tensor {
    let s = SKETCH_SIZE as i64;
    Tensor::from_slice(hwc)
        .view([n as i64, s, s, 3])
        .permute([0, 3, 1, 2])
        .contiguous()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_spline_endpoints() {
        let _rng = crate::torch_rng_lock();
        let vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(&vs, ModelConfig::default());
        let a = Tensor::rand([2, 3, 64, 64], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([2, 3, 64, 64], (Kind::Float, Device::Cpu));
        let e = Tensor::rand([3, 3, 64, 64], (Kind::Float, Device::Cpu));
        let f = g.forward_t(&a, &b, Some(&e), true);
        assert_eq!(f.mu.size(), [7, 32]);
        assert_eq!(f.recon.unwrap().size(), [7, 3, 64, 64]);
        assert_eq!(f.traj.size(), [2, 100, 3]);
        // clamped spline: first/last trajectory points equal first/last control points
        let d0 = (f.traj.get(0).get(0) - f.cp.get(0).get(0))
            .abs()
            .max()
            .double_value(&[]);
        let d1 = (f.traj.get(1).get(99) - f.cp.get(1).get(19))
            .abs()
            .max()
            .double_value(&[]);
        assert!(d0 < 1e-6 && d1 < 1e-6);
        let t = g.generate(&a.narrow(0, 0, 1), &b.narrow(0, 0, 1), 3, 1.0, true);
        assert_eq!(t.size(), [3, 100, 3]);
        // no-VAE variant has no decoder and no logvar
        let vs2 = nn::VarStore::new(Device::Cpu);
        let g2 = Generator::new(
            &vs2,
            ModelConfig {
                vae: false,
                ..Default::default()
            },
        );
        let f2 = g2.forward_t(&a, &b, None, true);
        assert!(f2.recon.is_none() && f2.logvar.is_none());
        assert!(vs2.len() < vs.len());
    }

    #[test]
    fn xavier_bounds_hold() {
        let _rng = crate::torch_rng_lock();
        let vs = nn::VarStore::new(Device::Cpu);
        let _g = Generator::new(&vs, ModelConfig::default());
        let vars = vs.variables();
        let w = &vars["mlp.l1.weight"]; // 1024 → 512
        let a = (6.0f64 / (1024.0 + 512.0)).sqrt();
        let m = w.abs().max().double_value(&[]);
        assert!(m <= a && m > 0.9 * a, "max |w| {m} vs bound {a}");
        assert_eq!(vars["mlp.l1.bias"].abs().max().double_value(&[]), 0.0);
    }

    #[test]
    fn torchscript_export_loads_back_and_matches() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let mut vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(&vs, ModelConfig::default());
        let p = dir.path().join("gen.pt");
        g.export_torchscript(&mut vs, &p).unwrap();
        let m = tch::CModule::load(&p).unwrap();
        let a = Tensor::rand([1, 3, 64, 64], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([1, 3, 64, 64], (Kind::Float, Device::Cpu));
        let eps = Tensor::randn([3, 64], (Kind::Float, Device::Cpu));
        let want = tch::no_grad(|| g.generate_with_eps(&a, &b, &eps));
        let got = m.forward_ts(&[a, b, eps]).unwrap();
        assert_eq!(got.size(), [3, 100, 3]);
        let d = (got - want).abs().max().double_value(&[]);
        assert!(d < 1e-5, "traced module differs by {d}");
    }

    #[test]
    fn coord_channels_are_normalised_coordinates() {
        let x = Tensor::rand([2, 3, 4, 5], (Kind::Float, Device::Cpu));
        let y = add_coord_channels(&x);
        assert_eq!(y.size(), [2, 5, 4, 5]);
        // the RGB channels are untouched
        let d = (y.narrow(1, 0, 3) - &x).abs().max().double_value(&[]);
        assert_eq!(d, 0.0);
        for n in 0..2 {
            for r in 0..4 {
                for c in 0..5 {
                    let cx = y.double_value(&[n, 3, r, c]);
                    let cy = y.double_value(&[n, 4, r, c]);
                    assert!(
                        (cx - (-1.0 + 2.0 * c as f64 / 4.0)).abs() < 1e-6,
                        "x at {r},{c}: {cx}"
                    );
                    assert!(
                        (cy - (-1.0 + 2.0 * r as f64 / 3.0)).abs() < 1e-6,
                        "y at {r},{c}: {cy}"
                    );
                }
            }
        }
    }

    #[test]
    fn widths_and_coordconv_shape_the_variables() {
        let _rng = crate::torch_rng_lock();
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = ModelConfig {
            widths: [16, 32, 64, 128],
            coordconv: true,
            ..Default::default()
        };
        let g = Generator::new(&vs, cfg.clone());
        let v = vs.variables();
        assert_eq!(v["enc.conv0.weight"].size(), [16, 5, 4, 4]);
        assert_eq!(v["enc.conv3.weight"].size(), [128, 64, 4, 4]);
        assert_eq!(v["enc.mu.weight"].size(), [32, 128 * 16]);
        assert_eq!(v["dec.fc.weight"].size(), [128 * 16, 32]);
        assert_eq!(v["dec.deconv3.weight"].size(), [16, 3, 4, 4]);
        let a = Tensor::rand([2, 3, 64, 64], (Kind::Float, Device::Cpu));
        let f = g.forward_t(&a, &a, None, true);
        assert_eq!(f.traj.size(), [2, 100, 3]);
        // the configuration round-trips through model.json; an old file
        // without `coordconv` reads as false
        let dir = tempfile::tempdir().unwrap();
        g.save(&vs, dir.path()).unwrap();
        let (_vs2, g2) = Generator::load(dir.path()).unwrap();
        assert_eq!(g2.cfg, cfg);
        let mut j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("model.json")).unwrap())
                .unwrap();
        j.as_object_mut().unwrap().remove("coordconv");
        let old: ModelConfig = serde_json::from_value(j).unwrap();
        assert!(!old.coordconv);
        assert_eq!(old.widths, [16, 32, 64, 128]);
        // width parsing
        assert_eq!(parse_widths("16,32,64,128").unwrap(), [16, 32, 64, 128]);
        assert_eq!(parse_widths("32-64-128-256").unwrap(), DEFAULT_WIDTHS);
        assert!(parse_widths("16,32,64").is_err());
        assert!(parse_widths("16,0,64,128").is_err());
        assert!(parse_widths("a,b,c,d").is_err());
    }

    #[test]
    fn decoder_subset_reconstructs_the_chosen_rows() {
        let _rng = crate::torch_rng_lock();
        let vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(
            &vs,
            ModelConfig {
                widths: [8, 8, 8, 8],
                ..Default::default()
            },
        );
        let a = Tensor::rand([4, 3, 64, 64], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([4, 3, 64, 64], (Kind::Float, Device::Cpu));
        let e = Tensor::rand([3, 3, 64, 64], (Kind::Float, Device::Cpu));
        let f = tch::no_grad(|| g.forward_sub(&a, &b, Some(&e), false, 1));
        assert_eq!(f.mu.size(), [11, 32]);
        let rows = Vec::<i64>::try_from(f.recon_rows.as_ref().unwrap()).unwrap();
        assert_eq!(rows, [0, 4, 8, 9, 10]);
        let full = tch::no_grad(|| g.forward_t(&a, &b, Some(&e), false));
        assert!(full.recon_rows.is_none());
        // eval mode, z = μ: the subset equals the same rows of the full pass
        let want = full
            .recon
            .unwrap()
            .index_select(0, f.recon_rows.as_ref().unwrap());
        let d = (f.recon.unwrap() - want).abs().max().double_value(&[]);
        assert!(d < 1e-6, "{d}");
        // nothing to reconstruct: no decoder pass at all
        let none = tch::no_grad(|| g.forward_sub(&a, &b, None, false, 0));
        assert!(none.recon.is_none() && none.logvar.is_some());
    }

    #[test]
    fn coordconv_export_loads_back_and_matches() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let mut vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(
            &vs,
            ModelConfig {
                widths: [16, 32, 64, 128],
                coordconv: true,
                ..Default::default()
            },
        );
        let p = dir.path().join("gen.pt");
        g.export_torchscript(&mut vs, &p).unwrap();
        let m = tch::CModule::load(&p).unwrap();
        let a = Tensor::rand([1, 3, 64, 64], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([1, 3, 64, 64], (Kind::Float, Device::Cpu));
        let eps = Tensor::randn([5, 64], (Kind::Float, Device::Cpu));
        let want = tch::no_grad(|| g.generate_with_eps(&a, &b, &eps));
        let got = m.forward_ts(&[a, b, eps]).unwrap();
        assert_eq!(got.size(), [5, 100, 3]);
        let d = (got - want).abs().max().double_value(&[]);
        assert!(d < 1e-5, "traced module differs by {d}");
    }
}
