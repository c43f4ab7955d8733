//! Optimisers shared by every trainer (the generator, BC, IBRL): Adam,
//! implemented here so that its moments can be checkpointed and a resumed
//! run continues with the same state.
use crate::support::error::{LearnerError, Result};
use crate::support::fused::{TorchTeam, f32s, f32s_mut, is_cpu_f32};
use s2s_kernels::ShapeError;
use std::collections::BTreeMap;
use std::path::Path;
use tch::{Tensor, nn};

/// Adam with bias correction; moments kept per named variable.
pub struct Adam {
    lr: f64,
    b1: f64,
    b2: f64,
    eps: f64,
    /// Step counter.
    pub t: i64,
    params: Vec<(String, Tensor, Tensor, Tensor)>,
}

impl Adam {
    /// Adam over every trainable variable of `vs` (β = 0.9, 0.999; ε = 1e-8).
    pub fn new(vs: &nn::VarStore, lr: f64) -> Self {
        let vars: BTreeMap<String, Tensor> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        let params = vars
            .into_iter()
            .map(|(k, p)| {
                let m = p.zeros_like().detach();
                let v = p.zeros_like().detach();
                (k, p, m, v)
            })
            .collect();
        Adam {
            lr,
            b1: 0.9,
            b2: 0.999,
            eps: 1e-8,
            t: 0,
            params,
        }
    }

    /// Sets the learning rate (for a schedule).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Clears the gradients.
    pub fn zero_grad(&mut self) {
        for (_, p, _, _) in &self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// One update from the current gradients (`.grad()` of each variable),
    /// in place (PyTorch's single-tensor Adam: `m ← lerp(m, g, 1−β1)`,
    /// `v ← lerp(v, g², 1−β2)`, `p ← p − (lr/(1−β1^t))·m / (√v/√(1−β2^t) + ε)`).
    /// CPU f32 variables take one fused pass each ([`s2s_kernels::adam_step`]
    /// on libtorch's team); others (CUDA) the same formula in tensor ops.
    pub fn step(&mut self) -> std::result::Result<(), ShapeError> {
        self.step_from(|_, p| {
            let g = p.grad();
            g.defined().then_some(g)
        })
    }

    /// One update from gradients computed without autograd (the critic's
    /// hand-written backward), by variable name; a variable without one
    /// is left as it is, like one whose `.grad()` is undefined.
    pub fn step_with(
        &mut self,
        grads: &BTreeMap<String, Tensor>,
    ) -> std::result::Result<(), ShapeError> {
        self.step_from(|k, _| grads.get(k).map(|g| g.shallow_clone()))
    }

    fn step_from(
        &mut self,
        grad: impl Fn(&str, &Tensor) -> Option<Tensor>,
    ) -> std::result::Result<(), ShapeError> {
        self.t += 1;
        let c = s2s_kernels::AdamStep::new(self.lr, self.b1, self.b2, self.eps, self.t);
        let team = TorchTeam::current();
        tch::no_grad(|| {
            for (k, p, m, v) in self.params.iter_mut() {
                let Some(g) = grad(k, p) else {
                    continue;
                };
                if [&*p, &g, &*m, &*v].into_iter().all(is_cpu_f32) {
                    // One fused pass (the same formula, s2s-kernels).
                    let mut pd = p.shallow_clone();
                    s2s_kernels::adam_step(
                        f32s_mut(&mut pd),
                        f32s(&g),
                        f32s_mut(m),
                        f32s_mut(v),
                        c,
                        &team,
                    )?;
                } else {
                    let _ = m.lerp_(&g, 1.0 - self.b1);
                    let _ = v.lerp_(&(&g * &g), 1.0 - self.b2);
                    let mut denom = v.sqrt();
                    let _ = denom.g_mul_scalar_(c.inv_sqrt_bc2 as f64);
                    let _ = denom.g_add_scalar_(self.eps);
                    // p + m / (−denom/step_size) = p − step_size·m/denom
                    let _ = denom.g_mul_scalar_(-1.0 / c.step_size as f64);
                    let _ = p.shallow_clone().addcdiv_(m, &denom);
                }
            }
            Ok(())
        })
    }

    /// Saves the moments.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, &Tensor)> = Vec::new();
        for (k, _, m, v) in &self.params {
            named.push((format!("m.{k}"), m));
            named.push((format!("v.{k}"), v));
        }
        Tensor::write_safetensors(&named, path)?;
        Ok(())
    }

    /// Loads moments saved by [`Adam::save`]; every variable must be present.
    pub fn load(&mut self, path: &Path, t: i64) -> Result<()> {
        let map: BTreeMap<String, Tensor> = Tensor::read_safetensors(path)?.into_iter().collect();
        for (k, _, m, v) in self.params.iter_mut() {
            for (prefix, dst) in [("m", &mut *m), ("v", &mut *v)] {
                let src =
                    map.get(&format!("{prefix}.{k}"))
                        .ok_or_else(|| LearnerError::Checkpoint {
                            path: path.to_path_buf(),
                            msg: format!("no Adam moment {prefix}.{k}"),
                        })?;
                tch::no_grad(|| dst.copy_(src));
            }
        }
        self.t = t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// Two steps on `f(p) = Σ c·p²` against Adam computed by hand in f64:
    /// the fused kernel (an f32 variable) and the tensor-op path it falls
    /// back to (an f64 one, as a CUDA variable would).
    #[test]
    fn adam_matches_the_textbook_update() {
        for kind in [Kind::Float, Kind::Double] {
            let mut vs = nn::VarStore::new(Device::Cpu);
            let _ = vs.root().var("p", &[3], nn::Init::Const(0.0));
            if kind == Kind::Double {
                vs.double();
            }
            let p = vs.variables()["p"].shallow_clone();
            assert_eq!(p.kind(), kind);
            let p0 = [1.0f64, -2.0, 0.5];
            let c = [1.0f64, 0.1, 3.0];
            tch::no_grad(|| {
                p.shallow_clone()
                    .copy_(&Tensor::from_slice(&p0).to_kind(kind));
            });
            let (lr, b1, b2, eps) = (0.01, 0.9, 0.999, 1e-8);
            let mut opt = Adam::new(&vs, lr);
            let (mut want, mut m, mut v) = (p0, [0.0f64; 3], [0.0f64; 3]);
            for t in 1..=2 {
                opt.zero_grad();
                let ct = Tensor::from_slice(&c).to_kind(kind);
                (&ct * &p * &p).sum(kind).backward();
                opt.step().unwrap();
                for i in 0..3 {
                    let g = 2.0 * c[i] * want[i];
                    m[i] = b1 * m[i] + (1.0 - b1) * g;
                    v[i] = b2 * v[i] + (1.0 - b2) * g * g;
                    let mh = m[i] / (1.0 - b1.powi(t));
                    let vh = v[i] / (1.0 - b2.powi(t));
                    want[i] -= lr * mh / (vh.sqrt() + eps);
                }
            }
            let got: Vec<f64> = Vec::try_from(&p.to_kind(Kind::Double)).unwrap();
            for i in 0..3 {
                assert!(
                    (got[i] - want[i]).abs() < 1e-6,
                    "{kind:?} p[{i}] = {} want {}",
                    got[i],
                    want[i]
                );
            }
            assert_eq!(opt.t, 2);
        }
    }
}
