//! The networks: a LayerNorm MLP policy (the BC policy π_IL and the TD3
//! actor share it: tanh output, dropout), a critic ensemble and the
//! discriminator. Each lives in its own `VarStore` so that it can be saved,
//! copied into a target and optimised on its own.
use super::features::{ACT_DIM, DISC_DIM, OBS_DIM};
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module, ModuleT};
use tch::{Device, Kind, Tensor};

/// Shape of a policy network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Hidden widths.
    pub hidden: Vec<i64>,
    /// Dropout after each hidden layer (training only).
    pub dropout: f64,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            dropout: 0.5,
        }
    }
}

/// How a network's weights start: `Random` (nn::linear's initialisation),
/// or `Blank` (zeros, for a copy about to be overwritten: no random draws).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Init {
    Random,
    Blank,
}

impl Init {
    fn linear(self) -> nn::LinearConfig {
        match self {
            Init::Random => Default::default(),
            Init::Blank => nn::LinearConfig {
                ws_init: nn::Init::Const(0.0),
                bs_init: Some(nn::Init::Const(0.0)),
                bias: true,
            },
        }
    }
}

fn mlp(
    p: &nn::Path,
    inp: i64,
    hidden: &[i64],
    out: i64,
    dropout: f64,
    init: Init,
) -> nn::SequentialT {
    let mut s = nn::seq_t();
    let mut d = inp;
    for (i, h) in hidden.iter().enumerate() {
        s = s
            .add(nn::linear(p / format!("l{i}"), d, *h, init.linear()))
            .add(nn::layer_norm(
                p / format!("ln{i}"),
                vec![*h],
                Default::default(),
            ))
            .add_fn(|x| x.relu());
        if dropout > 0.0 {
            s = s.add_fn_t(move |x, train| {
                if train {
                    crate::fused::dropout(x, dropout)
                } else {
                    x.shallow_clone()
                }
            });
        }
        d = *h;
    }
    s.add(nn::linear(
        p / format!("l{}", hidden.len()),
        d,
        out,
        init.linear(),
    ))
}

/// A deterministic policy: observation → action in [−1, 1] (tanh).
pub struct Policy {
    /// Its variables.
    pub vs: nn::VarStore,
    net: nn::SequentialT,
    /// Its shape.
    pub cfg: PolicyConfig,
}

impl Policy {
    /// A freshly initialised policy.
    pub fn new(cfg: &PolicyConfig) -> Self {
        Self::build(cfg, Init::Random)
    }

    fn build(cfg: &PolicyConfig, init: Init) -> Self {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = mlp(
            &(vs.root() / "pi"),
            OBS_DIM as i64,
            &cfg.hidden,
            ACT_DIM as i64,
            cfg.dropout,
            init,
        );
        Self {
            vs,
            net,
            cfg: cfg.clone(),
        }
    }

    /// Actions `[B, ACT_DIM]` of observations `[B, OBS_DIM]`; `train`
    /// switches dropout on.
    pub fn forward(&self, obs: &Tensor, train: bool) -> Tensor {
        self.net.forward_t(obs, train).tanh()
    }

    /// A copy with the same weights (dropout still as configured).
    pub fn copy(&self) -> Self {
        let p = Self::build(&self.cfg, Init::Blank);
        soft_update(&p.vs, &self.vs, 1.0);
        p
    }

    /// One action, no gradient, dropout off.
    pub fn act(&self, obs: &[f32; OBS_DIM]) -> [f32; ACT_DIM] {
        let t = tch::no_grad(|| self.forward(&Tensor::from_slice(obs).view([1, -1]), false));
        let v: Vec<f32> = Vec::try_from(t.view([-1])).unwrap_or_default();
        let mut a = [f32::NAN; ACT_DIM];
        for (d, s) in a.iter_mut().zip(v) {
            *d = s;
        }
        a
    }
}

/// The discriminator D(p, Δp, g): 9 → 256 → 256 → 1 (logit; D = sigmoid).
pub struct Discriminator {
    /// Its variables.
    pub vs: nn::VarStore,
    net: nn::Sequential,
}

impl Default for Discriminator {
    fn default() -> Self {
        Self::new()
    }
}

impl Discriminator {
    /// A freshly initialised discriminator.
    pub fn new() -> Self {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root() / "d";
        let net = nn::seq()
            .add(nn::linear(
                &p / "l0",
                DISC_DIM as i64,
                256,
                Default::default(),
            ))
            .add_fn(|x| x.relu())
            .add(nn::linear(&p / "l1", 256, 256, Default::default()))
            .add_fn(|x| x.relu())
            .add(nn::linear(&p / "l2", 256, 1, Default::default()));
        Self { vs, net }
    }

    /// Logits `[B]` of features `[B, DISC_DIM]`.
    pub fn logits(&self, f: &Tensor) -> Tensor {
        self.net.forward(f).view([-1])
    }

    /// BCE loss: `pos` are demo features (label 1), `neg` policy features (0).
    pub fn loss(&self, pos: &Tensor, neg: &Tensor) -> Tensor {
        let lp = self.logits(pos);
        let ln = self.logits(neg);
        let logits = Tensor::cat(&[&lp, &ln], 0);
        let labels = Tensor::cat(&[lp.ones_like(), ln.zeros_like()], 0);
        logits.binary_cross_entropy_with_logits::<Tensor>(&labels, None, None, tch::Reduction::Mean)
    }

    /// log D of features `[B, DISC_DIM]`, no gradient.
    pub fn log_d(&self, f: &Tensor) -> Tensor {
        tch::no_grad(|| self.logits(f).log_sigmoid())
    }
}

/// Copies `src`'s variables into `dst` (same names); `tau` = 1 is a hard copy,
/// else the soft (Polyak/EMA) update `dst ← τ·src + (1 − τ)·dst`.
pub fn soft_update(dst: &nn::VarStore, src: &nn::VarStore, tau: f64) {
    let s = src.variables();
    tch::no_grad(|| {
        for (k, mut d) in dst.variables() {
            if let Some(v) = s.get(&k) {
                if tau == 1.0 {
                    d.copy_(v);
                } else {
                    // d + τ·(v − d), in place
                    let _ = d.lerp_(v, tau);
                }
            }
        }
    });
}

/// Float tensor `[rows, cols]` from a flat slice.
pub fn tensor2(v: &[f32], cols: usize) -> Tensor {
    Tensor::from_slice(v).view([-1, cols as i64])
}

/// Scalar value of a 0-d/1-element tensor.
pub fn scalar(t: &Tensor) -> f64 {
    t.to_kind(Kind::Double).double_value(&[])
}

/// A plain `nn::linear`/`nn::layer_norm` MLP `inp → hidden → 1` (no
/// dropout), the per-head reference the critic's tests compare against.
#[cfg(test)]
pub(crate) fn mlp_for_test(inp: i64, hidden: &[i64]) -> (nn::VarStore, nn::SequentialT) {
    let vs = nn::VarStore::new(Device::Cpu);
    let net = mlp(&vs.root(), inp, hidden, 1, 0.0, Init::Random);
    (vs, net)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::critic::Critic;

    #[test]
    fn soft_update_moves_targets_by_tau() {
        let _g = crate::torch_rng_lock();
        let a = Critic::new(2, &[8]);
        let b = Critic::new(2, &[8]);
        let before: std::collections::HashMap<String, Tensor> =
            b.vs.variables()
                .into_iter()
                .map(|(k, v)| (k, v.detach().copy()))
                .collect();
        soft_update(&b.vs, &a.vs, 0.01);
        let av = a.vs.variables();
        for (k, v) in b.vs.variables() {
            let want = &av[&k] * 0.01 + &before[&k] * 0.99;
            let err = scalar(&(&v - want).abs().max());
            assert!(err < 1e-6, "{k}: {err}");
        }
        soft_update(&b.vs, &a.vs, 1.0);
        for (k, v) in b.vs.variables() {
            assert_eq!(scalar(&(&v - &av[&k]).abs().max()), 0.0, "{k}");
        }
        // Copies (built blank, then overwritten) carry every weight.
        let c = a.copy();
        for (k, v) in c.vs.variables() {
            assert_eq!(scalar(&(&v - &av[&k]).abs().max()), 0.0, "critic copy {k}");
        }
        let pi = Policy::new(&PolicyConfig::default());
        let pv = pi.vs.variables();
        let pc = pi.copy();
        assert_eq!(pc.vs.variables().len(), pv.len());
        for (k, v) in pc.vs.variables() {
            assert_eq!(scalar(&(&v - &pv[&k]).abs().max()), 0.0, "policy copy {k}");
        }
        let o = Tensor::rand([5, OBS_DIM as i64], tch::kind::FLOAT_CPU);
        assert_eq!(
            scalar(&(pi.forward(&o, false) - pc.forward(&o, false)).abs().max()),
            0.0
        );
    }
}
