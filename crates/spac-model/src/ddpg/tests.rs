use super::*;
use crate::nets::{matrix, to_vec};
use crate::replay::Transition;
use spac_env::GameKind;

#[test]
fn lr_schedule_by_hand() {
    let s = LrSchedule {
        end_factor: 0.1,
        steps: 1000,
    };
    // Linear from 1 to 0.1: halfway 0.55, then constant.
    assert!((s.factor(0) - 1.0).abs() < 1e-12);
    assert!((s.factor(500) - 0.55).abs() < 1e-12);
    assert!((s.factor(1000) - 0.1).abs() < 1e-12 && (s.factor(5000) - 0.1).abs() < 1e-12);
    assert!(LrSchedule::default().is_constant() && LrSchedule::default().factor(7) == 1.0);
    let bad = DdpgConfig {
        lr_schedule: LrSchedule {
            end_factor: f64::NAN,
            steps: 10,
        },
        ..DdpgConfig::default()
    };
    assert!(bad.validate().is_err());
}

#[test]
fn td_target_by_hand() {
    let mut y = Vec::new();
    // y = r + 0.9 * nd * q: 1 + 0.9 * 2 = 2.8; -1 + 0 = -1 (terminated); 0.5 + 0.9 * -1 = -0.4.
    td_targets(
        &[1.0, -1.0, 0.5],
        &[1.0, 0.0, 1.0],
        &[2.0, 7.0, -1.0],
        0.9,
        &mut y,
    );
    let want = [2.8, -1.0, -0.4];
    for k in 0..3 {
        assert!((y[k] - want[k]).abs() < 1e-6, "{y:?}");
    }
}

fn filled_replay(spec: &GameSpec, n: usize) -> ReplayBuffer {
    let mut rb = ReplayBuffer::new(spec, n).unwrap();
    for k in 0..n {
        let f = |len: usize, s: f32| {
            (0..len)
                .map(|i| ((k * 7 + i) % 11) as f32 * s - 0.5)
                .collect::<Vec<f32>>()
        };
        let (obs, next) = (
            f(spec.players * spec.obs_dim, 0.1),
            f(spec.players * spec.obs_dim, 0.09),
        );
        let extra = f(2 * spec.extra_state_dim, 0.05);
        let acts = f(spec.players * spec.action_dim, 0.1);
        let rew = f(spec.players, 0.2);
        rb.push(&Transition {
            obs: &obs,
            extra: &extra,
            actions: &acts,
            rewards: &rew,
            next_obs: &next,
            next_extra: &extra,
            terminated: k % 5 == 0,
        })
        .unwrap();
    }
    rb
}

#[test]
fn updates_run_for_every_critic_input_and_game_layout() {
    for game in [GameKind::Push, GameKind::Soccer] {
        let spec = game.spec();
        let rb = filled_replay(&spec, 64);
        for input in CriticInput::ALL {
            let cfg = DdpgConfig {
                critic_input: input,
                batch_size: 8,
                ..DdpgConfig::default()
            };
            let mut d = Ddpg::new(&spec, cfg, 1).unwrap();
            assert_eq!(d.side(0).critic.input_dim(), input.q_input_dim(&spec));
            for side in 0..2 {
                let s = d.update(side, &rb).unwrap();
                assert!(s.critic_loss.is_finite() && s.actor_loss.is_finite());
            }
        }
    }
}

#[test]
fn a_non_finite_loss_skips_the_update_and_leaves_every_weight_alone() {
    let spec = GameKind::Push.spec();
    // A reward of 3e38 is finite, but its squared TD error is not.
    let mut rb = ReplayBuffer::new(&spec, 4).unwrap();
    let (obs, extra) = (
        vec![0.1; spec.players * spec.obs_dim],
        vec![0.0; 2 * spec.extra_state_dim],
    );
    let acts = vec![0.2; spec.players * spec.action_dim];
    let rew = vec![3e38; spec.players];
    rb.push(&Transition {
        obs: &obs,
        extra: &extra,
        actions: &acts,
        rewards: &rew,
        next_obs: &obs,
        next_extra: &extra,
        terminated: true,
    })
    .unwrap();
    let cfg = DdpgConfig {
        batch_size: 4,
        ..DdpgConfig::default()
    };
    let mut d = Ddpg::new(&spec, cfg, 1).unwrap();
    let params = |d: &Ddpg| -> Vec<Vec<u32>> {
        d.sides
            .iter()
            .flat_map(|s| {
                [&s.actor, &s.critic, &s.target_actor, &s.target_critic]
                    .into_iter()
                    .flat_map(|m| m.vars())
            })
            .map(|v| {
                to_vec(v.as_tensor())
                    .unwrap()
                    .iter()
                    .map(|x| x.to_bits())
                    .collect()
            })
            .collect()
    };
    let before = params(&d);
    let s = d.update(0, &rb).unwrap();
    assert!(s.skipped && !s.critic_loss.is_finite(), "{s:?}");
    assert_eq!(params(&d), before, "nothing was applied");
    assert_eq!(d.side(0).updates, 0);
    // The learner counts it instead of an update.
    let mut l = super::learner::DdpgLearner::new(
        &spec,
        DdpgConfig {
            batch_size: 4,
            warmup_steps: 0,
            updates_per_step: 1.0,
            ..DdpgConfig::default()
        },
        1,
    )
    .unwrap();
    let exp = crate::selfplay::Experience {
        obs: &obs,
        extra: &extra,
        actions: &acts,
        rewards: &rew,
        next_obs: &obs,
        next_extra: &extra,
        terminated: &[true],
        truncated: &[false],
    };
    use crate::selfplay::SelfPlayLearner;
    let st = l.record(&exp).unwrap().unwrap();
    assert_eq!((st.updates, st.skipped_nonfinite), (0, 2), "{st:?}");
}

/// `update_pair` is one sampled minibatch for both sides with both sides' target actions
/// computed once, before side 0's step: side 0's update is exactly a lone update on that
/// minibatch; side 1's differs from one that recomputes its target actions only through
/// side 0's soft target update (negligible with a tiny tau, visible with a big one).
#[test]
fn update_pair_shares_one_minibatch_and_its_target_actions() {
    for game in [GameKind::Push, GameKind::Soccer] {
        let spec = game.spec();
        let rb = filled_replay(&spec, 64);
        for tau in [1e-7, 0.5] {
            let cfg = DdpgConfig {
                batch_size: 16,
                tau,
                ..DdpgConfig::default()
            };
            let mut shared = Ddpg::new(&spec, cfg.clone(), 5).unwrap();
            let mut own = Ddpg::new(&spec, cfg, 5).unwrap();
            let pair = shared.update_pair(&rb).unwrap();
            own.sample(&rb).unwrap();
            assert_eq!(own.idx, shared.idx, "one minibatch, sampled as before");
            assert_eq!(pair[0], own.step(0, &rb).unwrap(), "{game:?} side 0");
            own.next_actions = None;
            let second = own.step(1, &rb).unwrap();
            let rel = (pair[1].critic_loss - second.critic_loss).abs()
                / second.critic_loss.abs().max(1e-6);
            if tau < 1e-3 {
                assert!(rel < 1e-4, "{game:?}: {pair:?} vs {second:?}");
            } else {
                assert_ne!(pair[1], second, "{game:?}: side 0's target moved");
            }
        }
    }
}

/// Largest absolute difference, relative to the reference's largest magnitude.
fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
    got.iter()
        .zip(want)
        .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
        / scale
}

#[test]
fn manual_gradients_match_candle_autograd() {
    // The hand-written forward/backward must give exactly the gradients of the paper's
    // losses as candle's autograd computes them on the same batch.
    use candle_core::Tensor;
    for game in [GameKind::Push, GameKind::Soccer] {
        let spec = game.spec();
        let rb = filled_replay(&spec, 64);
        for input in CriticInput::ALL {
            let cfg = DdpgConfig {
                critic_input: input,
                batch_size: 16,
                actor_adam: AdamConfig {
                    lr: 1e-2,
                    ..AdamConfig::default()
                },
                critic_adam: AdamConfig {
                    lr: 1e-2,
                    ..AdamConfig::default()
                },
                ..DdpgConfig::default()
            };
            let mut d = Ddpg::new(&spec, cfg, 3).unwrap();
            // Move away from the initialisation (tiny output layers) first.
            for _ in 0..5 {
                d.update(0, &rb).unwrap();
                d.update(1, &rb).unwrap();
            }
            for side in 0..2 {
                d.sample(&rb).unwrap();
                let (cg, ag, stats) = d.gradients(side, &rb).unwrap();
                let (s, b, dev) = (&d.sides[side], &d.batch, &Device::Cpu);
                let (xd, ad, qd) = (
                    input.observation_dim(&spec),
                    spec.action_dim,
                    input.q_input_dim(&spec),
                );
                let rows = b.rewards.len();
                let xn = matrix(&b.xin_next, qd, dev).unwrap();
                let qn = to_vec(&s.target_critic.forward(&xn).unwrap()).unwrap();
                let mut y = Vec::new();
                td_targets(&b.rewards, &b.not_done, &qn, 0.99, &mut y);
                let y = Tensor::from_vec(y, (rows, 1), dev).unwrap();
                let xin = matrix(&b.xin, qd, dev).unwrap();
                let q = s.critic.forward(&xin).unwrap();
                let lc = (&q - &y).unwrap().sqr().unwrap().mean_all().unwrap();
                let lcv = lc.to_scalar::<f32>().unwrap();
                assert!((lcv - stats.critic_loss).abs() <= 1e-4 * lcv.abs().max(1e-3));
                let g = lc.backward().unwrap();
                for (k, v) in s.critic.vars().iter().enumerate() {
                    let want = to_vec(g.get(v).unwrap()).unwrap();
                    let e = rel_diff(&cg[k], &want);
                    assert!(e < 1e-3, "{game:?} {input:?} critic param {k}: {e}");
                }
                let o = matrix(&b.own_obs, spec.obs_dim, dev).unwrap();
                let mu = s.actor.forward(&o).unwrap().tanh().unwrap();
                let mut parts = vec![xin.narrow(1, 0, xd).unwrap(), mu];
                if qd > xd + ad {
                    parts.push(xin.narrow(1, xd + ad, qd - xd - ad).unwrap());
                }
                let la = s
                    .critic
                    .forward(&Tensor::cat(&parts, 1).unwrap())
                    .unwrap()
                    .mean_all()
                    .unwrap()
                    .neg()
                    .unwrap();
                let lav = la.to_scalar::<f32>().unwrap();
                assert!((lav - stats.actor_loss).abs() <= 1e-4 * lav.abs().max(1e-3));
                let g = la.backward().unwrap();
                for (k, v) in s.actor.vars().iter().enumerate() {
                    let want = to_vec(g.get(v).unwrap()).unwrap();
                    let e = rel_diff(&ag[k], &want);
                    assert!(e < 1e-3, "{game:?} {input:?} actor param {k}: {e}");
                }
            }
        }
    }
}

#[test]
fn the_two_thread_update_is_bit_identical_to_the_one_thread_update() {
    let spec = GameKind::Soccer.spec();
    let rb = filled_replay(&spec, 256);
    let run = |threads: usize| {
        let cfg = DdpgConfig {
            batch_size: PARALLEL_ROWS.div_ceil(spec.players_per_side),
            update_threads: threads,
            ..DdpgConfig::default()
        };
        let mut d = Ddpg::new(&spec, cfg, 4).unwrap();
        let mut stats = Vec::new();
        for _ in 0..3 {
            for side in 0..2 {
                stats.push(d.update(side, &rb).unwrap());
            }
        }
        let params: Vec<Vec<f32>> = d
            .sides
            .iter()
            .flat_map(|s| s.actor.vars().into_iter().chain(s.critic.vars()))
            .map(|v| to_vec(v.as_tensor()).unwrap())
            .collect();
        (stats, params)
    };
    let (one, two) = (run(1), run(2));
    assert!(two.0.iter().all(|s| s.critic_loss.is_finite()));
    assert_eq!(one, two);
}

#[test]
fn an_h_step_transition_bootstraps_with_gamma_to_the_h() {
    // The same transitions stored with horizon 1 and 3: with γ = 1 the targets agree, with
    // γ = 0.5 they must not (γ^3 Q' instead of γ Q'), so the horizon reaches the target.
    let spec = GameKind::Push.spec();
    let one = filled_replay(&spec, 32);
    let mut three = ReplayBuffer::new(&spec, 32).unwrap();
    for i in 0..one.len() {
        three.push_n(&one.get(i), 3).unwrap();
    }
    let loss = |rb: &ReplayBuffer, gamma: f64| {
        let cfg = DdpgConfig {
            gamma,
            n_step: 3,
            batch_size: 32,
            ..DdpgConfig::default()
        };
        Ddpg::new(&spec, cfg, 5)
            .unwrap()
            .update(0, rb)
            .unwrap()
            .critic_loss
    };
    assert_eq!(loss(&one, 1.0), loss(&three, 1.0));
    assert_ne!(loss(&one, 0.5), loss(&three, 0.5));
    let bad = DdpgConfig {
        n_step: 0,
        ..DdpgConfig::default()
    };
    assert!(bad.validate().is_err());
}

#[test]
fn critic_fits_the_td_target_and_replacement_copies_the_winner() {
    let spec = GameKind::Push.spec();
    let rb = filled_replay(&spec, 64);
    let cfg = DdpgConfig {
        batch_size: 64,
        critic_adam: AdamConfig {
            lr: 1e-3,
            ..AdamConfig::default()
        },
        ..DdpgConfig::default()
    };
    let mut d = Ddpg::new(&spec, cfg, 2).unwrap();
    let first = d.update(0, &rb).unwrap().critic_loss;
    let mut last = first;
    for _ in 0..300 {
        last = d.update(0, &rb).unwrap().critic_loss;
    }
    assert!(
        last < 0.5 * first,
        "critic loss did not fall: {first} -> {last}"
    );
    let obs = vec![0.3; 4 * spec.obs_dim];
    let (mut a0, mut a1) = (vec![0.0; 8], vec![0.0; 8]);
    d.act(0, &obs, &mut a0).unwrap();
    d.act(1, &obs, &mut a1).unwrap();
    assert_ne!(a0, a1);
    d.replace(Side::Zero, Side::One).unwrap();
    d.act(1, &obs, &mut a1).unwrap();
    assert_eq!(
        a0, a1,
        "the loser must act exactly like the winner after a replacement"
    );
    assert_eq!(d.side(1).actor_opt.steps(), 0);
    assert!(d.replace(Side::One, Side::One).is_err());
    assert!(d.act(0, &obs[1..], &mut a0).is_err());
}
