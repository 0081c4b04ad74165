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
    let x = Var::from_tensor(&Tensor::new(&[1.0f32, -2.0, 3.0], &Device::Cpu).unwrap()).unwrap();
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
        (got[0] - 0.9).abs() < 1e-5 && (got[1] + 1.9).abs() < 1e-5 && (got[2] - 3.0).abs() < 1e-6,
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
