//! The learner's Prometheus metrics (see `spac_rpc::metrics`): its counters are copied into
//! the recorder at each scrape; the version lag of each ingested batch is recorded as it comes.

use std::sync::atomic::Ordering::Relaxed;

use metrics::{Histogram, describe_counter, describe_gauge, describe_histogram};

use crate::shared::Shared;

/// Help texts (the `# HELP` lines).
pub(crate) fn describe() {
    describe_counter!(
        "spac_learner_transitions_received_total",
        "Environment steps ingested (transitions of accepted batches)"
    );
    describe_counter!(
        "spac_learner_batches_accepted_total",
        "Transition batches ingested"
    );
    describe_counter!(
        "spac_learner_batches_duplicate_total",
        "Batches seen before (resends after a reconnect), acknowledged without ingesting"
    );
    describe_counter!(
        "spac_learner_batches_rejected_total",
        "Batches refused, by reason: invalid (malformed, oversized, NaN), stale (policy version), dropped (queue full)"
    );
    describe_counter!(
        "spac_learner_checkpoint_failures_total",
        "Checkpoints that failed (full disk, I/O error, non-finite weights); retried after checkpoint_every updates"
    );
    describe_counter!(
        "spac_learner_updates_skipped_nonfinite_total",
        "Updates skipped because a loss or gradient was not finite (weights untouched)"
    );
    describe_counter!(
        "spac_learner_updates_total",
        "Gradient steps, both sides together"
    );
    describe_counter!(
        "spac_learner_updates_skipped_no_learning_rows_total",
        "Side updates skipped: every row was played against a frozen copy of the side (opponent pools)"
    );
    describe_counter!(
        "spac_learner_frozen_rows_total",
        "Transitions ingested that were played against a frozen opponent (opponent pools)"
    );
    describe_counter!(
        "spac_learner_replacements_total",
        "League replacements applied (loser's weights replaced by the winner's)"
    );
    describe_counter!(
        "spac_auth_refused_total",
        "Calls refused for want of a valid token"
    );
    describe_gauge!(
        "spac_learner_queue_depth",
        "Work items waiting for the training thread"
    );
    describe_gauge!("spac_learner_connected_workers", "Open transition streams");
    describe_gauge!(
        "spac_learner_critic_loss",
        "Mean critic loss of the last update"
    );
    describe_gauge!(
        "spac_learner_actor_loss",
        "Mean actor loss of the last update"
    );
    describe_gauge!(
        "spac_learner_policy_version",
        "Version of each side's current policy"
    );
    describe_gauge!(
        "spac_learner_eval_vs_random_margin",
        "Latest evaluation of the leading side: mean margin over a random policy"
    );
    describe_gauge!(
        "spac_learner_eval_vs_scripted_margin",
        "Latest evaluation of the leading side: mean margin over the game's scripted player"
    );
    describe_gauge!(
        "spac_learner_eval_env_steps",
        "Env steps of training when the latest evaluated policy was taken"
    );
    describe_histogram!(
        "spac_learner_policy_version_lag",
        "Per ingested batch: publications between the policy that played it and the current one"
    );
}

/// Copies the counters of `s` into the recorder.
pub(crate) fn export(s: &Shared) {
    let c = &s.counters;
    let run = || ("run", s.run_id.clone());
    let counter = |name: &'static str, v: u64| metrics::counter!(name, &[run()]).absolute(v);
    counter(
        "spac_learner_transitions_received_total",
        c.env_steps.load(Relaxed),
    );
    counter(
        "spac_learner_batches_accepted_total",
        c.accepted.load(Relaxed),
    );
    counter(
        "spac_learner_batches_duplicate_total",
        c.duplicate.load(Relaxed),
    );
    for (reason, v) in [
        ("invalid", &c.rejected_invalid),
        ("stale", &c.rejected_stale),
        ("dropped", &c.rejected_dropped),
        ("train_failed", &c.train_failed),
    ] {
        metrics::counter!(
            "spac_learner_batches_rejected_total",
            &[run(), ("reason", reason.to_string())]
        )
        .absolute(v.load(Relaxed));
    }
    counter("spac_learner_updates_total", c.updates.load(Relaxed));
    counter(
        "spac_learner_updates_skipped_no_learning_rows_total",
        c.updates_skipped_no_learning_rows.load(Relaxed),
    );
    counter(
        "spac_learner_frozen_rows_total",
        c.frozen_rows.load(Relaxed),
    );
    counter(
        "spac_learner_updates_skipped_nonfinite_total",
        c.updates_skipped_nonfinite.load(Relaxed),
    );
    counter(
        "spac_learner_checkpoint_failures_total",
        c.checkpoint_failures.load(Relaxed),
    );
    counter(
        "spac_learner_replacements_total",
        c.replacements.load(Relaxed),
    );
    metrics::counter!("spac_auth_refused_total", "role" => "learner")
        .absolute(c.auth_refused.total());
    let gauge = |name: &'static str, v: f64| metrics::gauge!(name, &[run()]).set(v);
    gauge(
        "spac_learner_queue_depth",
        c.queue_depth.load(Relaxed) as f64,
    );
    gauge(
        "spac_learner_connected_workers",
        c.connected_workers.load(Relaxed) as f64,
    );
    let (critic, actor) = s.losses();
    gauge("spac_learner_critic_loss", f64::from(critic));
    gauge("spac_learner_actor_loss", f64::from(actor));
    if let Some(e) = s.last_evaluation() {
        gauge("spac_learner_eval_vs_random_margin", e.vs_random.margin);
        if let Some(r) = &e.vs_scripted {
            gauge("spac_learner_eval_vs_scripted_margin", r.margin);
        }
        gauge("spac_learner_eval_env_steps", e.env_steps as f64);
    }
    let board = s.board();
    for (side, v) in board.versions.iter().enumerate() {
        metrics::gauge!(
            "spac_learner_policy_version",
            &[run(), ("side", side.to_string())]
        )
        .set(*v as f64);
    }
}

/// One version-lag summary per side, labelled with the run.
pub(crate) fn lag_histograms(run_id: &str) -> [Histogram; 2] {
    [0, 1].map(|side: usize| {
        metrics::histogram!(
            "spac_learner_policy_version_lag",
            "run" => run_id.to_string(),
            "side" => side.to_string(),
        )
    })
}
