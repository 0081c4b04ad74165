//! Multi-layer perceptrons with seeded initialisation, and the operations self-play needs on
//! them: hard copies (replacement), soft updates (target networks), named parameters
//! (checkpoints).

use candle_core::{CpuStorage, DType, Device, Layout, Shape, Storage, StorageRef, Tensor, Var};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use crate::Result;
use crate::matmul::Epilogue;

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

/// Calls `f` with a tensor's values as a row-major f32 slice, without a copy when the tensor is
/// a contiguous f32 CPU tensor (a copy otherwise).
pub(crate) fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    if t.dtype() == DType::F32 && t.layout().is_contiguous() {
        let (st, l) = t.storage_and_layout();
        if let Storage::Cpu(cpu) = &*st {
            let v = cpu.as_slice::<f32>()?;
            let o = l.start_offset();
            return Ok(f(&v[o..o + t.elem_count()]));
        }
    }
    Ok(f(&to_vec(t)?))
}

/// Calls `f` with a tensor's values as a mutable row-major f32 slice, in place (no copy, no
/// allocation). The tensor must be a contiguous f32 CPU tensor; its storage is write-locked
/// during `f`, so `f` must not touch the same storage through another handle.
pub(crate) fn with_values_mut<R>(t: &Tensor, f: impl FnOnce(&mut [f32]) -> R) -> Result<R> {
    struct Op<F, R> {
        f: std::cell::Cell<Option<F>>,
        out: std::cell::Cell<Option<R>>,
        n: usize,
    }
    impl<F: FnOnce(&mut [f32]) -> R, R> candle_core::InplaceOp1 for Op<F, R> {
        fn name(&self) -> &'static str {
            "spac-values-mut"
        }
        fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
            let (CpuStorage::F32(v), true) = (s, l.is_contiguous()) else {
                candle_core::bail!("in-place update needs a contiguous f32 tensor")
            };
            let o = l.start_offset();
            if let Some(f) = self.f.take() {
                self.out.set(Some(f(&mut v[o..o + self.n])));
            }
            Ok(())
        }
    }
    let op = Op {
        f: std::cell::Cell::new(Some(f)),
        out: std::cell::Cell::new(None),
        n: t.elem_count(),
    };
    t.inplace_op1(&op)?;
    op.out
        .into_inner()
        .ok_or_else(|| crate::ModelError::Config("the in-place update needs CPU tensors".into()))
}

/// Whether two CPU tensors are views of one storage (then one cannot be read while the other
/// is written in place).
pub(crate) fn shares_storage(a: &Tensor, b: &Tensor) -> bool {
    let (sa, _) = a.storage_and_layout();
    let (sb, _) = b.storage_and_layout();
    match (&*sa, &*sb) {
        (Storage::Cpu(CpuStorage::F32(x)), Storage::Cpu(CpuStorage::F32(y))) => {
            std::ptr::eq(x.as_ptr(), y.as_ptr())
        }
        _ => false,
    }
}

fn cpu_of<'a>(s: &'a StorageRef<'_>) -> Result<&'a CpuStorage> {
    match &**s {
        Storage::Cpu(c) => Ok(c),
        _ => Err(crate::ModelError::Config(
            "the manual update path needs CPU tensors".into(),
        )),
    }
}

fn into_f32(s: CpuStorage) -> Result<Vec<f32>> {
    match s {
        CpuStorage::F32(v) => Ok(v),
        _ => Err(crate::ModelError::Config(
            "the manual update path needs f32 tensors".into(),
        )),
    }
}

fn f32_of(s: &CpuStorage) -> &[f32] {
    match s {
        CpuStorage::F32(v) => v,
        _ => &[],
    }
}

/// Row-major `(rows, cols)` layout.
fn dense(rows: usize, cols: usize) -> Layout {
    Layout::contiguous((rows, cols))
}

/// The transpose `(cols, rows)` of a row-major `(rows, cols)` matrix starting at `offset`.
fn transposed(rows: usize, cols: usize, offset: usize) -> Layout {
    Layout::new(Shape::from((cols, rows)), vec![1, cols], offset)
}

/// `lhs (m, k) · rhs (k, n)` into a new row-major vector, then `epilogue`: by
/// [`crate::matmul`] where it applies, otherwise by the `gemm` crate's kernels (those candle's
/// CPU matmul uses) called directly: candle's matmul first zeroes its output (a memset per
/// product, 1.4% of a soccer update) and may hand these small products to rayon. One thread.
fn gemm(
    lhs: &CpuStorage,
    ll: &Layout,
    rhs: &CpuStorage,
    rl: &Layout,
    (m, n, k): (usize, usize, usize),
    epilogue: Epilogue<'_>,
) -> Result<Vec<f32>> {
    let (a, b) = (f32_of(lhs), f32_of(rhs));
    // Row and column strides, and a bounds check of the last element each operand reads.
    let strides = |l: &Layout, len: usize, (r, c): (usize, usize)| -> Result<(isize, isize)> {
        let (st, o) = (l.stride(), l.start_offset());
        let fits = st.len() == 2
            && l.dims() == [r, c]
            && (r == 0 || c == 0 || o + (r - 1) * st[0] + (c - 1) * st[1] < len);
        if !fits {
            return Err(crate::ModelError::Config(format!(
                "matrix product: a ({r}, {c}) operand does not fit its buffer"
            )));
        }
        Ok((st[0] as isize, st[1] as isize))
    };
    let (a_rs, a_cs) = strides(ll, a.len(), (m, k))?;
    let (b_rs, b_cs) = strides(rl, b.len(), (k, n))?;
    if crate::matmul::supports(n) && a_rs >= 0 && a_cs >= 0 && b_rs >= 0 && b_cs >= 0 {
        let b = &b[rl.start_offset()..];
        // The kernel reads `b` row-major: a transposed right operand (`W^T` of a backward
        // pass) is copied into that layout first, as gemm's packing would.
        let row_major;
        let b = if b_cs == 1 && b_rs == n as isize {
            b
        } else if b_rs == 1 && b_cs == k as isize {
            row_major = crate::matmul::transpose(b, n, k);
            &row_major
        } else {
            let (rs, cs) = (b_rs as usize, b_cs as usize);
            let mut t = vec![0.0f32; k * n];
            for (p, row) in t.chunks_exact_mut(n).enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = b[p * rs + j * cs];
                }
            }
            row_major = t;
            &row_major
        };
        return Ok(crate::matmul::matmul(
            (m, n, k),
            &a[ll.start_offset()..],
            (a_rs as usize, a_cs as usize),
            b,
            epilogue,
        ));
    }
    let mut dst: Vec<f32> = Vec::with_capacity(m * n);
    if m * n > 0 {
        // SAFETY: both operands were bounds-checked above for their shapes and strides; `dst`
        // has room for the (m, n) row-major result, which gemm writes in full without reading
        // it (`read_dst = false`), before `set_len`. A measured hot path (STYLE: no unsafe
        // code otherwise).
        #[allow(unsafe_code)]
        unsafe {
            ::gemm::gemm(
                m,
                n,
                k,
                dst.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr().add(ll.start_offset()),
                a_cs,
                a_rs,
                b.as_ptr().add(rl.start_offset()),
                b_cs,
                b_rs,
                0.0,
                1.0,
                false,
                false,
                false,
                ::gemm::Parallelism::None,
            );
            dst.set_len(m * n);
        }
    }
    epilogue.apply(&mut dst, n);
    Ok(dst)
}

/// Layers at most this wide (outputs of the actor and critic) are multiplied by hand: candle's
/// gemm is 5-10x below its usual throughput on such thin matrices.
const THIN: usize = 4;

/// `a · b` with eight independent partial sums (vectorizes; a plain fold does not).
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut acc = [0.0f32; 8];
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Whether this CPU runs the AVX2/FMA builds of the hand-written update loops (`*_avx2`
/// functions: the same code compiled with `#[target_feature]`). The portable build assumes only
/// SSE2, which halves the width of the element-wise loops of an update (Adam, bias, activations,
/// thin layers); `gemm` chooses its own kernels at run time the same way. Multiplies and adds
/// are not fused, so both builds give bit-identical results. `SPAC_PORTABLE=1` forces the
/// portable build (for comparisons).
#[inline]
pub(crate) fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVX2.get_or_init(|| {
            std::env::var_os("SPAC_PORTABLE").is_none_or(|v| v.is_empty() || v == "0")
                && std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Defines `$name`, a method that runs `$body` (an `#[inline(always)]` method with the same
/// arguments) compiled for AVX2/FMA when [`avx2`] says so, and as portable code otherwise.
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

/// tanh(x) by a rational approximation (Eigen's `generic_fast_tanh_float`, degree 13/6, within
/// 5e-7 of the exact value over all of f32). Branch-free, so loops over it vectorize: libm's
/// `tanhf` (through `expm1f`) took 4% of a soccer update.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    // Beyond this tanh(x) rounds to +-1 in f32; the clamp also maps +-inf to +-1.
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_5e-4;
    const A5: f32 = 1.485_722_35e-5;
    const A7: f32 = 5.122_297_3e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_4e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_7e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    // Plain multiply-adds: `mul_add` without the `fma` target feature is a libm call.
    // NaN stays NaN (clamp propagates it).
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = x2 * A13 + A11;
    let p = x2 * p + A9;
    let p = x2 * p + A7;
    let p = x2 * p + A5;
    let p = x2 * p + A3;
    let p = x2 * p + A1;
    let q = x2 * B6 + B4;
    let q = x2 * q + B2;
    let q = x2 * q + B0;
    x * p / q
}

/// Whether every value of every gradient is finite.
pub(crate) fn all_finite(grads: &[Vec<f32>]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU has AVX2 and FMA (checked by `avx2`). A measured hot path (STYLE: no
        // unsafe code otherwise).
        #[allow(unsafe_code)]
        return unsafe { all_finite_avx2(grads) };
    }
    all_finite_body(grads)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn all_finite_avx2(grads: &[Vec<f32>]) -> bool {
    all_finite_body(grads)
}

/// A value is finite iff its exponent bits are not all ones: the largest magnitude bit pattern
/// decides. No early exit, so the loop vectorizes (a short-circuiting `all` over 35k gradients
/// ran one value per cycle: 3.8% of a soccer update).
#[inline(always)]
fn all_finite_body(grads: &[Vec<f32>]) -> bool {
    grads.iter().all(|g| {
        let mut max = [0u32; 8];
        let chunks = g.chunks_exact(8);
        let tail = chunks.remainder();
        for c in chunks {
            for l in 0..8 {
                max[l] = max[l].max(c[l].to_bits() & 0x7fff_ffff);
            }
        }
        let m = tail
            .iter()
            .fold(0u32, |m, v| m.max(v.to_bits() & 0x7fff_ffff));
        max.iter().fold(m, |a, &b| a.max(b)) < 0x7f80_0000
    })
}

/// `y += alpha * x`.
#[inline(always)]
pub(crate) fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * x;
    }
}

/// The transpose of a row-major `(rows, cols)` matrix.
#[inline(always)]
fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; a.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = a[r * cols + c];
        }
    }
    t
}

/// `z[r] <- f(z[r] + b)` for every row `r` of `z` (rows as long as `b`).
#[inline(always)]
fn add_rows(z: &mut [f32], b: &[f32], f: impl Fn(f32) -> f32) {
    for row in z.chunks_exact_mut(b.len()) {
        for (z, b) in row.iter_mut().zip(b) {
            *z = f(*z + b);
        }
    }
}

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
    w: Vec<(StorageRef<'a>, usize)>,
    b: Vec<(StorageRef<'a>, usize)>,
    pub(crate) sizes: &'a [usize],
    activation: Activation,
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
    fn layer_body(&self, l: usize, x: &CpuStorage, rows: usize, act: bool) -> Result<Vec<f32>> {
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
    fn finish_pre(&self, rows: usize, z1: Vec<f32>) -> Result<Trace> {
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
    fn backward_body(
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

/// `data` as a CPU storage for the manual path (no copy).
pub(crate) fn storage(data: Vec<f32>) -> CpuStorage {
    CpuStorage::F32(data)
}

/// A storage's values (no copy).
pub(crate) fn values(s: &CpuStorage) -> &[f32] {
    f32_of(s)
}

/// The vector inside a storage (no copy).
pub(crate) fn take_values(s: CpuStorage) -> Vec<f32> {
    match s {
        CpuStorage::F32(v) => v,
        _ => Vec::new(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn net(seed: u64) -> Mlp {
        Mlp::new(
            &[3, 4, 2],
            Activation::Relu,
            0.5,
            &mut Pcg64Mcg::seed_from_u64(seed),
            &Device::Cpu,
        )
        .unwrap()
    }

    #[test]
    fn all_finite_finds_every_non_finite_value_in_the_lanes_and_the_tail() {
        let finite = [
            0.0,
            -0.0,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1e-45,
            -3.5,
        ];
        for len in [1usize, 7, 8, 9, 17, 35] {
            let clean: Vec<f32> = (0..len).map(|i| finite[i % finite.len()]).collect();
            assert!(all_finite(&[clean.clone(), Vec::new()]), "len {len}");
            for bad in [f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                for at in 0..len {
                    let mut g = clean.clone();
                    g[at] = bad;
                    assert!(!all_finite(&[clean.clone(), g]), "{bad} at {at} of {len}");
                    assert_eq!(
                        all_finite(&[g_of(&clean, at, bad)]),
                        all_finite_body(&[g_of(&clean, at, bad)])
                    );
                }
            }
        }
        fn g_of(c: &[f32], at: usize, v: f32) -> Vec<f32> {
            let mut g = c.to_vec();
            g[at] = v;
            g
        }
    }

    #[test]
    fn gemm_multiplies_plain_transposed_and_offset_operands_and_refuses_short_buffers() {
        let (m, n, k) = (7, 5, 9);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..3 + k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let naive = |at: &dyn Fn(usize, usize) -> f32, bt: &dyn Fn(usize, usize) -> f32| {
            let mut c = vec![0.0f32; m * n];
            for i in 0..m {
                for j in 0..n {
                    c[i * n + j] = (0..k).map(|l| at(i, l) * bt(l, j)).sum();
                }
            }
            c
        };
        let close = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(x, y)| (x - y).abs() < 1e-5);
        let (sa, sb) = (storage(a.clone()), storage(b.clone()));
        // Row-major a, and b starting 3 values in.
        let c = gemm(
            &sa,
            &dense(m, k),
            &sb,
            &Layout::contiguous_with_offset((k, n), 3),
            (m, n, k),
            Epilogue::None,
        )
        .unwrap();
        assert!(close(
            &c,
            &naive(&|i, l| a[i * k + l], &|l, j| b[3 + l * n + j])
        ));
        // a read as the transpose of a row-major (k, m) matrix.
        let c = gemm(
            &sa,
            &transposed(k, m, 0),
            &sb,
            &Layout::contiguous_with_offset((k, n), 3),
            (m, n, k),
            Epilogue::None,
        )
        .unwrap();
        assert!(close(
            &c,
            &naive(&|i, l| a[l * m + i], &|l, j| b[3 + l * n + j])
        ));
        // An operand larger than its buffer is an error, not an out-of-bounds read.
        let short = storage(b[..k * n].to_vec());
        let e = gemm(
            &sa,
            &dense(m, k),
            &short,
            &Layout::contiguous_with_offset((k, n), 3),
            (m, n, k),
            Epilogue::None,
        );
        assert!(e.is_err());
    }

    #[test]
    fn the_avx2_build_of_the_update_loops_gives_the_portable_builds_bits() {
        // Wide enough for the gemm and the thin paths, tanh hidden layers for the activation.
        for activation in [Activation::Relu, Activation::Tanh] {
            let net = Mlp::new(
                &[37, 64, 48, 3],
                activation,
                1.0,
                &mut Pcg64Mcg::seed_from_u64(7),
                &Device::Cpu,
            )
            .unwrap();
            let rows = 29;
            let mut rng = Pcg64Mcg::seed_from_u64(8);
            let x: Vec<f32> = (0..rows * 37)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let dout: Vec<f32> = (0..rows * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (x, v) = (storage(x), net.view());
            let bits = |t: &[f32]| t.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            // The dispatching methods take the AVX2 build on CPUs that have it.
            let fast = v.forward(&x, rows).unwrap();
            let z1 = v.layer_body(0, &x, rows, false).unwrap();
            let portable = v.finish_pre(rows, z1).unwrap();
            assert_eq!(bits(&fast.out), bits(&portable.out));
            let (g1, d1) = v.backward(Some(&x), &fast, dout.clone(), rows).unwrap();
            let (g2, d2) = v.backward_body(Some(&x), &portable, dout, rows).unwrap();
            assert_eq!(bits(&d1), bits(&d2));
            assert_eq!(g1.len(), g2.len());
            for (a, b) in g1.iter().zip(&g2) {
                assert_eq!(bits(a), bits(b));
            }
        }
    }

    #[test]
    fn fast_tanh_is_within_5e_7_of_the_exact_value() {
        let mut worst = (0.0f64, 0.0f32);
        // Every 1/4096 over [-12, 12], plus tiny magnitudes and the limits.
        let grid = (-12 * 4096..=12 * 4096).map(|i| i as f32 / 4096.0);
        let special = [0.0, -0.0, 1e-30, -1e-30, 1e-7, 3e-4, 7.9, 8.0, 1e6, -1e6];
        for x in grid.chain(special) {
            let exact = f64::from(x).tanh();
            let err = (f64::from(tanh(x)) - exact).abs();
            // Relative near zero (where tanh(x) ~ x), absolute elsewhere.
            let rel = err / exact.abs().max(1e-3);
            assert!(
                rel <= 2e-6 * 1e-3f64.max(1.0),
                "tanh({x}) = {} vs {exact}",
                tanh(x)
            );
            if err > worst.0 {
                worst = (err, x);
            }
            assert!(tanh(x).abs() <= 1.0);
        }
        assert!(worst.0 < 5e-7, "worst error {} at {}", worst.0, worst.1);
        assert_eq!(tanh(f32::INFINITY), 1.0);
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert!(tanh(f32::NAN).is_nan());
        // Odd, and monotone over the grid up to its error (0.99995506 then 0.9999548 at 5.349).
        for i in 0..10_000 {
            let x = i as f32 * 1e-3;
            assert_eq!(tanh(-x), -tanh(x));
            assert!(
                tanh(x + 1e-3) >= tanh(x) - 5e-7,
                "not monotone at {x}: {} {}",
                tanh(x),
                tanh(x + 1e-3)
            );
        }
    }

    #[test]
    fn seeded_init_and_shapes() {
        let (a, b, c) = (net(1), net(1), net(2));
        let x = matrix(&[0.1, -0.2, 0.3, 1.0, 0.0, -1.0], 3, &Device::Cpu).unwrap();
        let ya = to_vec(&a.forward(&x).unwrap()).unwrap();
        assert_eq!(ya.len(), 4);
        assert_eq!(ya, to_vec(&b.forward(&x).unwrap()).unwrap());
        assert_ne!(ya, to_vec(&c.forward(&x).unwrap()).unwrap());
        assert_eq!(a.parameters(), 3 * 4 + 4 + 4 * 2 + 2);
    }

    #[test]
    fn forward_matches_hand_computation() {
        let a = net(3);
        let v: Vec<Vec<f32>> = a
            .vars()
            .iter()
            .map(|v| to_vec(v.as_tensor()).unwrap())
            .collect();
        let (w0, b0, w1, b1) = (&v[0], &v[1], &v[2], &v[3]);
        let x = [0.5f32, -1.0, 2.0];
        let h: Vec<f32> = (0..4)
            .map(|j| (0..3).map(|i| x[i] * w0[i * 4 + j]).sum::<f32>() + b0[j])
            .map(|z| z.max(0.0))
            .collect();
        let y: Vec<f32> = (0..2)
            .map(|j| (0..4).map(|i| h[i] * w1[i * 2 + j]).sum::<f32>() + b1[j])
            .collect();
        let got = to_vec(&a.forward(&matrix(&x, 3, &Device::Cpu).unwrap()).unwrap()).unwrap();
        for k in 0..2 {
            assert!((got[k] - y[k]).abs() < 1e-5, "{got:?} vs {y:?}");
        }
    }

    #[test]
    fn soft_update_and_copy() {
        let (t, s) = (net(1), net(2));
        let before: Vec<f32> = to_vec(t.vars()[1].as_tensor()).unwrap();
        let src: Vec<f32> = to_vec(s.vars()[1].as_tensor()).unwrap();
        t.soft_update_from(&s, 0.25).unwrap();
        let after = to_vec(t.vars()[1].as_tensor()).unwrap();
        for k in 0..after.len() {
            // reference: 0.75 * target + 0.25 * source
            assert!((after[k] - (0.75 * before[k] + 0.25 * src[k])).abs() < 1e-6);
        }
        let c = s.deep_clone().unwrap();
        t.copy_from(&s).unwrap();
        assert_eq!(
            to_vec(t.vars()[0].as_tensor()).unwrap(),
            to_vec(s.vars()[0].as_tensor()).unwrap()
        );
        // The deep clone does not alias: changing s leaves c alone.
        s.soft_update_from(&net(9), 1.0).unwrap();
        assert_ne!(
            to_vec(c.vars()[0].as_tensor()).unwrap(),
            to_vec(s.vars()[0].as_tensor()).unwrap()
        );
    }
}
