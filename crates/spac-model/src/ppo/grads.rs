//! The gradients of one (SPAC-)PPO minibatch step, computed by hand on CPU buffers (no candle
//! graph): the actor's surrogate loss (KL penalty or clipped, with the entropy bonus) and the
//! value critic's squared error. The candle versions of these losses
//! (`super::reference`, test-only) are the autograd reference the tests check them against.
//!
//! Notation, per minibatch of `m` rows and `A` action dimensions: `z = actor(o)` the actor's
//! linear output, `μ = tanh(z)`, `s` the log-std (`σ = e^s`, `v = σ² = e^{2s}`), `s_old`,
//! `v_old`, `μ_old` the sampling policy's, `a` the sampled action, `Â` the advantage.
//!
//! - `log π(a|o) = Σ_d [-(a_d - μ_d)² / (2 v_d) - s_d] - A ln(2π) / 2`,
//!   `ratio = e^{log π - log π_old}`;
//! - `KL = Σ_d [s_d - s_old,d + (v_old,d + (μ_old,d - μ_d)²) / (2 v_d) - 1/2]`;
//! - `H = Σ_d s_d + A (1 + ln 2π) / 2`;
//! - the loss `L = (1/m) Σ_r ℓ_r - c_ent H` with `ℓ = -ratio Â + β KL` (KL penalty) or
//!   `ℓ = -min(ratio Â, clip(ratio, 1 ± ε) Â)` (clipped).
//!
//! With `q_r = (1/m) ∂ℓ_r/∂ratio · ratio` (`-ratio Â / m` for the KL penalty; for the clipped
//! objective the same where the unclipped term is the minimum, 0 where the clipped one is):
//!
//! - `∂L/∂μ_rd = q_r (a_rd - μ_rd) / v_d + (β/m) (μ_rd - μ_old,rd) / v_d`, then
//!   `∂L/∂z_rd = ∂L/∂μ_rd (1 - μ_rd²)`, back-propagated through the actor;
//! - `∂L/∂s_d = Σ_r [q_r ((a_rd - μ_rd)² / v_d - 1) +
//!   (β/m) (1 - (v_old,d + (μ_old,rd - μ_rd)²) / v_d)] - c_ent` (the β terms only for the KL
//!   penalty; the sum is taken in f64).
//!
//! The critic's loss is `c_v (1/m) Σ_r (V(x_r) - R_r)²`, so `∂L/∂V_r = 2 c_v (V(x_r) - R_r) / m`.
//!
//! Beyond rounding, these differ from candle's autograd only at measure-zero points: where a
//! ReLU's pre-activation is exactly 0 (candle passes the gradient, [`crate::nets::MlpView`]
//! does not; both are subgradients; a few times in a training run), and where the clipped
//! surrogate's two terms tie at a clip boundary (candle halves the gradient).

use candle_core::CpuStorage;

use super::{LN_2PI, Objective};
use crate::Result;
use crate::nets::Mlp;

/// Parameter gradients in [`Mlp::vars`] order; the actor's are followed by the log-std's.
pub(crate) type Grads = Vec<Vec<f32>>;

/// The actor loss's settings: the objective, the entropy weight, and the sampling policy's
/// log-std (the KL penalty's `π_old`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ActorLoss<'a> {
    pub(crate) objective: Objective,
    pub(crate) entropy_coef: f32,
    pub(crate) old_log_std: &'a [f32],
}

/// One minibatch of the actor loss's inputs, `rows = logp_old.len()` rows.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ActorBatch<'a> {
    /// Actor inputs, `(rows, obs_dim)`.
    pub(crate) obs: &'a CpuStorage,
    /// Sampled actions, `(rows, A)`.
    pub(crate) actions: &'a [f32],
    /// Sampling policy means, `(rows, A)`.
    pub(crate) mu_old: &'a [f32],
    /// Log-probabilities of the actions under the sampling policy, `(rows)`.
    pub(crate) logp_old: &'a [f32],
    /// Advantages, `(rows)`.
    pub(crate) adv: &'a [f32],
}

/// Buffers reused from one minibatch step to the next.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    /// `1 / v_d`.
    inv_var: Vec<f32>,
    /// `v_old,d`.
    var_old: Vec<f32>,
    /// The log-std gradient being summed over rows.
    dls: Vec<f64>,
    /// Recycled storage for the loss gradient of the actor's output.
    dout: Vec<f32>,
}

/// The actor loss (see the module documentation) and its gradients: the actor's parameters in
/// [`Mlp::vars`] order, then the log-std's, as [`crate::adam::Adam::step_values`] expects for
/// the actor's optimizer.
pub(crate) fn actor_gradients(
    actor: &Mlp,
    log_std: &[f32],
    loss: ActorLoss<'_>,
    b: ActorBatch<'_>,
    scratch: &mut Scratch,
) -> Result<(Grads, f32)> {
    let ad = log_std.len();
    let rows = b.logp_old.len();
    for (what, len, want) in [
        ("old log-std", loss.old_log_std.len(), ad),
        ("minibatch actions", b.actions.len(), rows * ad),
        ("minibatch means", b.mu_old.len(), rows * ad),
        ("minibatch advantages", b.adv.len(), rows),
    ] {
        crate::error::check_len(what, len, want)?;
    }
    let inv_m = 1.0 / rows as f32;
    let Scratch {
        inv_var,
        var_old,
        dls,
        dout,
    } = scratch;
    inv_var.clear();
    inv_var.extend(log_std.iter().map(|s| (-2.0 * s).exp()));
    var_old.clear();
    var_old.extend(loss.old_log_std.iter().map(|s| (2.0 * s).exp()));
    dls.clear();
    dls.resize(ad, 0.0);
    let sum_ls: f32 = log_std.iter().sum();
    let kl_const: f32 = log_std
        .iter()
        .zip(loss.old_log_std)
        .map(|(s, so)| s - so - 0.5)
        .sum();
    let norm = 0.5 * LN_2PI * ad as f32;
    // β for the KL penalty (the clipped objective has no KL term), the clip range otherwise.
    let (beta, clip) = match loss.objective {
        Objective::KlPenalty { beta } => (beta as f32, None),
        Objective::Clipped { epsilon } => {
            (0.0, Some(((1.0 - epsilon) as f32, (1.0 + epsilon) as f32)))
        }
    };
    let beta_m = beta * inv_m;

    let av = actor.view();
    let mut trace = av.forward(b.obs, rows)?;
    // The linear output is not needed by the backward pass: μ = tanh(z) replaces it.
    let mu = &mut trace.out;
    crate::error::check_len("actor output", mu.len(), rows * ad)?;
    mu.iter_mut().for_each(|v| *v = crate::nets::tanh(*v));
    let mut d = std::mem::take(dout);
    d.clear();
    d.resize(rows * ad, 0.0);
    let mut total = 0.0f64;
    for r in 0..rows {
        let span = r * ad..(r + 1) * ad;
        let (mu, a, mo) = (
            &mu[span.clone()],
            &b.actions[span.clone()],
            &b.mu_old[span.clone()],
        );
        let mut quad = 0.0f32;
        let mut kl_quad = 0.0f32;
        for k in 0..ad {
            let (diff, dm) = (a[k] - mu[k], mo[k] - mu[k]);
            quad += diff * diff * inv_var[k];
            kl_quad += (var_old[k] + dm * dm) * inv_var[k];
        }
        let logp = -0.5 * quad - sum_ls - norm;
        let ratio = (logp - b.logp_old[r]).exp();
        let gain = ratio * b.adv[r];
        let (per_row, q) = match clip {
            None => (beta * (0.5 * kl_quad + kl_const) - gain, -gain * inv_m),
            Some((lo, hi)) => {
                let clipped = ratio.clamp(lo, hi) * b.adv[r];
                // Where the clipped term is the (strict) minimum, the ratio has no gradient.
                if gain <= clipped {
                    (-gain, -gain * inv_m)
                } else {
                    (-clipped, 0.0)
                }
            }
        };
        total += f64::from(per_row);
        for k in 0..ad {
            let (diff, dm) = (a[k] - mu[k], mo[k] - mu[k]);
            let iv = inv_var[k];
            let dmu = (q * diff - beta_m * dm) * iv;
            d[r * ad + k] = dmu * (1.0 - mu[k] * mu[k]);
            dls[k] += f64::from(
                q * (diff * diff * iv - 1.0) + beta_m * (1.0 - (var_old[k] + dm * dm) * iv),
            );
        }
    }
    let entropy = sum_ls + 0.5 * (1.0 + LN_2PI) * ad as f32;
    let value = (total / rows as f64) as f32 - loss.entropy_coef * entropy;
    let (mut grads, dz1) = av.backward(Some(b.obs), &trace, d, rows)?;
    *dout = dz1;
    grads.push(dls.iter().map(|g| *g as f32 - loss.entropy_coef).collect());
    Ok((grads, value))
}

/// The value loss `value_coef · mean (V(x) - returns)²` and the critic's gradients in
/// [`Mlp::vars`] order; `x` is `(rows, input_dim)`, `rows = returns.len()`.
pub(crate) fn critic_gradients(
    critic: &Mlp,
    x: &CpuStorage,
    returns: &[f32],
    value_coef: f32,
) -> Result<(Grads, f32)> {
    let rows = returns.len();
    let cv = critic.view();
    let mut trace = cv.forward(x, rows)?;
    crate::error::check_len("critic output", trace.out.len(), rows)?;
    let scale = 2.0 * value_coef / rows as f32;
    let mut sq = 0.0f64;
    // The output becomes its own gradient (the backward pass does not read it).
    let mut dv = std::mem::take(&mut trace.out);
    for (v, t) in dv.iter_mut().zip(returns) {
        let e = *v - t;
        sq += f64::from(e * e);
        *v = scale * e;
    }
    let (grads, _) = cv.backward(Some(x), &trace, dv, rows)?;
    Ok((grads, (f64::from(value_coef) * sq / rows as f64) as f32))
}
