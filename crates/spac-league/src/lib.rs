//! # spac-league: the authority on who is winning
//!
//! The league records match results, applies the paper's replacement rule (a mean score margin
//! over a window of episodes, per run), keeps every snapshot a learner publishes with its
//! monotonic version and content hash, keeps **one champion per run** chosen by a gate (a
//! challenger is promoted only after beating the champion over rating games the league
//! schedules and the workers play, [`gate`]), rates snapshots with uncertainty ([`skill`]) and
//! versions with Elo (as ML-Agents' ghost trainer does) and broadcasts every replacement to
//! every subscriber. One league serves many runs; every
//! call names its run. It only coordinates and rates: it never runs a model. Games played outside
//! self-play (a tournament among stored snapshots) can be rated too (`ReportRatings`): they move
//! ratings only, never the replacement rule's window, the episode count or a replacement.
//!
//! State lives in one SQLite file (WAL, `synchronous=FULL`): a result, a replacement or a
//! snapshot is acknowledged only after its transaction is on disk, so after a crash every
//! acknowledged write is there, nothing is applied twice (reports are idempotent by
//! `(run_id, worker_id, report_id)`), and subscribers resume by sequence number without a gap.
//!
//! Only plausible results count: a run's learner announces every version it hands to workers
//! (`AnnounceVersions`) and registers its game's result bounds; a result naming another version,
//! or outside the bounds, is refused and counted per worker. A replacement needs results from
//! several workers when several are active (the rule's `min_workers`), so one lying worker cannot
//! force one. Growth is bounded by [`Retention`]: stored snapshots are pruned on every
//! publication, old result rows are folded into per-version-pair totals.
//!
//! With tokens configured (`net.auth`), the league's writes that decide which policy plays
//! ([`ADMIN_METHODS`]: registering runs, publishing policies, reporting ratings) need the admin
//! token; workers' calls (results, replacements, standings, snapshots, rating games) accept the
//! worker token. A rating game is recorded only if this league handed it out (by pair and
//! seed), so a worker cannot invent games; like a result, its outcome is the worker's word.
//!
//! Opponent pools ([`pool`]): a run may register a pool beyond the paper's self-play (a window
//! of stored snapshots, AlphaStar's PFSP, fixed anchors). Workers ask `AssignOpponents` for their
//! next episodes' opponents (the league draws the learning side and a frozen opponent for the
//! other side) and report each result naming it. Those results are episodes of the run but
//! never decide a replacement (only self-play does); they update the learning side's decayed
//! win-rate table, which PFSP weights by and `Standings` shows, and snapshot games are rated.
//!
//! # Layout
//! - [`LeagueConfig`], [`LeagueError`], [`serve`], [`ADMIN_METHODS`]: this file;
//! - [`rating`]: Elo as pure functions;
//! - [`pool`]: opponent pools (window, PFSP, anchors): the sampling rule and who does what
//!   (the store keeps each run's pool and win-rate tables and answers `AssignOpponents`);
//! - [`skill`]: ratings with uncertainty, a Bradley-Terry fit over every game at once;
//! - [`gate`]: the one champion of a run: a challenger is promoted only after beating the
//!   champion over rating games that workers play for the league (`ClaimRatingGames`);
//! - `domain`: the league's records, plain types: what the store applies (a run's
//!   registration, a report, a snapshot) and what it answers (standings, ratings, replacement
//!   events, stored snapshots, runs);
//! - `store`: the SQLite persistence, which takes and returns only those records: `schema`
//!   (tables and migrations), opening the database (WAL, `synchronous=FULL`) and rebuilding
//!   each run's window, `runs` (registration, announced versions), `results` (one transaction
//!   per report), `ratings`, `snapshots` (publication, pruning), `query` (read-only questions);
//! - `ingest`: group commit: one writer thread applies every queued report in one transaction;
//! - `run`: a run's in-memory state (the replacement rule's window, the pool and its win-rate
//!   tables, refused reports);
//! - [`service`]: [`LeagueService`], the `spac.v1.League` implementation (streams included),
//!   which checks requests and converts records to and from messages with `convert`;
//! - [`client`]: standings and a reconnecting replacement watcher, for the CLI;
//! - [`file`]: [`LeagueFile`], a league's database read without a server (every recorded
//!   result of a run, for `spac experiment --service`);
//! - `metrics`: Prometheus series per run (results, replacements, window means, assigned
//!   opponents) and errors.

pub mod client;
mod convert;
mod domain;
pub mod file;
pub mod gate;
mod ingest;
mod metrics;
pub mod pool;
pub mod rating;
mod run;
pub mod service;
pub mod skill;
mod store;

use std::future::Future;
use std::path::PathBuf;

use spac_proto::v1::league_server::{LeagueServer, SERVICE_NAME};
use spac_rpc::{NetConfig, ServingStatus};
use tokio::net::TcpListener;

pub use file::{LeagueFile, RecordedResult};
pub use gate::GateConfig;
pub use service::LeagueService;

/// Methods that need the admin token when tokens are configured; the others accept the worker
/// token too.
pub const ADMIN_METHODS: &[&str] = &[
    "/spac.v1.League/RegisterRun",
    "/spac.v1.League/PublishPolicy",
    "/spac.v1.League/ReportRatings",
    "/spac.v1.League/AnnounceVersions",
];

/// Configuration of a league server.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LeagueConfig {
    /// SQLite database file (created if missing; `-wal` and `-shm` files sit next to it).
    pub db: PathBuf,
    /// Network settings of the server.
    pub net: NetConfig,
    /// Elo step size K (ML-Agents' ghost trainer uses 16).
    pub elo_k: f64,
    /// An episode whose return difference |r0 - r1| is at or below this is a draw (0: only
    /// exact ties are draws). Affects ratings and win counts, not the replacement rule.
    pub draw_margin: f64,
    /// Largest snapshot (safetensors bytes) the league stores; larger ones are refused.
    pub max_snapshot_bytes: usize,
    /// What the league keeps as runs grow.
    pub retention: Retention,
    /// How stored snapshots are rated.
    pub ratings: RatingModel,
    /// When a challenger becomes the champion ([`gate`]).
    pub gate: GateConfig,
}

impl LeagueConfig {
    /// Checks the values the server cannot run with (the database is checked when opened).
    pub fn validate(&self) -> Result<(), String> {
        if !(self.elo_k.is_finite() && self.elo_k > 0.0) {
            return Err(format!(
                "elo_k must be a finite number > 0, got {}",
                self.elo_k
            ));
        }
        if !(self.draw_margin.is_finite() && self.draw_margin >= 0.0) {
            return Err(format!(
                "draw_margin must be a finite number >= 0, got {}",
                self.draw_margin
            ));
        }
        if !(self.ratings.prior_sd.is_finite() && self.ratings.prior_sd > 0.0) {
            return Err(format!(
                "ratings.prior_sd must be a finite number > 0, got {}",
                self.ratings.prior_sd
            ));
        }
        if self.max_snapshot_bytes == 0 {
            return Err("max_snapshot_bytes must be at least 1".into());
        }
        self.gate.validate()
    }
}

/// The rating model of stored snapshots ([`skill`]): a Bradley-Terry fit over every game, with
/// uncertainty, recomputed from the database when asked (so it survives restarts and resumes).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RatingModel {
    /// Standard deviation of the Gaussian prior on every snapshot's strength, Elo points
    /// (smaller: ratings shrink harder towards the mean until games say otherwise).
    pub prior_sd: f64,
}

impl Default for RatingModel {
    fn default() -> Self {
        RatingModel { prior_sd: 400.0 }
    }
}

/// What the league keeps as a run grows: stored snapshots are pruned on every publication to
/// the ones below, and old result rows are folded into per-(version pair) totals (episodes,
/// wins, draws, summed returns and lengths), so a run's database stays bounded. Ratings,
/// replacements and announced versions are kept whole (a few dozen bytes each).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Retention {
    /// The newest stored snapshots kept per side.
    pub snapshots_last: u32,
    /// Also kept: the oldest stored snapshot of each side in every block of this many versions
    /// (0: none), an evenly spread history for tournaments.
    pub snapshots_every: u64,
    /// Also kept: the run's best-rated stored snapshots (its champions). Every replacement's
    /// winner (the snapshot its event names) is always kept.
    pub snapshots_top: u32,
    /// Result rows kept per run (at least the replacement window); older ones are folded into
    /// totals, in batches of a tenth of this.
    pub result_rows: u64,
    /// ... and only once they are this old, so a retried report is recognised as a duplicate
    /// for at least this long.
    pub result_min_age_s: u64,
}

impl Default for Retention {
    fn default() -> Self {
        Retention {
            snapshots_last: 10,
            snapshots_every: 1000,
            snapshots_top: 10,
            result_rows: 20_000,
            result_min_age_s: 600,
        }
    }
}

impl Default for LeagueConfig {
    fn default() -> Self {
        LeagueConfig {
            db: PathBuf::from("league.db"),
            net: NetConfig::default(),
            elo_k: 16.0,
            draw_margin: 0.0,
            max_snapshot_bytes: 8 << 20,
            retention: Retention::default(),
            ratings: RatingModel::default(),
            gate: GateConfig::default(),
        }
    }
}

/// Everything that can go wrong in the league.
#[derive(Debug, thiserror::Error)]
pub enum LeagueError {
    /// A request field is malformed.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// A message failed spac-proto's checks.
    #[error("invalid argument: {0}")]
    Proto(#[from] spac_proto::ProtoError),
    /// A result names a version nobody announced for that side.
    #[error("{0}")]
    UnknownVersion(String),
    /// The run was never registered.
    #[error(
        "unknown run `{0}`: this league has no such run (a learner registers its run when it starts)"
    )]
    UnknownRun(String),
    /// A run exists with a different game or rule.
    #[error("{0}")]
    RunMismatch(String),
    /// A snapshot version is already taken by different weights.
    #[error("{0}")]
    SnapshotConflict(String),
    /// A snapshot exceeds `max_snapshot_bytes`.
    #[error("snapshot of {got} bytes exceeds the league's limit of {limit} (max_snapshot_bytes)")]
    TooLarge {
        /// Bytes sent.
        got: usize,
        /// The limit.
        limit: usize,
    },
    /// Nothing stored matches the request.
    #[error("not found: {0}")]
    NotFound(String),
    /// The league cannot serve the request now (its disk refuses writes); retry later.
    #[error("unavailable: {0}")]
    Unavailable(String),
    /// The database failed.
    #[error("league database: {0}")]
    Store(#[from] rusqlite::Error),
    /// An internal failure (a panicked task, a poisoned lock, an unusable database file).
    #[error("internal: {0}")]
    Internal(String),
    /// Server or client plumbing failed.
    #[error(transparent)]
    Rpc(#[from] spac_rpc::RpcError),
    /// The transport failed.
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// A call returned an error status (clients).
    #[error("league answered {}: {}", .0.code(), .0.message())]
    Status(#[from] tonic::Status),
}

impl From<LeagueError> for tonic::Status {
    fn from(e: LeagueError) -> Self {
        let status = status_of(e);
        metrics::error(status.code());
        status
    }
}

/// Whether a database error is the disk's (full, I/O, cannot open), which frees itself when
/// space does, rather than the data's.
pub(crate) fn storage_failure(e: &rusqlite::Error) -> bool {
    use rusqlite::ErrorCode as C;
    matches!(
        e.sqlite_error_code(),
        Some(
            C::DiskFull | C::SystemIoFailure | C::CannotOpen | C::DatabaseBusy | C::DatabaseLocked
        )
    )
}

fn status_of(e: LeagueError) -> tonic::Status {
    {
        use tonic::Status;
        let msg = e.to_string();
        match e {
            LeagueError::InvalidArgument(_) | LeagueError::Proto(_) => {
                Status::invalid_argument(msg)
            }
            LeagueError::UnknownRun(_) | LeagueError::NotFound(_) => Status::not_found(msg),
            LeagueError::RunMismatch(_) | LeagueError::UnknownVersion(_) => {
                Status::failed_precondition(msg)
            }
            LeagueError::SnapshotConflict(_) => Status::already_exists(msg),
            LeagueError::TooLarge { .. } => Status::resource_exhausted(msg),
            LeagueError::Store(e) if storage_failure(&e) => Status::unavailable(format!(
                "{msg} (the league cannot write: disk full or an I/O error; retry later)"
            )),
            LeagueError::Store(_) | LeagueError::Internal(_) => Status::internal(msg),
            LeagueError::Rpc(_) | LeagueError::Transport(_) | LeagueError::Unavailable(_) => {
                Status::unavailable(msg)
            }
            LeagueError::Status(s) => s,
        }
    }
}

/// Serves the league on `listener` until `shutdown` resolves: opens (or creates) the database,
/// answers `spac.v1.League`, health and reflection, and on shutdown reports `NOT_SERVING`, ends
/// every open `WatchReplacements` stream (a reconnecting watcher resumes from its sequence) and
/// returns once in-flight calls are done.
pub async fn serve<F>(
    listener: TcpListener,
    cfg: LeagueConfig,
    shutdown: F,
) -> Result<(), LeagueError>
where
    F: Future<Output = ()> + Send + 'static,
{
    let svc = open(&cfg).await?;
    serve_opened(listener, cfg, svc, shutdown).await
}

/// Opens (or creates) the league's database off the runtime's worker threads: what [`serve`]
/// does first, for a caller that wants a bad database refused before it announces an address.
pub async fn open(cfg: &LeagueConfig) -> Result<LeagueService, LeagueError> {
    tracing::debug!(?cfg, "league config");
    let open_cfg = cfg.clone();
    tokio::task::spawn_blocking(move || LeagueService::open(&open_cfg))
        .await
        .map_err(|e| LeagueError::Internal(format!("opening the store panicked: {e}")))?
}

/// [`serve`] with the service already [`open`]ed from `cfg`.
pub async fn serve_opened<F>(
    listener: TcpListener,
    cfg: LeagueConfig,
    svc: LeagueService,
    shutdown: F,
) -> Result<(), LeagueError>
where
    F: Future<Output = ()> + Send + 'static,
{
    tracing::info!(db = %cfg.db.display(), addr = ?listener.local_addr().ok(), "league starting");
    let access = spac_rpc::Access::with_admin_methods(ADMIN_METHODS);
    let refusals = access.refusals.clone();
    metrics::describe();
    let _metrics_hook = spac_rpc::metrics::on_scrape({
        let r = refusals.clone();
        move || {
            ::metrics::counter!("spac_auth_refused_total", "role" => "league").absolute(r.total())
        }
    });
    let mut builder = spac_rpc::secure_server(&cfg.net, access)?;
    let (reporter, router) = spac_rpc::standard_router(&mut builder, "spac.v1.League")?;
    let router = router.add_service(
        LeagueServer::new(svc.clone())
            .max_decoding_message_size(cfg.net.max_message_bytes)
            .max_encoding_message_size(cfg.net.max_message_bytes),
    );
    spac_rpc::set_status(&reporter, SERVICE_NAME, ServingStatus::Serving).await;
    // NOT_SERVING while the database cannot be written (a full disk), SERVING once it can.
    let mut writable = svc.writable();
    let health = reporter.clone();
    let mut closing = svc.closing();
    tokio::spawn(async move {
        loop {
            tokio::select! {
                r = writable.changed() => if r.is_err() { break },
                _ = closing.wait_for(|c| *c) => break,
            }
            let ok = *writable.borrow_and_update();
            let s = if ok {
                ServingStatus::Serving
            } else {
                ServingStatus::NotServing
            };
            spac_rpc::set_status(&health, SERVICE_NAME, s).await;
        }
    });
    let status = reporter.clone();
    let store = svc.clone();
    let signal = async move {
        shutdown.await;
        tracing::info!("league shutting down");
        spac_rpc::stop_serving(&status, SERVICE_NAME).await;
        svc.close_streams();
    };
    spac_rpc::serve(router, listener, &cfg.net, &reporter, signal).await?;
    // Everything into the database file itself: a copy of `league.db` alone, after a clean
    // stop, holds every result (the `-wal` file is empty).
    store.checkpoint().await;
    if refusals.total() > 0 {
        tracing::warn!(
            refused = refusals.total(),
            "calls refused for want of a valid token"
        );
    }
    Ok(())
}
