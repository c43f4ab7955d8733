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
            s = s.add_fn_t(move |x, train| x.dropout(dropout, train));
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

/// An ensemble of E Q heads Q_e(s, a), each a LayerNorm MLP, computed
/// together: every layer of the E heads is one stacked weight `[E, in, out]`
/// and one batched matmul (`baddbmm`), not a loop over heads. Head `e` is
/// the same function as an `nn::linear`/`nn::layer_norm` MLP with slice `e`
/// of the stacked weights (and the same initialisation).
pub struct Critic {
    /// Its variables: `q.l{i}.w [E, in, out]`, `q.l{i}.b [E, 1, out]`,
    /// `q.ln{i}.w`, `q.ln{i}.b [E, 1, h]`.
    pub vs: nn::VarStore,
    layers: Vec<(Tensor, Tensor)>,
    norms: Vec<(Tensor, Tensor)>,
    heads: usize,
    hidden: Vec<i64>,
}

impl Critic {
    /// `heads` LayerNorm MLPs of `hidden` widths.
    pub fn new(heads: usize, hidden: &[i64]) -> Self {
        Self::build(heads, hidden, Init::Random)
    }

    fn build(heads: usize, hidden: &[i64], init: Init) -> Self {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root() / "q";
        let e = heads as i64;
        let mut layers = Vec::new();
        let mut norms = Vec::new();
        let mut d = (OBS_DIM + ACT_DIM) as i64;
        for (i, &h) in hidden.iter().chain(std::iter::once(&1)).enumerate() {
            // nn::linear's initialisation: Kaiming-uniform (ReLU gain) for
            // the weight, U(±1/√in) for the bias.
            let wb = (6.0 / d as f64).sqrt();
            let bb = 1.0 / (d as f64).sqrt();
            let l = &p / format!("l{i}");
            let (wi, bi) = match init {
                Init::Random => (
                    nn::Init::Uniform { lo: -wb, up: wb },
                    nn::Init::Uniform { lo: -bb, up: bb },
                ),
                Init::Blank => (nn::Init::Const(0.0), nn::Init::Const(0.0)),
            };
            let w = l.var("w", &[e, d, h], wi);
            let b = l.var("b", &[e, 1, h], bi);
            layers.push((w, b));
            if i < hidden.len() {
                let ln = &p / format!("ln{i}");
                let g = ln.var("w", &[e, 1, h], nn::Init::Const(1.0));
                let bt = ln.var("b", &[e, 1, h], nn::Init::Const(0.0));
                norms.push((g, bt));
            }
            d = h;
        }
        Self {
            vs,
            layers,
            norms,
            heads,
            hidden: hidden.to_vec(),
        }
    }

    /// A copy with the same weights.
    pub fn copy(&self) -> Self {
        let c = Self::build(self.heads, &self.hidden, Init::Blank);
        soft_update(&c.vs, &self.vs, 1.0);
        c
    }

    /// Number of heads.
    pub fn len(&self) -> usize {
        self.heads
    }

    /// Whether there are no heads.
    pub fn is_empty(&self) -> bool {
        self.heads == 0
    }

    /// Q of the heads whose stacked parameters `pick` returns, `[E', B]`.
    fn run(&self, obs: &Tensor, act: &Tensor, pick: impl Fn(&Tensor) -> Tensor) -> Tensor {
        let x = Tensor::cat(&[obs, act], 1);
        let (w0, _) = &self.layers[0];
        let e = pick(w0).size()[0];
        let mut h = x.unsqueeze(0).expand([e, -1, -1], false);
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = pick(b).baddbmm(&h, &pick(w), 1.0, 1.0);
            if let Some((g, bt)) = self.norms.get(i) {
                let width = h.size()[2];
                h = (h.layer_norm([width], None::<Tensor>, None::<Tensor>, 1e-5, false) * pick(g)
                    + pick(bt))
                .relu();
            }
        }
        h.squeeze_dim(-1)
    }

    /// Q of every head, `[E, B]`.
    pub fn forward(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        self.run(obs, act, |t| t.shallow_clone())
    }

    /// Q of every head with the weights held constant, `[E, B]`: the
    /// gradient flows to `obs`/`act` only (the actor's loss: no weight
    /// gradients are computed for the critic, a third of that backward).
    pub fn forward_frozen(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        self.run(obs, act, |t| t.detach())
    }

    /// Q of the heads `idx` only, `[len(idx), B]`.
    pub fn forward_heads(&self, obs: &Tensor, act: &Tensor, idx: &[usize]) -> Tensor {
        let idx: Vec<i64> = idx.iter().map(|&i| i as i64).collect();
        let idx = Tensor::from_slice(&idx);
        self.run(obs, act, |t| t.index_select(0, &idx))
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Head `e` of the batched ensemble is the plain `nn::linear` /
    /// `nn::layer_norm` MLP with slice `e` of the stacked weights; a subset
    /// of heads is the same rows; a loss on one head leaves the others'
    /// gradients at zero.
    #[test]
    fn batched_critic_heads_match_one_mlp_per_head() {
        let _g = crate::torch_rng_lock();
        let (heads, hidden) = (3usize, [16i64, 8]);
        let c = Critic::new(heads, &hidden);
        let obs = Tensor::randn([5, OBS_DIM as i64], tch::kind::FLOAT_CPU);
        let act = Tensor::randn([5, ACT_DIM as i64], tch::kind::FLOAT_CPU);
        let q = c.forward(&obs, &act);
        assert_eq!(q.size(), vec![heads as i64, 5]);
        let vars = c.vs.variables();
        for e in 0..heads as i64 {
            let vs = nn::VarStore::new(Device::Cpu);
            let net = mlp(
                &vs.root(),
                (OBS_DIM + ACT_DIM) as i64,
                &hidden,
                1,
                0.0,
                Init::Random,
            );
            let mut plain = vs.variables();
            tch::no_grad(|| {
                for i in 0..=hidden.len() {
                    let w = vars[&format!("q.l{i}.w")].get(e);
                    let b = vars[&format!("q.l{i}.b")].get(e).view([-1]);
                    plain
                        .get_mut(&format!("l{i}.weight"))
                        .unwrap()
                        .copy_(&w.tr());
                    plain.get_mut(&format!("l{i}.bias")).unwrap().copy_(&b);
                }
                for i in 0..hidden.len() {
                    for (k, n) in [("w", "weight"), ("b", "bias")] {
                        let v = vars[&format!("q.ln{i}.{k}")].get(e).view([-1]);
                        plain.get_mut(&format!("ln{i}.{n}")).unwrap().copy_(&v);
                    }
                }
            });
            let want = net
                .forward_t(&Tensor::cat(&[&obs, &act], 1), false)
                .view([-1]);
            let err = scalar(&(q.get(e) - want).abs().max());
            assert!(err < 1e-5, "head {e}: {err}");
        }
        let a_in = act.detach().set_requires_grad(true);
        let fz = c.forward_frozen(&obs, &a_in);
        assert!(scalar(&(&fz - &q).abs().max()) < 1e-6);
        fz.sum(Kind::Float).backward();
        assert!(
            !vars["q.l0.w"].grad().defined(),
            "frozen forward made a weight gradient"
        );
        let a_full = act.detach().set_requires_grad(true);
        c.forward(&obs, &a_full).sum(Kind::Float).backward();
        assert!(scalar(&(a_in.grad() - a_full.grad()).abs().max()) < 1e-6);
        c.vs.variables().values().for_each(|v| {
            let mut g = v.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        });
        let sub = c.forward_heads(&obs, &act, &[2, 0]);
        let want = q.index_select(0, &Tensor::from_slice(&[2i64, 0]));
        assert!(scalar(&(sub - want).abs().max()) < 1e-6);
        c.forward(&obs, &act).get(1).sum(Kind::Float).backward();
        let g = vars["q.l0.w"].grad();
        assert!(scalar(&g.get(1).abs().sum(Kind::Float)) > 0.0);
        for e in [0, 2] {
            assert_eq!(scalar(&g.get(e).abs().sum(Kind::Float)), 0.0, "head {e}");
        }
    }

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
