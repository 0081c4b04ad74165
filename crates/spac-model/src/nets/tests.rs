//! Forward, backward and update paths of [`super::Mlp`] against candle.

use super::*;
use crate::nets::matmul::Epilogue;
use candle_core::Layout;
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
