//! Checks every game must pass, shared by the games' unit tests.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::{Game, GameError, Policy, RandomPolicy, SIDES, head_to_head};

fn observe(g: &dyn Game) -> Vec<f32> {
    let s = g.spec();
    let mut o = vec![0.0; s.players * s.obs_dim];
    g.observe_all(&mut o);
    o
}

fn extra(g: &dyn Game, side: usize) -> Vec<f32> {
    let mut e = vec![0.0; g.spec().extra_state_dim];
    g.extra_state(side, &mut e);
    e
}

/// One trajectory as raw bits: observations, rewards and status of `steps` random steps.
fn trajectory(g: &mut dyn Game, seed: u64, steps: usize) -> Vec<u32> {
    let spec = g.spec().clone();
    let mut rng = Pcg64Mcg::seed_from_u64(99);
    let mut bits = Vec::new();
    let mut actions = vec![0.0; spec.joint_action_dim()];
    let mut rewards = vec![0.0; spec.players];
    let mut episode = 0;
    g.reset(seed);
    bits.extend(observe(g).iter().map(|x| x.to_bits()));
    for _ in 0..steps {
        for a in actions.iter_mut() {
            *a = rng.random_range(-1.0..=1.0);
        }
        let info = g.step_into(&actions, &mut rewards).expect("valid actions");
        bits.extend(observe(g).iter().map(|x| x.to_bits()));
        bits.extend(rewards.iter().map(|x| x.to_bits()));
        bits.push(info.status.terminated as u32 | (info.status.truncated as u32) << 1);
        if info.status.done() {
            episode += 1;
            g.reset(seed.wrapping_add(1000 * episode));
        }
    }
    bits
}

/// Same seed and actions give bit-identical trajectories (also after other episodes have been
/// played on the same instance); different seeds give different ones.
pub(crate) fn assert_deterministic(make: &mut dyn FnMut() -> Box<dyn Game>) {
    let (mut a, mut b) = (make(), make());
    let ta = trajectory(&mut *a, 11, 300);
    assert_eq!(
        ta,
        trajectory(&mut *b, 11, 300),
        "two fresh instances diverged"
    );
    // `a` has played 300 steps: a reset must make it forget them.
    assert_eq!(
        ta,
        trajectory(&mut *a, 11, 300),
        "a reset did not restore a fresh episode"
    );
    assert_ne!(
        ta,
        trajectory(&mut *b, 12, 300),
        "different seeds gave the same trajectory"
    );
}

/// Mirroring swaps what the sides see: after `mirror()`, each side-0 player observes what the
/// matching side-1 player observed before, and vice versa; the extra state of side 0 becomes
/// that of side 1. Mirroring twice is the identity.
pub(crate) fn assert_mirror_swaps(g: &mut dyn Game) {
    let spec = g.spec().clone();
    let (d, k) = (spec.obs_dim, spec.players_per_side);
    let before = observe(g);
    let extras: Vec<Vec<f32>> = (0..SIDES).map(|s| extra(g, s)).collect();
    g.mirror();
    let after = observe(g);
    for p in 0..spec.players {
        let q = (p + k) % spec.players; // same slot on the other side
        close(
            &after[p * d..(p + 1) * d],
            &before[q * d..(q + 1) * d],
            &format!("player {p} after mirror vs player {q} before"),
        );
    }
    for s in 0..SIDES {
        close(
            &extra(g, s),
            &extras[1 - s],
            &format!("extra state of side {s} after mirror"),
        );
    }
    g.mirror();
    close(&observe(g), &before, "mirroring twice");
}

/// Asserts that two slices agree to 1e-4 (mirroring negates floats, rapier may renormalise
/// rotations).
pub(crate) fn close(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= 1e-4,
            "{what}: index {i}: {x} vs {y}\n  {a:?}\n  {b:?}"
        );
    }
}

/// Wrong length, NaN and infinity are errors that change nothing; out-of-range values are
/// clipped to [-1, 1].
pub(crate) fn assert_bad_actions(g: &mut dyn Game) {
    let spec = g.spec().clone();
    let n = spec.joint_action_dim();
    let mut rewards = vec![0.0; spec.players];
    g.reset(5);
    let before = observe(g);
    let err = g.step_into(&vec![0.0; n + 1], &mut rewards).unwrap_err();
    assert!(
        matches!(err, GameError::ActionLength { expected, got, .. } if expected == n && got == n + 1),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains(&format!("expected {n} action values")),
        "{err}"
    );
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut a = vec![0.0; n];
        a[n - 1] = bad;
        let err = g.step_into(&a, &mut rewards).unwrap_err();
        assert!(
            matches!(err, GameError::NonFiniteAction { player, .. } if player == spec.players - 1),
            "{err}"
        );
        assert!(err.to_string().contains("must be finite"), "{err}");
    }
    let err = g
        .step_into(&vec![0.0; n], &mut [0.0; 7][..spec.players + 1])
        .unwrap_err();
    assert!(matches!(err, GameError::BufferLength { .. }), "{err}");
    assert_eq!(observe(g), before, "a rejected step changed the game");
    assert_eq!(g.elapsed(), 0, "a rejected step advanced time");
    // Clipping: 7.5 acts exactly like 1.0, -3 like -1.
    let wild: Vec<f32> = (0..n)
        .map(|i| if i % 2 == 0 { 7.5 } else { -3.0 })
        .collect();
    let tame: Vec<f32> = wild.iter().map(|a| a.clamp(-1.0, 1.0)).collect();
    g.reset(5);
    let sw = g.step(&wild).expect("finite actions are clipped");
    g.reset(5);
    let st = g.step(&tame).expect("in range");
    assert_eq!(sw, st, "out-of-range actions were not clipped to [-1, 1]");
}

/// The scripted policy beats the random one by at least `margin` in mean episode return over
/// `episodes` episodes, sides alternating.
pub(crate) fn assert_scripted_beats_random(
    g: &mut dyn Game,
    scripted: &mut dyn Policy,
    episodes: usize,
    margin: f32,
) {
    let mut random = RandomPolicy::new(1);
    let m = head_to_head(g, scripted, &mut random, episodes, 2024).expect("valid actions");
    let (s, r) = (m.mean_a(), m.mean_b());
    assert!(
        s - r >= margin,
        "{}: scripted {s:.3} vs random {r:.3}: margin {:.3} < {margin}",
        g.spec().name,
        s - r
    );
}

/// With zero actions the episode is not done before `limit` steps and is truncated (not
/// terminated) at step `limit`. Only for games where idling cannot end the episode early.
pub(crate) fn assert_time_limit(g: &mut dyn Game, limit: u32) {
    let n = g.spec().joint_action_dim();
    g.reset(1);
    for t in 1..=limit {
        let s = g.step(&vec![0.0; n]).expect("valid");
        if t < limit {
            assert!(
                !s.terminated && !s.truncated,
                "episode ended early at step {t}"
            );
        } else {
            assert!(s.truncated && !s.terminated, "step {t}: {s:?}");
        }
    }
    assert_eq!(g.elapsed(), limit);
}
