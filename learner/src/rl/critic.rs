//! The critic ensemble: E Q heads Q_e(s, a), each a LayerNorm MLP, computed
//! together, with a hand-written backward instead of autograd.
//!
//! Every layer of the E heads is one stacked weight `[E, in, out]` and one
//! batched matmul (`baddbmm`, libtorch's sgemm), not a loop over heads.
//! Between the matmuls, each hidden layer's LayerNorm + affine + ReLU (and
//! the last one's scalar head) is one fused row kernel of `s2s-kernels`,
//! forward and backward, run on libtorch's own OpenMP team
//! ([`crate::support::fused`]). The forward keeps what the backward needs in a
//! [`Tape`]; [`Critic::backward`] returns the weight gradients (for
//! [`crate::support::optim::Adam::step_with`]) and/or ∂L/∂(s, a) (for the actor's
//! loss, which needs no critic weight gradients at all). The update it
//! serves is `learner/src/rl/ibrl.rs`; the speed-up against autograd is in
//! learner/RL_BENCHMARKS.md.
//!
//! Head `e` is the same function as an `nn::linear`/`nn::layer_norm` MLP with
//! slice `e` of the stacked weights (tested against autograd below).
use super::features::{ACT_DIM, OBS_DIM};
use super::nets::soft_update;
use crate::support::fused::{TorchTeam, f32s, f32s_mut};
use s2s_kernels::{Affine, Grads, Head, Out, Shape, ShapeError, Upstream};
use std::collections::BTreeMap;
use tch::{Device, Kind, Tensor, nn};

/// LayerNorm's ε (torch's default).
const LN_EPS: f32 = 1e-5;

/// The critic ensemble.
pub struct Critic {
    /// Its variables: `q.l{i}.w [E, in, out]`, `q.l{i}.b [E, 1, out]`,
    /// `q.ln{i}.w`, `q.ln{i}.b [E, 1, h]`.
    pub vs: nn::VarStore,
    params: Params,
    heads: usize,
    hidden: Vec<i64>,
}

/// Stacked parameters of the heads a pass runs (all of them, or a subset):
/// `w`, `b` per linear layer (the last is the scalar head), `g`, `beta` per
/// hidden layer.
struct Params {
    w: Vec<Tensor>,
    b: Vec<Tensor>,
    g: Vec<Tensor>,
    beta: Vec<Tensor>,
}

impl Params {
    fn map(&self, f: impl Fn(&Tensor) -> Tensor) -> Self {
        let m = |v: &[Tensor]| v.iter().map(&f).collect();
        Self {
            w: m(&self.w),
            b: m(&self.b),
            g: m(&self.g),
            beta: m(&self.beta),
        }
    }

    fn heads(&self) -> i64 {
        self.w[0].size()[0]
    }
}

/// What a forward keeps for its backward.
pub struct Tape {
    params: Params,
    /// The input rows `[B, in]`.
    x: Tensor,
    /// The activations that fed the next matmul, one per hidden layer but
    /// the last `[E, B, h]`.
    acts: Vec<Tensor>,
    /// n̂ of each hidden layer `[E, B, h]`.
    norms: Vec<Tensor>,
    /// 1/σ of each hidden layer's rows `[E·B]`.
    rstds: Vec<Tensor>,
}

/// What [`Critic::backward`] computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Want {
    /// The weight gradients.
    pub weights: bool,
    /// ∂L/∂(s, a).
    pub input: bool,
}

/// What [`Critic::backward`] returns.
pub struct Backward {
    /// Weight gradients by variable name (with [`Want::weights`]).
    pub grads: BTreeMap<String, Tensor>,
    /// ∂L/∂(s, a) `[B, OBS_DIM + ACT_DIM]` (with [`Want::input`]).
    pub input: Option<Tensor>,
}

impl Critic {
    /// `heads` LayerNorm MLPs of `hidden` widths (at least one).
    pub fn new(heads: usize, hidden: &[i64]) -> Self {
        Self::build(heads, hidden, true)
    }

    fn build(heads: usize, hidden: &[i64], random: bool) -> Self {
        assert!(
            !hidden.is_empty() && heads > 0,
            "a critic needs at least one head and one hidden layer"
        );
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root() / "q";
        let e = heads as i64;
        let mut params = Params {
            w: vec![],
            b: vec![],
            g: vec![],
            beta: vec![],
        };
        let mut d = (OBS_DIM + ACT_DIM) as i64;
        for (i, &h) in hidden.iter().chain(std::iter::once(&1)).enumerate() {
            // nn::linear's initialisation: Kaiming-uniform (ReLU gain) for
            // the weight, U(±1/√in) for the bias; a blank copy is zeros.
            let wb = (6.0 / d as f64).sqrt();
            let bb = 1.0 / (d as f64).sqrt();
            let l = &p / format!("l{i}");
            let (wi, bi) = if random {
                (
                    nn::Init::Uniform { lo: -wb, up: wb },
                    nn::Init::Uniform { lo: -bb, up: bb },
                )
            } else {
                (nn::Init::Const(0.0), nn::Init::Const(0.0))
            };
            params.w.push(l.var("w", &[e, d, h], wi));
            params.b.push(l.var("b", &[e, 1, h], bi));
            if i < hidden.len() {
                let ln = &p / format!("ln{i}");
                params.g.push(ln.var("w", &[e, 1, h], nn::Init::Const(1.0)));
                params
                    .beta
                    .push(ln.var("b", &[e, 1, h], nn::Init::Const(0.0)));
            }
            d = h;
        }
        Self {
            vs,
            params,
            heads,
            hidden: hidden.to_vec(),
        }
    }

    /// A copy with the same weights.
    pub fn copy(&self) -> Self {
        let c = Self::build(self.heads, &self.hidden, false);
        soft_update(&c.vs, &self.vs, 1.0);
        c
    }

    /// Number of heads.
    pub fn len(&self) -> usize {
        self.heads
    }

    /// Whether there are no heads (never: [`Critic::new`] refuses).
    pub fn is_empty(&self) -> bool {
        self.heads == 0
    }

    /// Q of every head, `[E, B]` (no gradient).
    pub fn forward(&self, obs: &Tensor, act: &Tensor) -> Result<Tensor, ShapeError> {
        Ok(self.run(self.all(), obs, act, false)?.0)
    }

    /// Q of the heads `idx` only, `[len(idx), B]` (no gradient).
    pub fn forward_heads(
        &self,
        obs: &Tensor,
        act: &Tensor,
        idx: &[usize],
    ) -> Result<Tensor, ShapeError> {
        let idx: Vec<i64> = idx.iter().map(|&i| i as i64).collect();
        let idx = Tensor::from_slice(&idx);
        let p = self.params.map(|t| t.index_select(0, &idx));
        Ok(self.run(p, obs, act, false)?.0)
    }

    /// Q of every head `[E, B]`, and the tape for [`Critic::backward`].
    pub fn forward_taped(&self, obs: &Tensor, act: &Tensor) -> Result<(Tensor, Tape), ShapeError> {
        let (q, tape) = self.run(self.all(), obs, act, true)?;
        let tape = tape.ok_or_else(|| ShapeError("a taped run kept no tape".into()))?;
        Ok((q, tape))
    }

    fn all(&self) -> Params {
        self.params.map(|t| t.shallow_clone())
    }

    fn run(
        &self,
        params: Params,
        obs: &Tensor,
        act: &Tensor,
        taped: bool,
    ) -> Result<(Tensor, Option<Tape>), ShapeError> {
        tch::no_grad(|| {
            let team = TorchTeam::current();
            let x = Tensor::cat(&[obs, act], 1)
                .to_kind(Kind::Float)
                .contiguous();
            let bsz = x.size()[0];
            let e = params.heads();
            let layers = self.hidden.len();
            let mut h = x.unsqueeze(0).expand([e, -1, -1], false);
            let (mut acts, mut norms, mut rstds) = (vec![], vec![], vec![]);
            let mut q = Tensor::empty([e, bsz], tch::kind::FLOAT_CPU);
            for i in 0..layers {
                // The bias is added by the kernel, in its pass over z.
                let mut z = h.bmm(&params.w[i]).contiguous();
                let width = z.size()[2];
                let shape = shape(e, bsz, width);
                let mut rstd = Tensor::empty([e * bsz], tch::kind::FLOAT_CPU);
                let affine = Affine {
                    gain: f32s(&params.g[i]),
                    bias: f32s(&params.beta[i]),
                };
                let last = i + 1 == layers;
                let mut a = Tensor::empty(
                    if last { vec![0] } else { vec![e, bsz, width] },
                    tch::kind::FLOAT_CPU,
                );
                let out = if last {
                    let head = Head {
                        w: f32s(&params.w[layers]),
                        b: f32s(&params.b[layers]),
                    };
                    Out::Head(head, f32s_mut(&mut q))
                } else {
                    Out::Act(f32s_mut(&mut a))
                };
                s2s_kernels::ln_relu_forward(
                    shape,
                    f32s_mut(&mut z),
                    Some(f32s(&params.b[i])),
                    affine,
                    LN_EPS,
                    f32s_mut(&mut rstd),
                    out,
                    &team,
                )?;
                if taped {
                    norms.push(z);
                    rstds.push(rstd);
                }
                if !last {
                    if taped {
                        acts.push(a.shallow_clone());
                    }
                    h = a;
                }
            }
            let tape = taped.then(|| Tape {
                params,
                x,
                acts,
                norms,
                rstds,
            });
            Ok((q, tape))
        })
    }

    /// Backward of a taped forward for the upstream gradient `dq` = ∂L/∂Q
    /// `[E, B]`.
    pub fn backward(&self, tape: &Tape, dq: &Tensor, want: Want) -> Result<Backward, ShapeError> {
        tch::no_grad(|| {
            let team = TorchTeam::current();
            let p = &tape.params;
            let layers = self.hidden.len();
            let e = p.heads();
            let bsz = tape.x.size()[0];
            let dq = dq.to_kind(Kind::Float).contiguous();
            let mut grads = BTreeMap::new();
            let mut up = None::<Tensor>;
            let mut input = None;
            for i in (0..layers).rev() {
                let width = tape.norms[i].size()[2];
                let shape = shape(e, bsz, width);
                let affine = Affine {
                    gain: f32s(&p.g[i]),
                    bias: f32s(&p.beta[i]),
                };
                let last = i + 1 == layers;
                let head = Head {
                    w: f32s(&p.w[layers]),
                    b: f32s(&p.b[layers]),
                };
                let upstream = match &up {
                    None => Upstream::Head(head, f32s(&dq)),
                    Some(da) => Upstream::Act(f32s(da)),
                };
                let mut dz = Tensor::empty([e, bsz, width], tch::kind::FLOAT_CPU);
                let zeros = |s: &[i64]| Tensor::zeros(s, tch::kind::FLOAT_CPU);
                let mut gg = zeros(&[e, 1, width]);
                let mut gb = zeros(&[e, 1, width]);
                let mut glb = zeros(&[e, 1, width]);
                let mut ghw = zeros(&[e, width, 1]);
                let mut ghb = zeros(&[e, 1, 1]);
                let g = want.weights.then(|| Grads {
                    gain: f32s_mut(&mut gg),
                    bias: f32s_mut(&mut gb),
                    lin_bias: f32s_mut(&mut glb),
                    head: last.then(|| (f32s_mut(&mut ghw), f32s_mut(&mut ghb))),
                });
                s2s_kernels::ln_relu_backward(
                    shape,
                    f32s(&tape.norms[i]),
                    f32s(&tape.rstds[i]),
                    affine,
                    upstream,
                    f32s_mut(&mut dz),
                    g,
                    &team,
                )?;
                if want.weights {
                    grads.insert(format!("q.ln{i}.w"), gg);
                    grads.insert(format!("q.ln{i}.b"), gb);
                    grads.insert(format!("q.l{i}.b"), glb);
                    if last {
                        grads.insert(format!("q.l{layers}.w"), ghw);
                        grads.insert(format!("q.l{layers}.b"), ghb);
                    }
                    // ∂W_i = in_iᵀ·∂z_i, per head.
                    let dw = if i == 0 {
                        tape.x.tr().matmul(&dz)
                    } else {
                        tape.acts[i - 1].transpose(1, 2).bmm(&dz)
                    };
                    grads.insert(format!("q.l{i}.w"), dw);
                }
                if i > 0 {
                    up = Some(dz.bmm(&p.w[i].transpose(1, 2)).contiguous());
                } else if want.input {
                    // Every head saw the same rows: their gradients add up.
                    input = Some(dz.bmm(&p.w[0].transpose(1, 2)).sum_dim_intlist(
                        [0i64].as_slice(),
                        false,
                        Kind::Float,
                    ));
                }
            }
            Ok(Backward { grads, input })
        })
    }

    /// For `L = scale · Σ_b min_e Q_e(s_b, a_b)` of a taped forward whose Q
    /// is `q` `[E, B]`: `min_e Q` `[B]` and ∂L/∂(s, a) `[B, in]`. A min's
    /// gradient flows through the one head that attains it in each row, so
    /// this backward runs only those B (head, row) pairs instead of all
    /// E·B (the same result as [`Critic::backward`] with that one-hot ∂L/∂Q,
    /// tested; at E = 10 a tenth of the work).
    pub fn min_backward(
        &self,
        tape: &Tape,
        q: &Tensor,
        scale: f64,
    ) -> Result<(Tensor, Tensor), ShapeError> {
        tch::no_grad(|| {
            let team = TorchTeam::current();
            let p = &tape.params;
            let layers = self.hidden.len();
            let e = p.heads();
            let bsz = tape.x.size()[0];
            let (q_min, argmin) = q.min_dim(0, false);
            // Row b of head argmin[b] in the stacked [E·B, h] activations.
            let flat = &argmin * bsz + Tensor::arange(bsz, (Kind::Int64, Device::Cpu));
            let heads: Vec<i64> = Vec::<i64>::try_from(&argmin).unwrap_or_default();
            // The rows each head attains the min in.
            let groups: Vec<(i64, Tensor)> = (0..e)
                .filter_map(|h| {
                    let rows: Vec<i64> = (0..bsz).filter(|&b| heads[b as usize] == h).collect();
                    (!rows.is_empty()).then(|| (h, Tensor::from_slice(&rows)))
                })
                .collect();
            // x · W_h for each row's own head: one small product per head.
            let per_head = |x: &Tensor, w: &Tensor, out_width: i64| {
                let mut out = Tensor::zeros([bsz, out_width], tch::kind::FLOAT_CPU);
                for (h, rows) in &groups {
                    let _ = out.index_copy_(0, rows, &x.index_select(0, rows).mm(&w.get(*h)));
                }
                out
            };
            let pick = |t: &Tensor| t.index_select(0, &argmin).contiguous();
            let dq = Tensor::full([bsz], scale, tch::kind::FLOAT_CPU);
            let mut up = None::<Tensor>;
            let mut dz = Tensor::new();
            for i in (0..layers).rev() {
                let width = tape.norms[i].size()[2];
                let norm = tape.norms[i].view([e * bsz, width]).index_select(0, &flat);
                let rstd = tape.rstds[i].index_select(0, &flat);
                let (g, beta) = (pick(&p.g[i]), pick(&p.beta[i]));
                let (hw, hb) = (pick(&p.w[layers]), pick(&p.b[layers]));
                let upstream = match &up {
                    None => Upstream::Head(
                        Head {
                            w: f32s(&hw),
                            b: f32s(&hb),
                        },
                        f32s(&dq),
                    ),
                    Some(da) => Upstream::Act(f32s(da)),
                };
                dz = Tensor::empty([bsz, width], tch::kind::FLOAT_CPU);
                // Each row its own "head" (its parameters gathered above).
                s2s_kernels::ln_relu_backward(
                    shape(bsz, 1, width),
                    f32s(&norm),
                    f32s(&rstd),
                    Affine {
                        gain: f32s(&g),
                        bias: f32s(&beta),
                    },
                    upstream,
                    f32s_mut(&mut dz),
                    None,
                    &team,
                )?;
                if i > 0 {
                    let prev = tape.norms[i - 1].size()[2];
                    up = Some(per_head(&dz, &p.w[i].transpose(1, 2), prev).contiguous());
                }
            }
            let input = per_head(&dz, &p.w[0].transpose(1, 2), tape.x.size()[1]);
            Ok((q_min, input))
        })
    }
}

fn shape(heads: i64, rows: i64, width: i64) -> Shape {
    Shape {
        heads: heads as usize,
        rows: rows as usize,
        width: width as usize,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::nets::{mlp_for_test, scalar};
    use tch::nn::ModuleT;

    /// The same function in autograd ops (baddbmm, layer_norm, affine,
    /// ReLU), the way the critic was computed before the fused kernels:
    /// the reference the fused passes must match.
    fn autograd_q(c: &Critic, obs: &Tensor, act: &Tensor) -> Tensor {
        let p = &c.params;
        let x = Tensor::cat(&[obs, act], 1);
        let mut h = x.unsqueeze(0).expand([c.heads as i64, -1, -1], false);
        for i in 0..p.w.len() {
            h = p.b[i].baddbmm(&h, &p.w[i], 1.0, 1.0);
            if i < p.g.len() {
                let width = h.size()[2];
                h = (h.layer_norm([width], None::<Tensor>, None::<Tensor>, 1e-5, false) * &p.g[i]
                    + &p.beta[i])
                    .relu();
            }
        }
        h.squeeze_dim(-1)
    }

    fn perturbed(heads: usize, hidden: &[i64]) -> Critic {
        let c = Critic::new(heads, hidden);
        // Move g and β off 1 and 0 so that their gradients are exercised.
        tch::no_grad(|| {
            for t in c.params.g.iter().chain(&c.params.beta) {
                let _ = t.shallow_clone().g_add_(&(Tensor::randn_like(t) * 0.3));
            }
        });
        c
    }

    fn max_err(a: &Tensor, b: &Tensor) -> f64 {
        scalar(&(a - b).abs().max())
    }

    /// Head `e` is the plain `nn::linear` / `nn::layer_norm` MLP with slice
    /// `e` of the stacked weights; a subset of heads is the same rows.
    #[test]
    fn heads_match_one_mlp_per_head_and_subsets_pick_rows() {
        let _g = crate::torch_rng_lock();
        let (heads, hidden) = (3usize, [16i64, 8]);
        let c = perturbed(heads, &hidden);
        let obs = Tensor::randn([5, OBS_DIM as i64], tch::kind::FLOAT_CPU);
        let act = Tensor::randn([5, ACT_DIM as i64], tch::kind::FLOAT_CPU);
        let q = c.forward(&obs, &act).unwrap();
        assert_eq!(q.size(), vec![heads as i64, 5]);
        let vars = c.vs.variables();
        for e in 0..heads as i64 {
            let (vs, net) = mlp_for_test((OBS_DIM + ACT_DIM) as i64, &hidden);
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
            let err = max_err(&q.get(e), &want);
            assert!(err < 1e-5, "head {e}: {err}");
        }
        let sub = c.forward_heads(&obs, &act, &[2, 0]).unwrap();
        let want = q.index_select(0, &Tensor::from_slice(&[2i64, 0]));
        assert!(max_err(&sub, &want) < 1e-6);
        let (qt, _) = c.forward_taped(&obs, &act).unwrap();
        assert!(max_err(&qt, &q) < 1e-6);
        assert!(!q.requires_grad(), "the fused forward builds no graph");
    }

    /// The hand-written backward against autograd on the same function:
    /// the critic's loss (weight gradients) and the actor's loss (the
    /// gradient to the action only), for one and two hidden layers, with 1
    /// and 2 kernel threads; and a loss on one head leaves the others'
    /// gradients at zero.
    #[test]
    fn backward_matches_autograd_for_the_critic_and_the_actor_loss() {
        let _g = crate::torch_rng_lock();
        let threads = tch::get_num_threads();
        for (hidden, bsz, t) in [(vec![32i64], 7i64, 1), (vec![24, 16], 130, 2)] {
            tch::set_num_threads(t);
            let heads = 3;
            let c = perturbed(heads, &hidden);
            let obs = Tensor::randn([bsz, OBS_DIM as i64], tch::kind::FLOAT_CPU);
            let act = Tensor::randn([bsz, ACT_DIM as i64], tch::kind::FLOAT_CPU);
            let y = Tensor::randn([bsz], tch::kind::FLOAT_CPU);
            // Critic loss Σ_e mean_b (Q − y)².
            let q_ref = autograd_q(&c, &obs, &act);
            let loss = (&q_ref - y.unsqueeze(0))
                .square()
                .mean_dim([1i64].as_slice(), false, Kind::Float)
                .sum(Kind::Float);
            loss.backward();
            let (q, tape) = c.forward_taped(&obs, &act).unwrap();
            assert!(max_err(&q, &q_ref) < 1e-5);
            let dq = (&q - y.unsqueeze(0)) * (2.0 / bsz as f64);
            let all = Want {
                weights: true,
                input: false,
            };
            let out = c.backward(&tape, &dq, all).unwrap();
            let vars = c.vs.variables();
            assert_eq!(out.grads.len(), vars.len(), "a gradient for every variable");
            for (k, v) in &vars {
                let want = v.grad();
                let got = &out.grads[k];
                assert_eq!(got.size(), v.size(), "{k}");
                let err = max_err(got, &want) / (1.0 + scalar(&want.abs().max()));
                assert!(err < 1e-4, "{hidden:?} {k}: {err}");
            }
            // Actor loss −mean_b min_e Q_e(s, a): the gradient to a.
            let a = act.detach().set_requires_grad(true);
            let qa = autograd_q(&c, &obs, &a);
            (-qa.min_dim(0, false).0.mean(Kind::Float)).backward();
            let (q, tape) = c.forward_taped(&obs, &act).unwrap();
            let idx = q.min_dim(0, false).1;
            let dq = q
                .zeros_like()
                .scatter_value(0, &idx.unsqueeze(0), -1.0 / bsz as f64);
            let back = c
                .backward(
                    &tape,
                    &dq,
                    Want {
                        weights: false,
                        input: true,
                    },
                )
                .unwrap();
            assert!(back.grads.is_empty());
            let dx = back.input.expect("input gradient");
            let da = dx.narrow(1, OBS_DIM as i64, ACT_DIM as i64);
            let err = max_err(&da, &a.grad()) / (1.0 + scalar(&a.grad().abs().max()));
            assert!(err < 1e-4, "{hidden:?} d/da: {err}");
            // The sparse min backward: the same ∂/∂(s, a) and min.
            let (q_min, dx2) = c.min_backward(&tape, &q, -1.0 / bsz as f64).unwrap();
            assert!(max_err(&q_min, &q.min_dim(0, false).0) < 1e-7);
            assert!(
                max_err(&dx2, &dx) < 1e-6,
                "{hidden:?} min_backward: {}",
                max_err(&dx2, &dx)
            );
            // One head's loss touches only that head's weights.
            let dq = q.zeros_like();
            let _ = dq.get(1).fill_(1.0);
            let out = c.backward(&tape, &dq, all).unwrap();
            let g = &out.grads["q.l0.w"];
            assert!(scalar(&g.get(1).abs().sum(Kind::Float)) > 0.0);
            for e in [0, 2] {
                assert_eq!(scalar(&g.get(e).abs().sum(Kind::Float)), 0.0, "head {e}");
            }
        }
        tch::set_num_threads(threads);
    }
}
