//! The gate over gRPC: one champion per run, promoted only after beating the incumbent (the
//! random player before the first) over the rating games the league hands out; rejected
//! challengers leave it in place; every game counts once; a restart keeps the champion and
//! resumes the challenge; seeded tournament games are not counted twice.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use common::{claim_rating as claim, report_rating as report};
use spac_core::Side;
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::Channel;
use tonic::Code;

async fn champion(c: &mut LeagueClient<Channel>, run: &str) -> Option<u64> {
    standings(c, run).await.fitted_champion.map(|r| r.version)
}

#[tokio::test]
async fn a_challenger_becomes_champion_only_by_beating_the_incumbent() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 50, 0.5).await;
    // No snapshot: nothing to play, no champion (GetPolicy says why).
    assert!(claim(&mut c, "r", 10).await.is_empty());
    let err = c
        .get_policy(v1::GetPolicyRequest {
            run_id: "r".into(),
            which: Some(v1::get_policy_request::Which::Champion(true)),
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    assert!(
        err.message().contains("no champion yet"),
        "{}",
        err.message()
    );

    // v1 faces the random player first: one round of 40, seats alternating, distinct seeds.
    publish(&mut c, snapshot("r", Side::Zero, 1, 0.1))
        .await
        .unwrap();
    let first = claim(&mut c, "r", 1024).await;
    assert_eq!(first.len(), 40, "one round against the incumbent (random)");
    assert!(first.iter().all(|g| g.version_a == 1 && g.version_b == 0));
    let seats = first
        .iter()
        .filter(|g| g.a_seat == v1::Side::One as i32)
        .count();
    assert_eq!(seats, 20);
    let seeds: std::collections::HashSet<u64> = first.iter().map(|g| g.seed).collect();
    assert_eq!(seeds.len(), 40);
    // Leased: a second rater gets none of them meanwhile.
    assert!(claim(&mut c, "r", 1024).await.is_empty());
    // Winning half of them is no evidence: a second round is asked for, no champion yet.
    let ack = report(&mut c, "r", &first, |g| g.a_seat == v1::Side::Zero as i32).await;
    assert_eq!((ack.recorded, ack.duplicates, ack.refused), (40, 0, 0));
    let s = standings(&mut c, "r").await;
    assert_eq!(s.fitted_champion, None);
    assert_eq!(s.challenger, 1);
    assert!(s.gate.is_empty());
    // Then it wins every game of the next round: promoted over random.
    let second = play_out(&mut c, "r", |_| true).await;
    assert_eq!(second.len(), 40);
    let s = standings(&mut c, "r").await;
    let champ = s.fitted_champion.clone().unwrap();
    assert_eq!((champ.version, champ.side), (1, v1::Side::Zero as i32));
    assert_eq!(s.champion.as_ref().unwrap().version, 1);
    assert!(
        (s.champion.unwrap().elo - champ.rating).abs() < 1e-9,
        "one rating"
    );
    let d = s.gate.last().unwrap();
    assert!(d.promoted && d.incumbent == 0 && d.version == 1);
    assert_eq!((d.games, d.points), (80, 60.0));
    // The games against random are in the fit (random is one more, unlisted player).
    assert_eq!((champ.games, champ.wins, champ.losses), (80, 60, 20));
    assert!(champ.sd < 200.0, "{champ:?}");

    // Repeats are recognised, unclaimed games refused: nothing changes.
    let again = report(&mut c, "r", &first, |_| false).await;
    assert_eq!(again.recorded, 0);
    let forged = v1::RatingGame {
        version_a: 1,
        version_b: 0,
        seed: 12345,
        a_seat: v1::Side::Zero as i32,
        return_a: -1.0,
        return_b: 1.0,
        ..Default::default()
    };
    let r = report(&mut c, "r", &[forged], |_| false).await;
    assert_eq!((r.recorded, r.refused), (0, 1));

    // v2 and v3 published; v3 (the newest) is judged, v2 skipped. It loses to v1: rejected.
    publish(&mut c, snapshot("r", Side::One, 2, 0.2))
        .await
        .unwrap();
    publish(&mut c, snapshot("r", Side::One, 3, 0.3))
        .await
        .unwrap();
    let games = play_out(&mut c, "r", |g| g.version_b == 0).await;
    assert!(games.iter().all(|g| g.version_a == 3));
    let vs_champion = games.iter().filter(|g| g.version_b == 1).count();
    let vs_random = games.iter().filter(|g| g.version_b == 0).count();
    assert_eq!(
        (vs_champion, vs_random),
        (40, 20),
        "one round and the gauntlet"
    );
    assert_eq!(
        champion(&mut c, "r").await,
        Some(1),
        "a loser is not crowned"
    );
    let s = standings(&mut c, "r").await;
    let d = s.gate.last().unwrap();
    assert!(!d.promoted && d.version == 3 && d.incumbent == 1);
    assert_eq!((d.games, d.points), (40, 0.0));
    // v2 is older than a judged snapshot: never a challenger.
    assert!(claim(&mut c, "r", 1024).await.is_empty());

    // v4 beats v1 and random: the champion, for every reader.
    publish(&mut c, snapshot("r", Side::Zero, 4, 0.4))
        .await
        .unwrap();
    play_out(&mut c, "r", |_| true).await;
    assert_eq!(champion(&mut c, "r").await, Some(4));
    let p = c
        .get_policy(v1::GetPolicyRequest {
            run_id: "r".into(),
            which: Some(v1::get_policy_request::Which::Champion(true)),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(p.version, 4);
    let s = standings(&mut c, "r").await;
    assert_eq!(s.gate.len(), 3);
    assert_eq!(s.rating_games, 80 + 60 + 60);
    // v5 must also hold off the earlier champion v1 (the gauntlet): it plays v4, v1, random.
    publish(&mut c, snapshot("r", Side::One, 5, 0.5))
        .await
        .unwrap();
    let games = play_out(&mut c, "r", |g| g.version_b != 1).await;
    let mut opponents: Vec<u64> = games.iter().map(|g| g.version_b).collect();
    opponents.sort();
    opponents.dedup();
    assert_eq!(opponents, vec![0, 1, 4]);
    assert_eq!(
        champion(&mut c, "r").await,
        Some(4),
        "beating the champion but losing every game to an earlier one is vetoed"
    );
    server.stop().await;
}

#[tokio::test]
async fn the_same_weights_are_not_judged_twice() {
    // A learner that does not move (learning rate 0) publishes the same weights again and
    // again: judged once, they would otherwise be re-tested until one test passed by chance.
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 50, 0.5).await;
    publish(&mut c, snapshot("r", Side::Zero, 1, 0.1))
        .await
        .unwrap();
    let lost = play_out(&mut c, "r", |_| false).await;
    assert!(!lost.is_empty() && lost.iter().all(|g| g.version_a == 1));
    let s = standings(&mut c, "r").await;
    assert!(!s.gate.last().unwrap().promoted);
    // v2 and v3: v1's weights again (on either side): nothing to judge.
    for (v, side) in [(2, Side::One), (3, Side::Zero)] {
        publish(&mut c, snapshot("r", side, v, 0.1)).await.unwrap();
        assert!(
            claim(&mut c, "r", 1024).await.is_empty(),
            "v{v} was judged as v1"
        );
    }
    assert_eq!(standings(&mut c, "r").await.challenger, 0);
    // New weights are judged (the newest).
    publish(&mut c, snapshot("r", Side::One, 4, 0.4))
        .await
        .unwrap();
    let games = claim(&mut c, "r", 1024).await;
    assert!(!games.is_empty() && games.iter().all(|g| g.version_a == 4));
    server.stop().await;
}

#[tokio::test]
async fn a_restart_keeps_the_champion_and_resumes_the_challenge() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 50, 0.5).await;
    publish(&mut c, snapshot("r", Side::Zero, 1, 0.1))
        .await
        .unwrap();
    play_out(&mut c, "r", |_| true).await;
    publish(&mut c, snapshot("r", Side::One, 2, 0.2))
        .await
        .unwrap();
    // Half the first round of v2 against v1 is played, a quarter claimed and lost with the
    // league.
    let games = claim(&mut c, "r", 20).await;
    assert_eq!(games.len(), 20);
    report(&mut c, "r", &games, |_| true).await;
    let lost = claim(&mut c, "r", 10).await;
    server.stop().await;

    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    assert_eq!(champion(&mut c, "r").await, Some(1));
    // The lease died with the old process: its games are refused and handed out again.
    let r = report(&mut c, "r", &lost, |_| true).await;
    assert_eq!((r.recorded, r.refused), (0, lost.len() as u32));
    let rest = claim(&mut c, "r", 1024).await;
    assert!(rest.iter().all(|g| g.version_a == 2));
    let vs_v1 = rest.iter().filter(|g| g.version_b == 1).count();
    assert_eq!(
        vs_v1, 20,
        "the round's other 20 games, none of the 20 played"
    );
    assert!(rest.iter().all(|g| {
        !games
            .iter()
            .any(|p| p.seed == g.seed && p.version_b == g.version_b)
    }));
    report(&mut c, "r", &rest, |_| true).await;
    assert_eq!(champion(&mut c, "r").await, Some(2));
    server.stop().await;
}

#[tokio::test]
async fn seeded_tournament_games_count_once() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 50, 0.5).await;
    publish(&mut c, snapshot("r", Side::Zero, 1, 0.1))
        .await
        .unwrap();
    publish(&mut c, snapshot("r", Side::One, 2, 0.2))
        .await
        .unwrap();
    let req = |id: u64| v1::ReportRatingsRequest {
        run_id: "r".into(),
        evaluator_id: "tournament-test".into(),
        report_id: id,
        version_a: 1,
        version_b: 2,
        scores_a: vec![1.0, 1.0, 0.0, 0.5],
        seeds: vec![11, 12, 13, 14],
    };
    let first = c.report_ratings(req(1)).await.unwrap().into_inner();
    assert_eq!(first.games_seen_before, 0);
    let games = |s: &v1::StandingsResponse| {
        s.snapshot_ratings
            .iter()
            .find(|r| r.version == 1)
            .map_or(0, |r| r.games)
    };
    let s = standings(&mut c, "r").await;
    assert_eq!(games(&s), 4);
    assert_eq!(s.rating_games, 4);
    // The same games again under a new report id (a rerun with the same seed): not counted.
    let second = c.report_ratings(req(2)).await.unwrap().into_inner();
    assert_eq!(second.games_seen_before, 4);
    let s = standings(&mut c, "r").await;
    assert_eq!(games(&s), 4);
    // Seeds must match the scores one to one.
    let mut bad = req(3);
    bad.seeds.pop();
    let err = c.report_ratings(bad).await.unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    server.stop().await;
}

/// A fixed-sides run's policy of a side.
async fn champion_of(c: &mut LeagueClient<Channel>, run: &str, side: v1::Side) -> Option<u64> {
    c.get_policy(v1::GetPolicyRequest {
        run_id: run.into(),
        which: Some(v1::get_policy_request::Which::ChampionOf(side as i32)),
    })
    .await
    .ok()
    .map(|p| p.into_inner().version)
}

#[tokio::test]
async fn fixed_sides_keep_a_champion_per_side_judged_by_paired_games() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    let mut reg = register_request("f", 50, 0.5, None);
    reg.fixed_sides = true;
    c.register_run(reg).await.unwrap();
    publish(&mut c, snapshot("f", Side::Zero, 1, 0.1))
        .await
        .unwrap();
    publish(&mut c, snapshot("f", Side::One, 2, 0.2))
        .await
        .unwrap();

    // Side 0 first: v1 against the random player *of side 0*, both playing side 0 against the
    // same opponent (random: side 1 has no champion yet), never head to head.
    let first = claim(&mut c, "f", 1024).await;
    assert_eq!(first.len(), 40);
    assert!(first.iter().all(|g| g.version_a == 1
        && g.version_b == 0
        && g.paired
        && g.opponent == 0
        && g.a_seat == v1::Side::Zero as i32));
    // A head-to-head report of a paired game, or one naming another opponent, is refused.
    let mut unpaired = first[0];
    unpaired.paired = false;
    let mut other = first[1];
    other.opponent = 2;
    let r = report(&mut c, "f", &[unpaired, other], |_| true).await;
    assert_eq!((r.recorded, r.refused), (0, 2));
    // Better in all 40 comparisons: promoted after one round.
    report(&mut c, "f", &first, |_| true).await;
    let s = standings(&mut c, "f").await;
    assert!(s.fixed_sides);
    assert_eq!((s.champion, s.fitted_champion), (None, None));
    let v: Vec<u64> = s.side_champions.iter().map(|r| r.version).collect();
    assert_eq!(v, [1, 0], "{:?}", s.side_champions);
    // "The champion" means nothing here: the refusal names what to ask for.
    let err = c
        .get_policy(v1::GetPolicyRequest {
            run_id: "f".into(),
            which: Some(v1::get_policy_request::Which::Champion(true)),
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err.message().contains("champion0"), "{}", err.message());
    assert_eq!(champion_of(&mut c, "f", v1::Side::Zero).await, Some(1));
    assert_eq!(champion_of(&mut c, "f", v1::Side::One).await, None);

    // Then side 1 (the sides take turns): v2 plays side 1, against side 0's champion in even
    // games and the random player in odd ones.
    let games = claim(&mut c, "f", 1024).await;
    assert!(!games.is_empty());
    assert!(games.iter().all(|g| g.version_a == 2
        && g.version_b == 0
        && g.paired
        && g.a_seat == v1::Side::One as i32));
    let vs_champion = games.iter().filter(|g| g.opponent == 1).count();
    assert_eq!(
        vs_champion * 2,
        games.len(),
        "half against side 0's champion"
    );
    report(&mut c, "f", &games, |_| true).await;
    play_out(&mut c, "f", |_| true).await;
    assert_eq!(champion_of(&mut c, "f", v1::Side::One).await, Some(2));

    // A newer side-0 snapshot must beat side 0's champion (v1) and the random player: it
    // loses every comparison, so v1 stays.
    publish(&mut c, snapshot("f", Side::Zero, 3, 0.3))
        .await
        .unwrap();
    let games = play_out(&mut c, "f", |_| false).await;
    assert!(
        games
            .iter()
            .all(|g| g.version_a == 3 && g.a_seat == v1::Side::Zero as i32)
    );
    assert!(games.iter().any(|g| g.version_b == 1), "v3 meets v1");
    assert!(
        games.iter().any(|g| g.opponent == 2),
        "against side 1's champion"
    );
    let s = standings(&mut c, "f").await;
    let d = s.gate.last().unwrap();
    assert!(!d.promoted && d.version == 3 && d.incumbent == 1, "{d:?}");
    let v: Vec<u64> = s.side_champions.iter().map(|r| r.version).collect();
    assert_eq!(v, [1, 2]);

    // The league restarted: the same champions, read from its database.
    let addr = server.addr.clone();
    server.stop().await;
    let server = start_on(&addr, config(&dir.path().join("league.db"))).await;
    let mut c = connect(&server.addr).await;
    let s = standings(&mut c, "f").await;
    assert!(s.fixed_sides);
    let v: Vec<u64> = s.side_champions.iter().map(|r| r.version).collect();
    assert_eq!(v, [1, 2]);
    server.stop().await;
}
