//! The actor and critic losses as candle tensor expressions, differentiable by candle's
//! autograd: the reference the hand-written gradients of [`super::grads`] (which the learner
//! uses) are checked against. Test-only.

use candle_core::Tensor;

use super::{LN_2PI, Objective};
use crate::Result;

/// Row-wise log-density of `a` (`(rows, A)`) under `N(mu, exp(log_std)²)` (`mu` `(rows, A)`,
/// `log_std` `(A)`), as a `(rows)` tensor; differentiable in `mu` and `log_std`.
pub(crate) fn log_prob_t(a: &Tensor, mu: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let z = (a - mu)?.broadcast_div(&log_std.exp()?)?;
    let per_dim = (z.sqr()? * -0.5)?.broadcast_sub(log_std)?;
    Ok((per_dim.sum(1)? - 0.5 * LN_2PI as f64 * a.dim(1)? as f64)?)
}

/// Row-wise `KL(N(mu_old, σ_old²) || N(mu_new, σ_new²))` as a `(rows)` tensor (`mu_*` `(rows, A)`,
/// `log_std_*` `(A)`); differentiable in the new parameters.
pub(crate) fn kl_t(
    mu_old: &Tensor,
    log_std_old: &Tensor,
    mu_new: &Tensor,
    log_std_new: &Tensor,
) -> Result<Tensor> {
    let var_old = (log_std_old * 2.0)?.exp()?;
    let var_new = (log_std_new * 2.0)?.exp()?;
    let num = (mu_old - mu_new)?.sqr()?.broadcast_add(&var_old)?;
    let quad = (num.broadcast_div(&(var_new * 2.0)?)? - 0.5)?;
    let per_dim = quad.broadcast_add(&(log_std_new - log_std_old)?)?;
    Ok(per_dim.sum(1)?)
}

/// The policy loss, averaged over rows: for [`Objective::KlPenalty`]
/// `mean[-(ratio · A) + β · KL]` (Eq. 8), for [`Objective::Clipped`]
/// `mean[-min(ratio · A, clip(ratio, 1 - ε, 1 + ε) · A)]` (`kl` unused), with
/// `ratio = exp(logp_new - logp_old)`. All inputs are `(rows)` tensors.
pub(crate) fn surrogate_loss(
    objective: Objective,
    logp_new: &Tensor,
    logp_old: &Tensor,
    advantages: &Tensor,
    kl: &Tensor,
) -> Result<Tensor> {
    let ratio = (logp_new - logp_old)?.exp()?;
    let gain = (&ratio * advantages)?;
    let per_row = match objective {
        Objective::KlPenalty { beta } => ((kl * beta)? - gain)?,
        Objective::Clipped { epsilon } => {
            let clipped = (ratio.clamp(1.0 - epsilon, 1.0 + epsilon)? * advantages)?;
            gain.minimum(&clipped)?.neg()?
        }
    };
    Ok(per_row.mean_all()?)
}

/// Entropy of a diagonal Gaussian with `log_std` (`(A)`): `Σ_d [log σ_d + (1 + ln 2π) / 2]`.
pub(crate) fn entropy_t(log_std: &Tensor) -> Result<Tensor> {
    Ok((log_std.sum_all()? + 0.5 * (1.0 + LN_2PI as f64) * log_std.dim(0)? as f64)?)
}
