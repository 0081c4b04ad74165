//! The dense kernels of the manual path: matrix products (the AVX2 kernel of [`crate::nets::matmul`]
//! or the `gemm` crate's), dot products, `tanh`, finiteness checks, `axpy`, transposes and bias
//! rows, each dispatched to AVX2/FMA where the CPU has it.

use candle_core::{CpuStorage, Layout};

use crate::Result;
use crate::nets::matmul::Epilogue;

use super::*;

/// `lhs (m, k) · rhs (k, n)` into a new row-major vector, then `epilogue`: by
/// [`crate::nets::matmul`] where it applies, otherwise by the `gemm` crate's kernels (those candle's
/// CPU matmul uses) called directly: candle's matmul first zeroes its output (a memset per
/// product, 1.4% of a soccer update) and may hand these small products to rayon. One thread.
pub(super) fn gemm(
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
            return Err(crate::ModelError::Internal(format!(
                "matrix product: a ({r}, {c}) operand does not fit its buffer"
            )));
        }
        Ok((st[0] as isize, st[1] as isize))
    };
    let (a_rs, a_cs) = strides(ll, a.len(), (m, k))?;
    let (b_rs, b_cs) = strides(rl, b.len(), (k, n))?;
    if crate::nets::matmul::supports(n) && a_rs >= 0 && a_cs >= 0 && b_rs >= 0 && b_cs >= 0 {
        let b = &b[rl.start_offset()..];
        // The kernel reads `b` row-major: a transposed right operand (`W^T` of a backward
        // pass) is copied into that layout first, as gemm's packing would.
        let row_major;
        let b = if b_cs == 1 && b_rs == n as isize {
            b
        } else if b_rs == 1 && b_cs == k as isize {
            row_major = crate::nets::matmul::transpose(b, n, k);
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
        return Ok(crate::nets::matmul::matmul(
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
pub(super) const THIN: usize = 4;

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
pub(super) fn all_finite_avx2(grads: &[Vec<f32>]) -> bool {
    all_finite_body(grads)
}

/// A value is finite iff its exponent bits are not all ones: the largest magnitude bit pattern
/// decides. No early exit, so the loop vectorizes (a short-circuiting `all` over 35k gradients
/// ran one value per cycle: 3.8% of a soccer update).
#[inline(always)]
pub(super) fn all_finite_body(grads: &[Vec<f32>]) -> bool {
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
pub(super) fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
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
pub(super) fn add_rows(z: &mut [f32], b: &[f32], f: impl Fn(f32) -> f32) {
    for row in z.chunks_exact_mut(b.len()) {
        for (z, b) in row.iter_mut().zip(b) {
            *z = f(*z + b);
        }
    }
}
