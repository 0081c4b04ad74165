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

use prost::Message;
use spac_proto::v1::league_server::League;
use spac_proto::{ProtoError, v1};
use tokio::sync::{broadcast, mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use crate::domain::{NewSnapshot, RatingsReport, ReplacementEvent, ReplacementRule, Report};
use crate::ingest::Ingest;
use crate::run::RefusalKind;
use crate::store::Store;
use crate::{LeagueConfig, LeagueError, convert};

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

fn check_id(field: &str, id: &str) -> Result<(), LeagueError> {
    if id.is_empty() || id.len() > MAX_ID_LEN || id.chars().any(char::is_control) {
        return Err(LeagueError::InvalidArgument(format!(
            "{field} must be 1 to {MAX_ID_LEN} printable characters, got {id:?}"
        )));
    }
    Ok(())
}

/// A result report as the league's record, if its message passes spac-proto's checks (the
/// result, and its opponent when it names one; an `OPPONENT_LATEST` opponent is self-play).
/// The rest is checked by the store, against the run. A malformed one is returned as its run,
/// its worker and why (the refusal is counted for them).
fn report_of(m: v1::ReportResultRequest) -> Result<Report, Box<(String, String, ProtoError)>> {
    let checked = spac_proto::match_result_from_wire(&m).and_then(|result| {
        let opponent = m
            .opponent
            .as_ref()
            .map(spac_proto::pool::assignment_from_wire)
            .transpose()?
            .filter(|a| a.opponent != spac_core::pool::Opponent::Latest);
        Ok((result, opponent))
    });
    match checked {
        Ok((result, opponent)) => Ok(Report {
            returns: [m.returns[0], m.returns[1]],
            events: m.events.as_ref().map(Message::encode_to_vec),
            run_id: m.run_id,
            worker_id: m.worker_id,
            report_id: m.report_id,
            result,
            opponent,
        }),
        Err(e) => Err(Box::new((m.run_id, m.worker_id, e))),
    }
}

/// The checks of a `ReportRatings` request that need no database.
fn ratings_report(m: v1::ReportRatingsRequest) -> Result<RatingsReport, LeagueError> {
    check_id("evaluator_id", &m.evaluator_id)?;
    if m.version_a == m.version_b {
        return Err(LeagueError::InvalidArgument(format!(
            "version_a and version_b are both {}: a version cannot be rated against itself",
            m.version_a
        )));
    }
    if m.scores_a.is_empty() || m.scores_a.len() > MAX_RATED_GAMES {
        return Err(LeagueError::InvalidArgument(format!(
            "scores_a must hold 1 to {MAX_RATED_GAMES} games, has {}",
            m.scores_a.len()
        )));
    }
    if let Some((i, s)) = m
        .scores_a
        .iter()
        .enumerate()
        .find(|(_, s)| !(**s == 0.0 || **s == 0.5 || **s == 1.0))
    {
        return Err(LeagueError::InvalidArgument(format!(
            "scores_a[{i}] is {s}; a score is 1 (win), 0.5 (draw) or 0 (loss)"
        )));
    }
    if !m.seeds.is_empty() && m.seeds.len() != m.scores_a.len() {
        return Err(LeagueError::InvalidArgument(format!(
            "seeds has {} entries for {} scores: give none, or one per game",
            m.seeds.len(),
            m.scores_a.len()
        )));
    }
    Ok(RatingsReport {
        run_id: m.run_id,
        evaluator_id: m.evaluator_id,
        report_id: m.report_id,
        versions: [m.version_a, m.version_b],
        scores_a: m.scores_a,
        seeds: m.seeds,
    })
}

/// Takes the exclusive lock of `<db>.lock` (None for an in-memory database).
fn lock_database(db: &std::path::Path) -> Result<Option<std::fs::File>, LeagueError> {
    if db.as_os_str().is_empty() || db == std::path::Path::new(":memory:") {
        return Ok(None);
    }
    let mut name = db.as_os_str().to_owned();
    name.push(".lock");
    let path = std::path::PathBuf::from(name);
    if let Some(dir) = db.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        return Err(LeagueError::InvalidArgument(format!(
            "cannot open the league database {}: the directory {} does not exist",
            db.display(),
            dir.display()
        )));
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| {
            LeagueError::Internal(format!(
                "cannot create the lock file {}: {e}",
                path.display()
            ))
        })?;
    match file.try_lock() {
        Ok(()) => Ok(Some(file)),
        Err(std::fs::TryLockError::WouldBlock) => Err(LeagueError::InvalidArgument(format!(
            "another league is serving {} (it holds {}); stop it, or give this one another --db",
            db.display(),
            path.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(LeagueError::Internal(format!(
            "cannot lock {}: {e}",
            path.display()
        ))),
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

/// The task behind one `WatchReplacements` stream.
struct Watcher {
    svc: LeagueService,
    run_id: String,
    /// Highest sequence sent (or the subscriber's `after_sequence`).
    last: u64,
    tx: mpsc::Sender<Result<v1::ReplacementEvent, Status>>,
    closing: watch::Receiver<bool>,
    /// `spac_league_watchers` counts this stream while it is open.
    _open: crate::metrics::WatcherGauge,
}

impl Watcher {
    async fn run(
        mut self,
        mut stored: Vec<ReplacementEvent>,
        mut live: broadcast::Receiver<ReplacementEvent>,
    ) {
        loop {
            for ev in stored.drain(..) {
                if ev.sequence > self.last {
                    let seq = ev.sequence;
                    if !self.send(ev).await {
                        return;
                    }
                    self.last = seq;
                }
            }
            // Live events until a gap or a lag, then catch up from the database again.
            loop {
                let got = tokio::select! {
                    biased;
                    _ = self.closing.wait_for(|c| *c) => return,
                    _ = self.tx.closed() => return,
                    got = live.recv() => got,
                };
                match got {
                    Ok(ev) if ev.run_id != self.run_id || ev.sequence <= self.last => {}
                    Ok(ev) if ev.sequence == self.last + 1 => {
                        let seq = ev.sequence;
                        if !self.send(ev).await {
                            return;
                        }
                        self.last = seq;
                    }
                    Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => break,
                    Err(broadcast::error::RecvError::Closed) => return,
                }
            }
            let (run_id, after) = (self.run_id.clone(), self.last);
            match self
                .svc
                .with_store(move |s| s.events_after(&run_id, after))
                .await
            {
                Ok(evs) => stored = evs,
                Err(e) => {
                    let _ = self.tx.send(Err(e.into())).await;
                    return;
                }
            }
        }
    }

    /// Sends one event; false when the subscriber left or the league is closing.
    async fn send(&mut self, ev: ReplacementEvent) -> bool {
        tokio::select! {
            biased;
            _ = self.closing.wait_for(|c| *c) => false,
            sent = self.tx.send(Ok(ev.into())) => sent.is_ok(),
        }
    }
}
