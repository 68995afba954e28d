//! Adam with global gradient-norm clipping, its state kept in tensors so a
//! checkpoint resumes exactly (candle's AdamW exposes no state).

use std::collections::HashMap;

use candle_core::{backprop::GradStore, Result, Tensor, Var};

/// Adam's moments for a set of variables.
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken.
    pub t: u64,
    /// First moments by variable name.
    pub m: HashMap<String, Tensor>,
    /// Second moments by variable name.
    pub v: HashMap<String, Tensor>,
}

impl Adam {
    /// Adam (β = 0.9, 0.999; ε = 1e-5 as in MAPPO's reference) at `lr`.
    pub fn new(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            t: 0,
            m: HashMap::new(),
            v: HashMap::new(),
        }
    }

    /// Global L2 norm of the gradients of `vars`.
    pub fn grad_norm(vars: &[(String, Var)], grads: &GradStore) -> Result<f64> {
        let mut total = 0.0f64;
        for (_, v) in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                total += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        Ok(total.sqrt())
    }

    /// One step over `vars`, gradients first scaled so their global norm is
    /// at most `max_norm`. Returns the norm before clipping.
    pub fn step(&mut self, vars: &[(String, Var)], grads: &GradStore, max_norm: f64) -> Result<f64> {
        let norm = Self::grad_norm(vars, grads)?;
        let scale = if norm > max_norm && norm > 0.0 {
            max_norm / norm
        } else {
            1.0
        };
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        for (name, var) in vars {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            // Detached: moments must not drag the history of every earlier
            // step along (that graph grows without bound).
            let g = (g.detach() * scale)?;
            let m = match self.m.get(name) {
                Some(m) => ((m * self.beta1)? + (&g * (1.0 - self.beta1))?)?,
                None => (&g * (1.0 - self.beta1))?,
            };
            let v = match self.v.get(name) {
                Some(v) => ((v * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?,
                None => (g.sqr()? * (1.0 - self.beta2))?,
            };
            let (m, v) = (m.detach(), v.detach());
            let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + self.eps)?)?;
            var.set(&(var.as_tensor().detach() - (update * self.lr)?)?)?;
            self.m.insert(name.clone(), m);
            self.v.insert(name.clone(), v);
        }
        Ok(norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn moments_carry_no_graph_and_descend() -> Result<()> {
        let x = Var::new(&[3.0f32, -2.0], &Device::Cpu)?;
        let vars = vec![("x".to_string(), x.clone())];
        let mut adam = Adam::new(0.1);
        for _ in 0..200 {
            let loss = x.as_tensor().sqr()?.sum_all()?;
            adam.step(&vars, &loss.backward()?, 10.0)?;
        }
        assert!(
            !adam.m["x"].track_op() && !adam.v["x"].track_op(),
            "moments keep a graph"
        );
        let v: Vec<f32> = x.as_tensor().to_vec1()?;
        assert!(v.iter().all(|a| a.abs() < 0.1), "did not descend: {v:?}");
        Ok(())
    }
}
