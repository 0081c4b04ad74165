//! The league served for real on 127.0.0.1:0, in-process: replacements, streams, duplicates,
//! standings, restarts.
#![allow(clippy::unwrap_used)]

mod common;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::*;
use spac_core::{PolicyVersion, Side};
use spac_league::client;
use spac_proto::v1;
use tonic::Code;

#[tokio::test]
async fn a_replacement_is_returned_and_streamed_to_live_subscribers() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    assert!(register(&mut c, "r", 4, 1.0).await.created);
    let published = publish(&mut c, snapshot("r", Side::Zero, 0, 0.1))
        .await
        .unwrap();
    let mut live = watch(&mut c, "r", 0).await;
    // Margins 2, 2, 0 and then 2: the window (4) fills with mean 1.5 >= 1 at the fourth.
    for (id, r0) in [(1, 2.0), (2, 2.0), (3, 0.0)] {
        let reply = report(&mut c, result("r", id, r0, 0.0, [0, 1])).await;
        assert_eq!((reply.duplicate, reply.episodes), (false, id));
        assert!(reply.replacement.is_none());
    }
    let reply = report(&mut c, result("r", 4, 2.0, 0.0, [0, 1])).await;
    let ev = reply.replacement.unwrap();
    assert_eq!(ev.sequence, 1);
    assert_eq!(
        (ev.winner, ev.loser),
        (v1::Side::Zero as i32, v1::Side::One as i32)
    );
    assert!((ev.margin - 1.5).abs() < 1e-6);
    assert_eq!((ev.episodes, ev.at_episode, ev.winner_version), (4, 4, 0));
    assert_eq!(ev.winner_hash, published.content_hash);
    assert_eq!(
        next(&mut live).await,
        ev,
        "the live subscriber gets the same event"
    );
    server.stop().await;
}

#[tokio::test]
async fn late_subscribers_catch_up_in_order_then_follow_live() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 2, 1.0).await;
    wins(&mut c, "r", 1, 6, Side::One).await;
    let mut all = watch(&mut c, "r", 0).await;
    let seqs: Vec<u64> = [
        next(&mut all).await,
        next(&mut all).await,
        next(&mut all).await,
    ]
    .iter()
    .map(|e| e.sequence)
    .collect();
    assert_eq!(seqs, [1, 2, 3]);
    let mut tail = watch(&mut c, "r", 2).await;
    let third = next(&mut tail).await;
    assert_eq!((third.sequence, third.at_episode), (3, 6));
    assert_eq!(third.winner, v1::Side::One as i32);
    // Both move on from catch-up to live without a gap or a repeat.
    wins(&mut c, "r", 7, 2, Side::Zero).await;
    assert_eq!(next(&mut all).await.sequence, 4);
    let fourth = next(&mut tail).await;
    assert_eq!((fourth.sequence, fourth.winner), (4, v1::Side::Zero as i32));
    // Another run's replacements are not mixed in, and an unknown run is refused.
    register(&mut c, "other", 2, 1.0).await;
    wins(&mut c, "other", 1, 2, Side::Zero).await;
    wins(&mut c, "r", 9, 2, Side::Zero).await;
    assert_eq!(next(&mut all).await.sequence, 5);
    let err = c
        .watch_replacements(v1::WatchReplacementsRequest {
            run_id: "nope".into(),
            after_sequence: 0,
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    server.stop().await;
}

#[tokio::test]
async fn a_repeated_report_is_acknowledged_but_not_applied_twice() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 2, 1.0).await;
    let first = report(&mut c, result("r", 1, 2.0, 0.0, [0, 1])).await;
    let again = report(&mut c, result("r", 1, 2.0, 0.0, [0, 1])).await;
    assert_eq!((first.duplicate, first.episodes), (false, 1));
    assert_eq!((again.duplicate, again.episodes), (true, 1));
    // The same report id from another worker is a different report.
    let mut other = result("r", 1, 2.0, 0.0, [0, 1]);
    other.worker_id = "w1".into();
    let trig = report(&mut c, other.clone()).await;
    assert_eq!(trig.episodes, 2);
    let ev = trig.replacement.unwrap();
    // A retry of the triggering report gets the same replacement back, and no second one.
    let retry = report(&mut c, other).await;
    assert!(retry.duplicate);
    assert_eq!(retry.replacement, Some(ev));
    let s = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(s.episodes, 2);
    assert_eq!(s.history.len(), 1);
    assert!(s.ratings.iter().all(|r| r.games == 2), "{:?}", s.ratings);
    server.stop().await;
}

#[tokio::test]
async fn standings_ratings_and_policies() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 3, 1.0).await;
    publish(&mut c, snapshot("r", Side::Zero, 0, 0.1))
        .await
        .unwrap();
    let one = publish(&mut c, snapshot("r", Side::One, 1, 0.2))
        .await
        .unwrap();
    // One win of side 0, K = 16, both at 1200: 1208 / 1192.
    report(&mut c, result("r", 1, 1.0, 0.0, [0, 1])).await;
    // A draw (equal returns).
    report(&mut c, result("r", 2, 0.5, 0.5, [0, 1])).await;
    let s = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(s.side_wins, [1, 0]);
    assert_eq!(s.draws, 1);
    assert_eq!(s.window_means, [0.75, 0.25]);
    assert_eq!(s.leader, v1::Side::Zero as i32);
    assert!((s.leader_margin - 0.5).abs() < 1e-9);
    let best = &s.ratings[0];
    assert_eq!(
        (best.side, best.version, best.wins, best.draws),
        (0, 0, 1, 1)
    );
    // The draw moves 1208 vs 1192 back a little: 16 * (0.5 - E(1208, 1192)).
    let e = 1.0 / (1.0 + 10f64.powf(-16.0 / 400.0));
    assert!(
        (best.elo - (1208.0 + 16.0 * (0.5 - e))).abs() < 1e-9,
        "{}",
        best.elo
    );
    // Self-play rates versions; only the gate's rating games crown a champion.
    assert_eq!(s.champion, None);
    let text = client::format_standings(&s);
    assert!(text.contains("champion: none yet"), "{text}");

    use v1::get_policy_request::Which;
    let get = |which| v1::GetPolicyRequest {
        run_id: "r".into(),
        which: Some(which),
    };
    let p = c
        .get_policy(get(Which::Version(1)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        (p.side, p.content_hash.as_str()),
        (1, one.content_hash.as_str())
    );
    assert_eq!(
        spac_proto::snapshot_from_wire(&p).unwrap().1.version,
        PolicyVersion(1)
    );
    let p = c
        .get_policy(get(Which::LatestOf(0)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(p.version, 0);
    let err = c.get_policy(get(Which::Champion(true))).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::NotFound);
    let err = c.get_policy(get(Which::Version(9))).await.unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    let again = publish(&mut c, snapshot("r", Side::One, 1, 0.2))
        .await
        .unwrap();
    assert!(again.duplicate);

    // Side 1 loses a replacement; its next version starts at the winner's rating.
    report(&mut c, result("r", 3, 3.0, 0.0, [0, 1])).await;
    let s = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(s.history.len(), 1);
    let winner_elo = s.ratings.iter().find(|r| r.side == 0).unwrap().elo;
    report(&mut c, result("r", 4, 0.0, 0.0, [0, 2])).await;
    let s = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let new = s.ratings.iter().find(|r| r.version == 2).unwrap();
    // Equal ratings drawing: nothing moves, so the new version sits exactly at the seed.
    assert!(
        (new.elo - winner_elo).abs() < 1e-9,
        "{} vs {winner_elo}",
        new.elo
    );
    let runs = c
        .list_runs(v1::ListRunsRequest {})
        .await
        .unwrap()
        .into_inner()
        .runs;
    assert_eq!(runs.len(), 1);
    assert_eq!((runs[0].episodes, runs[0].replacements), (4, 1));
    server.stop().await;
}

#[tokio::test]
async fn acknowledged_state_survives_a_restart_and_the_window_continues() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let addr = server.addr.clone();
    let mut c = connect(&addr).await;
    register(&mut c, "r", 4, 1.0).await;
    let snap = publish(&mut c, snapshot("r", Side::One, 3, 0.3))
        .await
        .unwrap();
    // A replacement (seq 1) and then half a window: 4 side-1 wins, then 2 more.
    for id in 1..=6 {
        report(&mut c, result("r", id, 0.0, 2.0, [0, 3])).await;
    }
    // A watcher that must follow across the restart.
    let seen = Arc::new(Mutex::new(Vec::new()));
    let sink = seen.clone();
    let watch_addr = addr.clone();
    let watcher = tokio::spawn(async move {
        client::watch(&watch_addr, "r", 0, &Default::default(), move |e| {
            sink.lock().unwrap().push(e.sequence);
        })
        .await
    });
    let before = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((before.episodes, before.history.len()), (6, 1));
    server.stop().await;

    let server = start_on(&addr, config(&db)).await;
    let mut c = connect(&server.addr).await;
    let again = register(&mut c, "r", 4, 1.0).await;
    assert_eq!((again.created, again.last_sequence), (false, 1));
    let after = c
        .standings(v1::StandingsRequest {
            run_id: "r".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        after, before,
        "results, ratings, history and window all restored"
    );
    let p = c
        .get_policy(v1::GetPolicyRequest {
            run_id: "r".into(),
            which: Some(v1::get_policy_request::Which::Version(3)),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(p.content_hash, snap.content_hash);
    // A retry of an acknowledged report is still a duplicate.
    assert!(
        report(&mut c, result("r", 6, 0.0, 2.0, [0, 3]))
            .await
            .duplicate
    );
    // Two more results complete the window begun before the restart: seq 2 at episode 8,
    // exactly as without a restart.
    assert!(
        report(&mut c, result("r", 7, 0.0, 2.0, [0, 3]))
            .await
            .replacement
            .is_none()
    );
    let ev = report(&mut c, result("r", 8, 0.0, 2.0, [0, 3]))
        .await
        .replacement
        .unwrap();
    assert_eq!((ev.sequence, ev.at_episode), (2, 8));
    assert_eq!(ev.winner_hash, snap.content_hash);
    let deadline = tokio::time::Instant::now() + WAIT;
    while seen.lock().unwrap().len() < 2 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "watcher saw {:?}",
            seen.lock().unwrap()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(
        *seen.lock().unwrap(),
        [1, 2],
        "no gap, no repeat across the restart"
    );
    watcher.abort();
    server.stop().await;
}

#[tokio::test]
async fn a_replacement_names_the_version_its_hash_belongs_to() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 2, 1.0).await;
    // Version 2 of side 0 is stored; the winning matches are played with version 6, which
    // the learner published to the workers but not to the league.
    let stored = publish(&mut c, snapshot("r", Side::Zero, 2, 0.1))
        .await
        .unwrap();
    report(&mut c, result("r", 1, 2.0, 0.0, [6, 7])).await;
    let ev = report(&mut c, result("r", 2, 2.0, 0.0, [6, 7]))
        .await
        .replacement
        .unwrap();
    assert_eq!(ev.winner_version, 6);
    assert_eq!(ev.winner_hash, stored.content_hash);
    assert_eq!(ev.winner_hash_version, 2, "the hash is v2's, not v6's");
    // The same from the store (a late watcher, read back by the query).
    let mut all = watch(&mut c, "r", 0).await;
    assert_eq!(next(&mut all).await, ev);
    let text = client::format_standings(
        &c.standings(v1::StandingsRequest {
            run_id: "r".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner(),
    );
    assert!(
        text.contains("v2 ") && text.contains("(v6 was not stored)"),
        "{text}"
    );
    server.stop().await;
}

#[tokio::test]
async fn standings_come_in_pages_with_totals() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 2, 1.0).await;
    // 100 reports, each with fresh versions (200 rated versions); side 0 wins them all, so a
    // replacement every two reports (50). Every 10th side-0 version is stored.
    for id in 1..=100u64 {
        let (v0, v1) = (2 * id, 2 * id + 1);
        if id % 10 == 0 {
            publish(&mut c, snapshot("r", Side::Zero, v0, id as f32))
                .await
                .unwrap();
        }
        report(&mut c, result("r", id, 2.0, 0.0, [v0, v1])).await;
    }
    let page = |max_ratings, ratings_offset, stored_only| v1::StandingsRequest {
        run_id: "r".into(),
        max_ratings,
        ratings_offset,
        stored_only,
        ..Default::default()
    };
    let s = c.standings(page(0, 0, false)).await.unwrap().into_inner();
    assert_eq!((s.ratings.len(), s.history.len()), (50, 20));
    assert_eq!((s.total_ratings, s.total_replacements), (200, 50));
    assert_eq!(s.next_ratings_offset, 50);
    // The last 20 replacements, in order.
    let seqs: Vec<u64> = s.history.iter().map(|e| e.sequence).collect();
    assert_eq!(seqs, (31..=50).collect::<Vec<_>>());
    // No rating games were played: no champion, however the self-play ratings rank.
    assert_eq!(s.champion, None);
    let stored = c.standings(page(1000, 0, true)).await.unwrap().into_inner();
    assert_eq!(stored.total_ratings, 10);
    assert!(stored.ratings.iter().all(|r| !r.content_hash.is_empty()));
    // Paging visits every rating once, best first.
    let mut seen = Vec::new();
    let mut offset = 0;
    loop {
        let p = c
            .standings(page(64, offset, false))
            .await
            .unwrap()
            .into_inner();
        seen.extend(p.ratings.iter().map(|r| (r.side, r.version)));
        if p.next_ratings_offset == 0 {
            break;
        }
        offset = p.next_ratings_offset;
    }
    let mut unique = seen.clone();
    unique.sort();
    unique.dedup();
    assert_eq!((seen.len(), unique.len()), (200, 200));
    // The default page stays small however long the run.
    let bytes = prost::Message::encoded_len(&s);
    eprintln!("default standings page: {bytes} bytes for 200 ratings and 50 replacements");
    assert!(bytes < 16_000, "{bytes}");
    server.stop().await;
}

#[tokio::test]
async fn the_database_file_is_readable_without_the_server_while_it_serves() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 100, 1.0).await;
    register(&mut c, "empty", 100, 1.0).await;
    for (id, r0) in [(1, 2.0), (2, -1.5), (3, 0.25)] {
        report(&mut c, result("r", id, r0, 0.5, [0, 1])).await;
    }
    // A retry is one row, not two.
    report(&mut c, result("r", 2, -1.5, 0.5, [0, 1])).await;
    let file = spac_league::LeagueFile::open(&db).unwrap();
    let rows = file.results("r").unwrap();
    assert_eq!(
        rows.iter()
            .map(|r| (r.episode, r.returns[0]))
            .collect::<Vec<_>>(),
        [(1, 2.0), (2, -1.5), (3, 0.25)]
    );
    let r = &rows[0];
    assert_eq!(
        (r.worker_id.as_str(), r.versions, r.length),
        ("w0", [0, 1], 100)
    );
    assert_eq!(r.events.as_ref().unwrap().hits, [3, 1]);
    assert!(r.unix_ms > 0);
    assert!(file.results("empty").unwrap().is_empty());
    assert!(matches!(
        file.results("nope"),
        Err(spac_league::LeagueError::UnknownRun(_))
    ));
    // Standings from the file are the server's.
    publish(&mut c, snapshot("r", Side::Zero, 0, 0.1))
        .await
        .unwrap();
    publish(&mut c, snapshot("r", Side::One, 1, 0.2))
        .await
        .unwrap();
    let req = v1::StandingsRequest {
        run_id: "r".into(),
        ..Default::default()
    };
    let served = standings(&mut c, "r").await;
    server.stop().await;
    let file = spac_league::LeagueFile::open(&db).unwrap();
    assert_eq!(file.standings(&req).unwrap(), served);
    assert_eq!(served.snapshot_ratings.len(), 2, "{served:?}");
    // A file from before the `published` table: its stored snapshots stand for themselves.
    rusqlite::Connection::open(&db)
        .unwrap()
        .execute_batch("DROP TABLE published;")
        .unwrap();
    let old = spac_league::LeagueFile::open(&db).unwrap();
    assert_eq!(
        old.standings(&req).unwrap().snapshot_ratings,
        served.snapshot_ratings
    );
}

/// `ReportResults`: every result gets its own outcome, in order: recorded, a retry
/// recognised as a duplicate (within the same call too), a malformed one refused with
/// INVALID_ARGUMENT without holding up the others; an oversized call is refused whole.
#[tokio::test]
async fn batched_reports_answer_each_result_and_record_each_once() {
    use v1::report_outcome::Outcome;
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 1000, 1e9).await;
    let mut nan = result("r", 3, 1.0, 0.0, [0, 1]);
    nan.returns[0] = f64::NAN;
    let batch = vec![
        result("r", 1, 1.0, 0.0, [0, 1]),
        result("r", 2, 0.0, 1.0, [0, 1]),
        nan,
        result("r", 1, 1.0, 0.0, [0, 1]),
        result("r", 4, 0.5, 0.5, [0, 1]),
    ];
    let out = c
        .report_results(v1::ReportResultsRequest { results: batch })
        .await
        .unwrap()
        .into_inner()
        .outcomes;
    let got: Vec<String> = out
        .iter()
        .map(|o| match o.outcome.as_ref().unwrap() {
            Outcome::Recorded(r) => format!("ok ep{} dup={}", r.episodes, r.duplicate),
            Outcome::Refused(r) => format!("refused {}", r.code),
        })
        .collect();
    assert_eq!(
        got,
        [
            "ok ep1 dup=false",
            "ok ep2 dup=false",
            format!("refused {}", Code::InvalidArgument as i32).as_str(),
            "ok ep2 dup=true",
            "ok ep3 dup=false",
        ]
    );
    let s = standings(&mut c, "r").await;
    assert_eq!(
        (s.episodes, s.side_wins.clone(), s.draws),
        (3, vec![1, 1], 1)
    );
    assert_eq!(s.refused_reports, 1);
    // Retrying the whole call records nothing new.
    let again = c
        .report_results(v1::ReportResultsRequest {
            results: vec![
                result("r", 1, 1.0, 0.0, [0, 1]),
                result("r", 4, 0.5, 0.5, [0, 1]),
            ],
        })
        .await
        .unwrap()
        .into_inner();
    assert!(again.outcomes.iter().all(|o| matches!(
        o.outcome,
        Some(Outcome::Recorded(v1::ReportResultResponse {
            duplicate: true,
            ..
        }))
    )));
    assert_eq!(standings(&mut c, "r").await.episodes, 3);
    let huge =
        vec![result("r", 9, 1.0, 0.0, [0, 1]); spac_league::service::MAX_RESULTS_PER_CALL + 1];
    let e = c
        .report_results(v1::ReportResultsRequest { results: huge })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e}");
    server.stop().await;
}

/// After a clean stop the database file alone holds everything: a copy of `league.db` without
/// its `-wal` file reads every episode (the log was checkpointed into it and truncated).
#[tokio::test]
async fn a_copy_of_the_database_file_after_a_clean_stop_holds_every_episode() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 100_000, 1e9).await;
    for id in 1..=800u64 {
        report(&mut c, result("r", id, 1.0, 0.0, [0, 1])).await;
    }
    server.stop().await;
    let wal = dir.path().join("league.db-wal");
    assert!(
        std::fs::metadata(&wal).map_or(0, |m| m.len()) == 0,
        "the WAL was not checkpointed"
    );
    let copy = dir.path().join("copy.db");
    std::fs::copy(&db, &copy).unwrap();
    let file = spac_league::LeagueFile::open(&copy).unwrap();
    assert_eq!(file.results("r").unwrap().len(), 800);
}

/// Two leagues on one database: the second is refused, naming the database, while the first
/// serves; once it has stopped, a new one opens it.
#[tokio::test]
async fn a_second_league_on_the_same_database_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    // Answering a call: the first has opened its store.
    register(&mut connect(&server.addr).await, "r", 100, 1.0).await;
    let second = spac_league::LeagueService::open(&config(&db)).unwrap_err();
    assert!(
        second.to_string().contains("another league is serving"),
        "{second}"
    );
    server.stop().await;
    let again = start(&db).await;
    again.stop().await;
}
