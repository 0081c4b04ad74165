//! Evaluation during training: the leading side's current policy is played against random and
//! scripted opponents on the evaluator's own thread, every `eval.every_env_steps`.

use super::TrainLoop;
use crate::LearnerConfig;

impl TrainLoop {
    /// Takes a finished evaluation and starts the next one when it is due (never waits: an
    /// evaluation still running only makes them sparser).
    pub(super) fn evaluate(&mut self) {
        let steps = self.env_steps();
        let Some(ev) = self.evaluator.as_mut() else {
            return;
        };
        match ev.poll() {
            Some(Ok(e)) => {
                tracing::info!(
                    env_steps = e.env_steps,
                    side = e.side,
                    version = e.version,
                    vs_random = e.vs_random.margin,
                    vs_random_ci95 = e.vs_random.margin_ci95,
                    vs_scripted = e.vs_scripted.as_ref().map(|r| r.margin),
                    vs_scripted_ci95 = e.vs_scripted.as_ref().map(|r| r.margin_ci95),
                    "evaluation: {}",
                    e.brief()
                );
                self.shared.set_evaluation(e);
            }
            Some(Err(e)) => tracing::warn!(error = %e, "evaluation failed"),
            None => {}
        }
        if steps < self.next_eval || ev.is_busy() {
            return;
        }
        let every = eval_every(&self.cfg);
        self.next_eval = (steps / every + 1) * every;
        let side = self.last_winner;
        let version = self.shared.board().versions[side.index()];
        match self
            .trainer
            .snapshot(side, spac_core::PolicyVersion(version))
        {
            Ok(snapshot) => {
                ev.submit(spac_model::EvalRequest {
                    env_steps: steps,
                    side: side.index(),
                    snapshot,
                    episodes: self.cfg.eval.episodes,
                });
            }
            Err(e) => tracing::warn!(error = %e, "cannot snapshot the policy to evaluate"),
        }
    }
}

/// Env steps between evaluations.
pub(super) fn eval_every(cfg: &LearnerConfig) -> u64 {
    match cfg.eval.every_env_steps {
        0 => crate::config::DEFAULT_EVAL_EVERY,
        n => n,
    }
}
