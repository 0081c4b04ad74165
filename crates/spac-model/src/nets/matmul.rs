//! The small matrix products of an update (at most a few hundred rows, tens to a hundred and
//! twenty columns) by an AVX2/FMA register-blocked kernel, with the element-wise pass that
//! follows each product (bias, relu, relu mask) applied as the values are written.
//!
//! The `gemm` crate reaches about 85 GFLOP/s on one of these products alone, but allocates and
//! packs scratch buffers on every call and splits a 64-wide output into six-column blocks plus a
//! four-column remainder: in a soccer update 12% of the matrix time was packing, dispatch and
//! remainder kernels, and the separate bias and activation passes cost as much again. Here the
//! output is cut into blocks of up to 6 rows x 16 columns (12 accumulators), the right operand
//! is read row by row where it lies (a weight matrix or a batch of gradients, small enough to
//! stay in cache; a transposed one is copied by 8 x 8 register transposes first), and each
//! output value is the sequence of fused multiply-adds over `k` in order from zero: the
//! arithmetic of `gemm`'s own microkernel, so the results are bit-identical to it, and the
//! fused epilogues to the plain passes they replace (both checked by the tests, and by the
//! committed quick-preset baseline, which reproduces bit for bit). Used on CPUs with AVX2/FMA
//! when the output has a multiple of 8 columns (every hidden layer the configs use); other
//! shapes and CPUs go to `gemm`.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m256, _CMP_GT_OQ, _mm256_add_ps, _mm256_and_ps, _mm256_broadcast_ss, _mm256_cmp_ps,
    _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_max_ps, _mm256_setzero_ps, _mm256_storeu_ps,
};

/// Rows of one output block.
const MR: usize = 6;

/// What is done to each product value as it is written: the element-wise pass that follows a
/// layer's matrix product, fused into the store (one pass over the output instead of two).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Epilogue<'a> {
    /// The product as is.
    None,
    /// `z + bias[column]` (a layer's pre-activation).
    Bias(&'a [f32]),
    /// `max(z + bias[column], 0)` (a relu layer's output; NaN becomes 0, as `f32::max`).
    BiasRelu(&'a [f32]),
    /// `z` where `h > 0`, else 0, `h` of the output's shape (back-propagation through a relu
    /// whose output was `h`).
    ReluMask(&'a [f32]),
}

impl Epilogue<'_> {
    /// The epilogue applied to `z`, row-major `(rows, n)`, by plain code (the reference the
    /// kernel matches bit for bit, and the path for shapes the kernel does not take).
    pub(crate) fn apply(self, z: &mut [f32], n: usize) {
        match self {
            Epilogue::None => {}
            Epilogue::Bias(b) => z.chunks_exact_mut(n).for_each(|row| {
                row.iter_mut().zip(b).for_each(|(z, b)| *z += b);
            }),
            Epilogue::BiasRelu(b) => z.chunks_exact_mut(n).for_each(|row| {
                row.iter_mut()
                    .zip(b)
                    .for_each(|(z, b)| *z = (*z + b).max(0.0));
            }),
            // A select by bit mask, branch-free (the sign pattern is random: a branch
            // mispredicts half the time) and without the masked stores an in-place select
            // becomes, which Zen microcodes.
            Epilogue::ReluMask(h) => z.iter_mut().zip(h).for_each(|(z, h)| {
                let keep = if *h > 0.0 { u32::MAX } else { 0 };
                *z = f32::from_bits(z.to_bits() & keep);
            }),
        }
    }
}

/// Whether [`matmul`] handles an output of `n` columns.
pub(crate) fn supports(n: usize) -> bool {
    n > 0 && n.is_multiple_of(8) && crate::nets::avx2()
}

/// `c (m, n) row-major = a · b`, `a[r, p]` at `a[r * a_rs + p * a_cs]`, `b (k, n)` row-major,
/// then `epilogue`. Needs [`supports`]`(n)`; every index the
/// strides reach must lie inside the slices (the caller checks, this asserts).
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(
    (m, n, k): (usize, usize, usize),
    a: &[f32],
    (a_rs, a_cs): (usize, usize),
    b: &[f32],
    epilogue: Epilogue<'_>,
) -> Vec<f32> {
    assert!(supports(n), "matmul: {n} output columns");
    assert!(b.len() >= k * n);
    match epilogue {
        Epilogue::None => {}
        Epilogue::Bias(b) | Epilogue::BiasRelu(b) => assert!(b.len() >= n),
        Epilogue::ReluMask(h) => assert!(h.len() >= m * n),
    }
    if m > 0 && k > 0 {
        assert!(
            (m - 1) * a_rs + (k - 1) * a_cs < a.len(),
            "matmul: a too short"
        );
    }
    let mut c = Vec::with_capacity(m * n);
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `supports` checked that the CPU has AVX2 and FMA; the asserts above bound
        // every index the kernel reads, `c` has room for the m x n values it writes, every one
        // of them (the blocks tile the output), before `set_len`. A measured hot path (STYLE:
        // no unsafe code otherwise).
        #[allow(unsafe_code)]
        unsafe {
            matmul_avx2(m, n, k, a, a_rs, a_cs, b, epilogue, c.as_mut_ptr());
            c.set_len(m * n);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("supports() is false off x86_64");
    c
}

/// The transpose `(cols, rows)` of the row-major `(rows, cols)` matrix at the start of `src`,
/// by 8 x 8 register blocks where both sizes allow (the right operand of a backward pass,
/// `W^T`, which `gemm` would pack the same way).
pub(crate) fn transpose(src: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    assert!(src.len() >= rows * cols);
    let mut t = vec![0.0f32; rows * cols];
    #[cfg(target_arch = "x86_64")]
    if crate::nets::avx2() && rows.is_multiple_of(8) && cols.is_multiple_of(8) {
        for r in (0..rows).step_by(8) {
            for c in (0..cols).step_by(8) {
                // SAFETY: AVX2 is present (checked); the 8 x 8 block at (r, c) lies inside
                // `src` (rows x cols) and its transpose at (c, r) inside `t`.
                #[allow(unsafe_code)]
                unsafe {
                    transpose8(
                        src.as_ptr().add(r * cols + c),
                        cols,
                        t.as_mut_ptr().add(c * rows + r),
                        rows,
                    )
                };
            }
        }
        return t;
    }
    for (r, row) in src[..rows * cols].chunks_exact(cols).enumerate() {
        for (c, v) in row.iter().enumerate() {
            t[c * rows + r] = *v;
        }
    }
    t
}

/// One 8 x 8 block: `dst[c * ld_dst + r] = src[r * ld_src + c]`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
unsafe fn transpose8(src: *const f32, ld_src: usize, dst: *mut f32, ld_dst: usize) {
    use std::arch::x86_64::{
        _mm256_permute2f128_ps, _mm256_shuffle_ps, _mm256_unpackhi_ps, _mm256_unpacklo_ps,
    };
    // SAFETY: the caller guarantees the 8 rows of 8 values at `src` and at `dst`.
    unsafe {
        let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(src.add(i * ld_src)));
        let t = [
            _mm256_unpacklo_ps(r[0], r[1]),
            _mm256_unpackhi_ps(r[0], r[1]),
            _mm256_unpacklo_ps(r[2], r[3]),
            _mm256_unpackhi_ps(r[2], r[3]),
            _mm256_unpacklo_ps(r[4], r[5]),
            _mm256_unpackhi_ps(r[4], r[5]),
            _mm256_unpacklo_ps(r[6], r[7]),
            _mm256_unpackhi_ps(r[6], r[7]),
        ];
        let s = [
            _mm256_shuffle_ps::<0x44>(t[0], t[2]),
            _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
            _mm256_shuffle_ps::<0x44>(t[1], t[3]),
            _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
            _mm256_shuffle_ps::<0x44>(t[4], t[6]),
            _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
            _mm256_shuffle_ps::<0x44>(t[5], t[7]),
            _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
        ];
        let o = [
            _mm256_permute2f128_ps::<0x20>(s[0], s[4]),
            _mm256_permute2f128_ps::<0x20>(s[1], s[5]),
            _mm256_permute2f128_ps::<0x20>(s[2], s[6]),
            _mm256_permute2f128_ps::<0x20>(s[3], s[7]),
            _mm256_permute2f128_ps::<0x31>(s[0], s[4]),
            _mm256_permute2f128_ps::<0x31>(s[1], s[5]),
            _mm256_permute2f128_ps::<0x31>(s[2], s[6]),
            _mm256_permute2f128_ps::<0x31>(s[3], s[7]),
        ];
        for (i, v) in o.iter().enumerate() {
            _mm256_storeu_ps(dst.add(i * ld_dst), *v);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code, clippy::too_many_arguments)]
unsafe fn matmul_avx2(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_rs: usize,
    a_cs: usize,
    b: &[f32],
    epilogue: Epilogue<'_>,
    c: *mut f32,
) {
    let p = Panel {
        k,
        n,
        a: a.as_ptr(),
        a_rs,
        a_cs,
        b: b.as_ptr(),
        epilogue: match epilogue {
            Epilogue::None => (0, std::ptr::null()),
            Epilogue::Bias(b) => (1, b.as_ptr()),
            Epilogue::BiasRelu(b) => (2, b.as_ptr()),
            Epilogue::ReluMask(h) => (3, h.as_ptr()),
        },
        c,
    };
    let run = |i: usize, j: usize, rows: usize, wide: bool| {
        // SAFETY: i + rows <= m and j + 8 (or 16) <= n: inside the bounds `matmul` checked.
        unsafe {
            match (rows, wide) {
                (6, true) => block::<6, 2>(&p, i, j),
                (5, true) => block::<5, 2>(&p, i, j),
                (4, true) => block::<4, 2>(&p, i, j),
                (3, true) => block::<3, 2>(&p, i, j),
                (2, true) => block::<2, 2>(&p, i, j),
                (1, true) => block::<1, 2>(&p, i, j),
                (6, false) => block::<6, 1>(&p, i, j),
                (5, false) => block::<5, 1>(&p, i, j),
                (4, false) => block::<4, 1>(&p, i, j),
                (3, false) => block::<3, 1>(&p, i, j),
                (2, false) => block::<2, 1>(&p, i, j),
                _ => block::<1, 1>(&p, i, j),
            }
        }
    };
    // Column blocks outside, row blocks inside: a (k x 16) slice of `b` stays in cache while
    // every row block of `a` passes it.
    let mut j = 0;
    while j < n {
        let wide = n - j >= 16;
        let mut i = 0;
        while i < m {
            let rows = (m - i).min(MR);
            run(i, j, rows, wide);
            i += rows;
        }
        j += if wide { 16 } else { 8 };
    }
}

/// The operands of one product, as raw pointers for the kernel.
#[cfg(target_arch = "x86_64")]
struct Panel {
    k: usize,
    n: usize,
    a: *const f32,
    a_rs: usize,
    a_cs: usize,
    b: *const f32,
    /// 0 none, 1 bias, 2 bias and relu, 3 relu mask; the bias or the mask.
    epilogue: (u8, *const f32),
    c: *mut f32,
}

/// Output rows `i..i + R`, columns `j..j + 8 V`: `R x V` accumulators of 8 lanes, one fused
/// multiply-add per `k` each, in order.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(unsafe_code)]
unsafe fn block<const R: usize, const V: usize>(p: &Panel, i: usize, j: usize) {
    // SAFETY (whole body): the caller keeps i + R <= m and j + 8 V <= n; `matmul` checked that
    // a, b and c hold every index reached below.
    unsafe {
        let mut acc: [[__m256; V]; R] = [[_mm256_setzero_ps(); V]; R];
        let mut bp = p.b.add(j);
        let mut ap = p.a.add(i * p.a_rs);
        for _ in 0..p.k {
            let mut bv: [__m256; V] = [_mm256_setzero_ps(); V];
            for (v, b) in bv.iter_mut().enumerate() {
                *b = _mm256_loadu_ps(bp.add(8 * v));
            }
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*ap.add(r * p.a_rs));
                for (acc, b) in acc.iter_mut().zip(&bv) {
                    *acc = _mm256_fmadd_ps(x, *b, *acc);
                }
            }
            bp = bp.add(p.n);
            ap = ap.add(p.a_cs);
        }
        let (kind, e) = p.epilogue;
        let zero = _mm256_setzero_ps();
        for (r, acc) in acc.iter().enumerate() {
            let at = (i + r) * p.n + j;
            for (v, acc) in acc.iter().enumerate() {
                let z = match kind {
                    0 => *acc,
                    1 => _mm256_add_ps(*acc, _mm256_loadu_ps(e.add(j + 8 * v))),
                    // max(z, 0) with 0 second: NaN and -0 give +0, as `f32::max(z, 0.0)`.
                    2 => {
                        _mm256_max_ps(_mm256_add_ps(*acc, _mm256_loadu_ps(e.add(j + 8 * v))), zero)
                    }
                    _ => {
                        let h = _mm256_loadu_ps(e.add(at + 8 * v));
                        _mm256_and_ps(*acc, _mm256_cmp_ps::<_CMP_GT_OQ>(h, zero))
                    }
                };
                _mm256_storeu_ps(p.c.add(at + 8 * v), z);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `gemm`'s result for the same product (row-major output), the reference.
    #[allow(unsafe_code)]
    fn reference(
        (m, n, k): (usize, usize, usize),
        a: &[f32],
        (a_rs, a_cs): (usize, usize),
        b: &[f32],
    ) -> Vec<f32> {
        let mut c = vec![f32::NAN; m * n];
        // SAFETY: the shapes and strides match the buffers (as in `matmul`).
        unsafe {
            ::gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                a_cs as isize,
                a_rs as isize,
                b.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                ::gemm::Parallelism::None,
            );
        }
        c
    }

    fn values(len: usize, seed: u32) -> Vec<f32> {
        // Mixed magnitudes and signs, so rounding differences would show.
        (0..len)
            .map(|i| {
                let h = (i as u32 ^ seed).wrapping_mul(2_654_435_761) >> 8;
                (h as f32 / (1u32 << 24) as f32 - 0.5) * if i % 7 == 0 { 37.0 } else { 1.3 }
            })
            .collect()
    }

    #[test]
    fn products_are_bit_identical_to_gemm_for_plain_and_transposed_left_operands() {
        if !supports(8) {
            eprintln!("skipped: no AVX2/FMA");
            return;
        }
        for &(m, n, k) in &[
            (1, 8, 1),
            (5, 16, 3),
            (6, 24, 7),
            (7, 64, 20),
            (16, 64, 20),
            (64, 64, 120),
            (64, 64, 64),
            (64, 128, 64),
            (120, 64, 64),
            (13, 40, 33),
            (256, 64, 120),
            (1024, 64, 64),
        ] {
            let b = values(k * n, 11);
            // Plain a (m, k) row-major, then a transposed view of a (k, m) row-major.
            for (a, strides) in [(values(m * k, 3), (k, 1)), (values(k * m, 5), (1, m))] {
                let want = reference((m, n, k), &a, strides, &b);
                let got = matmul((m, n, k), &a, strides, &b, Epilogue::None);
                let same = want
                    .iter()
                    .zip(&got)
                    .all(|(w, g)| w.to_bits() == g.to_bits());
                assert!(same, "({m}, {n}, {k}) strides {strides:?}");
                // Every epilogue against its plain-code reference, with zeros, -0, NaN and
                // infinities among the values it sees.
                let mut bias = values(n, 9);
                bias[0] = -want[0];
                bias[n - 1] = f32::NAN;
                let mut h = values(m * n, 13);
                h[0] = -0.0;
                h[1] = f32::NAN;
                h[2] = 0.0;
                for e in [
                    Epilogue::Bias(&bias),
                    Epilogue::BiasRelu(&bias),
                    Epilogue::ReluMask(&h),
                ] {
                    let got = matmul((m, n, k), &a, strides, &b, e);
                    let mut w = want.clone();
                    e.apply(&mut w, n);
                    let same = w.iter().zip(&got).all(|(w, g)| w.to_bits() == g.to_bits());
                    assert!(same, "({m}, {n}, {k}) {e:?}");
                }
            }
        }
    }

    #[test]
    fn transposes_match_the_definition() {
        for (r, c) in [(8, 8), (64, 64), (16, 120), (120, 64), (3, 5), (8, 12)] {
            let a = values(r * c, 4);
            let t = transpose(&a, r, c);
            for i in 0..r {
                for j in 0..c {
                    assert_eq!(t[j * r + i].to_bits(), a[i * c + j].to_bits(), "({r}, {c})");
                }
            }
        }
    }

    #[test]
    fn non_finite_values_propagate_and_empty_products_are_zero() {
        if !supports(8) {
            return;
        }
        let (m, n, k) = (3, 8, 4);
        let mut a = values(m * k, 1);
        a[5] = f32::NAN; // row 1
        a[8] = f32::INFINITY; // row 2
        let b = values(k * n, 2);
        let c = matmul((m, n, k), &a, (k, 1), &b, Epilogue::None);
        assert!(c[..n].iter().all(|v| v.is_finite()));
        assert!(c[n..2 * n].iter().all(|v| v.is_nan()));
        assert!(c[2 * n..].iter().all(|v| !v.is_finite()));
        let z = matmul((2, 8, 0), &[], (0, 1), &[], Epilogue::None);
        assert!(z.len() == 16 && z.iter().all(|v| *v == 0.0));
    }
}
