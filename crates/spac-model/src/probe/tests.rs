use super::*;
use spac_env::{GameKind, RandomPolicy};

fn push_data(episodes: u32, seed: u64) -> Dataset {
    let game = GameKind::Push;
    let mut g = game.make();
    let (mut a, mut b) = (game.scripted(), game.scripted());
    let (mut r0, mut r1) = (RandomPolicy::new(seed), RandomPolicy::new(seed + 1));
    let mut d = collect(
        g.as_mut(),
        [
            Noisy {
                policy: a.as_mut(),
                sigma: 0.3,
            },
            Noisy {
                policy: b.as_mut(),
                sigma: 0.3,
            },
        ],
        episodes,
        0.95,
        seed,
        None,
    )
    .unwrap();
    d = collect(
        g.as_mut(),
        [
            Noisy {
                policy: a.as_mut(),
                sigma: 0.3,
            },
            Noisy {
                policy: &mut r1,
                sigma: 0.0,
            },
        ],
        episodes,
        0.95,
        seed + 2,
        Some(d),
    )
    .unwrap();
    collect(
        g.as_mut(),
        [
            Noisy {
                policy: &mut r0,
                sigma: 0.0,
            },
            Noisy {
                policy: b.as_mut(),
                sigma: 0.3,
            },
        ],
        episodes,
        0.95,
        seed + 3,
        Some(d),
    )
    .unwrap()
}

#[test]
fn returns_to_go_are_discounted_sums_of_each_players_rewards() {
    let d = push_data(2, 5);
    assert_eq!(d.episodes(), 6);
    let p = d.spec.players;
    for i in 0..d.steps() - 1 {
        if d.episode[i + 1] == d.episode[i] {
            for q in 0..p {
                let want = d.rewards[i * p + q] + d.gamma * d.returns[(i + 1) * p + q];
                assert!((d.returns[i * p + q] - want).abs() < 1e-4);
            }
        }
    }
    // The next step's observation is the one the next row starts from.
    let od = p * d.spec.obs_dim;
    assert_eq!(d.next_obs[..od], d.obs[od..2 * od]);
}

/// In push a player's own observation leaves out the opponent, which the returns depend on:
/// the comprehensive critic must predict them better on held-out episodes, both ways.
#[test]
fn in_push_the_comprehensive_critic_predicts_held_out_returns_better_than_the_local_one() {
    let d = push_data(40, 11);
    let cfg = FitConfig {
        steps: 1500,
        ..FitConfig::default()
    };
    let local = fit(&d, CriticInput::Local, &cfg, 1).unwrap();
    let full = fit(&d, CriticInput::StateAndActions, &cfg, 1).unwrap();
    assert!(
        full.return_error < 0.8 * local.return_error,
        "local {local:?}, comprehensive {full:?}"
    );
    assert!(
        full.td_error < local.td_error,
        "local {local:?}, comprehensive {full:?}"
    );
    assert!(local.return_error.is_finite() && full.return_error > 0.0);
}

#[test]
fn a_fit_refuses_a_bad_configuration_or_too_few_episodes() {
    let d = push_data(1, 3);
    let bad = FitConfig {
        held_out: 1.5,
        ..FitConfig::default()
    };
    assert!(
        fit(&d, CriticInput::Local, &bad, 0)
            .unwrap_err()
            .to_string()
            .contains("held_out")
    );
    let one = {
        let game = GameKind::Push;
        let mut g = game.make();
        let mut r = RandomPolicy::new(0);
        let mut s = RandomPolicy::new(1);
        collect(
            g.as_mut(),
            [
                Noisy {
                    policy: &mut r,
                    sigma: 0.0,
                },
                Noisy {
                    policy: &mut s,
                    sigma: 0.0,
                },
            ],
            1,
            0.9,
            0,
            None,
        )
        .unwrap()
    };
    let err = fit(&one, CriticInput::Local, &FitConfig::default(), 0).unwrap_err();
    assert!(err.to_string().contains("too few"), "{err}");
}
