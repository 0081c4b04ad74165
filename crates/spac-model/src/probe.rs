//! The critic probe: does a comprehensive critic's extra input help it predict? Frozen policies
//! play a fixed dataset ([`collect`]); a critic of each [`CriticInput`] is fitted on the same
//! training episodes with the same network, optimizer and steps ([`fit`]), and scored on held-out
//! episodes two ways:
//!
//! - **return prediction**: `Q(x, a) ≈ G_t`, the discounted return-to-go, fitted by regression;
//!   the score is the held-out mean squared error over the held-out returns' variance (the share
//!   of the return the critic cannot explain);
//! - **TD-fitted**: `Q(x, a)` fitted by TD(0) on the data's own next actions (policy evaluation
//!   of the behaviour, with a slowly following target network, as a DDPG critic learns; no
//!   bootstrap past an episode's end, so it estimates the same returns); the score is the same
//!   share of the held-out returns' variance it leaves unexplained. Its own
//!   Bellman residual is reported too, but it does not compare inputs: a critic that sees the
//!   opponent's next (noisy) action has a noisier target by construction.
//!
//! Every player's rows are used (mirrored frames make one function fit both sides), so a
//! dataset of `n` steps gives `n × players` rows.

use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64Mcg;
use spac_env::{Game, GameError, GameSpec, Policy, SIDES};

use crate::adam::{Adam, AdamConfig};
use crate::critic::{CriticInput, observation_part, others_actions_part};
use crate::nets::{Activation, Mlp};
use crate::{ModelError, Result};

/// Steps played by frozen policies, every player's view of each.
#[derive(Debug, Clone)]
pub struct Dataset {
    spec: GameSpec,
    gamma: f32,
    steps: usize,
    obs: Vec<f32>,
    extra: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    next_extra: Vec<f32>,
    next_actions: Vec<f32>,
    ended: Vec<bool>,
    returns: Vec<f32>,
    episode: Vec<u32>,
    episodes: u32,
}

impl Dataset {
    /// Steps recorded.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Episodes recorded.
    pub fn episodes(&self) -> u32 {
        self.episodes
    }

    /// The discount of the returns.
    pub fn gamma(&self) -> f32 {
        self.gamma
    }

    /// Player `p`'s critic input at step `i` (`[x, a_p, a_others]`, the layout of the DDPG
    /// critic), from the step's columns or, with `next`, the next step's.
    fn row(&self, input: CriticInput, i: usize, p: usize, next: bool, out: &mut Vec<f32>) {
        let s = &self.spec;
        let (o, e, a) = if next {
            (&self.next_obs, &self.next_extra, &self.next_actions)
        } else {
            (&self.obs, &self.extra, &self.actions)
        };
        let (od, ed, ad) = (
            s.players * s.obs_dim,
            SIDES * s.extra_state_dim,
            s.players * s.action_dim,
        );
        let (obs, extra, act) = (
            &o[i * od..(i + 1) * od],
            &e[i * ed..(i + 1) * ed],
            &a[i * ad..(i + 1) * ad],
        );
        let side = s.side_of(p);
        let x = input.observation_dim(s);
        let at = out.len();
        out.resize(at + input.q_input_dim(s), 0.0);
        let row = &mut out[at..];
        let mine = &extra[side * s.extra_state_dim..(side + 1) * s.extra_state_dim];
        observation_part(input, s, p, obs, mine, &mut row[..x]);
        row[x..x + s.action_dim].copy_from_slice(&act[p * s.action_dim..(p + 1) * s.action_dim]);
        others_actions_part(input, s, p, act, &mut row[x + s.action_dim..]);
    }
}

/// A frozen policy with Gaussian exploration noise of `sigma` on its actions (clipped to
/// [-1, 1]), so the data holds varied actions for the critics to tell apart.
pub struct Noisy<'a> {
    /// The policy.
    pub policy: &'a mut dyn Policy,
    /// Noise standard deviation (0: none).
    pub sigma: f32,
}

/// Plays `episodes` episodes from seeds derived from `seed`, `side0` and `side1` controlling
/// every player of their side, and records every step with discount `gamma`.
pub fn collect(
    game: &mut dyn Game,
    mut sides: [Noisy<'_>; SIDES],
    episodes: u32,
    gamma: f32,
    seed: u64,
    into: Option<Dataset>,
) -> std::result::Result<Dataset, GameError> {
    let spec = game.spec().clone();
    let mut d = into.unwrap_or_else(|| Dataset {
        spec: spec.clone(),
        gamma,
        steps: 0,
        obs: Vec::new(),
        extra: Vec::new(),
        actions: Vec::new(),
        rewards: Vec::new(),
        next_obs: Vec::new(),
        next_extra: Vec::new(),
        next_actions: Vec::new(),
        ended: Vec::new(),
        returns: Vec::new(),
        episode: Vec::new(),
        episodes: 0,
    });
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let (od, ad, ed) = (spec.obs_dim, spec.action_dim, spec.extra_state_dim);
    let mut one = vec![0.0; od];
    let view = |game: &dyn Game, obs: &mut Vec<f32>, extra: &mut Vec<f32>, one: &mut [f32]| {
        obs.clear();
        extra.clear();
        for p in 0..spec.players {
            game.observe(p, one);
            obs.extend_from_slice(one);
        }
        let at = extra.len();
        extra.resize(at + SIDES * ed, 0.0);
        for s in 0..SIDES {
            game.extra_state(s, &mut extra[at + s * ed..at + (s + 1) * ed]);
        }
    };
    // One distribution per side, built once (sigma 0: no noise).
    let noise: Vec<Option<Normal<f32>>> = sides
        .iter()
        .map(|n| (n.sigma > 0.0).then(|| Normal::new(0.0, n.sigma).expect("a positive deviation")))
        .collect();
    let act =
        |sides: &mut [Noisy<'_>; SIDES], obs: &[f32], out: &mut Vec<f32>, rng: &mut Pcg64Mcg| {
            out.clear();
            out.resize(spec.players * ad, 0.0);
            for p in 0..spec.players {
                let side = spec.side_of(p);
                let a = &mut out[p * ad..(p + 1) * ad];
                sides[side].policy.act(&obs[p * od..(p + 1) * od], a);
                if let Some(noise) = &noise[side] {
                    for v in a.iter_mut() {
                        *v = (*v + noise.sample(rng)).clamp(-1.0, 1.0);
                    }
                }
            }
        };
    let mut rewards = vec![0.0; spec.players];
    // This step's and the next step's views, reused (swapped) from step to step.
    let (mut cur_obs, mut cur_extra, mut cur_act) = (Vec::new(), Vec::new(), Vec::new());
    let (mut n_obs, mut n_extra, mut n_act) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..episodes {
        let first = d.steps;
        game.try_reset(rng.random())?;
        view(game, &mut cur_obs, &mut cur_extra, &mut one);
        act(&mut sides, &cur_obs, &mut cur_act, &mut rng);
        loop {
            let info = game.step_into(&cur_act, &mut rewards)?;
            d.obs.extend_from_slice(&cur_obs);
            d.extra.extend_from_slice(&cur_extra);
            d.actions.extend_from_slice(&cur_act);
            d.rewards.extend_from_slice(&rewards);
            view(game, &mut n_obs, &mut n_extra, &mut one);
            if info.status.terminated {
                n_act.clear();
                n_act.resize(spec.players * ad, 0.0);
            } else {
                // At the step limit too (the episode is cut, not over). The probe's TD does not
                // bootstrap past an episode's end, but the draw keeps the noise stream, and so
                // the committed results, as they were measured.
                act(&mut sides, &n_obs, &mut n_act, &mut rng);
            }
            d.next_obs.extend_from_slice(&n_obs);
            d.next_extra.extend_from_slice(&n_extra);
            d.next_actions.extend_from_slice(&n_act);
            d.ended.push(info.status.done());
            d.episode.push(d.episodes);
            d.steps += 1;
            if info.status.done() {
                break;
            }
            std::mem::swap(&mut cur_obs, &mut n_obs);
            std::mem::swap(&mut cur_extra, &mut n_extra);
            std::mem::swap(&mut cur_act, &mut n_act);
        }
        // Discounted returns-to-go, from the episode's end backwards.
        d.returns.resize(d.steps * spec.players, 0.0);
        let mut g = vec![0.0f32; spec.players];
        for i in (first..d.steps).rev() {
            let row = i * spec.players..(i + 1) * spec.players;
            for ((g, r), out) in g
                .iter_mut()
                .zip(&d.rewards[row.clone()])
                .zip(&mut d.returns[row])
            {
                *g = r + gamma * *g;
                *out = *g;
            }
        }
        d.episodes += 1;
    }
    Ok(d)
}

/// How each critic is fitted (the same for every input).
#[derive(Debug, Clone, PartialEq)]
pub struct FitConfig {
    /// Hidden layer sizes.
    pub hidden: Vec<usize>,
    /// Gradient steps.
    pub steps: usize,
    /// Rows per step.
    pub batch: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Soft update rate of the TD target network.
    pub tau: f64,
    /// Share of the episodes held out (every k-th episode, k = round(1 / share)).
    pub held_out: f64,
    /// Held-out evaluations along the fit (the curve's points).
    pub evals: usize,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            hidden: vec![64, 64],
            steps: 3000,
            batch: 256,
            lr: 1e-3,
            tau: 0.01,
            held_out: 0.25,
            evals: 10,
        }
    }
}

/// One critic input's held-out scores after fitting, and along the way.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProbeScores {
    /// Held-out return-prediction MSE over the held-out returns' variance.
    pub return_error: f64,
    /// Held-out return MSE of the TD-fitted critic over the held-out returns' variance.
    pub td_error: f64,
    /// Held-out mean squared Bellman residual of the TD-fitted critic against itself.
    pub td_residual: f64,
    /// All three, at evenly spaced fitting steps (the last is the final one).
    pub curve: Vec<CurvePoint>,
}

/// Held-out scores after `step` fitting steps.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CurvePoint {
    /// Fitting steps taken.
    pub step: usize,
    /// As [`ProbeScores::return_error`].
    pub return_error: f64,
    /// As [`ProbeScores::td_error`].
    pub td_error: f64,
    /// As [`ProbeScores::td_residual`].
    pub td_residual: f64,
}

struct Rows {
    x: Vec<f32>,
    next: Vec<f32>,
    reward: Vec<f32>,
    cont: Vec<f32>,
    ret: Vec<f32>,
    n: usize,
}

fn rows(d: &Dataset, input: CriticInput, held_out: bool, every: u32) -> Rows {
    let players = d.spec.players;
    let mut r = Rows {
        x: Vec::new(),
        next: Vec::new(),
        reward: Vec::new(),
        cont: Vec::new(),
        ret: Vec::new(),
        n: 0,
    };
    for i in 0..d.steps {
        if d.episode[i].is_multiple_of(every) != held_out {
            continue;
        }
        for p in 0..players {
            d.row(input, i, p, false, &mut r.x);
            d.row(input, i, p, true, &mut r.next);
            r.reward.push(d.rewards[i * players + p]);
            // No bootstrap past an episode's last step, cut or not: the TD critic then
            // estimates the same truncated return the regression fits.
            r.cont.push(if d.ended[i] { 0.0 } else { 1.0 });
            r.ret.push(d.returns[i * players + p]);
            r.n += 1;
        }
    }
    r
}

fn gather(src: &[f32], width: usize, idx: &[usize], dev: &Device) -> Result<Tensor> {
    let mut v = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        v.extend_from_slice(&src[i * width..(i + 1) * width]);
    }
    Ok(Tensor::from_vec(v, (idx.len(), width), dev)?)
}

fn column(src: &[f32], idx: &[usize], dev: &Device) -> Result<Tensor> {
    let v: Vec<f32> = idx.iter().map(|&i| src[i]).collect();
    Ok(Tensor::from_vec(v, (idx.len(), 1), dev)?)
}

fn mse(a: &Tensor, b: &Tensor) -> Result<f64> {
    Ok(f64::from((a - b)?.sqr()?.mean_all()?.to_scalar::<f32>()?))
}

/// Fits a critic of `input` on `d`'s training episodes both ways, scored on the held-out ones.
pub fn fit(d: &Dataset, input: CriticInput, cfg: &FitConfig, seed: u64) -> Result<ProbeScores> {
    if !(cfg.held_out > 0.0 && cfg.held_out < 1.0) || cfg.steps == 0 || cfg.batch == 0 {
        return Err(ModelError::Config(format!(
            "probe: held_out must lie in (0, 1), steps and batch be positive; got {cfg:?}"
        )));
    }
    let every = (1.0 / cfg.held_out).round().max(2.0) as u32;
    let (train, test) = (rows(d, input, false, every), rows(d, input, true, every));
    if train.n == 0 || test.n == 0 {
        return Err(ModelError::Config(format!(
            "probe: {} episodes are too few to hold one out of every {every}",
            d.episodes
        )));
    }
    let dev = Device::Cpu;
    let width = input.q_input_dim(&d.spec);
    let mut sizes = vec![width];
    sizes.extend(&cfg.hidden);
    sizes.push(1);
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let adam = AdamConfig {
        lr: cfg.lr,
        ..AdamConfig::default()
    };
    let gamma = f64::from(d.gamma);
    let all_test: Vec<usize> = (0..test.n).collect();
    let (tx, tnext) = (
        gather(&test.x, width, &all_test, &dev)?,
        gather(&test.next, width, &all_test, &dev)?,
    );
    let (tr, tc, tg) = (
        column(&test.reward, &all_test, &dev)?,
        column(&test.cont, &all_test, &dev)?,
        column(&test.ret, &all_test, &dev)?,
    );

    let var = {
        let m = tg.mean_all()?.to_scalar::<f32>()?;
        f64::from(
            tg.affine(1.0, f64::from(-m))?
                .sqr()?
                .mean_all()?
                .to_scalar::<f32>()?,
        )
    };
    // The return regression and the TD critic see the same batches.
    let mc = Mlp::new(&sizes, Activation::Relu, 3e-3, &mut rng, &dev)?;
    let q = Mlp::new(&sizes, Activation::Relu, 3e-3, &mut rng, &dev)?;
    let target = q.deep_clone()?;
    let (mut mc_opt, mut q_opt) = (Adam::new(mc.vars(), adam)?, Adam::new(q.vars(), adam)?);
    let var = var.max(1e-12);
    let held_out = |mc: &Mlp, q: &Mlp| -> Result<CurvePoint> {
        let y = (&tr + (q.forward(&tnext)? * &tc)?.affine(gamma, 0.0)?)?;
        let qx = q.forward(&tx)?;
        Ok(CurvePoint {
            step: 0,
            return_error: mse(&mc.forward(&tx)?, &tg)? / var,
            td_error: mse(&qx, &tg)? / var,
            td_residual: mse(&qx, &y)?,
        })
    };
    let mut order: Vec<usize> = (0..train.n).collect();
    let mut cursor = order.len();
    let evals = cfg.evals.clamp(1, cfg.steps);
    let mut curve = Vec::with_capacity(evals);
    for step in 1..=cfg.steps {
        let mut idx = Vec::with_capacity(cfg.batch);
        while idx.len() < cfg.batch {
            if cursor == order.len() {
                order.shuffle(&mut rng);
                cursor = 0;
            }
            idx.push(order[cursor]);
            cursor += 1;
        }
        let (x, nx) = (
            gather(&train.x, width, &idx, &dev)?,
            gather(&train.next, width, &idx, &dev)?,
        );
        let g = column(&train.ret, &idx, &dev)?;
        let loss = (mc.forward(&x)? - g)?.sqr()?.mean_all()?;
        mc_opt.step(&loss.backward()?)?;
        let (r, c) = (
            column(&train.reward, &idx, &dev)?,
            column(&train.cont, &idx, &dev)?,
        );
        let y = (r + (target.forward(&nx)? * c)?.affine(gamma, 0.0)?)?.detach();
        let loss = (q.forward(&x)? - y)?.sqr()?.mean_all()?;
        q_opt.step(&loss.backward()?)?;
        target.soft_update_from(&q, cfg.tau)?;
        if step * evals % cfg.steps < evals {
            curve.push(CurvePoint {
                step,
                ..held_out(&mc, &q)?
            });
        }
    }
    let last = *curve.last().expect("the last step is evaluated");
    Ok(ProbeScores {
        return_error: last.return_error,
        td_error: last.td_error,
        td_residual: last.td_residual,
        curve,
    })
}

#[cfg(test)]
mod tests;
