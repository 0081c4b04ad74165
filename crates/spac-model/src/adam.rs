//! Adam with inspectable state.
//!
//! candle-nn's `AdamW` keeps its moment estimates private, so a checkpoint could not restore an
//! optimizer mid-run; this is the same update (Kingma & Ba, with bias correction, no weight
//! decay) with its moments exposed for saving and loading.

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::Result;
use crate::nets::{Mlp, avx2, shares_storage, to_vec, with_values_mut};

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
        // Separate storages for m and v: both are updated in place.
        let zeros = || {
            vars.iter()
                .map(|v| v.as_tensor().zeros_like())
                .collect::<candle_core::Result<Vec<_>>>()
        };
        Ok(Adam {
            m: zeros()?,
            v: zeros()?,
            vars,
            t: 0,
            cfg,
        })
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.cfg
    }

    /// Sets the learning rate of the next steps (a schedule); the moments are kept.
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// Applies one update from `grads`; parameters without a gradient are left alone.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        // Gradients are read out as plain values: candle leaves a parameter's gradient attached
        // to the graph that produced it, and folding tensors into the moments would chain every
        // step's graph to the next (memory growth and, when dropped, a stack overflow).
        let gs = self
            .vars
            .iter()
            .map(|var| grads.get(var).map(to_vec).transpose())
            .collect::<Result<Vec<Option<Vec<f32>>>>>()?;
        self.t += 1;
        for (k, g) in gs.iter().enumerate() {
            if let Some(g) = g {
                self.apply(k, g, None)?;
            }
        }
        Ok(())
    }

    /// Applies one update from plain gradients, one per parameter in construction order
    /// (row-major values, as many as the parameter has). The same update as [`Adam::step`],
    /// computed in a single pass over each parameter.
    pub fn step_values(&mut self, grads: &[Vec<f32>]) -> Result<()> {
        crate::error::check_len("gradients", grads.len(), self.vars.len())?;
        for (g, var) in grads.iter().zip(&self.vars) {
            crate::error::check_len("gradient", g.len(), var.elem_count())?;
        }
        self.t += 1;
        for (k, g) in grads.iter().enumerate() {
            self.apply(k, g, None)?;
        }
        Ok(())
    }

    /// [`Adam::step_values`] of `source` (the network this optimizer was built for), then
    /// `target.soft_update_from(source, tau)` (its target network), in one pass over each
    /// parameter: exactly the same values as the two calls one after the other.
    pub fn step_values_and_track(
        &mut self,
        grads: &[Vec<f32>],
        source: &Mlp,
        target: &Mlp,
        tau: f64,
    ) -> Result<()> {
        let (sv, tv) = (source.vars(), target.vars());
        let fusable = sv.len() == self.vars.len()
            && tv.len() == self.vars.len()
            && self.vars.iter().zip(&sv).zip(&tv).all(|((p, s), t)| {
                p.as_tensor().id() == s.as_tensor().id()
                    && t.elem_count() == p.elem_count()
                    && t.as_tensor().is_contiguous()
                    && !shares_storage(t.as_tensor(), p.as_tensor())
            });
        if !fusable {
            self.step_values(grads)?;
            return target.soft_update_from(source, tau);
        }
        crate::error::check_len("gradients", grads.len(), self.vars.len())?;
        for (g, var) in grads.iter().zip(&self.vars) {
            crate::error::check_len("gradient", g.len(), var.elem_count())?;
        }
        self.t += 1;
        for (k, g) in grads.iter().enumerate() {
            self.apply(k, g, Some((&tv[k], tau)))?;
        }
        Ok(())
    }

    /// The fused Adam update of parameter `k` at step `self.t`:
    /// `m <- b1 m + (1 - b1) g`, `v <- b2 v + (1 - b2) g^2`,
    /// `p <- p - lr c1 m / (sqrt(c2 v) + eps)` with `c1 = 1 / (1 - b1^t)`, `c2 = 1 / (1 - b2^t)`.
    /// With `track = Some((target, τ))`, also `target <- (1 - τ) target + τ p` with the new `p`.
    fn apply(&mut self, k: usize, g: &[f32], track: Option<(&Var, f64)>) -> Result<()> {
        let AdamConfig {
            lr,
            beta1,
            beta2,
            eps,
        } = self.cfg;
        let t = self.t.min(i32::MAX as u64) as i32;
        let c1 = 1.0 / (1.0 - beta1.powi(t));
        let c2 = 1.0 / (1.0 - beta2.powi(t));
        let (b1, b2, nb1, nb2) = (
            beta1 as f32,
            beta2 as f32,
            (1.0 - beta1) as f32,
            (1.0 - beta2) as f32,
        );
        let (lrc1, c2, eps) = ((lr * c1) as f32, c2 as f32, eps as f32);
        let n = g.len();
        for t in [&self.m[k], &self.v[k], self.vars[k].as_tensor()] {
            crate::error::check_len("optimizer state", t.elem_count(), n)?;
        }
        let k_ = AdamStep {
            b1,
            b2,
            nb1,
            nb2,
            lrc1,
            c2,
            eps,
        };
        // In place: m, v and the parameter are three distinct storages (see `new`, `reset`,
        // `restore`), each write-locked once per parameter; a tracking target is a fourth.
        let Some((target, tau)) = track else {
            with_values_mut(&self.m[k], |mv| {
                with_values_mut(&self.v[k], |vv| {
                    with_values_mut(self.vars[k].as_tensor(), |pv| {
                        k_.run(&mut mv[..n], &mut vv[..n], &mut pv[..n], g, None)
                    })
                })
            })???;
            return Ok(());
        };
        let (keep, take) = ((1.0 - tau) as f32, tau as f32);
        with_values_mut(&self.m[k], |mv| {
            with_values_mut(&self.v[k], |vv| {
                with_values_mut(self.vars[k].as_tensor(), |pv| {
                    with_values_mut(target.as_tensor(), |tv| {
                        k_.run(
                            &mut mv[..n],
                            &mut vv[..n],
                            &mut pv[..n],
                            g,
                            Some((&mut tv[..n], keep, take)),
                        )
                    })
                })
            })
        })????;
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
        // Own copies: the moments are updated in place and must not alias each other, the
        // parameters or the caller's tensors.
        let own = |ts: Vec<Tensor>| {
            ts.iter()
                .map(Tensor::copy)
                .collect::<candle_core::Result<Vec<_>>>()
        };
        self.m = own(m)?;
        self.v = own(v)?;
        self.t = t;
        Ok(())
    }
}

#[cfg(test)]
mod tests;

/// The constants of one Adam step (see [`Adam::apply`]), and the loop over a parameter.
#[derive(Clone, Copy)]
struct AdamStep {
    b1: f32,
    b2: f32,
    nb1: f32,
    nb2: f32,
    lrc1: f32,
    c2: f32,
    eps: f32,
}

impl AdamStep {
    /// Steps `p` (moments `m`, `v`) by the gradient `g`; with `track = Some((t, keep, take))`
    /// also `t <- keep t + take p`, chunk by chunk right after each chunk's step, while it is
    /// still in L1 (the same values as a separate pass afterwards). AVX2 where the CPU has it
    /// ([`avx2`]): the same arithmetic, twice as wide.
    fn run(
        &self,
        m: &mut [f32],
        v: &mut [f32],
        p: &mut [f32],
        g: &[f32],
        track: Option<(&mut [f32], f32, f32)>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if avx2() {
            // SAFETY: the CPU has AVX2 and FMA (checked by `avx2`). A measured hot path
            // (STYLE: no unsafe code otherwise).
            #[allow(unsafe_code)]
            return unsafe { self.run_avx2(m, v, p, g, track) };
        }
        self.run_body(m, v, p, g, track)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn run_avx2(
        &self,
        m: &mut [f32],
        v: &mut [f32],
        p: &mut [f32],
        g: &[f32],
        track: Option<(&mut [f32], f32, f32)>,
    ) {
        self.run_body(m, v, p, g, track)
    }

    #[inline(always)]
    fn run_body(
        &self,
        m: &mut [f32],
        v: &mut [f32],
        p: &mut [f32],
        g: &[f32],
        track: Option<(&mut [f32], f32, f32)>,
    ) {
        let Some((t, keep, take)) = track else {
            return self.step(m, v, p, g);
        };
        const CHUNK: usize = 1024;
        let chunks = m
            .chunks_mut(CHUNK)
            .zip(v.chunks_mut(CHUNK))
            .zip(p.chunks_mut(CHUNK).zip(t.chunks_mut(CHUNK)))
            .zip(g.chunks(CHUNK));
        for (((mc, vc), (pc, tc)), gc) in chunks {
            self.step(mc, vc, pc, gc);
            for (t, p) in tc.iter_mut().zip(pc.iter()) {
                *t = keep * *t + take * p;
            }
        }
    }

    #[inline(always)]
    fn step(&self, mv: &mut [f32], vv: &mut [f32], pv: &mut [f32], g: &[f32]) {
        let AdamStep {
            b1,
            b2,
            nb1,
            nb2,
            lrc1,
            c2,
            eps,
        } = *self;
        // Zipped slices: no bounds checks, so the loop vectorizes.
        for (((m, v), p), &g) in mv.iter_mut().zip(vv.iter_mut()).zip(pv).zip(g) {
            let m1 = b1 * *m + nb1 * g;
            let v1 = b2 * *v + nb2 * (g * g);
            *m = m1;
            *v = v1;
            *p -= (lrc1 * m1) / ((v1 * c2).sqrt() + eps);
        }
    }
}
