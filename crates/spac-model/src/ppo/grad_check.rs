//! The hand-written gradients of [`super::grads`] against candle's autograd on the reference
//! losses of [`super::reference`] (the graph the learner built before), on random inputs.

use candle_core::{Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::grads::{ActorBatch, ActorLoss, Grads, Scratch, actor_gradients, critic_gradients};
use super::reference::{entropy_t, kl_t, log_prob_t, surrogate_loss};
use super::{Objective, gaussian_log_prob};
use crate::nets::{Activation, Mlp, matrix, storage, to_vec};

/// Largest relative difference allowed between a hand gradient and candle's: the maximum
/// absolute difference over a parameter's elements, divided by the largest magnitude of
/// candle's gradient of that parameter (floored at 1e-3, so a near-zero gradient is compared
/// absolutely). Both are f32 computations summed in different orders.
const TOL: f32 = 1e-4;

fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
    got.iter()
        .zip(want)
        .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
        / scale
}

fn uniform(rng: &mut Pcg64Mcg, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

const OBS: usize = 5;
const ACT: usize = 3;
const ROWS: usize = 40;

/// A random actor problem: the actor (output layer at full scale, so `tanh` is far from
/// linear), its log-std, the sampling policy's log-std and a minibatch whose ratios spread
/// well beyond `1 ± 0.1` (sampling log-probabilities perturbed by up to ±0.6).
struct Problem {
    actor: Mlp,
    log_std: Vec<f32>,
    old_log_std: Vec<f32>,
    obs: Vec<f32>,
    actions: Vec<f32>,
    mu_old: Vec<f32>,
    logp_old: Vec<f32>,
    adv: Vec<f32>,
}

fn problem(activation: Activation, seed: u64) -> Problem {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let actor = Mlp::new(&[OBS, 8, 6, ACT], activation, 1.0, &mut rng, &Device::Cpu).unwrap();
    let log_std = uniform(&mut rng, ACT, -0.5, 0.5);
    let old_log_std = uniform(&mut rng, ACT, -0.5, 0.5);
    let obs = uniform(&mut rng, ROWS * OBS, -1.5, 1.5);
    let mu_old = uniform(&mut rng, ROWS * ACT, -0.9, 0.9);
    let actions: Vec<f32> = mu_old
        .iter()
        .enumerate()
        .map(|(i, m)| m + old_log_std[i % ACT].exp() * rng.random_range(-2.0f32..2.0))
        .collect();
    let logp_old = (0..ROWS)
        .map(|r| {
            let span = r * ACT..(r + 1) * ACT;
            gaussian_log_prob(&actions[span.clone()], &mu_old[span], &old_log_std)
                + rng.random_range(-0.6f32..0.6)
        })
        .collect();
    let adv = uniform(&mut rng, ROWS, -2.0, 2.0);
    Problem {
        actor,
        log_std,
        old_log_std,
        obs,
        actions,
        mu_old,
        logp_old,
        adv,
    }
}

const ENTROPY: f64 = 0.01;

fn hand(p: &Problem, objective: Objective, scratch: &mut Scratch) -> (Grads, f32) {
    let obs = storage(p.obs.clone());
    actor_gradients(
        &p.actor,
        &p.log_std,
        ActorLoss {
            objective,
            entropy_coef: ENTROPY as f32,
            old_log_std: &p.old_log_std,
        },
        ActorBatch {
            obs: &obs,
            actions: &p.actions,
            mu_old: &p.mu_old,
            logp_old: &p.logp_old,
            adv: &p.adv,
        },
        scratch,
    )
    .unwrap()
}

/// Candle's loss and gradients (actor parameters, then the log-std), built as the learner built
/// its graph before the hand-written path.
fn autograd(p: &Problem, objective: Objective) -> (Grads, f32) {
    let dev = &Device::Cpu;
    let ls = Var::from_tensor(&Tensor::from_slice(&p.log_std, ACT, dev).unwrap()).unwrap();
    let old_ls = Tensor::from_slice(&p.old_log_std, ACT, dev).unwrap();
    let o = matrix(&p.obs, OBS, dev).unwrap();
    let a = matrix(&p.actions, ACT, dev).unwrap();
    let mu_old = matrix(&p.mu_old, ACT, dev).unwrap();
    let logp_old = Tensor::from_slice(&p.logp_old, ROWS, dev).unwrap();
    let adv = Tensor::from_slice(&p.adv, ROWS, dev).unwrap();
    let mu = p.actor.forward(&o).unwrap().tanh().unwrap();
    let logp = log_prob_t(&a, &mu, ls.as_tensor()).unwrap();
    let kl = kl_t(&mu_old, &old_ls, &mu, ls.as_tensor()).unwrap();
    let surrogate = surrogate_loss(objective, &logp, &logp_old, &adv, &kl).unwrap();
    let entropy = (entropy_t(ls.as_tensor()).unwrap() * ENTROPY).unwrap();
    let loss = (surrogate - entropy).unwrap();
    let g = loss.backward().unwrap();
    let mut vars = p.actor.vars();
    vars.push(ls);
    let grads = vars
        .iter()
        .map(|v| to_vec(g.get(v).expect("every parameter has a gradient")).unwrap())
        .collect();
    (grads, loss.to_scalar::<f32>().unwrap())
}

/// The largest [`rel_diff`] over the parameters.
fn worst(got: &Grads, want: &Grads) -> f32 {
    assert_eq!(got.len(), want.len());
    got.iter()
        .zip(want)
        .map(|(g, w)| rel_diff(g, w))
        .fold(0.0, f32::max)
}

fn check_actor(objective: Objective) {
    for (activation, seed) in [
        (Activation::Relu, 1),
        (Activation::Tanh, 2),
        (Activation::Relu, 3),
    ] {
        let p = problem(activation, seed);
        let mut scratch = Scratch::default();
        let (got, loss) = hand(&p, objective, &mut scratch);
        let (want, want_loss) = autograd(&p, objective);
        assert!(
            (loss - want_loss).abs() <= TOL * want_loss.abs().max(1e-3),
            "{objective:?} {activation:?}: loss {loss} vs candle {want_loss}"
        );
        eprintln!(
            "{objective:?} {activation:?}: largest relative difference {:e}",
            worst(&got, &want)
        );
        // Parameter by parameter: the actor's weights and biases, then the log-std.
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            let e = rel_diff(g, w);
            assert!(
                e <= TOL,
                "{objective:?} {activation:?} parameter {k}: relative difference {e}\n hand   {g:?}\n candle {w:?}"
            );
            assert!(
                w.iter().any(|v| v.abs() > 1e-4),
                "parameter {k} has a gradient"
            );
        }
        // The reused buffers give the same result again.
        assert_eq!(hand(&p, objective, &mut scratch), (got, loss));
    }
}

#[test]
fn kl_penalty_actor_gradients_match_candle_autograd() {
    check_actor(Objective::KlPenalty { beta: 0.95 });
}

#[test]
fn clipped_actor_gradients_match_candle_autograd() {
    let epsilon = 0.1;
    // The problems exercise both branches: rows where the unclipped term is the minimum (a
    // gradient) and rows where the clipped one is (none).
    let p = problem(Activation::Relu, 1);
    let mu = to_vec(
        &p.actor
            .forward(&matrix(&p.obs, OBS, &Device::Cpu).unwrap())
            .unwrap()
            .tanh()
            .unwrap(),
    )
    .unwrap();
    let clipped = (0..ROWS)
        .filter(|&r| {
            let span = r * ACT..(r + 1) * ACT;
            let lp = gaussian_log_prob(&p.actions[span.clone()], &mu[span], &p.log_std);
            let ratio = (lp - p.logp_old[r]).exp();
            let gain = ratio * p.adv[r];
            gain > ratio.clamp(1.0 - epsilon as f32, 1.0 + epsilon as f32) * p.adv[r]
        })
        .count();
    assert!(
        (5..ROWS - 5).contains(&clipped),
        "{clipped} of {ROWS} rows clipped"
    );
    check_actor(Objective::Clipped { epsilon });
}

#[test]
fn the_gradient_check_tells_the_objectives_apart() {
    // The comparison is sharp enough to catch a wrong loss: the KL penalty's hand gradients are
    // far from candle's clipped-objective gradients (and vice versa) on the same problem.
    let p = problem(Activation::Relu, 1);
    let (kl, _) = hand(
        &p,
        Objective::KlPenalty { beta: 0.95 },
        &mut Scratch::default(),
    );
    let (clip, _) = autograd(&p, Objective::Clipped { epsilon: 0.1 });
    assert!(worst(&kl, &clip) > 100.0 * TOL);
    let (no_beta, _) = hand(
        &p,
        Objective::KlPenalty { beta: 0.0 },
        &mut Scratch::default(),
    );
    let (beta, _) = autograd(&p, Objective::KlPenalty { beta: 0.95 });
    assert!(worst(&no_beta, &beta) > 100.0 * TOL);
}

#[test]
fn critic_gradients_match_candle_autograd() {
    let dev = &Device::Cpu;
    for (activation, seed) in [(Activation::Relu, 4), (Activation::Tanh, 5)] {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let critic = Mlp::new(&[7, 8, 6, 1], activation, 1.0, &mut rng, dev).unwrap();
        let x = uniform(&mut rng, ROWS * 7, -1.5, 1.5);
        let ret = uniform(&mut rng, ROWS, -2.0, 2.0);
        let coef = 0.5;
        let (got, loss) = critic_gradients(&critic, &storage(x.clone()), &ret, coef).unwrap();
        let v = critic.forward(&matrix(&x, 7, dev).unwrap()).unwrap();
        let target = Tensor::from_slice(&ret, (ROWS, 1), dev).unwrap();
        let want_loss =
            ((v - target).unwrap().sqr().unwrap().mean_all().unwrap() * coef as f64).unwrap();
        let g = want_loss.backward().unwrap();
        let want_loss = want_loss.to_scalar::<f32>().unwrap();
        assert!(
            (loss - want_loss).abs() <= TOL * want_loss.abs(),
            "{activation:?}: loss {loss} vs candle {want_loss}"
        );
        let vars = critic.vars();
        assert_eq!(got.len(), vars.len());
        for (k, (gk, var)) in got.iter().zip(&vars).enumerate() {
            let w = to_vec(g.get(var).unwrap()).unwrap();
            let e = rel_diff(gk, &w);
            assert!(
                e <= TOL,
                "{activation:?} critic parameter {k}: relative difference {e}"
            );
        }
    }
}
