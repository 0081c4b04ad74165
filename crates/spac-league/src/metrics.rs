//! The league's Prometheus metrics (see `spac_rpc::metrics`), recorded as things happen: per
//! run the recorded results, replacements and the rule's windowed mean returns (set from the
//! run's state, so they continue across league restarts), plus duplicates, published
//! snapshots, assigned opponents (per kind), open watch streams and errors answered.

use metrics::{describe_counter, describe_gauge};

use crate::run::{RefusalKind, RunState};

/// Help texts (the `# HELP` lines).
pub(crate) fn describe() {
    describe_counter!(
        "spac_league_results_total",
        "Match results recorded (episodes), per run, over the run's life"
    );
    describe_counter!(
        "spac_league_results_duplicate_total",
        "Match results reported again (retries), answered without recording"
    );
    describe_counter!(
        "spac_league_replacements_total",
        "Replacements decided (loser replaced by a copy of the winner), per run"
    );
    describe_gauge!(
        "spac_league_window_mean_return",
        "Mean return of each side over the replacement rule's current window"
    );
    describe_counter!(
        "spac_league_snapshots_published_total",
        "Policy snapshots stored (not counting re-publications)"
    );
    describe_gauge!("spac_league_watchers", "Open WatchReplacements streams");
    describe_counter!(
        "spac_league_reports_refused_total",
        "Match results refused, per run and reason (unknown_version, out_of_bounds, malformed)"
    );
    describe_counter!(
        "spac_league_snapshots_pruned_total",
        "Stored snapshots deleted by the retention policy, per run"
    );
    describe_counter!(
        "spac_league_results_compacted_total",
        "Result rows folded into per-version-pair totals, per run"
    );
    describe_counter!(
        "spac_league_commits_total",
        "Transactions that recorded match results (group commits: one fsync each)"
    );
    describe_counter!(
        "spac_league_committed_reports_total",
        "Match reports in those transactions (recorded, duplicate or refused in them)"
    );
    describe_counter!(
        "spac_league_assignments_total",
        "Episode opponents assigned by AssignOpponents, per run and kind (latest: self-play, \
         snapshot, scripted, random)"
    );
    describe_counter!(
        "spac_league_rating_games_total",
        "Rating games recorded for the gate (each game once), per run"
    );
    describe_counter!(
        "spac_league_rating_games_refused_total",
        "Rating games refused (not handed out by this league, or impossible returns), per run"
    );
    describe_counter!(
        "spac_league_gate_decisions_total",
        "Challengers judged by the gate, per run and outcome (promoted, rejected)"
    );
    describe_counter!(
        "spac_league_errors_total",
        "Requests answered with an error, by gRPC code"
    );
    describe_counter!(
        "spac_auth_refused_total",
        "Calls refused for want of a valid token"
    );
}

/// Sets the per-run series from `state`.
pub(crate) fn run_state(run_id: &str, state: &RunState) {
    let run = || ("run", run_id.to_string());
    metrics::counter!("spac_league_results_total", &[run()]).absolute(state.episodes);
    // Exported from the start (at 0), so dashboards and alerts see the series before any event.
    metrics::counter!("spac_league_results_duplicate_total", &[run()]).increment(0);
    metrics::counter!("spac_league_snapshots_published_total", &[run()]).increment(0);
    metrics::counter!("spac_league_snapshots_pruned_total", &[run()]).increment(0);
    metrics::counter!("spac_league_results_compacted_total", &[run()]).increment(0);
    for kind in [
        RefusalKind::UnknownVersion,
        RefusalKind::OutOfBounds,
        RefusalKind::Malformed,
    ] {
        metrics::counter!(
            "spac_league_reports_refused_total",
            &[run(), ("reason", kind.label().to_string())]
        )
        .increment(0);
    }
    for kind in ["latest", "snapshot", "scripted", "random"] {
        metrics::counter!(
            "spac_league_assignments_total",
            &[run(), ("kind", kind.to_string())]
        )
        .increment(0);
    }
    metrics::counter!("spac_league_replacements_total", &[run()]).absolute(state.last_sequence);
    for (side, m) in state.window_means().into_iter().enumerate() {
        metrics::gauge!(
            "spac_league_window_mean_return",
            &[run(), ("side", side.to_string())]
        )
        .set(m);
    }
}

/// A result reported again.
pub(crate) fn duplicate(run_id: &str) {
    metrics::counter!("spac_league_results_duplicate_total", "run" => run_id.to_string())
        .increment(1);
}

/// A new snapshot stored.
pub(crate) fn snapshot_published(run_id: &str) {
    metrics::counter!("spac_league_snapshots_published_total", "run" => run_id.to_string())
        .increment(1);
}

/// A report refused.
pub(crate) fn refused(run_id: &str, kind: RefusalKind) {
    metrics::counter!("spac_league_reports_refused_total", "run" => run_id.to_string(),
        "reason" => kind.label())
    .increment(1);
}

/// Snapshots deleted by the retention policy.
pub(crate) fn snapshots_pruned(run_id: &str, n: usize) {
    metrics::counter!("spac_league_snapshots_pruned_total", "run" => run_id.to_string())
        .increment(n as u64);
}

/// Result rows folded into totals.
pub(crate) fn results_compacted(run_id: &str, n: usize) {
    metrics::counter!("spac_league_results_compacted_total", "run" => run_id.to_string())
        .increment(n as u64);
}

/// `n` opponents of `kind` assigned.
pub(crate) fn assigned(run_id: &str, kind: &'static str, n: u64) {
    metrics::counter!("spac_league_assignments_total", "run" => run_id.to_string(),
        "kind" => kind)
    .increment(n);
}

/// `n` rating games recorded.
pub(crate) fn rating_games(run_id: &str, n: u32) {
    metrics::counter!("spac_league_rating_games_total", "run" => run_id.to_string())
        .increment(u64::from(n));
}

/// `n` rating games refused.
pub(crate) fn rating_games_refused(run_id: &str, n: u32) {
    metrics::counter!("spac_league_rating_games_refused_total", "run" => run_id.to_string())
        .increment(u64::from(n));
}

/// A challenger judged.
pub(crate) fn gate_decision(run_id: &str, promoted: bool) {
    let outcome = if promoted { "promoted" } else { "rejected" };
    metrics::counter!("spac_league_gate_decisions_total", "run" => run_id.to_string(),
        "outcome" => outcome)
    .increment(1);
}

/// One group commit of `reports` reports.
pub(crate) fn group_commit(reports: usize) {
    metrics::counter!("spac_league_commits_total").increment(1);
    metrics::counter!("spac_league_committed_reports_total").increment(reports as u64);
}

/// A request answered with `code`.
pub(crate) fn error(code: tonic::Code) {
    metrics::counter!("spac_league_errors_total", "code" => format!("{code:?}")).increment(1);
}

/// Counts an open watch stream while alive.
#[derive(Debug)]
pub(crate) struct WatcherGauge;

impl WatcherGauge {
    pub(crate) fn open() -> WatcherGauge {
        metrics::gauge!("spac_league_watchers").increment(1.0);
        WatcherGauge
    }
}

impl Drop for WatcherGauge {
    fn drop(&mut self) {
        metrics::gauge!("spac_league_watchers").decrement(1.0);
    }
}
