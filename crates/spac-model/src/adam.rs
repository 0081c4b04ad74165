//! Adam with inspectable state.
//!
//! candle-nn's `AdamW` keeps its moment estimates private, so a checkpoint could not restore an
//! optimizer mid-run; this is the same update (Kingma & Ba, with bias correction, no weight
//! decay) with its moments exposed for saving and loading.

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::Result;

/// Adam hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to the denominator for stability.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam over a fixed list of parameters.
#[derive(Debug)]
pub struct Adam {
    vars: Vec<Var>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: u64,
    cfg: AdamConfig,
}

impl Adam {
    /// An optimizer with zero moments.
    pub fn new(vars: Vec<Var>, cfg: AdamConfig) -> Result<Adam> {
        let m = vars
            .iter()
            .map(|v| v.as_tensor().zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Adam {
            v: m.clone(),
            m,
            vars,
            t: 0,
            cfg,
        })
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.cfg
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// Applies one update from `grads`; parameters without a gradient are left alone.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let AdamConfig {
            lr,
            beta1,
            beta2,
            eps,
        } = self.cfg;
        let t = self.t as i32;
        let c1 = 1.0 / (1.0 - beta1.powi(t));
        let c2 = 1.0 / (1.0 - beta2.powi(t));
        for ((var, m), v) in self
            .vars
            .iter()
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            let Some(g) = grads.get(var) else { continue };
            // candle leaves parameter gradients attached to the graph that produced them; folding
            // them into the moments unchanged would chain every step's graph to the next (memory
            // growth, slower steps, and a stack overflow when the chain is finally dropped).
            let g = g.detach();
            let g = &g;
            *m = ((&*m * beta1)? + (g * (1.0 - beta1))?)?;
            *v = ((&*v * beta2)? + (g.sqr()? * (1.0 - beta2))?)?;
            let step = ((&*m * (lr * c1))? / ((&*v * c2)?.sqrt()? + eps)?)?;
            var.set(&(var.as_tensor() - step)?)?;
        }
        Ok(())
    }

    /// Forgets the moments and the step count (after a replacement copies in new weights).
    pub fn reset(&mut self) -> Result<()> {
        for (m, v) in self.m.iter_mut().zip(self.v.iter_mut()) {
            *m = m.zeros_like()?;
            *v = v.zeros_like()?;
        }
        self.t = 0;
        Ok(())
    }

    /// The first and second moments, parameter by parameter (for checkpoints).
    pub fn moments(&self) -> (&[Tensor], &[Tensor]) {
        (&self.m, &self.v)
    }

    /// Restores moments and step count saved by [`Adam::moments`] / [`Adam::steps`]; shapes
    /// must match the parameters.
    pub fn restore(&mut self, m: Vec<Tensor>, v: Vec<Tensor>, t: u64) -> Result<()> {
        crate::error::check_len("optimizer first moments", m.len(), self.vars.len())?;
        crate::error::check_len("optimizer second moments", v.len(), self.vars.len())?;
        for ((var, a), b) in self.vars.iter().zip(&m).zip(&v) {
            if a.dims() != var.dims() || b.dims() != var.dims() {
                return Err(crate::ModelError::Checkpoint {
                    path: "<optimizer>".into(),
                    reason: format!(
                        "moment shape {:?}/{:?} does not match parameter {:?}",
                        a.dims(),
                        b.dims(),
                        var.dims()
                    ),
                });
            }
        }
        self.m = m;
        self.v = v;
        self.t = t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn first_step_moves_each_parameter_by_lr_against_the_gradient_sign() {
        // Reference (any Adam): after one step with bias correction, m_hat = g, v_hat = g^2,
        // so the update is lr * g / (|g| + eps) = lr * sign(g).
        let x =
            Var::from_tensor(&Tensor::new(&[1.0f32, -2.0, 3.0], &Device::Cpu).unwrap()).unwrap();
        let mut opt = Adam::new(
            vec![x.clone()],
            AdamConfig {
                lr: 0.1,
                ..AdamConfig::default()
            },
        )
        .unwrap();
        // loss = sum(x^2 * [1, 1, 0]) -> grad = [2, -4, 0]
        let mask = Tensor::new(&[1.0f32, 1.0, 0.0], &Device::Cpu).unwrap();
        let loss = (x.as_tensor().sqr().unwrap() * &mask)
            .unwrap()
            .sum_all()
            .unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        let got = x.as_tensor().to_vec1::<f32>().unwrap();
        assert!(
            (got[0] - 0.9).abs() < 1e-5
                && (got[1] + 1.9).abs() < 1e-5
                && (got[2] - 3.0).abs() < 1e-6,
            "{got:?}"
        );
        assert_eq!(opt.steps(), 1);
        opt.reset().unwrap();
        assert_eq!(opt.steps(), 0);
        assert_eq!(opt.moments().0[0].to_vec1::<f32>().unwrap(), [0.0; 3]);
    }

    #[test]
    fn minimises_a_quadratic() {
        let x = Var::from_tensor(&Tensor::new(&[5.0f32], &Device::Cpu).unwrap()).unwrap();
        let mut opt = Adam::new(
            vec![x.clone()],
            AdamConfig {
                lr: 0.1,
                ..AdamConfig::default()
            },
        )
        .unwrap();
        for _ in 0..500 {
            let loss = (x.as_tensor() - 2.0)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
        }
        let v = x.as_tensor().to_vec1::<f32>().unwrap()[0];
        assert!((v - 2.0).abs() < 0.05, "{v}");
    }
}
