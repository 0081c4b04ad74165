//! [`MlpView`]: an [`Mlp`]'s parameters read in place for a graph-free forward and backward
//! pass, and the [`Trace`] of activations the backward pass needs.

use candle_core::{CpuStorage, Layout, StorageRef};

use crate::Result;
use crate::nets::matmul::Epilogue;

use super::*;

/// Forward activations kept for [`MlpView::backward`].
#[derive(Debug)]
pub(crate) struct Trace {
    /// Post-activation outputs of the hidden layers, `(rows, sizes[l + 1])` each.
    hidden: Vec<CpuStorage>,
    /// The linear output, `(rows, output_dim)`.
    pub(crate) out: Vec<f32>,
}

/// Read access to an [`Mlp`]'s parameters for a manual (graph-free) forward and backward pass.
/// Holds read locks on the variables: drop it before updating them.
pub(crate) struct MlpView<'a> {
    pub(super) w: Vec<(StorageRef<'a>, usize)>,
    pub(super) b: Vec<(StorageRef<'a>, usize)>,
    pub(crate) sizes: &'a [usize],
    pub(super) activation: Activation,
}

impl MlpView<'_> {
    /// Layer `l`'s weights `(in, out)` row-major.
    pub(crate) fn weights(&self, l: usize) -> Result<&[f32]> {
        let (s, o) = &self.w[l];
        let n = self.sizes[l] * self.sizes[l + 1];
        Ok(&cpu_of(s)?.as_slice::<f32>()?[*o..*o + n])
    }

    fn bias(&self, l: usize) -> Result<&[f32]> {
        let (s, o) = &self.b[l];
        Ok(&cpu_of(s)?.as_slice::<f32>()?[*o..*o + self.sizes[l + 1]])
    }

    /// `x W_l + b_l` for a `(rows, sizes[l])` input.
    pub(crate) fn linear(&self, l: usize, x: &CpuStorage, rows: usize) -> Result<Vec<f32>> {
        self.layer(l, x, rows, false)
    }

    dispatch_method! {
        /// `x W_l + b_l`, with the hidden activation applied in the same pass if `act`.
        fn layer / layer_avx2 => layer_body(&self, l: usize, x: &CpuStorage, rows: usize, act: bool) -> Result<Vec<f32>>
    }

    #[inline(always)]
    pub(super) fn layer_body(
        &self,
        l: usize,
        x: &CpuStorage,
        rows: usize,
        act: bool,
    ) -> Result<Vec<f32>> {
        let (i, o) = (self.sizes[l], self.sizes[l + 1]);
        let (ws, wo) = &self.w[l];
        let b = self.bias(l)?;
        if o > THIN {
            // The bias (and a relu) are applied as the product is written.
            let relu = act && self.activation == Activation::Relu;
            let mut z = gemm(
                x,
                &dense(rows, i),
                cpu_of(ws)?,
                &Layout::contiguous_with_offset((i, o), *wo),
                (rows, o, i),
                if relu {
                    Epilogue::BiasRelu(b)
                } else {
                    Epilogue::Bias(b)
                },
            )?;
            if act && self.activation == Activation::Tanh {
                z.iter_mut().for_each(|v| *v = tanh(*v));
            }
            return Ok(z);
        }
        let wt = transpose(self.weights(l)?, i, o);
        let mut z = vec![0.0f32; rows * o];
        for (x, z) in f32_of(x).chunks_exact(i).zip(z.chunks_exact_mut(o)) {
            for (z, w) in z.iter_mut().zip(wt.chunks_exact(i)) {
                *z = dot(x, w);
            }
        }
        match (act, self.activation) {
            (false, _) => add_rows(&mut z, b, |v| v),
            (true, Activation::Relu) => add_rows(&mut z, b, |v| v.max(0.0)),
            (true, Activation::Tanh) => add_rows(&mut z, b, tanh),
        }
        Ok(z)
    }

    dispatch_method! {
        /// The rest of a forward pass from the first layer's pre-activation `z1`.
        pub(crate) fn finish / finish_avx2 => finish_pre(&self, rows: usize, z1: Vec<f32>) -> Result<Trace>
    }

    #[inline(always)]
    pub(super) fn finish_pre(&self, rows: usize, z1: Vec<f32>) -> Result<Trace> {
        let mut z = z1;
        if self.sizes.len() > 2 {
            match self.activation {
                Activation::Relu => z.iter_mut().for_each(|v| *v = v.max(0.0)),
                Activation::Tanh => z.iter_mut().for_each(|v| *v = tanh(*v)),
            }
        }
        self.finish_body(rows, z)
    }

    /// The rest of a forward pass from the first layer's output `h1` (activated if the layer
    /// is hidden).
    #[inline(always)]
    fn finish_body(&self, rows: usize, h1: Vec<f32>) -> Result<Trace> {
        let n = self.sizes.len() - 1;
        let mut hidden = Vec::with_capacity(n - 1);
        let mut z = h1;
        for l in 1..n {
            hidden.push(CpuStorage::F32(z));
            // Bias and activation of the hidden layers in one pass.
            z = self.layer_body(l, &hidden[l - 1], rows, l + 1 < n)?;
        }
        Ok(Trace { hidden, out: z })
    }

    dispatch_method! {
        /// A forward pass on a `(rows, input_dim)` input, keeping the activations.
        pub(crate) fn forward / forward_avx2 => forward_body(&self, x: &CpuStorage, rows: usize) -> Result<Trace>
    }

    #[inline(always)]
    fn forward_body(&self, x: &CpuStorage, rows: usize) -> Result<Trace> {
        // The first layer's activation applied as its product is written.
        let h1 = self.layer_body(0, x, rows, self.sizes.len() > 2)?;
        self.finish_body(rows, h1)
    }

    dispatch_method! {
        /// Back-propagates `dout` (the loss gradient of the linear output) through a forward
        /// pass. With `x` (the forward's input), also returns the parameter gradients in
        /// [`Mlp::vars`] order; always returns the gradient of the first layer's pre-activation.
        pub(crate) fn backward / backward_avx2 => backward_body(&self, x: Option<&CpuStorage>, trace: &Trace, dout: Vec<f32>, rows: usize) -> Result<(Vec<Vec<f32>>, Vec<f32>)>
    }

    #[inline(always)]
    pub(super) fn backward_body(
        &self,
        x: Option<&CpuStorage>,
        trace: &Trace,
        dout: Vec<f32>,
        rows: usize,
    ) -> Result<(Vec<Vec<f32>>, Vec<f32>)> {
        let n = self.sizes.len() - 1;
        let mut grads = vec![Vec::new(); if x.is_some() { 2 * n } else { 0 }];
        let mut dz = CpuStorage::F32(dout);
        for l in (0..n).rev() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            if let Some(x) = x {
                let input = if l == 0 { x } else { &trace.hidden[l - 1] };
                grads[2 * l] = if o <= THIN {
                    // dW^T row j = sum over rows of dz[r, j] * input row r.
                    let mut gt = vec![0.0f32; o * i];
                    for (h, d) in f32_of(input)
                        .chunks_exact(i)
                        .zip(f32_of(&dz).chunks_exact(o))
                    {
                        for (g, d) in gt.chunks_exact_mut(i).zip(d) {
                            axpy(*d, h, g);
                        }
                    }
                    transpose(&gt, o, i)
                } else {
                    gemm(
                        input,
                        &transposed(rows, i, 0),
                        &dz,
                        &dense(rows, o),
                        (i, o, rows),
                        Epilogue::None,
                    )?
                };
                let mut db = vec![0.0f32; o];
                for row in f32_of(&dz).chunks_exact(o) {
                    for (a, g) in db.iter_mut().zip(row) {
                        *a += g;
                    }
                }
                grads[2 * l + 1] = db;
            }
            if l == 0 {
                break;
            }
            let (ws, wo) = &self.w[l];
            let h = f32_of(&trace.hidden[l - 1]);
            let relu = self.activation == Activation::Relu;
            let mut dh = if o <= THIN {
                let wt = transpose(self.weights(l)?, i, o);
                let mut dh = vec![0.0f32; rows * i];
                for (h, d) in dh.chunks_exact_mut(i).zip(f32_of(&dz).chunks_exact(o)) {
                    for (w, d) in wt.chunks_exact(i).zip(d) {
                        axpy(*d, w, h);
                    }
                }
                if relu {
                    Epilogue::ReluMask(h).apply(&mut dh, i);
                }
                dh
            } else {
                // Through a relu, the mask is applied as the product is written.
                gemm(
                    &dz,
                    &dense(rows, o),
                    cpu_of(ws)?,
                    &transposed(i, o, *wo),
                    (rows, i, o),
                    if relu {
                        Epilogue::ReluMask(h)
                    } else {
                        Epilogue::None
                    },
                )?
            };
            if self.activation == Activation::Tanh {
                dh.iter_mut().zip(h).for_each(|(d, h)| *d *= 1.0 - h * h);
            }
            dz = CpuStorage::F32(dh);
        }
        Ok((grads, into_f32(dz)?))
    }
}
