//! Evaluation during `spac train`: which side represents the run, fetching its policy from
//! the learner, and waiting for the evaluation thread ([`spac_model::Evaluator`]) without
//! blocking the runtime.

use std::time::Duration;

use spac_proto::v1;

/// The side ahead over the league's window (side 0 on a tie or without standings): the one
/// whose policy represents the run.
pub(crate) fn leader(standings: Option<&v1::StandingsResponse>) -> usize {
    let m = |i: usize| {
        standings
            .and_then(|s| s.window_means.get(i).copied())
            .filter(|v| v.is_finite())
            .unwrap_or(0.0)
    };
    usize::from(m(1) > m(0))
}

/// The learner's current policy of `side`.
pub(crate) async fn fetch_policy(
    lc: &mut v1::learner_client::LearnerClient<spac_rpc::Channel>,
    run_id: &str,
    side: usize,
) -> anyhow::Result<spac_core::PolicySnapshot> {
    let p = lc
        .get_policy(v1::LearnerPolicyRequest {
            run_id: run_id.to_string(),
            side: side as i32,
        })
        .await?
        .into_inner();
    Ok(spac_proto::snapshot_from_wire(&p)?.1)
}

/// The running evaluation's result (`None` if none runs or it failed), polled without blocking
/// the runtime.
pub(crate) async fn wait_for(
    evaluator: &mut spac_model::Evaluator,
) -> Option<spac_model::Evaluation> {
    while evaluator.is_busy() {
        match evaluator.poll() {
            Some(Ok(e)) => return Some(e),
            Some(Err(e)) => {
                tracing::warn!(error = %e, "evaluation failed");
                return None;
            }
            None => tokio::time::sleep(Duration::from_millis(20)).await,
        }
    }
    None
}
