//! Self-play PPO and SPAC-PPO: the stochastic family (paper Eq. 3 and 8).
//!
//! Each side has a Gaussian actor `π(a | o) = N(tanh(μ(o)), diag(exp(log_std))²)` (an [`Mlp`](crate::nets::Mlp)
//! whose output is squashed by `tanh`, so the mean lies in the action box, plus a learned,
//! state-independent `log_std` per action dimension) and a state-value critic whose input is the
//! explicit [`CriticInput`] choice: `Local` is the self-play PPO baseline `V(o_i)`, `State` is
//! `V(S_i)` and `StateAndActions` is full SPAC-PPO `V(S_i, a_-i)`, conditioned on every other
//! player's action. Sampled actions are *not* clipped by the learner (their log-probabilities are
//! those of the unclipped Gaussian sample); the game clips them to [-1, 1]. The other players'
//! actions in a critic input are clipped to [-1, 1], the actions that really moved the game.
//!
//! The actor minimises the KL-penalty surrogate of Eq. 8,
//! `mean[-(ratio · A) + β · KL(π_old(·|o) || π(·|o))] - c_ent · H(π)`, or, as an option, PPO's
//! clipped surrogate `mean[-min(ratio · A, clip(ratio, 1 ± ε) · A)] - c_ent · H(π)`. Advantages
//! come from GAE(λ) over the rollout with the side's critic ([`gae`]), normalised per side and
//! update; the critic regresses the λ-returns `A + V`. Rows where a side was played by a frozen
//! opponent (opponent pools) are in its GAE but in none of its losses nor its normalisation
//! ([`learner`]).
//!
//! Teammates (soccer) share their side's actor and critic: every player of a side contributes
//! one row per environment step. [`learner::PpoLearner`] is the [`crate::SelfPlayLearner`].

use crate::critic::CriticInput;
use crate::nets::Activation;
use crate::{ModelError, Result};

pub(crate) mod grads;
pub mod learner;
#[cfg(test)]
pub(crate) mod reference;
pub(crate) mod rollout;
pub mod save;
pub(crate) mod trainer;

pub use crate::explore::gaussian_log_prob;
pub use learner::PpoLearner;

use crate::explore::LN_2PI;

/// The policy objective.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum Objective {
    /// The paper's Eq. 3 / 8: `-(ratio · A) + β · KL(π_old || π)`, averaged over the minibatch.
    KlPenalty {
        /// Weight β of the KL penalty (paper: 0.95).
        beta: f64,
    },
    /// PPO's clipped surrogate `-min(ratio · A, clip(ratio, 1 - ε, 1 + ε) · A)`.
    Clipped {
        /// Clip range ε (typically 0.2).
        epsilon: f64,
    },
}

impl Default for Objective {
    fn default() -> Self {
        Objective::KlPenalty { beta: 0.95 }
    }
}

/// Hyper-parameters of (SPAC-)PPO. Network sizes, γ, β and the batch size are the paper's
/// (section 5.2); the learning rates are not (see the fields).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// What each side's value critic sees: `local` (PPO baseline), `state` or
    /// `state-and-actions` (SPAC-PPO, the default).
    ///
    /// Set from the algorithm ([`crate::Algo::critic_input`]) by [`crate::new_trainer`]; never
    /// written to a config, and a config file that sets it is refused.
    #[serde(
        skip_serializing,
        deserialize_with = "crate::critic::refuse_critic_input"
    )]
    pub critic_input: CriticInput,
    /// Hidden layer sizes of the actor (paper: 64 and 32 units).
    pub actor_hidden: Vec<usize>,
    /// Hidden layer sizes of the value critic (paper: 64 and 32 units).
    pub critic_hidden: Vec<usize>,
    /// Hidden-layer activation of both networks (the paper does not say for PPO; relu, its DDPG
    /// choice, is also about twice as fast as tanh on the CPU).
    pub activation: Activation,
    /// Discount factor γ (paper: 0.99).
    pub gamma: f64,
    /// GAE's λ.
    pub gae_lambda: f64,
    /// The policy objective (default: the paper's KL penalty with β = 0.95).
    pub objective: Objective,
    /// Learning rate of the actor and its log-std. Default 1e-3, not the paper's 1e-4, which
    /// learns too slowly for runs of a few hundred thousand steps. Measured with all defaults on
    /// cooperative pong (8 environments, 153,600 steps, seed 0): training episodes go from 4.2
    /// to 7.2 paddle bounces, the deterministic pair makes 113 in 20 episodes (random: 81).
    pub actor_lr: f64,
    /// Learning rate of the value critic (default 1e-3).
    pub critic_lr: f64,
    /// Environment steps per environment between updates (the rollout length `T`).
    pub rollout: usize,
    /// Passes over the rollout per update.
    pub epochs: usize,
    /// Rows (player steps) per gradient step (paper: 32).
    pub minibatch: usize,
    /// Weight of the policy entropy bonus.
    pub entropy_coef: f64,
    /// Weight of the value loss (the critic has its own optimizer, so this scales its step size
    /// only through Adam's epsilon; kept for parity with PPO implementations).
    pub value_coef: f64,
    /// Initial log standard deviation of every action dimension (0: σ = 1, which explores the
    /// action box; -0.5 learned less reliably on cooperative pong).
    pub init_log_std: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            critic_input: CriticInput::StateAndActions,
            actor_hidden: vec![64, 32],
            critic_hidden: vec![64, 32],
            activation: Activation::Relu,
            gamma: 0.99,
            gae_lambda: 0.95,
            objective: Objective::default(),
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            rollout: 128,
            epochs: 4,
            minibatch: 32,
            entropy_coef: 0.0,
            value_coef: 0.5,
            init_log_std: 0.0,
        }
    }
}

impl PpoConfig {
    /// Checks value ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(ModelError::Config(m));
        let finite_nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad(format!(
                "gae_lambda must be in [0, 1], got {}",
                self.gae_lambda
            ));
        }
        match self.objective {
            Objective::KlPenalty { beta } if !finite_nonneg(beta) => {
                return bad(format!("beta must be a finite number >= 0, got {beta}"));
            }
            Objective::Clipped { epsilon } if !(epsilon.is_finite() && epsilon > 0.0) => {
                return bad(format!(
                    "epsilon must be a finite number > 0, got {epsilon}"
                ));
            }
            _ => {}
        }
        for (n, v) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("entropy_coef", self.entropy_coef),
            ("value_coef", self.value_coef),
        ] {
            if !finite_nonneg(v) {
                return bad(format!("{n} must be a finite number >= 0, got {v}"));
            }
        }
        if !(self.init_log_std.is_finite() && (-20.0..=2.0).contains(&self.init_log_std)) {
            return bad(format!(
                "init_log_std must be in [-20, 2], got {}",
                self.init_log_std
            ));
        }
        for (n, v) in [
            ("rollout", self.rollout),
            ("epochs", self.epochs),
            ("minibatch", self.minibatch),
        ] {
            if v == 0 {
                return bad(format!("{n} must be at least 1"));
            }
        }
        if self.actor_hidden.contains(&0) || self.critic_hidden.contains(&0) {
            return bad("hidden layer sizes must be positive".into());
        }
        Ok(())
    }
}

/// `KL(N(mu_old, σ_old²) || N(mu_new, σ_new²))` between diagonal Gaussians:
/// `Σ_d [log(σ_new/σ_old) + (σ_old² + (μ_old - μ_new)²) / (2σ_new²) - 1/2]`.
pub fn gaussian_kl(
    mu_old: &[f32],
    log_std_old: &[f32],
    mu_new: &[f32],
    log_std_new: &[f32],
) -> f32 {
    mu_old
        .iter()
        .zip(log_std_old)
        .zip(mu_new.iter().zip(log_std_new))
        .map(|((mo, lo), (mn, ln))| {
            let (vo, vn) = ((2.0 * lo).exp(), (2.0 * ln).exp());
            ln - lo + (vo + (mo - mn) * (mo - mn)) / (2.0 * vn) - 0.5
        })
        .sum()
}

/// Generalised advantage estimation over a rollout of `T = rewards.len() / rows` steps of `rows`
/// independent rows (row-major `[T, rows]`). Writes advantages and λ-returns (`A + V`).
///
/// - `values[t, r]`: `V(x_t)`;
/// - `bootstrap[t, r]`: the value of the observation *after* step `t`, used where that
///   observation does not start row `r`'s next stored step: where the episode was truncated
///   (the final observation) and at the rollout's last step. Ignored elsewhere;
/// - `terminated[t, r]`: no bootstrap at all (`V(terminal) = 0`); `truncated[t, r]`: bootstrap
///   from `bootstrap[t, r]`. Either ends the episode, so advantages do not flow across it.
///
/// `δ_t = r_t + γ V_next (1 - terminated_t) - V_t`, `A_t = δ_t + γλ (1 - done_t) A_{t+1}`.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    bootstrap: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    rows: usize,
    gamma: f32,
    lambda: f32,
    advantages: &mut Vec<f32>,
    returns: &mut Vec<f32>,
) -> Result<()> {
    let n = rewards.len();
    let steps = n.checked_div(rows).unwrap_or(0);
    crate::error::check_len("gae rewards", n, steps * rows)?;
    for (what, len) in [
        ("gae values", values.len()),
        ("gae bootstrap", bootstrap.len()),
        ("gae terminated", terminated.len()),
        ("gae truncated", truncated.len()),
    ] {
        crate::error::check_len(what, len, n)?;
    }
    advantages.clear();
    advantages.resize(n, 0.0);
    returns.clear();
    returns.resize(n, 0.0);
    for r in 0..rows {
        let mut next_adv = 0.0;
        for t in (0..steps).rev() {
            let i = t * rows + r;
            let last = t + 1 == steps;
            let v_next = if terminated[i] {
                0.0
            } else if truncated[i] || last {
                bootstrap[i]
            } else {
                values[i + rows]
            };
            let delta = rewards[i] + gamma * v_next - values[i];
            let carry = if terminated[i] || truncated[i] || last {
                0.0
            } else {
                next_adv
            };
            let a = delta + gamma * lambda * carry;
            advantages[i] = a;
            returns[i] = a + values[i];
            next_adv = a;
        }
    }
    Ok(())
}

/// Normalises `x` in place to mean 0 and standard deviation 1 (left centred only when the
/// standard deviation is below 1e-8).
pub fn normalise(x: &mut [f32]) {
    if x.is_empty() {
        return;
    }
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let sd = var.sqrt().max(1e-8);
    for v in x.iter_mut() {
        *v = ((*v as f64 - mean) / sd) as f32;
    }
}

/// Layer sizes `[input, hidden..., output]`.
pub(crate) fn sizes(input: usize, hidden: &[usize], output: usize) -> Vec<usize> {
    let mut s = vec![input];
    s.extend(hidden);
    s.push(output);
    s
}

#[cfg(test)]
mod grad_check;
#[cfg(test)]
mod tests;
