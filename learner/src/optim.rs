//! Optimisers shared by every trainer (the generator, BC, IBRL): Adam,
//! implemented here so that its moments can be checkpointed and a resumed
//! run continues with the same state.
use crate::error::{LearnerError, Result};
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

    /// One update from the current gradients.
    pub fn step(&mut self) {
        self.t += 1;
        let bc1 = 1.0 - self.b1.powi(self.t as i32);
        let bc2 = 1.0 - self.b2.powi(self.t as i32);
        tch::no_grad(|| {
            for (_, p, m, v) in self.params.iter_mut() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let nm = &*m * self.b1 + &g * (1.0 - self.b1);
                m.copy_(&nm);
                let nv = &*v * self.b2 + (&g * &g) * (1.0 - self.b2);
                v.copy_(&nv);
                let upd = (&*m / bc1) / ((&*v / bc2).sqrt() + self.eps) * self.lr;
                let _ = p.shallow_clone().g_sub_(&upd);
            }
        });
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
