//! In-process fakes of the learner and the league, served by real tonic servers on
//! `127.0.0.1:0`, and snapshot helpers.

#![allow(clippy::unwrap_used, dead_code, unreachable_pub)]

use std::collections::HashSet;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use spac_core::Transitions;
use spac_core::{PolicyVersion, Side};
use spac_env::GameKind;
use spac_model::{Algo, AlgoConfig};
use spac_proto::v1::league_server::{League, LeagueServer};
use spac_proto::v1::learner_server::{Learner, LearnerServer};
use spac_proto::v1::{self, BatchAck, TransitionBatch};
use spac_proto::{side_from_wire, snapshot_to_wire};
use tokio::net::TcpListener;
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

/// The run every test uses.
pub const RUN: &str = "run-1";

/// `side`'s actor of a fresh `algo` trainer seeded `seed`, labelled `version`, as a message.
pub fn wire_snapshot(
    algo: Algo,
    game: GameKind,
    seed: u64,
    side: Side,
    version: u64,
) -> v1::PolicySnapshot {
    let spec = game.spec();
    let mut cfg = AlgoConfig::default();
    cfg.ddpg.replay_capacity = 1_000;
    let trainer = spac_model::new_trainer(algo, &spec, &cfg, seed).unwrap();
    let snap = trainer.snapshot(side, PolicyVersion(version)).unwrap();
    snapshot_to_wire(RUN, side, &snap, 0, 100 * version).unwrap()
}

/// Both sides' initial policies: side 0 version 1, side 1 version 2.
pub fn initial(algo: Algo) -> [v1::PolicySnapshot; 2] {
    [
        wire_snapshot(algo, GameKind::Push, 1, Side::Zero, 1),
        wire_snapshot(algo, GameKind::Push, 1, Side::One, 2),
    ]
}

/// What the fake learner has seen.
#[derive(Debug, Default)]
pub struct Seen {
    /// Decoded batches, each (worker, sequence) once, in arrival order.
    pub batches: Vec<Transitions>,
    /// (worker, sequence) pairs ingested.
    pub keys: HashSet<(String, u64)>,
    /// Batches received again after being ingested.
    pub duplicates: u64,
    /// Batches that failed to decode.
    pub invalid: u64,
    /// Transition streams opened.
    pub streams: u64,
}

/// A learner that serves fixed status and policies and records every batch.
#[derive(Clone)]
pub struct FakeLearner {
    /// Game named in the status.
    pub game: String,
    /// Steps required per batch (0: any).
    pub segment_steps: u32,
    /// Whether the status says stochastic.
    pub stochastic: bool,
    /// The first stream fails (UNAVAILABLE) right after ingesting this many batches, without
    /// acknowledging the last one.
    pub fail_after: Option<usize>,
    /// Recorded traffic.
    pub seen: Arc<Mutex<Seen>>,
    /// Current policy of each side.
    pub current: Arc<Mutex<[v1::PolicySnapshot; 2]>>,
    /// Live policy pushes.
    pub pushes: broadcast::Sender<v1::PolicySnapshot>,
}

impl FakeLearner {
    /// A push learner with `policies`.
    pub fn new(policies: [v1::PolicySnapshot; 2]) -> FakeLearner {
        FakeLearner {
            game: "push".into(),
            segment_steps: 0,
            stochastic: false,
            fail_after: None,
            seen: Arc::default(),
            current: Arc::new(Mutex::new(policies)),
            pushes: broadcast::channel(16).0,
        }
    }

    /// Publishes `m` as its side's current policy.
    pub fn publish(&self, m: v1::PolicySnapshot) {
        let side = side_from_wire(m.side).unwrap().index();
        self.current.lock().unwrap()[side] = m.clone();
        let _ = self.pushes.send(m);
    }

    /// Sends `m` on the watch streams without making it current (e.g. a corrupt one).
    pub fn push_raw(&self, m: v1::PolicySnapshot) {
        let _ = self.pushes.send(m);
    }

    /// Batches recorded, sorted by sequence.
    pub fn batches(&self) -> Vec<Transitions> {
        let mut b = self.seen.lock().unwrap().batches.clone();
        b.sort_by_key(|t| t.sequence);
        b
    }

    /// Number of batches recorded.
    pub fn count(&self) -> usize {
        self.seen.lock().unwrap().batches.len()
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[tonic::async_trait]
impl Learner for FakeLearner {
    type StreamTransitionsStream = ReceiverStream<Result<BatchAck, Status>>;
    type WatchPoliciesStream = ReceiverStream<Result<v1::PolicySnapshot, Status>>;

    async fn stream_transitions(
        &self,
        req: Request<Streaming<TransitionBatch>>,
    ) -> Result<Response<Self::StreamTransitionsStream>, Status> {
        let mut inbound = req.into_inner();
        let (tx, rx) = mpsc::channel(16);
        let seen = self.seen.clone();
        let stream_no = {
            let mut s = seen.lock().unwrap();
            s.streams += 1;
            s.streams
        };
        let fail_after = if stream_no == 1 {
            self.fail_after
        } else {
            None
        };
        tokio::spawn(async move {
            let mut here = 0;
            while let Ok(Some(m)) = inbound.message().await {
                let mut ack = BatchAck {
                    sequence: m.sequence,
                    accepted: true,
                    ..BatchAck::default()
                };
                match Transitions::try_from(&m) {
                    Ok(t) => {
                        let mut s = seen.lock().unwrap();
                        if s.keys.insert((t.worker_id.clone(), t.sequence)) {
                            s.batches.push(t);
                        } else {
                            s.duplicates += 1;
                            ack.duplicate = true;
                        }
                    }
                    Err(e) => {
                        seen.lock().unwrap().invalid += 1;
                        ack.accepted = false;
                        ack.code = tonic::Code::InvalidArgument as i32;
                        ack.message = e.to_string();
                    }
                }
                here += 1;
                if fail_after == Some(here) {
                    let _ = tx
                        .send(Err(Status::unavailable("fake learner restarting")))
                        .await;
                    return;
                }
                if tx.send(Ok(ack)).await.is_err() {
                    return;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn push_transitions(
        &self,
        _req: Request<TransitionBatch>,
    ) -> Result<Response<BatchAck>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn watch_policies(
        &self,
        req: Request<v1::WatchPoliciesRequest>,
    ) -> Result<Response<Self::WatchPoliciesStream>, Status> {
        let after = req.into_inner().after_version;
        // Subscribe before reading the current ones, so nothing published meanwhile is missed.
        let mut live = self.pushes.subscribe();
        let current = self.current.lock().unwrap().clone();
        let (tx, rx) = mpsc::channel(16);
        tokio::spawn(async move {
            for m in current.into_iter().filter(|m| m.version > after) {
                if tx.send(Ok(m)).await.is_err() {
                    return;
                }
            }
            loop {
                match live.recv().await {
                    Ok(m) if m.version > after => {
                        if tx.send(Ok(m)).await.is_err() {
                            return;
                        }
                    }
                    Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => {}
                    Err(broadcast::error::RecvError::Closed) => return,
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn get_policy(
        &self,
        req: Request<v1::LearnerPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        let side = side_from_wire(req.into_inner().side)
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        Ok(Response::new(
            self.current.lock().unwrap()[side.index()].clone(),
        ))
    }

    async fn status(
        &self,
        req: Request<v1::LearnerStatusRequest>,
    ) -> Result<Response<v1::LearnerStatus>, Status> {
        let current = self.current.lock().unwrap().clone();
        Ok(Response::new(v1::LearnerStatus {
            run_id: req.into_inner().run_id,
            game: self.game.clone(),
            algo: if self.stochastic {
                "spac-ppo"
            } else {
                "spac-ddpg"
            }
            .into(),
            policy_versions: current.iter().map(|m| m.version).collect(),
            segment_steps: self.segment_steps,
            stochastic: self.stochastic,
            ..v1::LearnerStatus::default()
        }))
    }
}

/// A league that records every result.
#[derive(Clone, Default)]
pub struct FakeLeague {
    /// Results in arrival order.
    pub results: Arc<Mutex<Vec<v1::ReportResultRequest>>>,
    /// Answers to give, one per call, before recording results (a full disk's UNAVAILABLE, a
    /// not yet announced version's FAILED_PRECONDITION...).
    pub refuse: Arc<Mutex<std::collections::VecDeque<tonic::Code>>>,
    /// Report calls refused so far.
    pub refused: Arc<Mutex<Vec<u64>>>,
    /// Opponent assignments handed out in turn, cycling (None: AssignOpponents is
    /// UNIMPLEMENTED, as in a league without pools).
    pub assignments: Arc<Mutex<Option<Vec<v1::OpponentAssignment>>>>,
    /// Assignments handed out so far.
    pub assigned: Arc<Mutex<usize>>,
    /// Snapshots GetPolicy serves by version.
    pub snapshots: Arc<Mutex<std::collections::HashMap<u64, v1::PolicySnapshot>>>,
    /// Rating games to hand out once (None: ClaimRatingGames is UNIMPLEMENTED, as in a league
    /// without a gate).
    pub rating_games: Arc<Mutex<Option<Vec<v1::RatingGame>>>>,
    /// Rating games reported, in arrival order.
    pub rated: Arc<Mutex<Vec<v1::RatingGame>>>,
}

#[tonic::async_trait]
impl League for FakeLeague {
    type WatchReplacementsStream = BoxStream<v1::ReplacementEvent>;

    async fn register_run(
        &self,
        _r: Request<v1::RegisterRunRequest>,
    ) -> Result<Response<v1::RegisterRunResponse>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn assign_opponents(
        &self,
        r: Request<v1::AssignOpponentsRequest>,
    ) -> Result<Response<v1::AssignOpponentsResponse>, Status> {
        let cycle = self.assignments.lock().unwrap().clone();
        let Some(cycle) = cycle else {
            return Err(Status::unimplemented("fake"));
        };
        let mut n = self.assigned.lock().unwrap();
        let assignments = (0..r.get_ref().count as usize)
            .map(|i| cycle[(*n + i) % cycle.len()])
            .collect();
        *n += r.get_ref().count as usize;
        Ok(Response::new(v1::AssignOpponentsResponse { assignments }))
    }

    async fn report_result(
        &self,
        r: Request<v1::ReportResultRequest>,
    ) -> Result<Response<v1::ReportResultResponse>, Status> {
        let code = self.refuse.lock().unwrap().pop_front();
        if let Some(code) = code {
            self.refused.lock().unwrap().push(r.get_ref().report_id);
            return Err(Status::new(code, "scripted refusal"));
        }
        let mut results = self.results.lock().unwrap();
        results.push(r.into_inner());
        Ok(Response::new(v1::ReportResultResponse {
            episodes: results.len() as u64,
            ..Default::default()
        }))
    }

    /// One scripted answer per call, as for `report_result`: UNAVAILABLE fails the whole call
    /// (nothing recorded, as a failed commit), any other code refuses the call's first result;
    /// the rest are recorded.
    async fn report_results(
        &self,
        r: Request<v1::ReportResultsRequest>,
    ) -> Result<Response<v1::ReportResultsResponse>, Status> {
        use v1::report_outcome::Outcome;
        let items = r.into_inner().results;
        let code = self.refuse.lock().unwrap().pop_front();
        if let (Some(tonic::Code::Unavailable), Some(first)) = (code, items.first()) {
            self.refused.lock().unwrap().push(first.report_id);
            return Err(Status::unavailable("scripted refusal"));
        }
        let mut outcomes = Vec::new();
        let mut results = self.results.lock().unwrap();
        for (i, item) in items.into_iter().enumerate() {
            let outcome = match code.filter(|_| i == 0) {
                Some(c) => {
                    self.refused.lock().unwrap().push(item.report_id);
                    Outcome::Refused(v1::Refusal {
                        code: c as i32,
                        message: "scripted refusal".into(),
                    })
                }
                None => {
                    results.push(item);
                    Outcome::Recorded(v1::ReportResultResponse {
                        episodes: results.len() as u64,
                        ..Default::default()
                    })
                }
            };
            outcomes.push(v1::ReportOutcome {
                outcome: Some(outcome),
            });
        }
        Ok(Response::new(v1::ReportResultsResponse { outcomes }))
    }

    async fn watch_replacements(
        &self,
        _r: Request<v1::WatchReplacementsRequest>,
    ) -> Result<Response<Self::WatchReplacementsStream>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn standings(
        &self,
        _r: Request<v1::StandingsRequest>,
    ) -> Result<Response<v1::StandingsResponse>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn crosstable(
        &self,
        _r: Request<v1::CrosstableRequest>,
    ) -> Result<Response<v1::CrosstableResponse>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn publish_policy(
        &self,
        _r: Request<v1::PublishPolicyRequest>,
    ) -> Result<Response<v1::PublishPolicyResponse>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn get_policy(
        &self,
        r: Request<v1::GetPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        match r.into_inner().which {
            Some(v1::get_policy_request::Which::Version(v)) => self
                .snapshots
                .lock()
                .unwrap()
                .get(&v)
                .cloned()
                .map(Response::new)
                .ok_or_else(|| Status::not_found(format!("no snapshot v{v}"))),
            _ => Err(Status::unimplemented("fake")),
        }
    }

    async fn list_runs(
        &self,
        _r: Request<v1::ListRunsRequest>,
    ) -> Result<Response<v1::ListRunsResponse>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn claim_rating_games(
        &self,
        _r: Request<v1::ClaimRatingGamesRequest>,
    ) -> Result<Response<v1::ClaimRatingGamesResponse>, Status> {
        let mut games = self.rating_games.lock().unwrap();
        let Some(games) = games.as_mut() else {
            return Err(Status::unimplemented("fake"));
        };
        Ok(Response::new(v1::ClaimRatingGamesResponse {
            games: std::mem::take(games),
            lease_ms: 30_000,
            retry_after_ms: 50,
        }))
    }

    async fn report_rating_games(
        &self,
        r: Request<v1::ReportRatingGamesRequest>,
    ) -> Result<Response<v1::ReportRatingGamesResponse>, Status> {
        let games = r.into_inner().games;
        let n = games.len() as u32;
        self.rated.lock().unwrap().extend(games);
        Ok(Response::new(v1::ReportRatingGamesResponse {
            recorded: n,
            ..Default::default()
        }))
    }

    async fn report_ratings(
        &self,
        _r: Request<v1::ReportRatingsRequest>,
    ) -> Result<Response<v1::ReportRatingsResponse>, Status> {
        Err(Status::unimplemented("fake"))
    }

    async fn announce_versions(
        &self,
        _r: Request<v1::AnnounceVersionsRequest>,
    ) -> Result<Response<v1::AnnounceVersionsResponse>, Status> {
        Err(Status::unimplemented("fake"))
    }
}

/// A served fake; dropping it stops the server.
pub struct Served {
    /// `host:port`.
    pub addr: SocketAddr,
    _stop: oneshot::Sender<()>,
}

/// Serves `router`'s services on `127.0.0.1:0`.
async fn serve(router: tonic::transport::server::Router) -> Served {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let incoming = spac_rpc::incoming(listener, &spac_rpc::NetConfig::default());
    let (stop, stopped) = oneshot::channel::<()>();
    tokio::spawn(router.serve_with_incoming_shutdown(incoming, async {
        let _ = stopped.await;
    }));
    Served { addr, _stop: stop }
}

/// Serves `fake` as a learner.
pub async fn serve_learner(fake: FakeLearner) -> Served {
    serve(tonic::transport::Server::builder().add_service(LearnerServer::new(fake))).await
}

/// Serves `fake` as a league.
pub async fn serve_league(fake: FakeLeague) -> Served {
    serve(tonic::transport::Server::builder().add_service(LeagueServer::new(fake))).await
}

/// Waits until `cond` holds, failing after `limit`.
pub async fn wait_for(what: &str, limit: Duration, mut cond: impl FnMut() -> bool) {
    let deadline = tokio::time::Instant::now() + limit;
    while !cond() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}
