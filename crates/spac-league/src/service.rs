//! [`LeagueService`]: the `spac.v1.League` gRPC service over the store.
//!
//! SQLite calls block, so every call runs on `spawn_blocking` under one mutex (the league's load
//! is a few reports per second per worker; serialising them also gives each run a total order).
//! Replacements are broadcast from inside that lock right after their commit, so live
//! subscribers see them in sequence order.
//!
//! Requests are checked and turned into the league's records here, and the store's answers into
//! replies (`convert`): the store never sees a wire message.

use std::sync::{Arc, Mutex};

use spac_proto::v1;
use spac_proto::v1::league_server::League;
use tokio::sync::{broadcast, mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use crate::domain::{NewSnapshot, ReplacementEvent, ReplacementRule};
use crate::ingest::Ingest;
use crate::run::RefusalKind;
use crate::store::Store;
use crate::{LeagueConfig, LeagueError, convert};

mod lock;
mod requests;
mod watcher;

use lock::lock_database;
use requests::{check_id, ratings_report, report_of};
use watcher::Watcher;

/// Live replacements buffered per subscriber before it lags (and re-reads the database).
const BROADCAST_CAPACITY: usize = 256;
/// Events buffered per open stream.
const STREAM_BUFFER: usize = 64;
/// Longest run id accepted.
const MAX_ID_LEN: usize = 256;
/// Most games one `ReportRatings` may rate.
pub const MAX_RATED_GAMES: usize = 10_000;
/// Most results one `ReportResults` may carry.
pub const MAX_RESULTS_PER_CALL: usize = 4096;

/// The league service: cheap to clone, every clone shares one store.
#[derive(Clone)]
pub struct LeagueService {
    inner: Arc<Inner>,
}

struct Inner {
    store: Arc<Mutex<Store>>,
    /// The group-commit writer every result goes through.
    ingest: Ingest,
    events: broadcast::Sender<ReplacementEvent>,
    closing: watch::Sender<bool>,
    max_snapshot_bytes: usize,
    /// False from a write that failed for want of disk (or an I/O error) until one succeeds:
    /// health is NOT_SERVING meanwhile.
    writable: watch::Sender<bool>,
    /// `<db>.lock`, locked while this service lives: a second league on the same database
    /// is refused instead of interleaving its writes with this one's.
    _lock: Option<std::fs::File>,
}

impl std::fmt::Debug for LeagueService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LeagueService").finish_non_exhaustive()
    }
}

impl LeagueService {
    /// Opens (or creates) the database of `cfg` and restores every run. Blocks (file I/O):
    /// call it from `spawn_blocking` inside a runtime.
    pub fn open(cfg: &LeagueConfig) -> Result<LeagueService, LeagueError> {
        cfg.validate().map_err(LeagueError::InvalidArgument)?;
        let lock = lock_database(&cfg.db)?;
        let (events, _) = broadcast::channel(BROADCAST_CAPACITY);
        let mut store = Store::open(
            &cfg.db,
            cfg.elo_k,
            cfg.draw_margin,
            cfg.retention.clone(),
            cfg.ratings.clone(),
            events.clone(),
        )?;
        store.set_gate(cfg.gate.clone());
        let (closing, _) = watch::channel(false);
        let (writable, _) = watch::channel(true);
        let store = Arc::new(Mutex::new(store));
        let ingest = Ingest::start(store.clone(), writable.clone())?;
        Ok(LeagueService {
            inner: Arc::new(Inner {
                store,
                ingest,
                events,
                closing,
                max_snapshot_bytes: cfg.max_snapshot_bytes,
                writable,
                _lock: lock,
            }),
        })
    }

    /// Ends every open `WatchReplacements` stream (and any opened later): graceful shutdown
    /// waits for open streams, so the server calls this when it is asked to stop.
    pub fn close_streams(&self) {
        self.inner.closing.send_replace(true);
    }

    /// Moves the write-ahead log into the database file (at a clean stop); a failure is only
    /// logged: the WAL keeps the data and the next open replays it.
    pub async fn checkpoint(&self) {
        let r = self.with_store(|s| s.checkpoint()).await;
        if let Err(e) = r {
            tracing::warn!(error = %e, "could not checkpoint the database; its -wal file holds the latest writes");
        }
    }

    /// Follows whether the league is closing.
    pub(crate) fn closing(&self) -> watch::Receiver<bool> {
        self.inner.closing.subscribe()
    }

    async fn with_store<T, F>(&self, f: F) -> Result<T, LeagueError>
    where
        T: Send + 'static,
        F: FnOnce(&mut Store) -> Result<T, LeagueError> + Send + 'static,
    {
        let store = self.inner.store.clone();
        tokio::task::spawn_blocking(move || {
            let mut guard = store
                .lock()
                .map_err(|_| LeagueError::Internal("store lock poisoned by a panic".into()))?;
            f(&mut guard)
        })
        .await
        .map_err(|e| LeagueError::Internal(format!("store task failed: {e}")))?
    }

    /// [`Self::with_store`] for a call that writes: a failure for want of disk turns health
    /// NOT_SERVING (the caller gets UNAVAILABLE and retries), the next write that succeeds
    /// turns it back.
    async fn with_store_write<T, F>(&self, f: F) -> Result<T, LeagueError>
    where
        T: Send + 'static,
        F: FnOnce(&mut Store) -> Result<T, LeagueError> + Send + 'static,
    {
        let r = self.with_store(f).await;
        crate::ingest::note_write(&self.inner.writable, r.as_ref().map(|_| ()));
        r
    }

    /// Follows whether writes succeed (for the health status).
    pub(crate) fn writable(&self) -> watch::Receiver<bool> {
        self.inner.writable.subscribe()
    }
}

#[tonic::async_trait]
impl League for LeagueService {
    async fn register_run(
        &self,
        request: Request<v1::RegisterRunRequest>,
    ) -> Result<Response<v1::RegisterRunResponse>, Status> {
        let m = request.into_inner();
        check_id("run_id", &m.run_id)?;
        let rule = ReplacementRule::from(m.rule.ok_or_else(|| {
            LeagueError::InvalidArgument("RegisterRun needs a replacement rule".into())
        })?);
        crate::run::rule_config(&rule)
            .validate()
            .map_err(|e| LeagueError::InvalidArgument(format!("replacement rule: {e}")))?;
        let pool = match &m.pool {
            Some(p) => spac_proto::pool::pool_from_wire(p).map_err(LeagueError::from)?,
            None => spac_core::pool::PoolConfig::default(),
        };
        let run = convert::new_run(m, rule, pool);
        let registered = self.with_store_write(move |s| s.register(&run)).await?;
        Ok(Response::new(registered.into()))
    }

    async fn report_result(
        &self,
        request: Request<v1::ReportResultRequest>,
    ) -> Result<Response<v1::ReportResultResponse>, Status> {
        let m = request.into_inner();
        check_id("worker_id", &m.worker_id)?;
        let report = match report_of(m) {
            Ok(r) => r,
            Err(bad) => {
                let (run, worker, e) = *bad;
                let err = self
                    .with_store(move |s| {
                        Ok(s.refuse(&run, &worker, RefusalKind::Malformed, e.into()))
                    })
                    .await?;
                return Err(err.into());
            }
        };
        let ack = self
            .inner
            .ingest
            .submit(vec![report])
            .await?
            .pop()
            .unwrap_or_else(|| Err(LeagueError::Internal("a report went missing".into())))?;
        Ok(Response::new(ack.into()))
    }

    async fn assign_opponents(
        &self,
        request: Request<v1::AssignOpponentsRequest>,
    ) -> Result<Response<v1::AssignOpponentsResponse>, Status> {
        let m = request.into_inner();
        let assigned = self
            .with_store(move |s| s.assign(&m.run_id, m.count))
            .await?;
        Ok(Response::new(v1::AssignOpponentsResponse {
            assignments: assigned
                .iter()
                .map(spac_proto::pool::assignment_to_wire)
                .collect(),
        }))
    }

    async fn report_results(
        &self,
        request: Request<v1::ReportResultsRequest>,
    ) -> Result<Response<v1::ReportResultsResponse>, Status> {
        use v1::report_outcome::Outcome;
        let m = request.into_inner();
        if m.results.len() > MAX_RESULTS_PER_CALL {
            return Err(LeagueError::InvalidArgument(format!(
                "ReportResults carries at most {MAX_RESULTS_PER_CALL} results, got {}",
                m.results.len()
            ))
            .into());
        }
        let refused = |e: LeagueError| {
            let s = Status::from(e);
            Outcome::Refused(v1::Refusal {
                code: s.code() as i32,
                message: s.message().to_string(),
            })
        };
        let mut outcomes: Vec<Option<Outcome>> = vec![None; m.results.len()];
        let (mut reports, mut slots, mut malformed) = (Vec::new(), Vec::new(), Vec::new());
        for (i, r) in m.results.into_iter().enumerate() {
            if let Err(e) = check_id("worker_id", &r.worker_id) {
                outcomes[i] = Some(refused(e));
                continue;
            }
            match report_of(r) {
                Ok(report) => {
                    reports.push(report);
                    slots.push(i);
                }
                Err(bad) => {
                    let (run, worker, e) = *bad;
                    malformed.push((i, run, worker, e));
                }
            }
        }
        if !malformed.is_empty() {
            let errs = self
                .with_store(move |s| {
                    Ok(malformed
                        .into_iter()
                        .map(|(i, run, worker, e)| {
                            (i, s.refuse(&run, &worker, RefusalKind::Malformed, e.into()))
                        })
                        .collect::<Vec<_>>())
                })
                .await?;
            for (i, e) in errs {
                outcomes[i] = Some(refused(e));
            }
        }
        let acks = self.inner.ingest.submit(reports).await?;
        for (i, ack) in slots.into_iter().zip(acks) {
            outcomes[i] = Some(match ack {
                Ok(a) => Outcome::Recorded(a.into()),
                Err(e) => refused(e),
            });
        }
        Ok(Response::new(v1::ReportResultsResponse {
            outcomes: outcomes
                .into_iter()
                .map(|o| v1::ReportOutcome { outcome: o })
                .collect(),
        }))
    }

    type WatchReplacementsStream = ReceiverStream<Result<v1::ReplacementEvent, Status>>;

    async fn watch_replacements(
        &self,
        request: Request<v1::WatchReplacementsRequest>,
    ) -> Result<Response<Self::WatchReplacementsStream>, Status> {
        let m = request.into_inner();
        // Subscribe before reading the stored events: whatever commits after the read is then
        // in the broadcast, and what is in both is skipped by sequence number.
        let live = self.inner.events.subscribe();
        let run_id = m.run_id.clone();
        let stored = self
            .with_store(move |s| s.events_after(&run_id, m.after_sequence))
            .await?;
        let (tx, rx) = mpsc::channel(STREAM_BUFFER);
        let watcher = Watcher {
            svc: self.clone(),
            run_id: m.run_id,
            last: m.after_sequence,
            tx,
            closing: self.inner.closing.subscribe(),
            _open: crate::metrics::WatcherGauge::open(),
        };
        tokio::spawn(watcher.run(stored, live));
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn standings(
        &self,
        request: Request<v1::StandingsRequest>,
    ) -> Result<Response<v1::StandingsResponse>, Status> {
        let query = crate::domain::StandingsQuery::from(request.into_inner());
        let standings = self.with_store(move |s| s.standings(&query)).await?;
        Ok(Response::new(standings.into()))
    }

    async fn crosstable(
        &self,
        request: Request<v1::CrosstableRequest>,
    ) -> Result<Response<v1::CrosstableResponse>, Status> {
        let run_id = request.into_inner().run_id;
        let id = run_id.clone();
        let table = self.with_store(move |s| s.crosstable(&id)).await?;
        Ok(Response::new(crate::convert::crosstable(&run_id, table)))
    }

    async fn publish_policy(
        &self,
        request: Request<v1::PublishPolicyRequest>,
    ) -> Result<Response<v1::PublishPolicyResponse>, Status> {
        let wire = request
            .into_inner()
            .snapshot
            .ok_or_else(|| LeagueError::InvalidArgument("PublishPolicy needs a snapshot".into()))?;
        let limit = self.inner.max_snapshot_bytes;
        if wire.safetensors.len() > limit {
            return Err(LeagueError::TooLarge {
                got: wire.safetensors.len(),
                limit,
            }
            .into());
        }
        // Parsing and hashing a few MB is CPU work: keep it off the async workers too.
        let snap = tokio::task::spawn_blocking(move || {
            let (side, snap) = spac_proto::snapshot_from_wire(&wire)?;
            let hash = snap.content_hash();
            Ok::<_, LeagueError>(NewSnapshot {
                run_id: wire.run_id,
                version: wire.version,
                side,
                game: snap.game,
                hash,
                bytes: Vec::from(wire.safetensors),
                learner_updates: wire.learner_updates,
                env_steps: wire.env_steps,
            })
        })
        .await
        .map_err(|e| LeagueError::Internal(format!("snapshot check failed: {e}")))??;
        let published = self.with_store_write(move |s| s.publish(snap)).await?;
        Ok(Response::new(published.into()))
    }

    async fn get_policy(
        &self,
        request: Request<v1::GetPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        let m = request.into_inner();
        let snapshot = self
            .with_store(move |s| {
                // An unknown run is named before a malformed choice, as the store would.
                s.run(&m.run_id)?;
                s.policy(&m.run_id, convert::policy_query(m.which.as_ref())?)
            })
            .await?;
        Ok(Response::new(snapshot.into()))
    }

    async fn report_ratings(
        &self,
        request: Request<v1::ReportRatingsRequest>,
    ) -> Result<Response<v1::ReportRatingsResponse>, Status> {
        let report = ratings_report(request.into_inner())?;
        let ack = self
            .with_store_write(move |s| s.report_ratings(report))
            .await?;
        Ok(Response::new(ack.into()))
    }

    async fn claim_rating_games(
        &self,
        request: Request<v1::ClaimRatingGamesRequest>,
    ) -> Result<Response<v1::ClaimRatingGamesResponse>, Status> {
        let m = request.into_inner();
        check_id("rater_id", &m.rater_id)?;
        let claim = self
            .with_store(move |s| s.claim_rating_games(&m.run_id, m.max_games))
            .await?;
        Ok(Response::new(claim.into()))
    }

    async fn report_rating_games(
        &self,
        request: Request<v1::ReportRatingGamesRequest>,
    ) -> Result<Response<v1::ReportRatingGamesResponse>, Status> {
        let m = request.into_inner();
        check_id("rater_id", &m.rater_id)?;
        let games = m
            .games
            .iter()
            .map(crate::convert::rating_game)
            .collect::<Result<Vec<_>, LeagueError>>()?;
        let ack = self
            .with_store_write(move |s| s.report_rating_games(&m.run_id, &m.rater_id, &games))
            .await?;
        Ok(Response::new(ack.into()))
    }

    async fn announce_versions(
        &self,
        request: Request<v1::AnnounceVersionsRequest>,
    ) -> Result<Response<v1::AnnounceVersionsResponse>, Status> {
        let m = request.into_inner();
        let versions = m
            .versions
            .iter()
            .map(|v| Ok((v.version, spac_proto::side_from_wire(v.side)?)))
            .collect::<Result<Vec<_>, LeagueError>>()?;
        let added = self
            .with_store_write(move |s| s.announce(&m.run_id, &versions))
            .await?;
        Ok(Response::new(v1::AnnounceVersionsResponse { added }))
    }

    async fn list_runs(
        &self,
        _request: Request<v1::ListRunsRequest>,
    ) -> Result<Response<v1::ListRunsResponse>, Status> {
        let runs = self.with_store(|s| Ok(s.list_runs())).await?;
        Ok(Response::new(v1::ListRunsResponse {
            runs: runs.into_iter().map(Into::into).collect(),
        }))
    }
}
