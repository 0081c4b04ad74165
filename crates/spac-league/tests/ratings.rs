//! `ReportRatings`: games outside self-play (tournaments) move ratings by hand-computed Elo
//! amounts, are applied once, are refused when malformed, and never count as episodes or
//! trigger a replacement.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use spac_core::Side;
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::Channel;
use tonic::Code;

fn ratings(run: &str, id: u64, a: u64, b: u64, scores: &[f32]) -> v1::ReportRatingsRequest {
    v1::ReportRatingsRequest {
        run_id: run.into(),
        evaluator_id: "tournament-test".into(),
        report_id: id,
        version_a: a,
        version_b: b,
        scores_a: scores.to_vec(),
        seeds: Vec::new(),
    }
}

async fn rate(
    c: &mut LeagueClient<Channel>,
    m: v1::ReportRatingsRequest,
) -> v1::ReportRatingsResponse {
    c.report_ratings(m).await.unwrap().into_inner()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

/// (games, wins, draws, losses) of a rating.
fn record(r: &v1::Rating) -> (u64, u64, u64, u64) {
    (r.games, r.wins, r.draws, r.losses)
}

/// Registers `run` (window 2, margin 0.01: any lead replaces) and publishes versions 1 (side
/// 0) and 2 (side 1).
async fn run_with_two_snapshots(c: &mut LeagueClient<Channel>, run: &str) -> [String; 2] {
    register(c, run, 2, 0.01).await;
    let h1 = publish(c, snapshot(run, Side::Zero, 1, 0.1)).await.unwrap();
    let h2 = publish(c, snapshot(run, Side::One, 2, 0.2)).await.unwrap();
    [h1.content_hash, h2.content_hash]
}

#[tokio::test]
async fn ratings_move_by_elo_game_by_game_and_once_per_report() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    let hashes = run_with_two_snapshots(&mut c, "r").await;

    // Equal (fresh) ratings, one win with K = 16: E = 0.5, so +8 / -8.
    let reply = rate(&mut c, ratings("r", 1, 1, 2, &[1.0])).await;
    assert!(!reply.duplicate);
    let (a, b) = (reply.a.unwrap(), reply.b.unwrap());
    assert!(close(a.elo, 1208.0) && close(b.elo, 1192.0), "{a:?} {b:?}");
    assert_eq!((a.version, a.side), (1, v1::Side::Zero as i32));
    assert_eq!((b.version, b.side), (2, v1::Side::One as i32));
    assert_eq!(record(&a), (1, 1, 0, 0));
    assert_eq!(record(&b), (1, 0, 0, 1));
    assert_eq!([a.content_hash.clone(), b.content_hash.clone()], hashes);

    // A retry is acknowledged with the current ratings and not applied again.
    let again = rate(&mut c, ratings("r", 1, 1, 2, &[1.0])).await;
    assert!(again.duplicate);
    assert_eq!((again.a.unwrap(), again.b.unwrap()), (a.clone(), b.clone()));

    // Game by game, in order: B (1192) beats A (1208), then they draw.
    // E_B = 1 / (1 + 10^(16/400)) = 0.476981...; B: 1192 + 16 (1 - E_B), A loses as much.
    let e_b = 1.0 / (1.0 + 10f64.powf(16.0 / 400.0));
    let (a1, b1) = (1208.0 - 16.0 * (1.0 - e_b), 1192.0 + 16.0 * (1.0 - e_b));
    let e_a1 = 1.0 / (1.0 + 10f64.powf((b1 - a1) / 400.0));
    let (a2, b2) = (a1 + 16.0 * (0.5 - e_a1), b1 - 16.0 * (0.5 - e_a1));
    // Reported with B first: B scores 1 then 0.5.
    let reply = rate(&mut c, ratings("r", 2, 2, 1, &[1.0, 0.5])).await;
    let (b_now, a_now) = (reply.a.unwrap(), reply.b.unwrap());
    assert!(
        close(a_now.elo, a2) && close(b_now.elo, b2),
        "{a_now:?} {b_now:?}"
    );
    assert!(close(a_now.elo + b_now.elo, 2400.0), "Elo is zero-sum");
    assert_eq!(record(&a_now), (3, 1, 1, 1));
    assert_eq!(record(&b_now), (3, 1, 1, 1));

    // The same report id from another evaluator is another report.
    let mut other = ratings("r", 1, 1, 2, &[0.5]);
    other.evaluator_id = "someone-else".into();
    let reply = rate(&mut c, other.clone()).await;
    assert!(!reply.duplicate);
    assert_eq!(reply.a.unwrap().games, 4);

    // Standings show the same, and the snapshots' ratings survive a restart (as does the
    // idempotence record).
    let s = standings(&mut c, "r").await;
    assert_eq!(s.ratings.len(), 2);
    assert!(s.ratings.iter().all(|r| r.games == 4), "{:?}", s.ratings);
    let addr = server.addr.clone();
    server.stop().await;
    let server = start_on(&addr, config(&db)).await;
    let mut c = connect(&server.addr).await;
    assert!(rate(&mut c, other).await.duplicate);
    assert_eq!(standings(&mut c, "r").await.ratings, s.ratings);
    server.stop().await;
}

#[tokio::test]
async fn a_draw_between_equals_changes_no_elo_but_counts_the_game() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    run_with_two_snapshots(&mut c, "d").await;
    let reply = rate(&mut c, ratings("d", 7, 1, 2, &[0.5])).await;
    let (a, b) = (reply.a.unwrap(), reply.b.unwrap());
    assert_eq!((a.elo, b.elo), (1200.0, 1200.0));
    assert_eq!(record(&a), (1, 0, 1, 0));
    assert_eq!(record(&b), (1, 0, 1, 0));
    server.stop().await;
}

#[tokio::test]
async fn malformed_reports_are_refused_with_the_right_code_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    run_with_two_snapshots(&mut c, "r").await;
    let code = |r: Result<tonic::Response<v1::ReportRatingsResponse>, tonic::Status>| {
        r.unwrap_err().code()
    };
    let cases: Vec<(v1::ReportRatingsRequest, Code)> = vec![
        (ratings("ghost", 1, 1, 2, &[1.0]), Code::NotFound),
        // Version 3 is not stored.
        (ratings("r", 1, 1, 3, &[1.0]), Code::NotFound),
        (ratings("r", 1, 1, 1, &[1.0]), Code::InvalidArgument),
        (ratings("r", 1, 1, 2, &[]), Code::InvalidArgument),
        (ratings("r", 1, 1, 2, &[1.0, 0.7]), Code::InvalidArgument),
        (ratings("r", 1, 1, 2, &[2.0]), Code::InvalidArgument),
        (
            ratings("r", 1, 1, 2, &[-0.0, f32::NAN]),
            Code::InvalidArgument,
        ),
        (
            ratings("r", 1, 1, 2, &[f32::INFINITY]),
            Code::InvalidArgument,
        ),
        (ratings("r", 1, 1, 2, &[1.0; 10_001]), Code::InvalidArgument),
        (
            v1::ReportRatingsRequest {
                evaluator_id: String::new(),
                ..ratings("r", 1, 1, 2, &[1.0])
            },
            Code::InvalidArgument,
        ),
        (ratings("r", 1, 1, u64::MAX, &[1.0]), Code::InvalidArgument),
    ];
    for (m, want) in cases {
        let what = format!("{m:?}");
        let got = code(c.report_ratings(m).await);
        assert_eq!(got, want, "{}", what.get(..200).unwrap_or(&what));
    }
    assert!(standings(&mut c, "r").await.ratings.is_empty());
    // None of the refusals used up report id 1, and 10 000 games are accepted.
    let reply = rate(&mut c, ratings("r", 1, 1, 2, &[0.5; 10_000])).await;
    assert!(!reply.duplicate);
    assert_eq!(reply.a.unwrap().games, 10_000);
    server.stop().await;
}

#[tokio::test]
async fn a_lopsided_tournament_is_no_episode_and_replaces_nobody() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    // Window 2, margin 0.01: two self-play episodes with any lead replace.
    run_with_two_snapshots(&mut c, "r").await;
    let mut live = watch(&mut c, "r", 0).await;
    // One self-play episode that side 0 wins: the window is half full.
    report(&mut c, result("r", 1, 2.0, 0.0, [1, 2])).await;
    let before = standings(&mut c, "r").await;
    assert_eq!(before.episodes, 1);

    // Side 1's version 2 wins 1000 tournament games against side 0's version 1.
    for id in 1..=2 {
        let reply = rate(&mut c, ratings("r", id, 2, 1, &[1.0; 500])).await;
        assert!(!reply.duplicate);
    }
    let after = standings(&mut c, "r").await;
    assert_eq!(after.episodes, before.episodes);
    assert!(after.history.is_empty(), "{:?}", after.history);
    assert_eq!(after.side_wins, before.side_wins);
    assert_eq!(after.draws, before.draws);
    assert_eq!(after.window_means, before.window_means);
    assert_eq!(
        (after.leader, after.leader_margin),
        (before.leader, before.leader_margin)
    );
    let runs = c
        .list_runs(v1::ListRunsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!((runs.runs[0].episodes, runs.runs[0].replacements), (1, 0));
    let v2 = after.ratings.iter().find(|r| r.version == 2).unwrap();
    let v1_ = after.ratings.iter().find(|r| r.version == 1).unwrap();
    assert_eq!(record(v2), (1001, 1000, 0, 1));
    assert_eq!(record(v1_), (1001, 1, 0, 1000));
    assert!(v2.elo > v1_.elo + 400.0, "{v2:?} {v1_:?}");
    // A tournament rates; it does not crown (only the gate does).
    assert_eq!(after.champion, None);

    // The window holds self-play only: the second self-play episode completes it, and the
    // replacement it triggers is side 0's (as self-play says), at episode 2.
    let reply = report(&mut c, result("r", 2, 2.0, 0.0, [1, 2])).await;
    let ev = reply.replacement.unwrap();
    assert_eq!((ev.sequence, ev.at_episode, ev.episodes), (1, 2, 2));
    assert_eq!(ev.winner, v1::Side::Zero as i32);
    assert_eq!(next(&mut live).await, ev, "the first streamed replacement");
    server.stop().await;
}

#[tokio::test]
async fn an_old_unrated_snapshot_does_not_take_the_losers_seed() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    // Versions 1 (side 0) and 2 (side 1) are stored but never play self-play.
    run_with_two_snapshots(&mut c, "r").await;
    publish(&mut c, snapshot("r", Side::Zero, 3, 0.3))
        .await
        .unwrap();
    // Self-play between versions 3 and 4: side 0 wins twice, side 1 is replaced and its next
    // new version is owed the winner's rating.
    report(&mut c, result("r", 1, 2.0, 0.0, [3, 4])).await;
    let ev = report(&mut c, result("r", 2, 2.0, 0.0, [3, 4]))
        .await
        .replacement
        .unwrap();
    assert_eq!(ev.loser, v1::Side::One as i32);
    let s = standings(&mut c, "r").await;
    let elo =
        |s: &v1::StandingsResponse, v: u64| s.ratings.iter().find(|r| r.version == v).unwrap().elo;
    let (v3, v4) = (elo(&s, 3), elo(&s, 4));
    // A draw between old version 2 (side 1, unrated: starts at side 1's newest rating, v4's)
    // and version 3 (side 0).
    let e = 1.0 / (1.0 + 10f64.powf((v3 - v4) / 400.0));
    let reply = rate(&mut c, ratings("r", 1, 2, 3, &[0.5])).await;
    let a = reply.a.unwrap();
    assert!(
        close(a.elo, v4 + 16.0 * (0.5 - e)),
        "{a:?} (v3 {v3}, v4 {v4})"
    );
    // The seed is still owed: side 1's next new version (5) starts at the winner's rating
    // (v3's at the replacement), so a draw with v3 leaves it there.
    let winner_elo = v3;
    let v3_now = elo(&standings(&mut c, "r").await, 3);
    report(&mut c, result("r", 3, 1.0, 1.0, [3, 5])).await;
    let e5 = 1.0 / (1.0 + 10f64.powf((v3_now - winner_elo) / 400.0));
    let v5 = elo(&standings(&mut c, "r").await, 5);
    assert!(
        close(v5, winner_elo + 16.0 * (0.5 - e5)),
        "{v5} (seed {winner_elo})"
    );
    server.stop().await;
}

/// Stored snapshots with known strengths (0, 100, ..., 400 Elo apart) play a round robin
/// of rated games; the fit orders them as their strengths are ordered, every rating carries a
/// deviation, and the champion is the best *lower bound* among snapshots with enough games:
/// a snapshot that won its only 4 games against the strongest rates high but is not the
/// champion. Self-play results of unstored versions count for the snapshot they descend from.
/// A restarted league rates the same.
#[tokio::test]
async fn snapshots_are_rated_with_uncertainty() {
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    // A window no margin fills: no replacement interferes.
    register(&mut c, "r", 1000, 1e9).await;
    let sides = [Side::Zero, Side::One];
    for v in 1..=6u64 {
        publish(
            &mut c,
            snapshot("r", sides[(v % 2) as usize], v, v as f32 * 0.1),
        )
        .await
        .unwrap();
    }
    let strength = |v: u64| (v as f64 - 1.0) * 100.0;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let mut id = 0;
    for a in 1..=5u64 {
        for b in (a + 1)..=5 {
            let p = 1.0 / (1.0 + 10f64.powf((strength(b) - strength(a)) / 400.0));
            let scores: Vec<f32> = (0..40)
                .map(|_| f32::from(u8::from(rng.random::<f64>() < p)))
                .collect();
            id += 1;
            rate(&mut c, ratings("r", id, a, b, &scores)).await;
        }
    }
    id += 1;
    rate(&mut c, ratings("r", id, 6, 5, &[1.0; 4])).await;

    let s = standings(&mut c, "r").await;
    let by_version = |v: u64| {
        s.snapshot_ratings
            .iter()
            .find(|r| r.version == v)
            .unwrap()
            .clone()
    };
    let mut order: Vec<u64> = (1..=5).collect();
    order.sort_by(|&a, &b| by_version(a).rating.total_cmp(&by_version(b).rating));
    assert_eq!(order, [1, 2, 3, 4, 5], "{:#?}", s.snapshot_ratings);
    for v in 1..=5 {
        let r = by_version(v);
        assert_eq!(r.games, if v == 5 { 164 } else { 160 });
        assert!(r.sd > 10.0 && r.sd < 100.0, "{r:?}");
        assert!((r.lower - (r.rating - 1.96 * r.sd)).abs() < 1e-9);
    }
    let lucky = by_version(6);
    assert_eq!((lucky.games, lucky.wins), (4, 4));
    assert!(lucky.sd > 2.0 * by_version(5).sd, "{lucky:?}");
    assert!(
        s.snapshot_ratings
            .windows(2)
            .all(|w| w[0].lower >= w[1].lower),
        "best lower bound first"
    );
    // Ratings are not the champion rule: without the gate's games there is none.
    assert_eq!(s.fitted_champion, None);

    // Self-play: versions 8 (side 0, after the stored v6) and 7 (side 1, after the stored v5)
    // are unstored; their games count for v6 and v5.
    for k in 0..10 {
        report(&mut c, result("r", 100 + k, 1.0, 0.0, [8, 7])).await;
    }
    let after = standings(&mut c, "r").await;
    let games = |s: &v1::StandingsResponse, v: u64| {
        s.snapshot_ratings
            .iter()
            .find(|r| r.version == v)
            .unwrap()
            .games
    };
    assert_eq!(games(&after, 5), 174);
    assert_eq!(games(&after, 6), 14);

    // Restart: the ratings are recomputed from the database, identically.
    server.stop().await;
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    let again = standings(&mut c, "r").await;
    assert_eq!(again.snapshot_ratings, after.snapshot_ratings);
    assert_eq!(again.fitted_champion, after.fitted_champion);
    server.stop().await;
}
