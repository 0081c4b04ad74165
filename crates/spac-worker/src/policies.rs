//! The policy task: follows the learner's `WatchPolicies` stream, verifies every snapshot and
//! forwards the good ones to the stepping thread (which applies them between batches).

use std::sync::Arc;
use std::sync::mpsc::Sender;

use spac_proto::snapshot_from_wire;
use spac_proto::v1::{self, learner_client::LearnerClient};
use spac_rpc::Backoff;
use spac_rpc::Channel;

use crate::WorkerStats;
use crate::stepper::PolicyUpdate;

/// Watches `run_id`'s policies from just above version `highest`, re-opening the stream with
/// backoff whenever it ends. Returns when the stepping thread is gone.
pub(crate) async fn watch(
    mut client: LearnerClient<Channel>,
    run_id: String,
    mut highest: u64,
    to_stepper: Sender<PolicyUpdate>,
    stats: Arc<WorkerStats>,
) {
    let mut backoff = Backoff::default();
    loop {
        let req = v1::WatchPoliciesRequest {
            run_id: run_id.clone(),
            after_version: highest,
        };
        match client.watch_policies(req).await {
            Ok(resp) => {
                let mut stream = resp.into_inner();
                loop {
                    match stream.message().await {
                        Ok(Some(m)) => {
                            backoff.reset();
                            let Some(update) = verify(&m, &run_id, &stats) else {
                                continue;
                            };
                            highest = highest.max(update.snap.version.0);
                            if to_stepper.send(update).is_err() {
                                return;
                            }
                        }
                        Ok(None) => {
                            tracing::debug!("policy stream ended; re-opening");
                            break;
                        }
                        Err(s) => {
                            tracing::debug!(error = %s, "policy stream failed; re-opening");
                            break;
                        }
                    }
                }
            }
            Err(s) => {
                tracing::warn!(code = ?s.code(), message = s.message(), "WatchPolicies failed")
            }
        }
        backoff.wait().await;
    }
}

/// The update a message carries, or `None` (logged and counted) if it fails verification.
fn verify(m: &v1::PolicySnapshot, run_id: &str, stats: &WorkerStats) -> Option<PolicyUpdate> {
    let checked = if !m.run_id.is_empty() && m.run_id != run_id {
        Err(format!("it belongs to run `{}`, not `{run_id}`", m.run_id))
    } else {
        snapshot_from_wire(m).map_err(|e| e.to_string())
    };
    match checked {
        Ok((side, snap)) => Some(PolicyUpdate {
            side,
            snap,
            env_steps: m.env_steps,
        }),
        Err(why) => {
            WorkerStats::add(&stats.policies_rejected, 1);
            tracing::warn!(version = m.version, side = m.side, %why, "policy snapshot refused");
            None
        }
    }
}
