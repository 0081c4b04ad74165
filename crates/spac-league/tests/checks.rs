//! Refused input and the standard services: status codes, health, reflection, config.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::*;
use spac_core::Side;
use spac_league::LeagueConfig;
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::Channel;
use tonic::Code;

fn code<T: std::fmt::Debug>(r: Result<tonic::Response<T>, tonic::Status>) -> Code {
    r.unwrap_err().code()
}

#[tokio::test]
async fn bad_input_is_refused_with_the_right_code() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = LeagueConfig {
        max_snapshot_bytes: 4096,
        ..config(&dir.path().join("league.db"))
    };
    let server = start_on("127.0.0.1:0", cfg).await;
    let mut c = connect(&server.addr).await;
    let e = c.report_result(result("ghost", 1, 1.0, 0.0, [0, 1])).await;
    assert_eq!(code(e), Code::NotFound);
    register(&mut c, "r", 2, 1.0).await;
    let e = c.report_result(result("r", 1, f64::NAN, 0.0, [0, 1])).await;
    assert_eq!(code(e), Code::InvalidArgument);
    let mut one_version = result("r", 2, 1.0, 0.0, [0, 1]);
    one_version.versions.pop();
    assert_eq!(
        code(c.report_result(one_version).await),
        Code::InvalidArgument
    );
    let reg = |run: &str, game: &str, window: u32| v1::RegisterRunRequest {
        run_id: run.into(),
        game: game.into(),
        algo: "spac".into(),
        rule: Some(v1::ReplacementRule {
            window,
            margin: 1.0,
            enabled: true,
            min_workers: 1,
        }),
        ..Default::default()
    };
    assert_eq!(
        code(c.register_run(reg("r", "pong", 3)).await),
        Code::FailedPrecondition
    );
    assert_eq!(
        code(c.register_run(reg("r", "push", 2)).await),
        Code::FailedPrecondition
    );
    assert_eq!(
        code(c.register_run(reg("", "pong", 2)).await),
        Code::InvalidArgument
    );
    assert_eq!(
        code(c.register_run(reg("new", "pong", 0)).await),
        Code::InvalidArgument
    );

    let mut corrupt = snapshot("r", Side::Zero, 0, 0.1);
    let mut bytes = corrupt.safetensors.to_vec();
    bytes.truncate(bytes.len() / 2);
    corrupt.safetensors = bytes.into();
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(corrupt)
            })
            .await
        ),
        Code::InvalidArgument
    );
    let mut lying = snapshot("r", Side::Zero, 0, 0.1);
    lying.content_hash = "0".repeat(64);
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(lying)
            })
            .await
        ),
        Code::InvalidArgument
    );
    let mut big = snapshot("r", Side::Zero, 0, 0.1);
    big.safetensors = vec![0u8; 5000].into();
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(big)
            })
            .await
        ),
        Code::ResourceExhausted
    );
    assert_eq!(
        code(
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(snapshot("ghost", Side::Zero, 0, 0.1))
            })
            .await
        ),
        Code::NotFound
    );
    publish(&mut c, snapshot("r", Side::Zero, 0, 0.1))
        .await
        .unwrap();
    let other = publish(&mut c, snapshot("r", Side::Zero, 0, 0.9))
        .await
        .unwrap_err();
    assert_eq!(other.code(), Code::AlreadyExists);
    let none = c
        .get_policy(v1::GetPolicyRequest {
            run_id: "r".into(),
            which: Some(v1::get_policy_request::Which::LatestOf(1)),
        })
        .await;
    assert_eq!(code(none), Code::NotFound);
    server.stop().await;
}

#[tokio::test]
async fn health_is_serving_and_reflection_lists_the_league() {
    use tonic_health::pb::health_client::HealthClient;
    use tonic_health::pb::{HealthCheckRequest, health_check_response::ServingStatus};
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let channel = spac_rpc::connect(&server.addr, &Default::default())
        .await
        .unwrap();
    let mut health = HealthClient::new(channel.clone());
    for service in ["", "spac.v1.League"] {
        let r = health
            .check(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.status, ServingStatus::Serving as i32, "{service:?}");
    }
    let mut reflection = ServerReflectionClient::new(channel);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies = reflection
        .server_reflection_info(tokio_stream::iter([req]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("not a service list: {reply:?}");
    };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"spac.v1.League"), "{names:?}");
    server.stop().await;
}

#[test]
fn config_reads_from_toml_with_defaults() {
    let cfg: LeagueConfig = toml::from_str("db = \"x.db\"\nelo_k = 32.0\n").unwrap();
    assert_eq!(cfg.db, Path::new("x.db"));
    assert_eq!(cfg.elo_k, 32.0);
    assert_eq!(cfg.net, spac_rpc::NetConfig::default());
    assert!(toml::from_str::<LeagueConfig>("dbb = 1").is_err());
}

/// A strict run, as a learner registers it: pong's bounds, versions checked, `min_workers`.
async fn strict_run(c: &mut LeagueClient<Channel>, run: &str, window: u32, min_workers: u32) {
    c.register_run(v1::RegisterRunRequest {
        run_id: run.into(),
        game: "pong".into(),
        algo: "spac".into(),
        rule: Some(v1::ReplacementRule {
            window,
            margin: 1.0,
            enabled: true,
            min_workers,
        }),
        // Pong's (`GameSpec::return_bounds`): one point and one hit reward a step at most.
        bounds: Some(v1::ResultBounds {
            min_return: -200.0,
            max_return: 220.0,
            max_length: 200,
        }),
        accept_unannounced_versions: false,
        pool: None,
        fixed_sides: false,
    })
    .await
    .unwrap();
}

async fn announce(c: &mut LeagueClient<Channel>, run: &str, versions: &[(u64, v1::Side)]) -> u32 {
    c.announce_versions(v1::AnnounceVersionsRequest {
        run_id: run.into(),
        versions: versions
            .iter()
            .map(|&(version, side)| v1::AnnouncedVersion {
                version,
                side: side as i32,
            })
            .collect(),
    })
    .await
    .unwrap()
    .into_inner()
    .added
}

/// Issue 14 item 2: results must name announced versions of their sides and stay within the
/// game's bounds; refusals are counted per worker and by reason.
#[tokio::test]
async fn results_name_announced_versions_within_the_game_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("l.db")).await;
    let mut c = connect(&server.addr).await;
    strict_run(&mut c, "r", 4, 1).await;
    // Nothing announced yet: a fresh run takes no result at all (the attack of reports naming
    // versions 1 and 2 that nobody published).
    let e = c
        .report_result(result("r", 1, 1.0, 0.0, [1, 2]))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(e.message().contains("never announced"), "{}", e.message());
    assert_eq!(
        announce(&mut c, "r", &[(1, v1::Side::Zero), (2, v1::Side::One)]).await,
        2
    );
    // Idempotent; the other side's claim on a version is refused.
    assert_eq!(announce(&mut c, "r", &[(1, v1::Side::Zero)]).await, 0);
    let e = c
        .announce_versions(v1::AnnounceVersionsRequest {
            run_id: "r".into(),
            versions: vec![v1::AnnouncedVersion {
                version: 1,
                side: v1::Side::One as i32,
            }],
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::AlreadyExists, "{e:?}");
    assert_eq!(
        report(&mut c, result("r", 2, 1.0, 0.0, [1, 2]))
            .await
            .episodes,
        1
    );
    // Sides swapped, a huge version, an unannounced one: refused, nothing recorded.
    for (id, versions) in [(3, [2, 1]), (4, [i64::MAX as u64, 2]), (5, [1, 9])] {
        let e = c
            .report_result(result("r", id, 1.0, 0.0, versions))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition, "{versions:?}: {e:?}");
    }
    // Pong's bounds: at most one point and one hit per step.
    let e = c
        .report_result(result("r", 6, 1e9, -1e9, [1, 2]))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(
        e.message().contains("outside the game's bounds"),
        "{}",
        e.message()
    );
    let mut long = result("r", 7, 1.0, 0.0, [1, 2]);
    long.length = 10_000;
    assert_eq!(code(c.report_result(long).await), Code::InvalidArgument);
    let mut other = result("r", 8, f64::INFINITY, 0.0, [1, 2]);
    other.worker_id = "w-other".into();
    assert_eq!(code(c.report_result(other).await), Code::InvalidArgument);
    let st = standings(&mut c, "r").await;
    assert_eq!(st.episodes, 1);
    assert_eq!(st.refused_reports, 7);
    assert_eq!(st.refused_by_worker.len(), 2);
    assert_eq!(
        (
            st.refused_by_worker[0].worker_id.as_str(),
            st.refused_by_worker[0].count
        ),
        ("w0", 6)
    );
    assert!(
        st.refused_by_worker[0]
            .last_reason
            .starts_with("out_of_bounds"),
        "{:?}",
        st.refused_by_worker[0]
    );
    assert!(st.refused_by_worker[1].last_reason.starts_with("malformed"));
    // A published snapshot announces its version too.
    publish(&mut c, snapshot("r", Side::Zero, 3, 0.5))
        .await
        .unwrap();
    assert_eq!(
        report(&mut c, result("r", 9, 1.0, 0.0, [3, 2]))
            .await
            .episodes,
        2
    );
    // The counts are in the metrics too (this process's recorder is not installed in a test,
    // so only the Standings figures are checked here; tests/observe.rs scrapes a server).
    server.stop().await;
}

/// A replacement needs results from `min_workers` distinct workers in its window when that
/// many are active: one worker among several cannot force one alone.
#[tokio::test]
async fn one_worker_among_several_cannot_force_a_replacement() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("l.db")).await;
    let mut c = connect(&server.addr).await;
    strict_run(&mut c, "r", 4, 2).await;
    announce(&mut c, "r", &[(1, v1::Side::Zero), (2, v1::Side::One)]).await;
    let from = |worker: &str, id: u64, r0: f64| {
        let mut m = result("r", id, r0, 0.0, [1, 2]);
        m.worker_id = worker.into();
        m
    };
    // Two workers are active; the liar fills the window with big wins for side 0, the honest
    // worker's results show a draw.
    let mut id = 0;
    for round in 0..6 {
        id += 1;
        report(&mut c, from("honest", id, 0.0)).await;
        for _ in 0..(1 + round % 3) {
            id += 1;
            let r = report(&mut c, from("liar", id, 50.0)).await;
            assert!(
                r.replacement.is_none(),
                "report {id} replaced on one worker's word"
            );
        }
    }
    // The honest worker's results show side 0 ahead too: now it replaces.
    id += 1;
    let r = report(&mut c, from("honest", id, 3.0)).await;
    let ev = r.replacement.expect("both workers' results call for it");
    assert_eq!(ev.winner, v1::Side::Zero as i32);
    // Alone, a worker's results replace (nobody else is active to vouch).
    strict_run(&mut c, "solo", 4, 2).await;
    announce(&mut c, "solo", &[(11, v1::Side::Zero), (12, v1::Side::One)]).await;
    let mut replaced = false;
    for id in 1..=4 {
        let mut m = result("solo", id, 5.0, 0.0, [11, 12]);
        m.worker_id = "only".into();
        replaced |= report(&mut c, m).await.replacement.is_some();
    }
    assert!(replaced);
    server.stop().await;
}

/// Issue 14 item 4: stored snapshots are pruned to the retention policy (the last K per side,
/// one per block of versions, the champions, every replacement's winner); result rows beyond
/// the kept ones are folded into totals, and the counts survive a restart.
#[tokio::test]
async fn snapshots_and_results_stay_bounded_and_counts_survive() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("l.db");
    let cfg = || LeagueConfig {
        retention: spac_league::Retention {
            snapshots_last: 3,
            snapshots_every: 10,
            snapshots_top: 1,
            result_rows: 100,
            result_min_age_s: 0,
        },
        ..config(&db)
    };
    let server = start_on("127.0.0.1:0", cfg()).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 10, 1e6).await;
    for v in 1..=40u64 {
        let side = if v % 2 == 1 { Side::Zero } else { Side::One };
        publish(&mut c, snapshot("r", side, v, v as f32))
            .await
            .unwrap();
    }
    let versions = |c: &mut LeagueClient<Channel>| {
        let mut c = c.clone();
        async move {
            let mut v: Vec<u64> = Vec::new();
            for version in 1..=40u64 {
                let got = c
                    .get_policy(v1::GetPolicyRequest {
                        run_id: "r".into(),
                        which: Some(v1::get_policy_request::Which::Version(version)),
                    })
                    .await;
                if got.is_ok() {
                    v.push(version);
                }
            }
            v
        }
    };
    // Odd versions are side 0's, even ones side 1's. Kept: the last 3 per side (35..=40) and
    // the oldest of each side in each block of 10 versions (1, 2; 10, 11; 20, 21; 30, 31);
    // no ratings or replacements yet.
    assert_eq!(
        versions(&mut c).await,
        vec![1, 2, 10, 11, 20, 21, 30, 31, 35, 36, 37, 38, 39, 40]
    );
    // 1,234 results: all but the newest 100 + a batch are folded into totals.
    for id in 1..=1234u64 {
        let (r0, r1) = match id % 3 {
            0 => (1.0, 0.0),
            1 => (0.0, 1.0),
            _ => (0.5, 0.5),
        };
        report(&mut c, result("r", id, r0, r1, [37, 38])).await;
    }
    let st = standings(&mut c, "r").await;
    assert_eq!(st.episodes, 1234);
    assert_eq!((st.side_wins.clone(), st.draws), (vec![411, 412], 411));
    assert_eq!(st.stored_snapshots, 14);
    assert_eq!((st.total_ratings, st.ratings.len()), (2, 2));
    let stored = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            stored_only: true,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(stored.total_ratings, 2);
    assert!(stored.ratings.iter().all(|r| !r.content_hash.is_empty()));
    // Self-play results rate versions, but only the gate's rating games crown a champion.
    assert_eq!(stored.champion, None);
    server.stop().await;
    let conn = rusqlite::Connection::open(&db).unwrap();
    let rows: i64 = conn
        .query_row("SELECT COUNT(*) FROM results", [], |r| r.get(0))
        .unwrap();
    let (folded, wins0): (i64, i64) = conn
        .query_row(
            "SELECT SUM(episodes), SUM(wins0) FROM result_totals",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert!((100..=210).contains(&rows), "{rows} result rows kept");
    assert_eq!(rows + folded, 1234);
    assert!(wins0 > 0);
    drop(conn);
    // Restarted: the same counts, the episode numbering goes on.
    let server = start_on("127.0.0.1:0", cfg()).await;
    let mut c = connect(&server.addr).await;
    let st = standings(&mut c, "r").await;
    assert_eq!(st.episodes, 1234);
    assert_eq!((st.side_wins.clone(), st.draws), (vec![411, 412], 411));
    assert_eq!(
        report(&mut c, result("r", 5000, 1.0, 0.0, [37, 38]))
            .await
            .episodes,
        1235
    );
    // A recent retry is still a duplicate.
    assert!(
        report(&mut c, result("r", 1234, 1.0, 0.0, [37, 38]))
            .await
            .duplicate
    );
    server.stop().await;
}
