//! The worker's Prometheus metrics (see `spac_rpc::metrics`): [`WorkerStats`] is copied into the
//! recorder at each scrape; each finished episode's returns and length are recorded as it ends.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

use metrics::{Histogram, describe_counter, describe_gauge, describe_histogram};

use crate::WorkerStats;

/// Help texts (the `# HELP` lines).
pub(crate) fn describe() {
    for (name, help) in [
        (
            "spac_worker_env_steps_total",
            "Environment steps (summed over instances) handed to the transport",
        ),
        ("spac_worker_episodes_total", "Episodes finished"),
        (
            "spac_worker_batches_sent_total",
            "Transition batches sent (each once, however often resent)",
        ),
        (
            "spac_worker_batches_acked_total",
            "Batches the learner accepted (duplicates included)",
        ),
        (
            "spac_worker_batches_rejected_total",
            "Batches the learner refused",
        ),
        (
            "spac_worker_policy_updates_total",
            "New policy versions applied (each side counted)",
        ),
        (
            "spac_worker_policies_rejected_total",
            "Policy snapshots refused (failed verification or did not fit the game)",
        ),
        (
            "spac_worker_reconnects_total",
            "Transition streams re-opened after a failure",
        ),
        (
            "spac_worker_results_reported_total",
            "Match results the league recorded",
        ),
        (
            "spac_worker_results_dropped_total",
            "Match results dropped (queue full or refused by the league)",
        ),
        (
            "spac_worker_frozen_episodes_total",
            "Episodes played against a frozen opponent the league assigned",
        ),
        (
            "spac_worker_unassigned_episodes_total",
            "Episodes started without an assignment at hand (played as self-play)",
        ),
        (
            "spac_worker_assignments_skipped_total",
            "Assigned opponents that could not be played (snapshot not fetched or not verified)",
        ),
        (
            "spac_worker_rating_games_total",
            "Rating games played for the league's gate and recorded by it",
        ),
        (
            "spac_worker_rating_games_refused_total",
            "Rating games the league refused or did not take (handed out again)",
        ),
    ] {
        describe_counter!(name, help);
    }
    describe_gauge!(
        "spac_worker_connected",
        "1 while a transition stream to the learner is open"
    );
    describe_gauge!(
        "spac_worker_unacked_batches",
        "Batches sent and not yet answered by the learner"
    );
    describe_gauge!(
        "spac_worker_policy_version",
        "Policy version each side is acting with"
    );
    describe_histogram!(
        "spac_worker_episode_return",
        "Return of each side over a finished episode"
    );
    describe_histogram!(
        "spac_worker_episode_length",
        "Steps of each finished episode"
    );
}

/// Copies `s` into the recorder.
pub(crate) fn export(s: &WorkerStats, run_id: &str) {
    let get = |c: &AtomicU64| c.load(Relaxed);
    let run = || ("run", run_id.to_string());
    for (name, c) in [
        ("spac_worker_env_steps_total", &s.env_steps),
        ("spac_worker_episodes_total", &s.episodes),
        ("spac_worker_batches_sent_total", &s.batches_sent),
        ("spac_worker_batches_acked_total", &s.batches_acked),
        ("spac_worker_batches_rejected_total", &s.batches_rejected),
        ("spac_worker_policy_updates_total", &s.policy_updates),
        ("spac_worker_policies_rejected_total", &s.policies_rejected),
        ("spac_worker_reconnects_total", &s.reconnects),
        ("spac_worker_results_reported_total", &s.results_reported),
        ("spac_worker_results_dropped_total", &s.results_dropped),
        ("spac_worker_frozen_episodes_total", &s.frozen_episodes),
        (
            "spac_worker_unassigned_episodes_total",
            &s.unassigned_episodes,
        ),
        (
            "spac_worker_assignments_skipped_total",
            &s.assignments_skipped,
        ),
        ("spac_worker_rating_games_total", &s.rating_games),
        (
            "spac_worker_rating_games_refused_total",
            &s.rating_games_refused,
        ),
    ] {
        metrics::counter!(name, &[run()]).absolute(get(c));
    }
    let unacked =
        get(&s.batches_sent).saturating_sub(get(&s.batches_acked) + get(&s.batches_rejected));
    metrics::gauge!("spac_worker_unacked_batches", &[run()]).set(unacked as f64);
    metrics::gauge!("spac_worker_connected", &[run()]).set(get(&s.connected) as f64);
    for (side, v) in s.versions.iter().enumerate() {
        metrics::gauge!(
            "spac_worker_policy_version",
            &[run(), ("side", side.to_string())]
        )
        .set(get(v) as f64);
    }
}

/// Per-episode summaries: each side's return, and the length.
#[derive(Debug)]
pub(crate) struct EpisodeMetrics {
    returns: [Histogram; 2],
    length: Histogram,
}

impl EpisodeMetrics {
    pub(crate) fn new(run_id: &str) -> EpisodeMetrics {
        EpisodeMetrics {
            returns: [0usize, 1].map(|side| {
                metrics::histogram!(
                    "spac_worker_episode_return",
                    "run" => run_id.to_string(),
                    "side" => side.to_string(),
                )
            }),
            length: metrics::histogram!("spac_worker_episode_length", "run" => run_id.to_string()),
        }
    }

    pub(crate) fn record(&self, returns: [f32; 2], length: u32) {
        for (h, r) in self.returns.iter().zip(returns) {
            h.record(f64::from(r));
        }
        self.length.record(f64::from(length));
    }
}
