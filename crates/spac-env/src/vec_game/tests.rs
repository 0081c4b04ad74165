use super::*;
use crate::GameKind;

const N: usize = 4;

fn push_vec(seed: u64) -> VecGame {
    VecGame::new(N, seed, || GameKind::Push.make())
}

fn actions(t: usize, spec: &GameSpec) -> Vec<f32> {
    (0..N * spec.joint_action_dim())
        .map(|i| (((t * 31 + i * 17) % 13) as f32 / 6.0) - 1.0)
        .collect()
}

#[test]
fn matches_independent_games_and_auto_resets() {
    let mut vg = push_vec(9);
    let spec = vg.spec().clone();
    let mut buf = VecBuffers::new(&spec, N);
    let mut singles: Vec<Box<dyn Game>> = (0..N)
        .map(|i| {
            let mut g = GameKind::Push.make();
            g.reset(derive_seed(9, i as u64, 0));
            g
        })
        .collect();
    let (ad, od, sd) = (
        spec.joint_action_dim(),
        spec.players * spec.obs_dim,
        2 * spec.state_dim(),
    );
    let mut ret = vec![0.0f32; N * spec.players];
    for t in 0..spec.max_steps as usize {
        let a = actions(t, &spec);
        vg.step(&a, buf.view()).unwrap();
        for (i, g) in singles.iter_mut().enumerate() {
            let s = g.step(&a[i * ad..(i + 1) * ad]).unwrap();
            assert_eq!(&buf.rewards[i * 2..i * 2 + 2], &s.rewards[..]);
            ret[i * 2] += s.rewards[0];
            ret[i * 2 + 1] += s.rewards[1];
            let last = t + 1 == spec.max_steps as usize;
            assert_eq!(buf.truncated[i], last);
            assert!(!buf.terminated[i]);
            if last {
                assert_eq!(
                    &buf.final_obs[i * od..(i + 1) * od],
                    &s.observations[..],
                    "final obs of env {i}"
                );
                let mut st = vec![0.0; spec.state_dim()];
                g.state(1, &mut st);
                assert_eq!(
                    &buf.final_state[i * sd + spec.state_dim()..(i + 1) * sd],
                    &st[..]
                );
            } else {
                assert_eq!(
                    &buf.obs[i * od..(i + 1) * od],
                    &s.observations[..],
                    "obs of env {i} at {t}"
                );
            }
        }
        if t + 1 < spec.max_steps as usize {
            assert!(vg.finished().is_empty());
        }
    }
    // Every environment finished its first episode at step 25 and started episode 1.
    let fin = vg.finished();
    assert_eq!(fin.len(), N);
    for f in fin {
        assert_eq!((f.episode, f.summary.length), (0, 25));
        assert!(!f.summary.terminated);
        assert!((f.summary.returns[0] - ret[f.env * 2]).abs() < 1e-4);
        assert!((f.summary.returns[1] - ret[f.env * 2 + 1]).abs() < 1e-4);
        let mut fresh = GameKind::Push.make();
        fresh.reset(derive_seed(9, f.env as u64, 1));
        let mut o = vec![0.0; od];
        fresh.observe_all(&mut o);
        assert_eq!(
            &buf.obs[f.env * od..(f.env + 1) * od],
            &o[..],
            "env {} was not reset with its episode-1 seed",
            f.env
        );
    }
}

#[test]
fn state_rows_are_seen_from_each_side() {
    let vg = push_vec(1);
    let spec = vg.spec().clone();
    let mut buf = VecBuffers::new(&spec, N);
    vg.observe(&mut buf.obs, &mut buf.state).unwrap();
    let (d, sd) = (spec.obs_dim, spec.state_dim());
    for i in 0..N {
        let obs = &buf.obs[i * 2 * d..(i + 1) * 2 * d];
        let s0 = &buf.state[i * 2 * sd..i * 2 * sd + sd];
        let s1 = &buf.state[i * 2 * sd + sd..(i + 1) * 2 * sd];
        assert_eq!(&s0[..2 * d], obs);
        assert_eq!(&s1[..d], &obs[d..]);
        assert_eq!(&s1[d..2 * d], &obs[..d]);
        let mut st = vec![0.0; sd];
        vg.envs()[i].state(1, &mut st);
        assert_eq!(
            s1,
            &st[..],
            "VecGame's state assembly differs from Game::state"
        );
    }
}

#[test]
fn bad_input_changes_nothing() {
    let mut vg = push_vec(3);
    let spec = vg.spec().clone();
    let mut buf = VecBuffers::new(&spec, N);
    let mut a = actions(0, &spec);
    vg.step(&a, buf.view()).unwrap();
    let before = buf.obs.clone();
    a[2 * spec.joint_action_dim() + 1] = f32::NAN;
    let err = vg.step(&a, buf.view()).unwrap_err();
    // Env 2, player 0 of that env: player index 4 across the batch, action index 1.
    assert!(
        matches!(
            err,
            GameError::NonFiniteAction {
                player: 4,
                index: 1,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(buf.obs, before);
    assert!(
        vg.envs().iter().all(|g| g.elapsed() == 1),
        "an env moved on a rejected batch"
    );
    let err = vg.step(&a[1..], buf.view()).unwrap_err();
    assert!(
        matches!(
            err,
            GameError::BufferLength {
                buffer: "actions",
                ..
            }
        ),
        "{err}"
    );
    let mut small = VecBuffers::new(&spec, N - 1);
    let err = vg.step(&actions(1, &spec), small.view()).unwrap_err();
    assert!(
        matches!(err, GameError::BufferLength { buffer: "obs", .. }),
        "{err}"
    );
}

#[test]
fn same_seed_same_run_other_seed_other_run() {
    let run = |seed| {
        let mut vg = push_vec(seed);
        let spec = vg.spec().clone();
        let mut buf = VecBuffers::new(&spec, N);
        let mut out = Vec::new();
        for t in 0..60 {
            vg.step(&actions(t, &spec), buf.view()).unwrap();
            out.extend(
                buf.obs
                    .iter()
                    .chain(&buf.state)
                    .chain(&buf.rewards)
                    .map(|x| x.to_bits()),
            );
        }
        out
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

/// Soccer, side 0 scripted and side 1 still, so that episodes end both ways (goals and
/// truncation): every shaped reward is the game's plus `c (Φ(s') - Φ(s))` with `Φ = 0`
/// after a goal, the summaries keep the game's returns, and over an episode the shaping
/// telescopes.
#[test]
fn shaping_adds_potential_differences_and_leaves_summaries_alone() {
    let (c, seed) = (0.3f32, 4);
    let mut vg = VecGame::new(1, seed, || GameKind::Soccer.make())
        .with_shaping(c)
        .unwrap();
    let spec = vg.spec().clone();
    let (np, od, ad) = (spec.players, spec.obs_dim, spec.action_dim);
    let mut buf = VecBuffers::new(&spec, 1);
    let mut single = GameKind::Soccer.make();
    single.reset(derive_seed(seed, 0, 0));
    let mut scripted = GameKind::Soccer.scripted();
    let mut obs = vec![0.0; np * od];
    let (mut shaped_sum, mut plain_sum) = (vec![0.0f32; np], vec![0.0f32; np]);
    let mut phi0: Vec<f32> = (0..np).map(|p| single.potential(p)).collect();
    let (mut episodes, mut goals, mut truncations) = (0u64, 0, 0);
    while episodes < 6 {
        single.observe_all(&mut obs);
        let mut a = vec![0.0; np * ad];
        for p in 0..2 {
            scripted.act(&obs[p * od..(p + 1) * od], &mut a[p * ad..(p + 1) * ad]);
        }
        let before: Vec<f32> = (0..np).map(|p| single.potential(p)).collect();
        vg.step(&a, buf.view()).unwrap();
        let s = single.step(&a).unwrap();
        for p in 0..np {
            let after = if s.terminated {
                0.0
            } else {
                single.potential(p)
            };
            let want = s.rewards[p] + c * (after - before[p]);
            assert!(
                (buf.rewards[p] - want).abs() < 1e-5,
                "player {p}: {} vs {want}",
                buf.rewards[p]
            );
            shaped_sum[p] += buf.rewards[p];
            plain_sum[p] += s.rewards[p];
        }
        if s.terminated || s.truncated {
            let done = vg.finished()[0];
            for side in 0..SIDES {
                let ps = spec.players_of(side);
                let plain = plain_sum[ps.clone()].iter().sum::<f32>() / ps.len() as f32;
                assert!((done.summary.returns[side] - plain).abs() < 1e-5);
            }
            for p in 0..np {
                let end = if s.terminated {
                    0.0
                } else {
                    single.potential(p)
                };
                let telescoped = plain_sum[p] + c * (end - phi0[p]);
                assert!((shaped_sum[p] - telescoped).abs() < 1e-3, "player {p}");
            }
            goals += usize::from(s.terminated);
            truncations += usize::from(s.truncated);
            episodes += 1;
            single.reset(derive_seed(seed, 0, episodes));
            phi0 = (0..np).map(|p| single.potential(p)).collect();
            shaped_sum.fill(0.0);
            plain_sum.fill(0.0);
        }
    }
    assert!(
        goals > 0 && truncations > 0,
        "{goals} goals, {truncations} truncations"
    );
    // Off by default, and refused when negative or not finite.
    assert_eq!(
        VecGame::new(1, 0, || GameKind::Soccer.make()).shaping(),
        0.0
    );
    for bad in [-0.1, f32::NAN, f32::INFINITY] {
        let err = VecGame::new(1, 0, || GameKind::Soccer.make())
            .with_shaping(bad)
            .unwrap_err();
        assert!(err.to_string().contains("shaping"), "{err}");
    }
}
