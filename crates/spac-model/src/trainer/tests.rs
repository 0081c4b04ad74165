use super::*;
use crate::inference::FastActor;
use crate::noise::NoiseConfig;
use crate::noise::NoiseKind;
use crate::ppo::gaussian_log_prob;
use crate::ppo::learner::PpoLearner;
use crate::{AlgoConfig, Collector, new_trainer};
use crate::{Behavior, CriticInput, PpoConfig};
use spac_core::BatchShape;
use spac_env::GameKind;
use spac_env::SIDES;

fn ppo_cfg(rollout: usize, input: CriticInput) -> PpoConfig {
    PpoConfig {
        rollout,
        critic_input: input,
        ..PpoConfig::default()
    }
}

/// Plays `steps` steps of `envs` games with `ppo`'s exploring act + record, and returns the
/// batch a worker would have sent for them.
fn play_locally(ppo: &mut PpoLearner, game: GameKind, envs: usize, steps: usize) -> Transitions {
    let mut collector = Collector::new(game, envs, 5, 0.0).unwrap();
    let spec = collector.spec().clone();
    let shape = BatchShape {
        steps,
        envs,
        players: spec.players,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        extra_dim: spec.extra_state_dim,
    };
    let mut b = Transitions::with_capacity(shape, steps, true);
    for _ in 0..steps {
        let step = collector
            .step(|obs, actions| ppo.act(obs, true, actions))
            .unwrap();
        // The pending sample has the worker's layout (player-major per environment).
        let p = ppo.pending().unwrap();
        b.push(&step.experience, Some((&p.logp, &p.mu)));
        ppo.record(&step.experience).unwrap();
    }
    b
}

/// `b` without its policy columns, as a deterministic behaviour sends it.
fn deterministic(mut b: Transitions) -> Transitions {
    b.log_probs.clear();
    b.means.clear();
    b
}

#[test]
fn algorithm_names_round_trip_and_pick_the_critic() {
    for a in Algo::ALL {
        assert_eq!(a.name().parse::<Algo>().unwrap(), a);
    }
    assert_eq!(Algo::SpacDdpg.critic_input(), CriticInput::StateAndActions);
    assert_eq!(Algo::SpacPpoObs.critic_input(), CriticInput::State);
    assert_eq!(Algo::Ppo.critic_input(), CriticInput::Local);
    let err = "maddpg".parse::<Algo>().unwrap_err().to_string();
    assert!(err.contains("spac-ppo-obs"), "{err}");
}

#[test]
fn a_worker_segment_fills_the_rollout_exactly_as_local_acting_does() {
    for game in [GameKind::PongCoop, GameKind::Soccer] {
        let spec = game.spec();
        let (envs, steps) = (3, 6);
        let cfg = ppo_cfg(100, CriticInput::State);
        let mut local = PpoLearner::new(&spec, cfg.clone(), 9).unwrap();
        let cols = play_locally(&mut local, game, envs, steps);
        let mut remote = PpoLearner::new(&spec, cfg, 9).unwrap();
        check_batch(&spec, &cols, Some(steps)).unwrap();
        // Part of a rollout (no update yet), stored as `Trainer::ingest` stores a whole one.
        let stored = crate::ppo::trainer::store_rollout(&mut remote, &cols).unwrap();
        assert!(stored.is_none());
        let (a, b) = (local.rollout(), remote.rollout());
        assert_eq!(a.steps, b.steps);
        for side in 0..SIDES {
            let (x, y) = (&a.sides[side], &b.sides[side]);
            assert_eq!(x.obs, y.obs, "{game:?}");
            assert_eq!(x.actions, y.actions);
            assert_eq!(x.mu, y.mu);
            assert_eq!(x.logp, y.logp);
            assert_eq!(x.x, y.x);
            assert_eq!(x.x_boot, y.x_boot);
            assert_eq!(x.rewards, y.rewards);
            assert_eq!(x.terminated, y.terminated);
            assert_eq!(x.truncated, y.truncated);
        }
    }
}

#[test]
fn ppo_trainer_takes_only_complete_rollouts_and_updates_on_each() {
    let spec = GameKind::PongCoop.spec();
    let (envs, steps) = (2, 8);
    let mut gen_cfg = ppo_cfg(100, CriticInput::StateAndActions);
    gen_cfg.minibatch = 8;
    let mut local = PpoLearner::new(&spec, gen_cfg, 1).unwrap();
    let cols = play_locally(&mut local, GameKind::PongCoop, envs, steps);
    let mut cfg = AlgoConfig::default();
    cfg.ppo.rollout = steps;
    cfg.ppo.minibatch = 8;
    let mut t = new_trainer(Algo::SpacPpo, &spec, &cfg, 3).unwrap();
    assert_eq!(t.segment_steps(), Some(steps));
    // One step short of a rollout, and a batch whose columns disagree with its shape.
    let mut short = cols.clone();
    short.clear();
    for s in 0..steps - 1 {
        let (lp, mu) = cols.step_policy(s);
        short.push(&cols.step(s), Some((lp, mu)));
    }
    assert!(matches!(t.ingest(&short), Err(ModelError::Batch(_))));
    let mut torn = cols.clone();
    torn.obs.pop();
    assert!(matches!(t.ingest(&torn), Err(ModelError::Batch(_))));
    let before = t
        .snapshot(Side::Zero, PolicyVersion(0))
        .unwrap()
        .content_hash();
    let stats = t.ingest(&cols).unwrap().unwrap();
    assert!(stats.updates > 0 && stats.critic_loss.is_finite());
    assert!(t.updates(Side::Zero) > 0 && t.updates(Side::One) > 0);
    assert_eq!(t.env_steps(), (envs * steps) as u64);
    assert_ne!(
        t.snapshot(Side::Zero, PolicyVersion(0))
            .unwrap()
            .content_hash(),
        before
    );
    assert!(matches!(
        t.ingest(&deterministic(cols)),
        Err(ModelError::Batch(_))
    ));
}

#[test]
fn ddpg_trainer_learns_from_segments_and_saves_and_loads() {
    let spec = GameKind::Push.spec();
    let mut cfg = AlgoConfig::default();
    cfg.ddpg.warmup_steps = 16;
    cfg.ddpg.batch_size = 8;
    let mut t = new_trainer(Algo::SpacDdpg, &spec, &cfg, 2).unwrap();
    assert_eq!(t.segment_steps(), None);
    let mut ppo = PpoLearner::new(&spec, ppo_cfg(100, CriticInput::Local), 0).unwrap();
    let cols = play_locally(&mut ppo, GameKind::Push, 4, 10);
    let stats = t.ingest(&deterministic(cols)).unwrap().unwrap();
    assert!(stats.updates > 0);
    assert_eq!(t.env_steps(), 40);
    let dir = tempfile::tempdir().unwrap();
    t.save(dir.path()).unwrap();
    let mut u = new_trainer(Algo::SpacDdpg, &spec, &cfg, 99).unwrap();
    assert_ne!(
        u.snapshot(Side::One, PolicyVersion(1))
            .unwrap()
            .content_hash(),
        t.snapshot(Side::One, PolicyVersion(1))
            .unwrap()
            .content_hash()
    );
    u.load(dir.path()).unwrap();
    for side in Side::BOTH {
        assert_eq!(
            u.snapshot(side, PolicyVersion(1)).unwrap().content_hash(),
            t.snapshot(side, PolicyVersion(1)).unwrap().content_hash()
        );
        assert_eq!(u.updates(side), t.updates(side));
    }
    std::fs::write(dir.path().join("side1.safetensors"), b"garbage").unwrap();
    assert!(u.load(dir.path()).is_err());
}

#[test]
fn behavior_plays_snapshots_with_noise_or_sampling() {
    let spec = GameKind::Soccer.spec();
    let cfg = AlgoConfig::default();
    let det = new_trainer(Algo::SpacDdpg, &spec, &cfg, 4).unwrap();
    let snaps = [
        det.snapshot(Side::Zero, PolicyVersion(3)).unwrap(),
        det.snapshot(Side::One, PolicyVersion(4)).unwrap(),
    ];
    let noise = NoiseConfig {
        kind: NoiseKind::Gaussian,
        sigma_start: 0.3,
        sigma_end: 0.3,
        anneal_steps: 1,
    };
    let mut b = Behavior::new(&spec, [&snaps[0], &snaps[1]], noise.clone(), 1).unwrap();
    assert_eq!(b.versions(), [PolicyVersion(3), PolicyVersion(4)]);
    assert!(!b.is_stochastic());
    let envs = 2;
    let obs: Vec<f32> = (0..envs * spec.players * spec.obs_dim)
        .map(|i| (i as f32 * 0.37).sin())
        .collect();
    let mut acts = vec![0.0; envs * spec.joint_action_dim()];
    let (mut lp, mut mu) = (vec![], vec![]);
    b.act(&obs, None, &mut acts, &mut lp, &mut mu).unwrap();
    // Player 3 of environment 1 is on side 1: its action is side 1's actor's.
    let mut want = vec![0.0; spec.action_dim];
    let mut a1 = FastActor::from_snapshot(&snaps[1]).unwrap();
    let row = spec.players + 3;
    a1.act_into(
        &obs[row * spec.obs_dim..(row + 1) * spec.obs_dim],
        &mut want,
    );
    assert_eq!(
        &acts[row * spec.action_dim..(row + 1) * spec.action_dim],
        &want[..]
    );
    let clean = acts.clone();
    b.act(&obs, Some(0), &mut acts, &mut lp, &mut mu).unwrap();
    assert!(lp.is_empty() && mu.is_empty());
    assert_ne!(acts, clean);
    assert!(acts.iter().all(|a| (-1.0..=1.0).contains(a)));

    let mut pcfg = AlgoConfig::default();
    pcfg.ppo.init_log_std = -1.0;
    let sto = new_trainer(Algo::SpacPpo, &spec, &pcfg, 4).unwrap();
    let gs = [
        sto.snapshot(Side::Zero, PolicyVersion(1)).unwrap(),
        sto.snapshot(Side::One, PolicyVersion(1)).unwrap(),
    ];
    let mut g = Behavior::new(&spec, [&gs[0], &gs[1]], noise, 2).unwrap();
    assert!(g.is_stochastic());
    let mut means_only = vec![0.0; acts.len()];
    g.act(&obs, None, &mut means_only, &mut lp, &mut mu)
        .unwrap();
    g.act(&obs, Some(0), &mut acts, &mut lp, &mut mu).unwrap();
    assert_eq!(mu, means_only);
    assert_eq!(lp.len(), envs * spec.players);
    let ad = spec.action_dim;
    let ls = vec![-1.0f32; ad];
    for r in 0..envs * spec.players {
        let want = gaussian_log_prob(&acts[r * ad..(r + 1) * ad], &mu[r * ad..(r + 1) * ad], &ls);
        assert!((lp[r] - want).abs() < 1e-5);
    }
    // A deterministic policy cannot replace a Gaussian one, nor a push policy a soccer one.
    assert!(g.set_policy(Side::Zero, &snaps[0]).is_err());
    let push = new_trainer(Algo::Ddpg, &GameKind::Push.spec(), &cfg, 0).unwrap();
    assert!(
        b.set_policy(
            Side::Zero,
            &push.snapshot(Side::Zero, PolicyVersion(9)).unwrap()
        )
        .is_err()
    );
    b.set_policy(Side::One, &snaps[0]).unwrap();
    assert_eq!(b.versions()[1], PolicyVersion(3));
}

/// Whatever a configuration says about the critic, each algorithm builds the critic its name
/// promises: the width of the saved critic's first layer is the algorithm's critic input, in
/// every game (where the inputs differ in width, so the check can fail).
#[test]
fn each_algorithm_builds_the_critic_its_name_promises_whatever_the_config_says() {
    let dir = tempfile::tempdir().unwrap();
    for game in GameKind::ALL {
        let spec = game.spec();
        assert_ne!(
            CriticInput::Local.q_input_dim(&spec),
            CriticInput::StateAndActions.q_input_dim(&spec),
            "{}",
            spec.name
        );
        for algo in Algo::ALL {
            for contrary in CriticInput::ALL {
                let mut cfg = AlgoConfig::default();
                cfg.ddpg.critic_input = contrary;
                cfg.ppo.critic_input = contrary;
                let t = new_trainer(algo, &spec, &cfg, 1).unwrap();
                let out = dir
                    .path()
                    .join(format!("{}-{}-{contrary:?}", spec.name, algo.name()));
                t.save(&out).unwrap();
                let f = spac_core::TensorFile::load(&out.join("side0.safetensors")).unwrap();
                let width = f.tensors["critic.0.w"].shape[0];
                let want = if algo.is_ppo() {
                    algo.critic_input().v_input_dim(&spec)
                } else {
                    algo.critic_input().q_input_dim(&spec)
                };
                assert_eq!(
                    width,
                    want,
                    "{} {} configured {contrary:?}",
                    spec.name,
                    algo.name()
                );
            }
        }
    }
}

/// A configuration file cannot choose the critic: the line is refused with the reason, not
/// silently overruled.
#[test]
fn a_config_file_that_sets_the_critic_input_is_refused_with_the_reason() {
    for section in ["ddpg", "ppo"] {
        let text = format!("{{\"{section}\": {{\"critic_input\": \"local\"}}}}");
        let err = serde_json::from_str::<AlgoConfig>(&text)
            .unwrap_err()
            .to_string();
        assert!(err.contains("set by the algorithm"), "{err}");
    }
    let ok: AlgoConfig = serde_json::from_str(r#"{"ddpg": {"batch_size": 64}}"#).unwrap();
    assert_eq!(ok.ddpg.batch_size, 64);
    assert!(!serde_json::to_string(&ok).unwrap().contains("critic_input"));
}
