//! Helpers shared by the league's integration tests: a real server on 127.0.0.1:0 with a
//! oneshot shutdown, and request builders.
#![allow(dead_code, unreachable_pub, missing_docs, clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use spac_core::{PolicyKind, PolicySnapshot, PolicyVersion, Side};
use spac_league::{LeagueConfig, LeagueError};
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::Channel;
use tokio::net::TcpListener;
use tokio::sync::oneshot;

pub const WAIT: Duration = Duration::from_secs(5);

pub struct Server {
    pub addr: String,
    stop: oneshot::Sender<()>,
    handle: tokio::task::JoinHandle<Result<(), LeagueError>>,
}

impl Server {
    pub async fn stop(self) {
        self.stop.send(()).unwrap();
        tokio::time::timeout(WAIT, self.handle)
            .await
            .expect("the league stops even with open streams")
            .unwrap()
            .unwrap();
    }
}

pub async fn start_on(addr: &str, cfg: LeagueConfig) -> Server {
    let listener = TcpListener::bind(addr).await.unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let (stop, rx) = oneshot::channel();
    let handle = tokio::spawn(spac_league::serve(listener, cfg, async {
        let _ = rx.await;
    }));
    Server { addr, stop, handle }
}

pub fn config(db: &Path) -> LeagueConfig {
    LeagueConfig {
        db: db.to_path_buf(),
        ..LeagueConfig::default()
    }
}

pub async fn start(db: &Path) -> Server {
    start_on("127.0.0.1:0", config(db)).await
}

pub async fn connect(addr: &str) -> LeagueClient<Channel> {
    LeagueClient::new(spac_rpc::connect(addr, &Default::default()).await.unwrap())
}

/// The RegisterRun request of the tests' pong runs (`pool`: the run's opponent pool, if any).
pub fn register_request(
    run: &str,
    window: u32,
    margin: f64,
    pool: Option<v1::OpponentPool>,
) -> v1::RegisterRunRequest {
    v1::RegisterRunRequest {
        run_id: run.into(),
        game: "pong".into(),
        algo: "spac".into(),
        rule: Some(v1::ReplacementRule {
            window,
            margin,
            enabled: true,
            min_workers: 1,
        }),
        bounds: None,
        // The tests' results name versions at will; `checks.rs` tests the announced ones.
        accept_unannounced_versions: true,
        pool,
        fixed_sides: false,
    }
}

pub async fn register(
    c: &mut LeagueClient<Channel>,
    run: &str,
    window: u32,
    margin: f64,
) -> v1::RegisterRunResponse {
    c.register_run(register_request(run, window, margin, None))
        .await
        .unwrap()
        .into_inner()
}

pub fn result(run: &str, id: u64, r0: f64, r1: f64, versions: [u64; 2]) -> v1::ReportResultRequest {
    v1::ReportResultRequest {
        run_id: run.into(),
        worker_id: "w0".into(),
        report_id: id,
        returns: vec![r0, r1],
        versions: versions.to_vec(),
        length: 100,
        events: Some(v1::GameEvents {
            hits: vec![3, 1],
            ..Default::default()
        }),
        opponent: None,
    }
}

pub async fn report(
    c: &mut LeagueClient<Channel>,
    m: v1::ReportResultRequest,
) -> v1::ReportResultResponse {
    c.report_result(m).await.unwrap().into_inner()
}

/// The default page of a run's standings.
pub async fn standings(c: &mut LeagueClient<Channel>, run: &str) -> v1::StandingsResponse {
    c.standings(v1::StandingsRequest {
        run_id: run.into(),
        ..Default::default()
    })
    .await
    .unwrap()
    .into_inner()
}

pub fn snapshot(run: &str, side: Side, version: u64, w: f32) -> v1::PolicySnapshot {
    let snap = PolicySnapshot {
        game: "pong".into(),
        kind: PolicyKind::Deterministic,
        activation: "relu".into(),
        sizes: vec![2, 1],
        layers: vec![(vec![w, 0.5], vec![0.0])],
        log_std: None,
        version: PolicyVersion(version),
    };
    spac_proto::snapshot_to_wire(run, side, &snap, 10, 1000).unwrap()
}

pub async fn publish(
    c: &mut LeagueClient<Channel>,
    s: v1::PolicySnapshot,
) -> Result<v1::PublishPolicyResponse, tonic::Status> {
    c.publish_policy(v1::PublishPolicyRequest { snapshot: Some(s) })
        .await
        .map(|r| r.into_inner())
}

pub async fn watch(
    c: &mut LeagueClient<Channel>,
    run: &str,
    after: u64,
) -> tonic::Streaming<v1::ReplacementEvent> {
    c.watch_replacements(v1::WatchReplacementsRequest {
        run_id: run.into(),
        after_sequence: after,
    })
    .await
    .unwrap()
    .into_inner()
}

pub async fn next(s: &mut tonic::Streaming<v1::ReplacementEvent>) -> v1::ReplacementEvent {
    tokio::time::timeout(WAIT, s.message())
        .await
        .unwrap()
        .unwrap()
        .unwrap()
}

/// Reports `n` results that side `winner` wins by 2 (window 2, margin 1: every second one
/// replaces); ids start at `first_id`.
pub async fn wins(c: &mut LeagueClient<Channel>, run: &str, first_id: u64, n: u64, winner: Side) {
    for id in first_id..first_id + n {
        let (r0, r1) = if winner == Side::Zero {
            (2.0, 0.0)
        } else {
            (0.0, 2.0)
        };
        report(c, result(run, id, r0, r1, [0, 1])).await;
    }
}

/// The gate's rating games: up to `max` claimed for `run`.
pub async fn claim_rating(
    c: &mut LeagueClient<Channel>,
    run: &str,
    max: u32,
) -> Vec<v1::RatingGame> {
    c.claim_rating_games(v1::ClaimRatingGamesRequest {
        run_id: run.into(),
        rater_id: "rater-test".into(),
        max_games: max,
    })
    .await
    .unwrap()
    .into_inner()
    .games
}

/// Reports `games` with A scoring `a_wins(game)` (a win +1 / −1, else a loss).
pub async fn report_rating(
    c: &mut LeagueClient<Channel>,
    run: &str,
    games: &[v1::RatingGame],
    a_wins: impl Fn(&v1::RatingGame) -> bool,
) -> v1::ReportRatingGamesResponse {
    let games = games
        .iter()
        .map(|g| {
            let (ra, rb) = if a_wins(g) { (1.0, -1.0) } else { (-1.0, 1.0) };
            v1::RatingGame {
                return_a: ra,
                return_b: rb,
                ..*g
            }
        })
        .collect();
    c.report_rating_games(v1::ReportRatingGamesRequest {
        run_id: run.into(),
        rater_id: "rater-test".into(),
        games,
    })
    .await
    .unwrap()
    .into_inner()
}

/// Claims and reports rating games until the league has nothing more for the current challenge.
pub async fn play_out(
    c: &mut LeagueClient<Channel>,
    run: &str,
    a_wins: impl Fn(&v1::RatingGame) -> bool + Copy,
) -> Vec<v1::RatingGame> {
    let mut all = Vec::new();
    for _ in 0..20 {
        let games = claim_rating(c, run, 1024).await;
        if games.is_empty() {
            break;
        }
        report_rating(c, run, &games, a_wins).await;
        all.extend(games);
    }
    all
}
