//! Multi-layer perceptrons with seeded initialisation, and the operations self-play needs on
//! them: hard copies (replacement), soft updates (target networks), named parameters
//! (checkpoints).

use candle_core::{DType, Device, StorageRef, Tensor, Var};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use crate::Result;

/// Defines `$name`, a method that runs `$body` (an `#[inline(always)]` method with the same
/// arguments) compiled for AVX2/FMA when `avx2` says so, and as portable code otherwise.
macro_rules! dispatch_method {
    ($(#[$m:meta])* $vis:vis fn $name:ident / $avx:ident => $body:ident (&self $(, $a:ident : $t:ty)*) -> $r:ty) => {
        $(#[$m])*
        $vis fn $name(&self $(, $a: $t)*) -> $r {
            #[cfg(target_arch = "x86_64")]
            if avx2() {
                // SAFETY: the CPU has AVX2 and FMA (checked by `avx2`). A measured hot path
                // (STYLE: no unsafe code otherwise).
                #[allow(unsafe_code)]
                return unsafe { self.$avx($($a),*) };
            }
            self.$body($($a),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $avx(&self $(, $a: $t)*) -> $r {
            self.$body($($a),*)
        }
    };
}

mod kernels;
pub(crate) mod matmul;
mod storage;
#[cfg(test)]
mod tests;
mod view;

pub use kernels::tanh;
pub(crate) use kernels::*;
pub(crate) use storage::*;
pub(crate) use view::MlpView;

/// Hidden-layer activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// max(0, x), the paper's choice.
    Relu,
    /// tanh(x).
    Tanh,
}

/// One fully connected layer `y = x W + b`, `W` stored as `(in, out)` so no transpose is needed.
#[derive(Debug, Clone)]
pub struct Dense {
    /// Weights, shape `(in, out)`.
    pub w: Var,
    /// Bias, shape `(out)`.
    pub b: Var,
}

/// A multi-layer perceptron: `sizes[0]` inputs, hidden layers with `activation`, linear output.
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<Dense>,
    sizes: Vec<usize>,
    activation: Activation,
}

fn uniform(
    rng: &mut Pcg64Mcg,
    n: usize,
    bound: f32,
    device: &Device,
    shape: &[usize],
) -> Result<Var> {
    let data: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..=bound)).collect();
    Ok(Var::from_tensor(&Tensor::from_vec(data, shape, device)?)?)
}

impl Mlp {
    /// A new network. Weights and biases of every layer are uniform in `±1/sqrt(fan_in)` (as
    /// PyTorch's `Linear`), except the output layer, uniform in `±out_scale` (DDPG's 3e-3 keeps
    /// initial actions and values near zero). All randomness comes from `rng`.
    pub fn new(
        sizes: &[usize],
        activation: Activation,
        out_scale: f32,
        rng: &mut Pcg64Mcg,
        device: &Device,
    ) -> Result<Mlp> {
        if sizes.len() < 2 || sizes.contains(&0) {
            return Err(crate::ModelError::Config(format!(
                "a network needs at least an input and an output size, all positive; got {sizes:?}"
            )));
        }
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        for (k, io) in sizes.windows(2).enumerate() {
            let (i, o) = (io[0], io[1]);
            let last = k == sizes.len() - 2;
            let bound = if last {
                out_scale
            } else {
                1.0 / (i as f32).sqrt()
            };
            layers.push(Dense {
                w: uniform(rng, i * o, bound, device, &[i, o])?,
                b: uniform(rng, o, bound, device, &[o])?,
            });
        }
        Ok(Mlp {
            layers,
            sizes: sizes.to_vec(),
            activation,
        })
    }

    /// Rebuilds a network from per-layer `(weights (in, out) row-major, bias)` values.
    pub fn from_layers(
        sizes: &[usize],
        activation: Activation,
        layers: &[(Vec<f32>, Vec<f32>)],
        device: &Device,
    ) -> Result<Mlp> {
        if sizes.len() < 2 || layers.len() != sizes.len() - 1 {
            return Err(crate::ModelError::Config(format!(
                "{} layers do not fit sizes {sizes:?}",
                layers.len()
            )));
        }
        let layers = layers
            .iter()
            .zip(sizes.windows(2))
            .map(|((w, b), io)| {
                Ok(Dense {
                    w: Var::from_tensor(&Tensor::from_slice(w, (io[0], io[1]), device)?)?,
                    b: Var::from_tensor(&Tensor::from_slice(b, io[1], device)?)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Mlp {
            layers,
            sizes: sizes.to_vec(),
            activation,
        })
    }

    /// Per-layer `(weights, bias)` values (for snapshots).
    pub fn to_layers(&self) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
        self.layers
            .iter()
            .map(|l| Ok((to_vec(l.w.as_tensor())?, to_vec(l.b.as_tensor())?)))
            .collect()
    }

    /// The hidden activation.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// Layer sizes, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Inputs expected.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Outputs produced.
    pub fn output_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Forward pass on a `(batch, input_dim)` tensor.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let n = self.layers.len();
        for (k, l) in self.layers.iter().enumerate() {
            h = h.matmul(l.w.as_tensor())?.broadcast_add(l.b.as_tensor())?;
            if k + 1 < n {
                h = match self.activation {
                    Activation::Relu => h.relu()?,
                    Activation::Tanh => h.tanh()?,
                };
            }
        }
        Ok(h)
    }

    /// Every parameter, layer by layer (weight, then bias).
    pub fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|l| [l.w.clone(), l.b.clone()])
            .collect()
    }

    /// Parameters with stable names: `{prefix}.{k}.w` and `{prefix}.{k}.b`.
    pub fn named_vars(&self, prefix: &str) -> Vec<(String, Var)> {
        self.layers
            .iter()
            .enumerate()
            .flat_map(|(k, l)| {
                [
                    (format!("{prefix}.{k}.w"), l.w.clone()),
                    (format!("{prefix}.{k}.b"), l.b.clone()),
                ]
            })
            .collect()
    }

    /// An independent copy (new parameter storage).
    pub fn deep_clone(&self) -> Result<Mlp> {
        let layers = self
            .layers
            .iter()
            .map(|l| {
                Ok(Dense {
                    w: Var::from_tensor(&l.w.as_tensor().copy()?)?,
                    b: Var::from_tensor(&l.b.as_tensor().copy()?)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Mlp {
            layers,
            sizes: self.sizes.clone(),
            activation: self.activation,
        })
    }

    /// Overwrites these parameters with `src`'s (same architecture).
    pub fn copy_from(&self, src: &Mlp) -> Result<()> {
        for (d, s) in self.vars().iter().zip(src.vars()) {
            d.set(&s.as_tensor().copy()?)?;
        }
        Ok(())
    }

    /// Polyak averaging `θ <- (1 - τ) θ + τ θ_src`, the target-network update (one pass over
    /// each parameter's values).
    pub fn soft_update_from(&self, src: &Mlp, tau: f64) -> Result<()> {
        let (keep, take) = ((1.0 - tau) as f32, tau as f32);
        for (dl, sl) in self.layers.iter().zip(&src.layers) {
            for (d, s) in [(&dl.w, &sl.w), (&dl.b, &sl.b)] {
                crate::error::check_len("soft update", s.elem_count(), d.elem_count())?;
                if shares_storage(d.as_tensor(), s.as_tensor()) {
                    // θ_src is θ (one lock: the nested read below would wait for itself).
                    with_values_mut(d.as_tensor(), |dv| {
                        dv.iter_mut().for_each(|d| *d = keep * *d + take * *d)
                    })?;
                    continue;
                }
                // In place, one vectorized pass (no allocation, no copy back).
                with_values_mut(d.as_tensor(), |dv| {
                    with_values(s.as_tensor(), |sv| {
                        for (d, s) in dv.iter_mut().zip(sv) {
                            *d = keep * *d + take * s;
                        }
                    })
                })??;
            }
        }
        Ok(())
    }

    /// Read access to the parameters for the manual update path.
    pub(crate) fn view(&self) -> MlpView<'_> {
        fn lock(v: &Var) -> (StorageRef<'_>, usize) {
            let (s, l) = v.as_tensor().storage_and_layout();
            (s, l.start_offset())
        }
        MlpView {
            w: self.layers.iter().map(|l| lock(&l.w)).collect(),
            b: self.layers.iter().map(|l| lock(&l.b)).collect(),
            sizes: &self.sizes,
            activation: self.activation,
        }
    }

    /// Parameter count.
    pub fn parameters(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }
}

/// Rows of `data` (row-major, `cols` wide) as a `(rows, cols)` f32 tensor.
pub fn matrix(data: &[f32], cols: usize, device: &Device) -> Result<Tensor> {
    let rows = data.len().checked_div(cols).unwrap_or(0);
    crate::error::check_len("matrix", data.len(), rows * cols)?;
    Ok(Tensor::from_slice(data, (rows, cols), device)?)
}

/// A tensor's values as a flat vector.
pub fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?)
}
