//! The averaged actor (`average_actor_env_steps`): the mean of the iterates, then an
//! exponential moving average; training unchanged; replaced, saved and loaded with its side.

use super::*;
use crate::ddpg::save::{load_ddpg_side, save_ddpg_side};

fn flat(m: &Mlp) -> Vec<f32> {
    m.vars()
        .iter()
        .flat_map(|v| to_vec(v.as_tensor()).unwrap())
        .collect()
}

fn averaging(env_steps: u64) -> DdpgConfig {
    DdpgConfig {
        batch_size: 16,
        average_actor_env_steps: env_steps,
        ..DdpgConfig::default()
    }
}

#[test]
fn the_average_is_the_mean_of_the_iterates_then_a_moving_average_and_training_is_unchanged() {
    let spec = GameKind::Push.spec();
    let rb = filled_replay(&spec, 64);
    // 40 env steps at 0.25 updates per step: a time constant of 10 updates.
    let cfg = averaging(40);
    assert_eq!(cfg.average_rate(1), 1.0);
    assert_eq!(cfg.average_rate(4), 0.25);
    assert_eq!(cfg.average_rate(10), 0.1);
    assert_eq!(cfg.average_rate(500), 0.1);
    let mut with = Ddpg::new(&spec, cfg, 5).unwrap();
    let mut without = Ddpg::new(&spec, averaging(0), 5).unwrap();
    assert!(without.side(0).average_actor.is_none());
    // By hand: avg_k = avg_{k-1} + r_k (θ_k − avg_{k-1}) with r_k = max(1/10, 1/k).
    let mut want = flat(&with.side(0).actor);
    let mut mean = vec![0.0f64; want.len()];
    for k in 1..=30u64 {
        with.update(0, &rb).unwrap();
        without.update(0, &rb).unwrap();
        let theta = flat(&with.side(0).actor);
        let r = (1.0f64 / 10.0).max(1.0 / k as f64) as f32;
        for (w, t) in want.iter_mut().zip(&theta) {
            *w = (1.0 - r) * *w + r * t;
        }
        if k <= 10 {
            for (m, t) in mean.iter_mut().zip(&theta) {
                *m += f64::from(*t);
            }
        }
        if k == 10 {
            // Up to the time constant the average is the plain mean of the iterates.
            let got = flat(with.side(0).average_actor.as_ref().unwrap());
            for (g, m) in got.iter().zip(&mean) {
                assert!(
                    (f64::from(*g) - m / 10.0).abs() < 1e-5,
                    "{g} vs {}",
                    m / 10.0
                );
            }
        }
    }
    let got = flat(with.side(0).average_actor.as_ref().unwrap());
    let theta = flat(&with.side(0).actor);
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 1e-5, "{g} vs {w}");
    }
    // A real average: neither the last iterate nor the initial weights.
    assert!(got.iter().zip(&theta).any(|(g, t)| (g - t).abs() > 1e-4));
    // Keeping an average changes nothing of the training: the same weights bit for bit.
    assert_eq!(all_params(&with), all_params(&without));
    // The other side was never updated: its average is still its initial actor.
    assert_eq!(
        flat(with.side(1).average_actor.as_ref().unwrap()),
        flat(&with.side(1).actor)
    );
}

#[test]
fn the_average_is_replaced_saved_and_loaded_with_its_side() {
    let spec = GameKind::Push.spec();
    let rb = filled_replay(&spec, 64);
    let mut d = Ddpg::new(&spec, averaging(400), 7).unwrap();
    for _ in 0..20 {
        d.update_pair(&rb).unwrap();
    }
    let avg0 = flat(d.side(0).average_actor.as_ref().unwrap());
    assert_ne!(avg0, flat(d.side(1).average_actor.as_ref().unwrap()));
    // Saved and loaded into a fresh learner: the same average.
    let file = save_ddpg_side(&d, 0).unwrap();
    let mut e = Ddpg::new(&spec, averaging(400), 99).unwrap();
    load_ddpg_side(&mut e, 0, &file, "side0").unwrap();
    assert_eq!(flat(e.side(0).average_actor.as_ref().unwrap()), avg0);
    // A file without an average (averaging turned on at a resume) starts it at the actor.
    let plain = Ddpg::new(&spec, averaging(0), 7).unwrap();
    let old = save_ddpg_side(&plain, 0).unwrap();
    load_ddpg_side(&mut e, 0, &old, "old").unwrap();
    assert_eq!(
        flat(e.side(0).average_actor.as_ref().unwrap()),
        flat(&e.side(0).actor)
    );
    // An average the learner cannot keep is refused with the reason.
    let mut off = Ddpg::new(&spec, averaging(0), 1).unwrap();
    let err = load_ddpg_side(&mut off, 0, &file, "side0").unwrap_err();
    assert!(err.to_string().contains("average_actor_env_steps"), "{err}");
    // The loser of a replacement takes the winner's average too.
    d.replace(Side::Zero, Side::One).unwrap();
    assert_eq!(flat(d.side(1).average_actor.as_ref().unwrap()), avg0);
}
