use super::reference::{entropy_t, kl_t, log_prob_t, surrogate_loss};
use super::*;
use crate::nets::to_vec;
use crate::selfplay::{self, Experience, SelfPlayConfig, SelfPlayLearner};
use candle_core::{Device, Tensor};
use spac_core::ReplacementConfig;
use spac_env::{GameKind, Matchup, Policy, RandomPolicy, head_to_head};

fn close(got: f32, want: f32, what: &str) {
    assert!((got - want).abs() < 1e-5, "{what}: got {got}, want {want}");
}

fn t1(v: &[f32]) -> Tensor {
    Tensor::from_slice(v, v.len(), &Device::Cpu).unwrap()
}

fn t2(v: &[f32], cols: usize) -> Tensor {
    crate::nets::matrix(v, cols, &Device::Cpu).unwrap()
}

#[test]
fn gaussian_log_prob_and_entropy_by_hand() {
    // Dim 1: σ = 1, z = 0.5: -0.125 - 0 - 0.9189385 = -1.0439385.
    // Dim 2: σ = 2, z = -0.5: -0.125 - ln 2 - 0.9189385 = -1.7370857.
    let ls = [0.0, std::f32::consts::LN_2];
    let want = -2.781_024_2;
    close(
        gaussian_log_prob(&[0.5, -1.0], &[0.0, 0.0], &ls),
        want,
        "log-prob",
    );
    // The training (tensor) version agrees, row by row.
    let lp = log_prob_t(&t2(&[0.5, -1.0, 0.0, 0.0], 2), &t2(&[0.0; 4], 2), &t1(&ls)).unwrap();
    let lp = to_vec(&lp).unwrap();
    close(lp[0], want, "tensor log-prob");
    // a = mu: only the normalisers: -0.9189385 * 2 - ln 2.
    close(lp[1], -2.531_024_2, "tensor log-prob at the mean");
    // H = Σ log σ + (1 + ln 2π) / 2 per dim = ln 2 + 2 * 1.4189385.
    let h = entropy_t(&t1(&ls)).unwrap().to_scalar::<f32>().unwrap();
    close(h, 3.531_024_2, "entropy");
}

#[test]
fn gaussian_kl_by_hand() {
    // Dim 1: same σ = 1, means 0 vs 1: 0 + (1 + 1) / 2 - 0.5 = 0.5.
    // Dim 2: same mean, σ 1 -> 2: ln 2 + 1 / 8 - 0.5 = 0.3181472.
    let (mo, lo, mn, ln) = (
        [0.0, 1.0],
        [0.0, 0.0],
        [1.0, 1.0],
        [0.0, std::f32::consts::LN_2],
    );
    close(gaussian_kl(&mo, &lo, &mn, &ln), 0.818_147_2, "KL");
    close(
        gaussian_kl(&mn, &ln, &mn, &ln),
        0.0,
        "KL of a distribution with itself",
    );
    // KL is not symmetric: KL(new || old) on dim 2 = -ln 2 + 4 / 2 - 0.5 = 0.8068528.
    close(
        gaussian_kl(&mn, &ln, &mo, &lo),
        0.5 + 0.806_852_8,
        "reverse KL",
    );
    let kl = kl_t(&t2(&mo, 2), &t1(&lo), &t2(&mn, 2), &t1(&ln)).unwrap();
    close(to_vec(&kl).unwrap()[0], 0.818_147_2, "tensor KL");
}

#[test]
fn gae_by_hand_with_a_termination_and_a_truncation() {
    // Two rows, three steps, γ = 0.9, λ = 0.5, layout [t, row].
    // Row 0 terminates at t = 1; the rollout ends at t = 2 (bootstrap 4).
    //   t2: δ = 2 + 0.9 * 4 - 1.5 = 4.1, A = 4.1
    //   t1: terminated: δ = 0 + 0 - 1 = -1, nothing flows back: A = -1
    //   t0: δ = 1 + 0.9 * V(t1) 1.0 - 0.5 = 1.4, A = 1.4 + 0.45 * -1 = 0.95
    // Row 1 is truncated at t = 0 (final observation worth 3); the rollout ends at t = 2 (10).
    //   t2: δ = 0 + 0.9 * 10 - 0 = 9, A = 9
    //   t1: δ = 1 + 0.9 * V(t2) 0 - 1 = 0, A = 0 + 0.45 * 9 = 4.05
    //   t0: δ = 0 + 0.9 * 3 - 2 = 0.7 (the final observation, not V(t1)), A = 0.7
    let rewards = [1.0, 0.0, 0.0, 1.0, 2.0, 0.0];
    let values = [0.5, 2.0, 1.0, 1.0, 1.5, 0.0];
    // Bootstrap entries where they are not used hold junk that must be ignored.
    let bootstrap = [77.0, 3.0, 99.0, 55.0, 4.0, 10.0];
    let terminated = [false, false, true, false, false, false];
    let truncated = [false, true, false, false, false, false];
    let (mut adv, mut ret) = (Vec::new(), Vec::new());
    gae(
        &rewards,
        &values,
        &bootstrap,
        &terminated,
        &truncated,
        2,
        0.9,
        0.5,
        &mut adv,
        &mut ret,
    )
    .unwrap();
    let want_adv = [0.95, 0.7, -1.0, 4.05, 4.1, 9.0];
    for k in 0..6 {
        close(adv[k], want_adv[k], &format!("advantage {k}"));
        close(ret[k], want_adv[k] + values[k], &format!("return {k}"));
    }
    assert!(
        gae(
            &rewards,
            &values[1..],
            &bootstrap,
            &terminated,
            &truncated,
            2,
            0.9,
            0.5,
            &mut adv,
            &mut ret
        )
        .is_err()
    );
    assert!(
        gae(
            &rewards[1..],
            &values,
            &bootstrap,
            &terminated,
            &truncated,
            2,
            0.9,
            0.5,
            &mut adv,
            &mut ret
        )
        .is_err()
    );
    let mut x = vec![1.0, 3.0];
    normalise(&mut x);
    assert_eq!(x, [-1.0, 1.0]);
}

#[test]
fn kl_penalty_and_clipped_losses_by_hand() {
    // ratios 1, 2, 1.5; advantages 1, -1, 2; KL 0.1, 0.3, 0.
    let logp_new = t1(&[0.0, std::f32::consts::LN_2, 1.5f32.ln()]);
    let logp_old = t1(&[0.0, 0.0, 0.0]);
    let adv = t1(&[1.0, -1.0, 2.0]);
    let kl = t1(&[0.1, 0.3, 0.0]);
    // Eq. 8, β = 0.5: -1 + 0.05 = -0.95; 2 + 0.15 = 2.15; -3 + 0 = -3; mean -0.6.
    let loss = surrogate_loss(
        Objective::KlPenalty { beta: 0.5 },
        &logp_new,
        &logp_old,
        &adv,
        &kl,
    );
    close(
        loss.unwrap().to_scalar::<f32>().unwrap(),
        -0.6,
        "KL-penalty loss",
    );
    // Clipped, ε = 0.2: -min(1, 1) = -1; -min(-2, 1.2 * -1) = 2; -min(3, 1.2 * 2) = -2.4.
    let loss = surrogate_loss(
        Objective::Clipped { epsilon: 0.2 },
        &logp_new,
        &logp_old,
        &adv,
        &kl,
    );
    close(
        loss.unwrap().to_scalar::<f32>().unwrap(),
        -1.4 / 3.0,
        "clipped loss",
    );
}

fn small_cfg(input: CriticInput) -> PpoConfig {
    PpoConfig {
        critic_input: input,
        rollout: 4,
        minibatch: 16,
        epochs: 2,
        ..PpoConfig::default()
    }
}

/// One exploring act and a hand-made step on `envs` environments of `game`; returns the actions.
fn step_once(l: &mut PpoLearner, game: GameKind, envs: usize, truncated: bool) -> Vec<f32> {
    let spec = game.spec();
    let od = spec.players * spec.obs_dim;
    let obs: Vec<f32> = (0..envs * od).map(|i| (i % 7) as f32 * 0.1).collect();
    let next: Vec<f32> = (0..envs * od).map(|i| (i % 5) as f32 * -0.1).collect();
    let extra = vec![0.5; envs * 2 * spec.extra_state_dim];
    let mut actions = vec![0.0; envs * spec.joint_action_dim()];
    l.act(&obs, true, &mut actions).unwrap();
    let rewards = vec![0.1; envs * spec.players];
    let (term, trunc) = (vec![false; envs], vec![truncated; envs]);
    let exp = Experience {
        obs: &obs,
        extra: &extra,
        actions: &actions,
        rewards: &rewards,
        next_obs: &next,
        next_extra: &extra,
        terminated: &term,
        truncated: &trunc,
    };
    l.record(&exp).unwrap();
    actions
}

#[test]
fn state_and_actions_critic_input_contains_the_other_players_actions() {
    let game = GameKind::Push; // obs 4, extra 6, actions 2, one player a side
    let spec = game.spec();
    let mut l = PpoLearner::new(&spec, small_cfg(CriticInput::StateAndActions), 3).unwrap();
    assert_eq!(l.side(0).unwrap().critic.input_dim(), spec.state_dim() + 2);
    let actions: Vec<f32> = step_once(&mut l, game, 1, true)
        .iter()
        .map(|a| a.clamp(-1.0, 1.0))
        .collect();
    let r = l.rollout();
    let sd = spec.state_dim();
    // Side 0's row ends with player 1's action, side 1's with player 0's.
    assert_eq!(r.sides[0].x[sd..], actions[2..4]);
    assert_eq!(r.sides[1].x[sd..], actions[0..2]);
    let o = |i: usize| (i % 7) as f32 * 0.1;
    assert_eq!(
        r.sides[0].x[..4],
        [o(0), o(1), o(2), o(3)],
        "own observation first"
    );
    assert_eq!(
        r.sides[0].x[4..8],
        [o(4), o(5), o(6), o(7)],
        "then the opponent's"
    );
    // Truncated: the bootstrap input is built from the final observation.
    let n = |i: usize| (i % 5) as f32 * -0.1;
    assert_eq!(r.sides[0].x_boot[..4], [n(0), n(1), n(2), n(3)]);
    assert!(
        r.sides[0].x_boot[sd..]
            .iter()
            .all(|a| (-1.0..=1.0).contains(a))
    );
    assert_eq!(r.sides[0].logp.len(), 1);

    // The baseline critic sees only its own observation; soccer's sees three other players.
    let mut local = PpoLearner::new(&spec, small_cfg(CriticInput::Local), 3).unwrap();
    step_once(&mut local, game, 1, false);
    assert_eq!(local.rollout().sides[1].x, [o(4), o(5), o(6), o(7)]);
    assert!(
        local.rollout().sides[1].x_boot.iter().all(|&v| v == 0.0),
        "no bootstrap needed"
    );
    let soccer = GameKind::Soccer.spec();
    let mut s = PpoLearner::new(&soccer, small_cfg(CriticInput::StateAndActions), 3).unwrap();
    for _ in 0..4 {
        step_once(&mut s, GameKind::Soccer, 2, false);
    }
    assert_eq!(
        s.rollout_len(),
        0,
        "the fourth step trained and cleared the rollout"
    );
    assert!(s.side(1).unwrap().updates > 0);
}

#[test]
fn replacement_copies_the_winner_and_discards_the_rollout() {
    let game = GameKind::PongCoop;
    let spec = game.spec();
    let mut l = PpoLearner::new(&spec, small_cfg(CriticInput::StateAndActions), 5).unwrap();
    for _ in 0..4 {
        step_once(&mut l, game, 2, false); // one update, so the optimizers have state
    }
    step_once(&mut l, game, 2, false);
    assert_eq!(l.rollout_len(), 1);
    let obs: Vec<f32> = (0..spec.obs_dim).map(|i| 0.3 - 0.05 * i as f32).collect();
    let act = |p: &mut Box<dyn Policy>| {
        let mut a = [0.0; 2];
        p.act(&obs, &mut a);
        a
    };
    let (mut p0, mut p1) = (l.policy(0).unwrap(), l.policy(1).unwrap());
    assert_ne!(act(&mut p0), act(&mut p1));
    l.replace(spac_core::Side::Zero, spac_core::Side::One)
        .unwrap();
    assert_eq!(
        act(&mut p0),
        act(&mut l.policy(1).unwrap()),
        "the loser acts exactly like the winner"
    );
    let (s0, s1) = (l.side(0).unwrap(), l.side(1).unwrap());
    assert_eq!(
        to_vec(s0.log_std.as_tensor()).unwrap(),
        to_vec(s1.log_std.as_tensor()).unwrap()
    );
    assert_eq!(s1.actor_opt.steps(), 0);
    assert_eq!(s1.critic_opt.steps(), 0);
    assert!(s0.actor_opt.steps() > 0);
    assert_eq!(
        l.rollout_len(),
        0,
        "on-policy: the rollout in progress is dropped"
    );
    // A side cannot replace itself (and a side out of range is not a `Side`).
    assert!(
        l.replace(spac_core::Side::One, spac_core::Side::One)
            .is_err()
    );
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let spec = GameKind::Pong.spec();
    let mut l = PpoLearner::new(&spec, small_cfg(CriticInput::State), 1).unwrap();
    let mut a = vec![0.0; 4];
    assert!(l.act(&[0.0; 25], true, &mut a).is_err());
    assert!(l.act(&[], true, &mut []).is_err());
    assert!(l.act(&[0.0; 26], true, &mut a[..3]).is_err());
    assert!(l.policy(2).is_err());
    let exp = Experience {
        obs: &[0.0; 26],
        extra: &[],
        actions: &[0.0; 4],
        rewards: &[0.0; 2],
        next_obs: &[0.0; 26],
        next_extra: &[],
        terminated: &[false],
        truncated: &[false],
    };
    assert!(l.record(&exp).is_err(), "record without an exploring act");
    l.act(&[0.0; 26], true, &mut a).unwrap();
    assert!(
        l.record(&Experience {
            rewards: &[0.0; 3],
            ..exp
        })
        .is_err()
    );
    l.act(&[0.1; 26], true, &mut a).unwrap();
    assert!(
        l.record(&exp).is_err(),
        "observations differ from the act's"
    );
    for bad in [
        PpoConfig {
            gamma: 1.5,
            ..PpoConfig::default()
        },
        PpoConfig {
            minibatch: 0,
            ..PpoConfig::default()
        },
        PpoConfig {
            actor_lr: f64::NAN,
            ..PpoConfig::default()
        },
        PpoConfig {
            objective: Objective::Clipped { epsilon: 0.0 },
            ..PpoConfig::default()
        },
        PpoConfig {
            objective: Objective::KlPenalty { beta: -1.0 },
            ..PpoConfig::default()
        },
        PpoConfig {
            actor_hidden: vec![0],
            ..PpoConfig::default()
        },
    ] {
        assert!(PpoLearner::new(&spec, bad, 0).is_err());
    }
    let cfg = PpoConfig {
        objective: Objective::Clipped { epsilon: 0.1 },
        ..PpoConfig::default()
    };
    let json = serde_json::to_string(&cfg).unwrap();
    assert_eq!(serde_json::from_str::<PpoConfig>(&json).unwrap(), cfg);
    assert!(serde_json::from_str::<PpoConfig>(r#"{"betta": 1}"#).is_err());
    let d: PpoConfig = serde_json::from_str(r#"{"rollout": 64}"#).unwrap();
    assert_eq!(
        (d.rollout, d.objective),
        (64, Objective::KlPenalty { beta: 0.95 })
    );
}

fn short_run(seed: u64) -> (Vec<[f32; 2]>, Vec<f32>, PpoLearner) {
    let game = GameKind::PongCoop;
    let cfg = PpoConfig {
        rollout: 16,
        minibatch: 64,
        ..PpoConfig::default()
    };
    let mut l = PpoLearner::new(&game.spec(), cfg, seed).unwrap();
    let sp = SelfPlayConfig {
        envs: 4,
        env_steps: 4 * 16 * 13,
        seed,
        ..SelfPlayConfig::default()
    };
    let rep = selfplay::run(game, &mut l, &sp, |_| {}).unwrap();
    assert!(rep.updates > 0 && rep.episodes.len() >= 4);
    let returns = rep.episodes.iter().map(|e| e.returns).collect();
    (
        returns,
        to_vec(l.side(1).unwrap().actor.vars()[0].as_tensor()).unwrap(),
        l,
    )
}

#[test]
fn same_seed_same_run_and_moments_stay_detached() {
    let (ra, wa, l) = short_run(11);
    let (rb, wb, _) = short_run(11);
    assert_eq!(ra, rb);
    assert_eq!(wa, wb);
    let (_, wc, _) = short_run(12);
    assert_ne!(wa, wc);
    // Regression: candle leaves parameter gradients attached to their graph; if they reached
    // Adam's moments, every moment would chain all earlier steps (memory, stack overflow).
    let s = l.side(0).unwrap();
    assert!(s.actor_opt.steps() > 0);
    for opt in [&s.actor_opt, &s.critic_opt] {
        let (m, v) = opt.moments();
        assert!(m.iter().chain(v).all(|t| !t.track_op()));
    }
}

/// The learning test's bar: trained bounces >= FACTOR * random bounces.
const FACTOR: f32 = 1.3;

fn bounces(m: &Matchup) -> u32 {
    m.events.iter().map(|e| e.paddle_bounces()).sum()
}

/// Random vs random bounces over the 20 evaluation episodes (81 when measured).
fn random_bounces() -> u32 {
    let mut g = GameKind::PongCoop.make();
    let (mut r1, mut r2) = (RandomPolicy::new(1), RandomPolicy::new(2));
    bounces(&head_to_head(&mut g, &mut r1, &mut r2, 20, 7).unwrap())
}

/// Trains SPAC-PPO on cooperative pong by self-play (no replacement) and returns the paddle
/// bounces of its two deterministic policies over 20 episodes.
fn trained_bounces(lr: f64, seed: u64) -> u32 {
    let game = GameKind::PongCoop;
    // Faster than the defaults: larger steps and minibatches (candle's per-op overhead makes a
    // gradient step on 512 rows about as dear as one on 32).
    let cfg = PpoConfig {
        actor_lr: lr,
        critic_lr: lr,
        rollout: 128,
        minibatch: 512,
        epochs: 10,
        ..PpoConfig::default()
    };
    let mut l = PpoLearner::new(&game.spec(), cfg, seed).unwrap();
    let sp = SelfPlayConfig {
        envs: 8,
        env_steps: 120 * 128 * 8, // 120 updates
        replacement: ReplacementConfig {
            enabled: false,
            ..ReplacementConfig::default()
        },
        seed,
        shaping: 0.0,
    };
    selfplay::run(game, &mut l, &sp, |_| {}).unwrap();
    let (mut a, mut b) = (l.policy(0).unwrap(), l.policy(1).unwrap());
    bounces(&head_to_head(&mut game.make(), &mut a, &mut b, 20, 7).unwrap())
}

/// The seed of the learning test and its control.
const SEED: u64 = 10;

// Measured (122,880 steps, ~10 s each in the test profile; random's 81 bounces, bar 1.3x = 105.3)
// over seeds 0-53: 133 bounces on average (82-198), 11 of the 54 seeds below the bar. The
// update through candle's autograd that the hand-written gradients replaced (the same
// gradients to float tolerance, a different trajectory) made 143 on average (78-246), 5 seeds
// below the bar; 139 vs 138 on seeds 30-53, chosen after the change. Its seeds 0-4, on which
// this bar was set, made 175, 167, 158, 120 and 141 (now 100, 96, 107, 95 and 133). Seed 10,
// near the median, makes 130 (1.6x; 146 before).
#[test]
fn spac_ppo_learns_to_keep_the_ball_in_play_in_cooperative_pong() {
    let (random, trained) = (random_bounces(), trained_bounces(3e-3, SEED));
    eprintln!(
        "cooperative pong, 20 episodes: trained pair {trained} bounces, random pair {random}"
    );
    assert!(
        trained as f32 >= FACTOR * random as f32,
        "trained pair {trained} bounces vs random pair {random} (bar {FACTOR}x)"
    );
}

// The same run with learning rates 0 keeps the initial near-zero means: ~45 bounces.
#[test]
fn a_learner_that_cannot_learn_does_not_reach_the_bar() {
    let (random, broken) = (random_bounces(), trained_bounces(0.0, SEED));
    eprintln!("cooperative pong, 20 episodes: learning rate 0 {broken} bounces, random {random}");
    assert!(
        (broken as f32) < FACTOR * random as f32,
        "a learner with learning rate 0 made {broken} bounces vs random {random}"
    );
}

/// A one-environment rollout of `steps` steps of `spec` from seed `seed` (truncated halfway),
/// with log-probabilities and means; `code` is its frozen code for every step (frozen next
/// actions drawn too), its rewards are scaled by `reward_scale`.
fn env_rollout(
    spec: &spac_env::GameSpec,
    steps: usize,
    seed: u64,
    code: u8,
    reward_scale: f32,
) -> spac_core::Transitions {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let shape = spac_core::BatchShape {
        steps: 0,
        envs: 1,
        players: spec.players,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        extra_dim: spec.extra_state_dim,
    };
    let mut b = spac_core::Transitions::with_capacity(shape, steps, true);
    let (ad, ja) = (spec.action_dim, spec.joint_action_dim());
    let mut draw = |n: usize, s: f32| -> Vec<f32> {
        (0..n).map(|_| s * rng.random_range(-1.0..1.0)).collect()
    };
    for t in 0..steps {
        let (obs, next) = (
            draw(spec.players * spec.obs_dim, 1.0),
            draw(spec.players * spec.obs_dim, 1.0),
        );
        let (extra, next_extra) = (
            draw(2 * spec.extra_state_dim, 1.0),
            draw(2 * spec.extra_state_dim, 1.0),
        );
        let mu = draw(ja, 0.9);
        let noise = draw(ja, 0.5);
        let actions: Vec<f32> = mu.iter().zip(&noise).map(|(m, n)| m + n).collect();
        let rewards = draw(spec.players, reward_scale);
        let frozen_next = draw(ja, 1.5);
        let logp: Vec<f32> = (0..spec.players)
            .map(|p| {
                let span = p * ad..(p + 1) * ad;
                gaussian_log_prob(&actions[span.clone()], &mu[span], &vec![0.0; ad])
            })
            .collect();
        let x = Experience {
            obs: &obs,
            extra: &extra,
            actions: &actions,
            rewards: &rewards,
            next_obs: &next,
            next_extra: &next_extra,
            terminated: &[false],
            truncated: &[t == steps / 2],
        };
        let f = spac_core::FrozenStep {
            frozen: &[code],
            next_actions: &frozen_next,
        };
        b.push_frozen(&x, Some((&logp, &mu)), f);
    }
    b
}

/// Every parameter of `side` (actor, log-std, critic) bit for bit, and both optimizers' steps.
fn side_state(l: &PpoLearner, side: usize) -> (Vec<Vec<u32>>, [u64; 3]) {
    let s = l.side(side).unwrap();
    let mut vars = s.actor.vars();
    vars.push(s.log_std.clone());
    vars.extend(s.critic.vars());
    let bits = vars
        .iter()
        .map(|v| {
            to_vec(v.as_tensor())
                .unwrap()
                .iter()
                .map(|x| x.to_bits())
                .collect()
        })
        .collect();
    (bits, [s.actor_opt.steps(), s.critic_opt.steps(), s.updates])
}

#[test]
fn a_side_frozen_in_every_row_is_left_bit_for_bit_unchanged() {
    for game in [GameKind::Push, GameKind::Soccer] {
        let spec = game.spec();
        let parts = [
            env_rollout(&spec, 8, 1, 2, 1.0),
            env_rollout(&spec, 8, 2, 2, 1.0),
        ];
        let batch = spac_core::Transitions::concat_envs(&[&parts[0], &parts[1]]).unwrap();
        crate::check_batch(&spec, &batch, Some(8)).unwrap();
        let cfg = PpoConfig {
            rollout: 8,
            minibatch: 8,
            ..PpoConfig::default()
        };
        let mut l = PpoLearner::new(&spec, cfg, 4).unwrap();
        let before = [side_state(&l, 0), side_state(&l, 1)];
        let stats = super::trainer::store_rollout(&mut l, &batch)
            .unwrap()
            .unwrap();
        assert_eq!(stats.skipped_no_learning_rows, 1, "{game:?}: {stats:?}");
        assert_eq!(stats.skipped_nonfinite, 0);
        assert!(stats.critic_loss.is_finite() && stats.actor_loss.is_finite());
        assert_eq!(side_state(&l, 1), before[1], "{game:?}: side 1 moved");
        let after = side_state(&l, 0);
        assert_ne!(after.0, before[0].0, "{game:?}: side 0 did not learn");
        assert_eq!(after.1[2], stats.updates, "only side 0's steps are counted");
        assert!(stats.updates > 0);
    }
}

#[test]
fn a_mixed_rollout_trains_each_side_on_its_learning_rows_only() {
    let spec = GameKind::Push.spec();
    let steps = 8;
    // Environment 1 was played by a frozen side 1 and carries rewards 40 times larger, which
    // would move side 1's critic and advantages a lot if it leaked into side 1's update;
    // environment 2 by a frozen side 0.
    let (e0, e1, e2) = (
        env_rollout(&spec, steps, 10, 0, 1.0),
        env_rollout(&spec, steps, 11, 2, 40.0),
        env_rollout(&spec, steps, 12, 1, 1.0),
    );
    let mut e1_selfplay = e1.clone();
    e1_selfplay.frozen.fill(0);
    let e2_selfplay = {
        let mut b = e2.clone();
        b.frozen.fill(0);
        b
    };
    // Full-batch steps: only the rows' order (rounding) can differ between two runs on the
    // same learning rows.
    let cfg = PpoConfig {
        rollout: steps,
        minibatch: 1024,
        epochs: 2,
        critic_input: CriticInput::State,
        ..PpoConfig::default()
    };
    let run = |parts: &[&spac_core::Transitions]| -> PpoLearner {
        let batch = spac_core::Transitions::concat_envs(parts).unwrap();
        let mut l = PpoLearner::new(&spec, cfg.clone(), 4).unwrap();
        let st = super::trainer::store_rollout(&mut l, &batch)
            .unwrap()
            .unwrap();
        assert_eq!(st.skipped_no_learning_rows, 0);
        l
    };
    let params = |l: &PpoLearner, side: usize| -> Vec<f32> {
        let s = l.side(side).unwrap();
        let mut vars = s.actor.vars();
        vars.push(s.log_std.clone());
        vars.extend(s.critic.vars());
        vars.iter()
            .flat_map(|v| to_vec(v.as_tensor()).unwrap())
            .collect()
    };
    let init = params(&PpoLearner::new(&spec, cfg.clone(), 4).unwrap(), 1);
    // Relative to how far the update moved the weights.
    let diff = |a: &[f32], b: &[f32]| -> f32 {
        let moved = b
            .iter()
            .zip(&init)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
            / moved
    };
    let mixed = run(&[&e0, &e1, &e2]);
    // Side 1 learns from environments 0 and 2: as if environment 1 did not exist.
    let side1_only = run(&[&e0, &e2_selfplay]);
    let d = diff(&params(&mixed, 1), &params(&side1_only, 1));
    assert!(d < 1e-5, "side 1: {d}");
    // Side 0 learns from environments 0 and 1.
    let side0_only = run(&[&e0, &e1_selfplay]);
    let d = diff(&params(&mixed, 0), &params(&side0_only, 0));
    assert!(d < 1e-5, "side 0: {d}");
    // The comparison has teeth: with environment 1 as self-play, side 1's update differs.
    let leaked = run(&[&e0, &e1_selfplay, &e2]);
    let d = diff(&params(&leaked, 1), &params(&side1_only, 1));
    assert!(d > 0.05, "{d}");
    assert_eq!(
        mixed.side(1).unwrap().updates,
        side1_only.side(1).unwrap().updates
    );
}

#[test]
fn a_frozen_opponents_next_actions_enter_the_bootstrap_critic_input() {
    let spec = GameKind::Push.spec(); // one player a side, action 2
    let cfg = PpoConfig {
        rollout: 100,
        critic_input: CriticInput::StateAndActions,
        ..PpoConfig::default()
    };
    // Two environments, one truncated step: environment 1's side 1 is frozen.
    let (a, b) = (
        env_rollout(&spec, 1, 5, 0, 1.0),
        env_rollout(&spec, 1, 6, 2, 1.0),
    );
    let batch = spac_core::Transitions::concat_envs(&[&a, &b]).unwrap();
    assert!(batch.truncated.iter().all(|&t| t));
    let mut l = PpoLearner::new(&spec, cfg, 1).unwrap();
    assert!(
        super::trainer::store_rollout(&mut l, &batch)
            .unwrap()
            .is_none()
    );
    let r = l.rollout();
    assert_eq!(r.sides[0].learn, [true, true]);
    assert_eq!(r.sides[1].learn, [true, false]);
    let vd = CriticInput::StateAndActions.v_input_dim(&spec);
    let ad = spec.action_dim;
    // Side 0's row of environment 1: its critic's other-player action is the frozen one
    // (clipped to the action box); environment 0's is sampled from side 1's policy.
    let boot = &r.sides[0].x_boot[vd..2 * vd];
    let frozen =
        &batch.frozen_next_actions[spec.joint_action_dim() + ad..2 * spec.joint_action_dim()];
    let want: Vec<f32> = frozen.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
    assert_eq!(&boot[vd - ad..], &want[..]);
    let sampled = &r.sides[0].x_boot[vd - ad..vd];
    assert_ne!(sampled, &want[..]);
}
