//! The networks: a LayerNorm MLP policy (the BC policy π_IL and the TD3
//! actor share it: tanh output, dropout) and the discriminator (the critic
//! ensemble is [`super::critic`]). Each lives in its own `VarStore` so that
//! it can be saved, copied into a target and optimised on its own.
//!
//! The policy has two training paths: autograd through `forward` (BC), and
//! for the IBRL actor a taped forward with a hand-written backward over the
//! same fused row kernels as the critic ([`Policy::forward_taped`],
//! [`Policy::backward`]).
use super::features::{ACT_DIM, DISC_DIM, OBS_DIM};
pub use crate::formats::policy::PolicyConfig;
use crate::support::fused::{TorchTeam, f32s, f32s_mut, torch_seed};
use s2s_kernels::{Affine, Grads, Out, Shape, ShapeError, Upstream};
use std::collections::BTreeMap;
use tch::nn::{self, Module, ModuleT};
use tch::{Device, Kind, Tensor};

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
            // libtorch's own dropout here: BC trains through this path,
            // and with a few demos its result hangs on the stream (the
            // main job's seed 8 BC goes from 10/10 to 0/10 with the fused
            // kernel's masks). The IBRL actor's taped path uses those.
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

/// What [`Policy::forward_taped`] keeps for [`Policy::backward`].
pub struct PolicyTape {
    /// Each linear layer's input: the observations, then each hidden
    /// layer's (dropped-out) activations `[B, h]`.
    inputs: Vec<Tensor>,
    /// n̂ of each hidden layer `[B, h]`.
    norms: Vec<Tensor>,
    /// 1/σ of each hidden layer's rows `[B]`.
    rstds: Vec<Tensor>,
    /// Each hidden layer's dropout mask (none with dropout 0).
    masks: Vec<Option<Tensor>>,
    /// The output `tanh(·)` `[B, ACT_DIM]`.
    out: Tensor,
}

impl Policy {
    fn vars(&self) -> std::collections::HashMap<String, Tensor> {
        self.vs.variables()
    }

    /// Training-mode actions (dropout on) `[B, ACT_DIM]`, without an
    /// autograd graph: the same function as `forward(obs, true)` (with its
    /// own dropout draw), and the tape for [`Policy::backward`].
    pub fn forward_taped(&self, obs: &Tensor) -> Result<(Tensor, PolicyTape), ShapeError> {
        tch::no_grad(|| {
            let v = self.vars();
            let team = TorchTeam::current();
            let bsz = obs.size()[0];
            let layers = self.cfg.hidden.len();
            let mut tape = PolicyTape {
                inputs: vec![],
                norms: vec![],
                rstds: vec![],
                masks: vec![],
                out: Tensor::new(),
            };
            let mut h = obs.to_kind(Kind::Float).contiguous();
            for i in 0..layers {
                // The bias is added by the kernel, in its pass over z.
                let mut z = h.mm(&v[&format!("pi.l{i}.weight")].tr()).contiguous();
                let width = z.size()[1];
                let mut rstd = Tensor::empty([bsz], tch::kind::FLOAT_CPU);
                let mut a = Tensor::empty([bsz, width], tch::kind::FLOAT_CPU);
                let mask = if self.cfg.dropout > 0.0 {
                    let mut m = Tensor::empty([bsz, width], tch::kind::FLOAT_CPU);
                    s2s_kernels::dropout_mask(
                        f32s_mut(&mut m),
                        self.cfg.dropout as f32,
                        torch_seed(),
                        &team,
                    )?;
                    Some(m)
                } else {
                    None
                };
                let out = match &mask {
                    Some(m) => Out::Dropped(f32s_mut(&mut a), f32s(m)),
                    None => Out::Act(f32s_mut(&mut a)),
                };
                let (g, beta) = (
                    &v[&format!("pi.ln{i}.weight")],
                    &v[&format!("pi.ln{i}.bias")],
                );
                s2s_kernels::ln_relu_forward(
                    shape1(bsz, width),
                    f32s_mut(&mut z),
                    Some(f32s(&v[&format!("pi.l{i}.bias")])),
                    Affine {
                        gain: f32s(g),
                        bias: f32s(beta),
                    },
                    1e-5,
                    f32s_mut(&mut rstd),
                    out,
                    &team,
                )?;
                tape.inputs.push(h);
                tape.norms.push(z);
                tape.rstds.push(rstd);
                tape.masks.push(mask);
                h = a;
            }
            let y = v[&format!("pi.l{layers}.bias")]
                .addmm(&h, &v[&format!("pi.l{layers}.weight")].tr())
                .tanh();
            tape.inputs.push(h);
            tape.out = y.shallow_clone();
            Ok((y, tape))
        })
    }

    /// The gradients of every variable, by name, for ∂L/∂actions `dy`
    /// `[B, ACT_DIM]` of a taped forward.
    pub fn backward(
        &self,
        tape: &PolicyTape,
        dy: &Tensor,
    ) -> Result<BTreeMap<String, Tensor>, ShapeError> {
        tch::no_grad(|| {
            let v = self.vars();
            let team = TorchTeam::current();
            let layers = self.cfg.hidden.len();
            let bsz = dy.size()[0];
            let mut grads = BTreeMap::new();
            // Through the tanh: ∂z = ∂y·(1 − y²).
            let mut dz: Tensor = dy * (tape.out.square().neg() + 1.0);
            let mut bias = dz.sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
            for i in (0..=layers).rev() {
                grads.insert(format!("pi.l{i}.weight"), dz.tr().mm(&tape.inputs[i]));
                grads.insert(format!("pi.l{i}.bias"), bias);
                if i == 0 {
                    break;
                }
                // ∂L/∂(input of layer i) = ∂L/∂(dropped activations of hidden
                // layer k), then that layer's fused backward.
                let k = i - 1;
                let da = dz.mm(&v[&format!("pi.l{i}.weight")]).contiguous();
                let width = da.size()[1];
                let zeros = || Tensor::zeros([width], tch::kind::FLOAT_CPU);
                let (mut gg, mut gb, mut glb) = (zeros(), zeros(), zeros());
                let mut dzk = Tensor::empty([bsz, width], tch::kind::FLOAT_CPU);
                let up = match &tape.masks[k] {
                    Some(m) => Upstream::Dropped(f32s(&da), f32s(m)),
                    None => Upstream::Act(f32s(&da)),
                };
                let (g, beta) = (
                    &v[&format!("pi.ln{k}.weight")],
                    &v[&format!("pi.ln{k}.bias")],
                );
                s2s_kernels::ln_relu_backward(
                    shape1(bsz, width),
                    f32s(&tape.norms[k]),
                    f32s(&tape.rstds[k]),
                    Affine {
                        gain: f32s(g),
                        bias: f32s(beta),
                    },
                    up,
                    f32s_mut(&mut dzk),
                    Some(Grads {
                        gain: f32s_mut(&mut gg),
                        bias: f32s_mut(&mut gb),
                        lin_bias: f32s_mut(&mut glb),
                        head: None,
                    }),
                    &team,
                )?;
                grads.insert(format!("pi.ln{k}.weight"), gg);
                grads.insert(format!("pi.ln{k}.bias"), gb);
                bias = glb;
                dz = dzk;
            }
            Ok(grads)
        })
    }
}

fn shape1(rows: i64, width: i64) -> Shape {
    Shape {
        heads: 1,
        rows: rows as usize,
        width: width as usize,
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

    /// The BCE loss (demo features `pos` labelled 1, policy features `neg`
    /// 0; one forward of both) and every variable's gradient, by name,
    /// differentiated by hand: no autograd graph.
    pub fn loss_and_grads(&self, pos: &Tensor, neg: &Tensor) -> (Tensor, BTreeMap<String, Tensor>) {
        tch::no_grad(|| {
            let v = self.vs.variables();
            let w = |i: usize| &v[&format!("d.l{i}.weight")];
            let b = |i: usize| &v[&format!("d.l{i}.bias")];
            let (np, nn) = (pos.size()[0], neg.size()[0]);
            let n = (np + nn) as f64;
            let x = Tensor::cat(&[pos, neg], 0).to_kind(Kind::Float);
            let a0 = b(0).addmm(&x, &w(0).tr()).relu();
            let a1 = b(1).addmm(&a0, &w(1).tr()).relu();
            let logits = b(2).addmm(&a1, &w(2).tr()).view([-1]);
            let labels = Tensor::cat(
                &[
                    Tensor::ones([np], tch::kind::FLOAT_CPU),
                    Tensor::zeros([nn], tch::kind::FLOAT_CPU),
                ],
                0,
            );
            let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
                &labels,
                None,
                None,
                tch::Reduction::Mean,
            );
            // ∂(mean BCE)/∂logit = (σ(logit) − label)/N, then back through
            // the three layers (ReLU: the gradient where the output is > 0).
            let dl = ((logits.sigmoid() - labels) / n).unsqueeze(1);
            let mut g = BTreeMap::new();
            let mut dz = dl;
            for (i, input) in [(2, &a1), (1, &a0), (0, &x)] {
                g.insert(format!("d.l{i}.weight"), dz.tr().mm(input));
                g.insert(
                    format!("d.l{i}.bias"),
                    dz.sum_dim_intlist([0i64].as_slice(), false, Kind::Float),
                );
                if i > 0 {
                    dz = input.threshold_backward(&dz.mm(w(i)), 0.0);
                }
            }
            (loss, g)
        })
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

    /// The actor's hand-written path against autograd on the same function
    /// with the tape's own dropout masks: actions, and every variable's
    /// gradient of L = Σ y·c; without dropout it is `forward` itself.
    #[test]
    fn taped_policy_backward_matches_autograd() {
        let _g = crate::torch_rng_lock();
        for (dropout, bsz) in [(0.5, 70i64), (0.0, 9)] {
            let cfg = PolicyConfig {
                hidden: vec![48, 24],
                dropout,
            };
            let pi = Policy::new(&cfg);
            let v = pi.vs.variables();
            tch::no_grad(|| {
                for (k, t) in &v {
                    if k.contains(".ln") {
                        let _ = t.shallow_clone().g_add_(&(Tensor::randn_like(t) * 0.3));
                    }
                }
            });
            let obs = Tensor::randn([bsz, OBS_DIM as i64], tch::kind::FLOAT_CPU);
            let c = Tensor::randn([bsz, ACT_DIM as i64], tch::kind::FLOAT_CPU);
            let (y, tape) = pi.forward_taped(&obs).unwrap();
            if dropout == 0.0 {
                let want = tch::no_grad(|| pi.forward(&obs, false));
                assert!(scalar(&(&y - want).abs().max()) < 1e-5);
            }
            let mut h = obs.shallow_clone();
            for i in 0..cfg.hidden.len() {
                let z =
                    h.matmul(&v[&format!("pi.l{i}.weight")].tr()) + &v[&format!("pi.l{i}.bias")];
                let n = z.layer_norm(
                    [cfg.hidden[i]],
                    Some(&v[&format!("pi.ln{i}.weight")]),
                    Some(&v[&format!("pi.ln{i}.bias")]),
                    1e-5,
                    false,
                );
                h = match &tape.masks[i] {
                    Some(m) => n.relu() * m,
                    None => n.relu(),
                };
            }
            let l = cfg.hidden.len();
            let y_ref = (h.matmul(&v[&format!("pi.l{l}.weight")].tr())
                + &v[&format!("pi.l{l}.bias")])
                .tanh();
            assert!(
                scalar(&(&y - &y_ref).abs().max()) < 1e-5,
                "p {dropout}: actions"
            );
            (&y_ref * &c).sum(Kind::Float).backward();
            let grads = pi.backward(&tape, &c).unwrap();
            assert_eq!(grads.len(), v.len(), "a gradient for every variable");
            for (k, t) in &v {
                let want = t.grad();
                let err =
                    scalar(&(&grads[k] - &want).abs().max()) / (1.0 + scalar(&want.abs().max()));
                assert!(err < 1e-4, "p {dropout}: {k}: {err}");
            }
        }
    }

    /// The discriminator's hand-written step against autograd on the
    /// same loss (`nn` layers, two forwards, BCE with logits).
    #[test]
    fn discriminator_gradients_match_autograd() {
        let _g = crate::torch_rng_lock();
        let d = Discriminator::new();
        let pos = Tensor::randn([40, DISC_DIM as i64], tch::kind::FLOAT_CPU);
        let neg = Tensor::randn([24, DISC_DIM as i64], tch::kind::FLOAT_CPU) + 0.5;
        let lp = d.logits(&pos);
        let ln = d.logits(&neg);
        let logits = Tensor::cat(&[&lp, &ln], 0);
        let labels = Tensor::cat(&[lp.ones_like(), ln.zeros_like()], 0);
        let want = logits.binary_cross_entropy_with_logits::<Tensor>(
            &labels,
            None,
            None,
            tch::Reduction::Mean,
        );
        want.backward();
        let (loss, grads) = d.loss_and_grads(&pos, &neg);
        assert!((scalar(&loss) - scalar(&want)).abs() < 1e-6);
        let v = d.vs.variables();
        assert_eq!(grads.len(), v.len(), "a gradient for every variable");
        for (k, t) in &v {
            let err = scalar(&(&grads[k] - t.grad()).abs().max());
            assert!(err < 1e-6, "{k}: {err}");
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
