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
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn the_avx2_build_of_the_step_gives_the_portable_builds_bits() {
        let k = AdamStep {
            b1: 0.9,
            b2: 0.999,
            nb1: 0.1,
            nb2: 0.001,
            lrc1: 1e-3 / (1.0 - 0.9f32.powi(3)),
            c2: 1.0 / (1.0 - 0.999f32.powi(3)),
            eps: 1e-8,
        };
        // Not a multiple of the chunk or the vector width.
        let n = 2_500;
        let f = |i: usize, a: f32| ((i as f32 * a).sin() * 0.3).to_bits();
        let start = |a: f32| (0..n).map(|i| f32::from_bits(f(i, a))).collect::<Vec<_>>();
        let g = start(1.3);
        let run = |avx: bool| {
            let (mut m, mut v, mut p, mut t) = (start(0.7), start(0.2), start(1.1), start(0.5));
            v.iter_mut().for_each(|x| *x = x.abs());
            let track = Some((&mut t[..], 0.99f32, 0.01f32));
            if avx {
                k.run(&mut m, &mut v, &mut p, &g, track);
            } else {
                k.run_body(&mut m, &mut v, &mut p, &g, track);
            }
            [m, v, p, t].map(|x| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        };
        // `run` takes the AVX2 build on CPUs that have it.
        assert_eq!(run(true), run(false));
    }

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
    fn fused_step_matches_the_tensor_reference() {
        // Reference: the textbook update with tensor ops, m and v kept alongside.
        let dev = Device::Cpu;
        let cfg = AdamConfig {
            lr: 0.01,
            ..AdamConfig::default()
        };
        let init = [0.5f32, -1.5, 2.0, 0.0, 3.0, -0.25];
        let x = Var::from_tensor(&Tensor::from_slice(&init, (2, 3), &dev).unwrap()).unwrap();
        let mut opt = Adam::new(vec![x.clone()], cfg).unwrap();
        let mut p = Tensor::from_slice(&init, (2, 3), &dev).unwrap();
        let (mut m, mut v) = (p.zeros_like().unwrap(), p.zeros_like().unwrap());
        for t in 1..=20i32 {
            let g: Vec<f32> = (0..6)
                .map(|i| ((i as f32 + 1.0) * (t as f32) * 0.7).sin() * (i as f32 + 0.5))
                .collect();
            let gt = Tensor::from_slice(&g, (2, 3), &dev).unwrap();
            if t % 2 == 0 {
                opt.step_values(std::slice::from_ref(&g)).unwrap();
            } else {
                // The GradStore path must give the same update.
                let loss = (x.as_tensor() * &gt).unwrap().sum_all().unwrap();
                opt.step(&loss.backward().unwrap()).unwrap();
            }
            let (b1, b2) = (cfg.beta1, cfg.beta2);
            let c1 = 1.0 / (1.0 - b1.powi(t));
            let c2 = 1.0 / (1.0 - b2.powi(t));
            m = ((&m * b1).unwrap() + (&gt * (1.0 - b1)).unwrap()).unwrap();
            v = ((&v * b2).unwrap() + (gt.sqr().unwrap() * (1.0 - b2)).unwrap()).unwrap();
            let step = ((&m * (cfg.lr * c1)).unwrap()
                / ((&v * c2).unwrap().sqrt().unwrap() + cfg.eps).unwrap())
            .unwrap();
            p = (&p - step).unwrap();
            let (got, want) = (to_vec(x.as_tensor()).unwrap(), to_vec(&p).unwrap());
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-6, "step {t}: {got:?} vs {want:?}");
            }
            let (om, ov) = opt.moments();
            for (a, b) in [(&om[0], &m), (&ov[0], &v)] {
                assert_eq!(a.dims(), &[2, 3]);
                for (a, b) in to_vec(a).unwrap().iter().zip(to_vec(b).unwrap()) {
                    assert!((a - b).abs() < 1e-6);
                }
            }
        }
        assert_eq!(opt.steps(), 20);
        assert!(opt.step_values(&[vec![0.0; 5]]).is_err());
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

    #[test]
    fn tracking_step_equals_a_step_then_a_soft_update() {
        use crate::nets::{Activation, Mlp};
        use rand::SeedableRng;
        let dev = Device::Cpu;
        let net = |seed| {
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
            // 2100 weights: more than one chunk of the fused pass.
            Mlp::new(&[30, 70, 3], Activation::Relu, 0.1, &mut rng, &dev).unwrap()
        };
        let (a, ta, b, tb) = (net(1), net(2), net(1), net(2));
        let cfg = AdamConfig {
            lr: 0.01,
            ..AdamConfig::default()
        };
        let (mut oa, mut ob) = (
            Adam::new(a.vars(), cfg).unwrap(),
            Adam::new(b.vars(), cfg).unwrap(),
        );
        for t in 0..5 {
            let g: Vec<Vec<f32>> = a
                .vars()
                .iter()
                .map(|v| {
                    (0..v.elem_count())
                        .map(|i| ((i * 7 + t) as f32 * 0.37).sin())
                        .collect()
                })
                .collect();
            oa.step_values(&g).unwrap();
            ta.soft_update_from(&a, 0.05).unwrap();
            ob.step_values_and_track(&g, &b, &tb, 0.05).unwrap();
        }
        let vals = |m: &Mlp| m.to_layers().unwrap();
        assert_eq!(vals(&a), vals(&b));
        assert_eq!(
            vals(&ta),
            vals(&tb),
            "the target must move exactly as before"
        );
        assert_eq!(oa.steps(), ob.steps());
        // A target that is the network itself falls back to the two separate steps.
        let g: Vec<Vec<f32>> = b.vars().iter().map(|v| vec![0.5; v.elem_count()]).collect();
        oa.step_values(&g).unwrap();
        a.soft_update_from(&a, 0.05).unwrap();
        ob.step_values_and_track(&g, &b, &b, 0.05).unwrap();
        assert_eq!(vals(&a), vals(&b));
    }
}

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
