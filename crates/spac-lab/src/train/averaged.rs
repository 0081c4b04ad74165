//! The averaged policy of `spac train` (`average_actor_env_steps` under `[learner.model.ddpg]`):
//! at every periodic evaluation the moving average of the evaluated side's actor is played
//! against the same opponents on its own evaluation thread (the same seed, so its episodes
//! pair with the training actor's), one row per evaluation in `averaged.csv`; at the end both
//! sides' averages are saved as `policies/averaged-side<k>.safetensors` and evaluated on
//! `final_episodes` episodes per opponent for the summary. Training is unchanged
//! by it: workers act with, and the league stores, the training actor.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use spac_proto::v1;

/// Columns of `averaged.csv`.
const HEADER: &str = "eval_env_steps,eval_side,eval_version,vs_random_margin,vs_random_ci95,\
                      vs_scripted_margin,vs_scripted_ci95";

/// The averaged policy's evaluations during a run.
pub(crate) struct Averaged {
    evaluator: spac_model::Evaluator,
    path: PathBuf,
    episodes: usize,
    /// Both sides' final averaged policies, once saved.
    finals: Vec<(usize, spac_core::PolicySnapshot)>,
}

impl Averaged {
    /// `None` unless the run's learner keeps averaged actors.
    pub(crate) fn open(
        cfg: &crate::TrainConfig,
        game: &spac_env::GameDef,
        dir: &Path,
    ) -> anyhow::Result<Option<Averaged>> {
        if cfg.algo.is_ppo() || cfg.learner.model.ddpg.average_actor_env_steps == 0 {
            return Ok(None);
        }
        let path = dir.join("averaged.csv");
        if !path.exists() {
            spac_core::tensor_file::write_atomic(&path, format!("{HEADER}\n").as_bytes())?;
        }
        Ok(Some(Averaged {
            // The periodic evaluations' seed: the same episodes as the training actor's.
            evaluator: spac_model::Evaluator::spawn(
                game,
                spac_env::derive_seed(cfg.seed, 0xe7a1, 0),
            )?,
            path,
            episodes: cfg.eval.episodes,
            finals: Vec::new(),
        }))
    }

    /// Writes a finished evaluation's row (never waits).
    pub(crate) fn poll(&mut self) -> anyhow::Result<()> {
        match self.evaluator.poll() {
            Some(Ok(e)) => self.write(&e),
            Some(Err(e)) => {
                tracing::warn!(error = %e, "evaluation of the averaged policy failed");
                Ok(())
            }
            None => Ok(()),
        }
    }

    /// Evaluates `side`'s averaged policy as taken now (skipped while one still runs).
    pub(crate) async fn submit(
        &mut self,
        lc: &mut v1::learner_client::LearnerClient<spac_rpc::Channel>,
        run_id: &str,
        side: usize,
        env_steps: u64,
    ) {
        if self.evaluator.is_busy() {
            return;
        }
        match fetch(lc, run_id, side).await {
            Ok(snapshot) => {
                self.evaluator.submit(spac_model::EvalRequest {
                    env_steps,
                    side,
                    snapshot,
                    episodes: self.episodes,
                });
            }
            Err(e) => tracing::warn!(error = %e, "cannot fetch the averaged policy"),
        }
    }

    /// Saves both sides' averaged policies into `policies` and writes the evaluation still
    /// running; returns the files written.
    pub(crate) async fn finish(
        &mut self,
        lc: &mut v1::learner_client::LearnerClient<spac_rpc::Channel>,
        run_id: &str,
        policies: &Path,
    ) -> anyhow::Result<Vec<PathBuf>> {
        let mut saved = Vec::with_capacity(2);
        for side in 0..2 {
            match fetch(lc, run_id, side).await {
                Ok(snap) => {
                    let p = policies.join(format!("averaged-side{side}.safetensors"));
                    snap.save(&p)?;
                    saved.push(p);
                    self.finals.push((side, snap));
                }
                Err(e) => {
                    tracing::warn!(side, error = %e, "cannot fetch the final averaged policy")
                }
            }
        }
        if let Some(e) = super::evaluate::wait_for(&mut self.evaluator).await {
            self.write(&e)?;
        }
        Ok(saved)
    }

    /// The final evaluation of each saved averaged policy on `episodes` episodes per opponent
    /// (after [`Averaged::finish`]; not written to `averaged.csv`, which holds the periodic ones).
    pub(crate) async fn evaluate_finals(
        &mut self,
        env_steps: u64,
        episodes: usize,
    ) -> Vec<spac_model::Evaluation> {
        let mut out = Vec::with_capacity(self.finals.len());
        for (side, snapshot) in std::mem::take(&mut self.finals) {
            let req = spac_model::EvalRequest {
                env_steps,
                side,
                snapshot,
                episodes,
            };
            if self.evaluator.submit(req)
                && let Some(e) = super::evaluate::wait_for(&mut self.evaluator).await
            {
                out.push(e);
            }
        }
        out
    }

    fn write(&self, e: &spac_model::Evaluation) -> anyhow::Result<()> {
        let (sm, sc) = e
            .vs_scripted
            .as_ref()
            .map_or((f64::NAN, f64::NAN), |r| (r.margin, r.margin_ci95));
        let mut f = std::fs::OpenOptions::new().append(true).open(&self.path)?;
        writeln!(
            f,
            "{},{},{},{},{},{sm},{sc}",
            e.env_steps, e.side, e.version, e.vs_random.margin, e.vs_random.margin_ci95
        )?;
        Ok(())
    }
}

/// The learner's averaged policy of `side`.
async fn fetch(
    lc: &mut v1::learner_client::LearnerClient<spac_rpc::Channel>,
    run_id: &str,
    side: usize,
) -> anyhow::Result<spac_core::PolicySnapshot> {
    let p = lc
        .get_policy(v1::LearnerPolicyRequest {
            run_id: run_id.to_string(),
            side: side as i32,
            averaged: true,
        })
        .await?
        .into_inner();
    Ok(spac_proto::snapshot_from_wire(&p)?.1)
}

/// The summary's lines about the averaged policies: where they were saved, and each final
/// average's evaluation.
pub(crate) fn summary(
    text: &mut String,
    files: &[PathBuf],
    finals: &[spac_model::Evaluation],
    dir: &Path,
) {
    use std::fmt::Write as _;
    if !files.is_empty() {
        let _ = writeln!(
            text,
            "  averaged policies: {} (their evaluations: {})",
            files
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            dir.join("averaged.csv").display()
        );
    }
    for e in finals {
        let _ = writeln!(
            text,
            "averaged policy of side {} (the moving average of its actor at the end), {} \
             episodes per opponent, sides alternating:\n  vs random: margin {}\n  vs \
             scripted: {}",
            e.side,
            e.vs_random.a.episodes,
            super::pk_result(&e.vs_random),
            e.vs_scripted.as_ref().map_or_else(
                || "n/a".to_string(),
                |r| format!("margin {}", super::pk_result(r))
            )
        );
    }
}
