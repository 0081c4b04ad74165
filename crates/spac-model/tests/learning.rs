//! "It learns" tests, in pairs: the feature learns on a tiny budget, and a deliberately broken
//! variant (learning rates of zero) does not.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test
use spac_core::ReplacementConfig;
use spac_env::{GameKind, RandomPolicy, head_to_head};
use spac_model::ddpg::learner::DdpgLearner;
use spac_model::{CriticInput, DdpgConfig, SelfPlayConfig, SelfPlayLearner, selfplay};

/// Trains (SPAC-)DDPG on push and returns side 0's margin over a random policy in a 50-episode
/// head-to-head (sides alternating): mean return of the trained policy minus random's.
fn push_margin(input: CriticInput, lr: f64, seed: u64) -> f32 {
    let spec = GameKind::Push.spec();
    let mut cfg = DdpgConfig {
        critic_input: input,
        batch_size: 64,
        warmup_steps: 1_000,
        updates_per_step: 0.25,
        ..DdpgConfig::default()
    };
    cfg.actor_adam.lr = lr;
    cfg.critic_adam.lr = lr * 10.0;
    cfg.noise.anneal_steps = 20_000;
    let mut learner = DdpgLearner::new(&spec, cfg, seed).unwrap();
    let sp = SelfPlayConfig {
        envs: 8,
        env_steps: 24_000,
        replacement: ReplacementConfig {
            window: 200,
            margin: 5.0,
            enabled: true,
            min_workers: 1,
        },
        seed,
        shaping: 0.0,
    };
    let report = selfplay::run(GameKind::Push, &mut learner, &sp, |_| {}).unwrap();
    assert!(report.updates > 0);
    let mut game = GameKind::Push.make();
    let mut trained = learner.policy(0).unwrap();
    let m = head_to_head(
        &mut *game,
        &mut *trained,
        &mut RandomPolicy::new(seed),
        50,
        99,
    )
    .unwrap();
    eprintln!(
        "{input:?} lr {lr}: trained {:.2} vs random {:.2} ({} updates)",
        m.mean_a(),
        m.mean_b(),
        report.updates
    );
    m.mean_a() - m.mean_b()
}

#[test]
fn spac_ddpg_learns_push_and_a_broken_learner_does_not() {
    let learned = push_margin(CriticInput::StateAndActions, 1e-3, 1);
    let broken = push_margin(CriticInput::StateAndActions, 0.0, 1);
    // Measured (seed 1, 24k env steps, ~20 s each in the test profile): margin 60.6 trained,
    // -1.5 broken. The bar sits far from both.
    assert!(
        learned >= 20.0,
        "SPAC-DDPG should beat random by >= 20 return per episode, got {learned:.2}"
    );
    assert!(
        broken < 20.0,
        "a learner with zero learning rates must not reach the bar, got {broken:.2}"
    );
}

#[test]
fn the_learning_rate_schedule_reaches_both_sides_optimizers() {
    // Decay to a tenth over 4,000 steps: after 2,000 steps the rates are 0.55 of the configured
    // ones, after 6,000 a tenth; a constant schedule leaves them alone.
    let spec = GameKind::Push.spec();
    let cfg = DdpgConfig {
        warmup_steps: 100,
        lr_schedule: spac_model::LrSchedule {
            end_factor: 0.1,
            steps: 4_000,
        },
        ..DdpgConfig::default()
    };
    let (a0, c0) = (cfg.actor_adam.lr, cfg.critic_adam.lr);
    let mut learner = DdpgLearner::new(&spec, cfg.clone(), 3).unwrap();
    let mut sp = selfplay::SelfPlay::new(
        GameKind::Push,
        &spec,
        &SelfPlayConfig {
            envs: 8,
            env_steps: 6_000,
            replacement: ReplacementConfig::default(),
            seed: 3,
            shaping: 0.0,
        },
    )
    .unwrap();
    let rates = |l: &DdpgLearner| -> Vec<(f64, f64)> {
        (0..2)
            .map(|s| {
                let side = l.ddpg().side(s);
                (side.actor_opt.config().lr, side.critic_opt.config().lr)
            })
            .collect()
    };
    for (until, f) in [(2_000u64, 0.55), (6_000, 0.1)] {
        sp.advance(&mut learner, until, |_| {}).unwrap();
        // The factor at the last recorded step (the loop stops at a whole vector step).
        let want = cfg.lr_schedule.factor(learner.steps());
        assert!((want - f).abs() < 0.01, "{want} vs {f}");
        for (a, c) in rates(&learner) {
            assert!(
                (a - a0 * want).abs() < 1e-12 && (c - c0 * want).abs() < 1e-12,
                "{a} {c}"
            );
        }
    }
    let mut constant = DdpgLearner::new(&spec, DdpgConfig::default(), 3).unwrap();
    sp.advance(&mut constant, 7_000, |_| {}).unwrap();
    assert!(rates(&constant).iter().all(|&(a, c)| a == a0 && c == c0));
}
