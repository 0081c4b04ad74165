//! Opponent pools on a real league: `AssignOpponents` draws each episode's learning side and
//! frozen opponent as the run's pool says (counted against `pool::distribution` with Pearson's
//! chi-square), PFSP follows the reported results, results against frozen opponents never
//! decide a replacement (self-play ones still do), the pool and its win-rate table survive a
//! restart (and an older database opens as the paper's self-play), and bad input is refused
//! with a clear code without recording anything.
#![allow(clippy::unwrap_used)]

mod common;

use std::collections::HashMap;

use common::*;
use spac_core::Side;
use spac_core::pool::{Assignment, Opponent, PoolConfig};
use spac_league::pool::{Frozen, WinRates, distribution, distribution_from};
use spac_proto::pool::{assignment_from_wire, assignment_to_wire, pool_from_wire};
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::Channel;
use tonic::Code;

/// Pearson chi-square critical values at p = 0.001, by degrees of freedom (1 to 12).
const CHI2_001: [f64; 12] = [
    10.83, 13.82, 16.27, 18.47, 20.52, 22.46, 24.32, 26.12, 27.88, 29.59, 31.26, 32.91,
];

async fn register_pool(
    c: &mut LeagueClient<Channel>,
    run: &str,
    window: u32,
    margin: f64,
    pool: v1::OpponentPool,
) {
    c.register_run(common::register_request(run, window, margin, Some(pool)))
        .await
        .unwrap();
}

fn window_pool(
    size: u32,
    latest_ratio: f64,
    anchors: &[&str],
    anchor_ratio: f64,
) -> v1::OpponentPool {
    v1::OpponentPool {
        selection: "window".into(),
        size,
        latest_ratio,
        anchors: anchors.iter().map(|a| a.to_string()).collect(),
        anchor_ratio,
        ..Default::default()
    }
}

fn pfsp_pool(weighting: &str, size: u32, latest_ratio: f64, decay: f64) -> v1::OpponentPool {
    v1::OpponentPool {
        selection: "pfsp".into(),
        weighting: weighting.into(),
        size,
        latest_ratio,
        decay,
        ..Default::default()
    }
}

/// Snapshots of side 0 at `zero` and of side 1 at `one`.
async fn publish_all(c: &mut LeagueClient<Channel>, run: &str, zero: &[u64], one: &[u64]) {
    for (side, versions) in [(Side::Zero, zero), (Side::One, one)] {
        for &v in versions {
            publish(c, snapshot(run, side, v, v as f32)).await.unwrap();
        }
    }
}

async fn assign(
    c: &mut LeagueClient<Channel>,
    run: &str,
    count: u32,
) -> Result<Vec<Assignment>, tonic::Status> {
    let r = c
        .assign_opponents(v1::AssignOpponentsRequest {
            run_id: run.into(),
            worker_id: "w0".into(),
            count,
        })
        .await?
        .into_inner();
    assert_eq!(r.assignments.len(), count as usize);
    Ok(r.assignments
        .iter()
        .map(|a| assignment_from_wire(a).unwrap())
        .collect())
}

/// `n` assignments, in calls of 1,000.
async fn draw(c: &mut LeagueClient<Channel>, run: &str, n: u32) -> Vec<Assignment> {
    let mut out = Vec::new();
    while out.len() < n as usize {
        let k = (n - out.len() as u32).min(1000);
        out.extend(assign(c, run, k).await.unwrap());
    }
    out
}

/// A result of an episode against a frozen opponent: the learning side played `version` and
/// scored `learning_return`, the frozen side `frozen_return`.
fn frozen_result(
    run: &str,
    id: u64,
    learning: Side,
    opponent: Opponent,
    version: u64,
    (learning_return, frozen_return): (f64, f64),
) -> v1::ReportResultRequest {
    let frozen_version = match opponent {
        Opponent::Snapshot(v) => v,
        _ => 0,
    };
    let (returns, versions) = match learning {
        Side::Zero => ([learning_return, frozen_return], [version, frozen_version]),
        Side::One => ([frozen_return, learning_return], [frozen_version, version]),
    };
    let mut m = result(run, id, returns[0], returns[1], versions);
    m.opponent = Some(assignment_to_wire(&Assignment {
        opponent,
        learning_side: learning,
    }));
    m
}

/// The learning side's score in a result (1 win, ½ draw, 0 loss), as the league scores it.
fn score((learning_return, frozen_return): (f64, f64)) -> f64 {
    if learning_return > frozen_return {
        1.0
    } else if learning_return == frozen_return {
        0.5
    } else {
        0.0
    }
}

/// Pearson's chi-square of the assignments against the expected distribution of each learning
/// side (half the assignments each). Cells: self-play (one cell: its learning side is
/// ignored), and each (learning side, frozen opponent). Returns (chi2, degrees of freedom).
fn chi_square(got: &[Assignment], expected: &[Vec<(Opponent, f64)>; 2]) -> (f64, usize) {
    let n = got.len() as f64;
    let mut want: HashMap<(Option<Side>, Opponent), f64> = HashMap::new();
    for side in Side::BOTH {
        for (o, p) in &expected[side.index()] {
            let key = (
                if *o == Opponent::Latest {
                    None
                } else {
                    Some(side)
                },
                *o,
            );
            *want.entry(key).or_default() += 0.5 * p * n;
        }
    }
    let mut counts: HashMap<(Option<Side>, Opponent), f64> = HashMap::new();
    for a in got {
        let key = (a.frozen_side().map(|_| a.learning_side), a.opponent);
        assert!(
            want.contains_key(&key),
            "assigned {a:?}, which has no probability"
        );
        *counts.entry(key).or_default() += 1.0;
    }
    let chi2 = want
        .iter()
        .map(|(k, e)| {
            let c = counts.get(k).copied().unwrap_or(0.0);
            (c - e) * (c - e) / e
        })
        .sum();
    (chi2, want.len() - 1)
}

fn assert_fits(got: &[Assignment], expected: &[Vec<(Opponent, f64)>; 2], what: &str) {
    let (chi2, df) = chi_square(got, expected);
    let limit = CHI2_001[df - 1];
    eprintln!("{what}: chi2 {chi2:.2} over {df} degrees of freedom (p = 0.001 limit {limit})");
    assert!(
        chi2 < limit,
        "{what}: chi2 {chi2} >= {limit} ({df} df): {expected:?}"
    );
    // The learning sides of frozen episodes, ~50/50 (4 standard deviations), where both sides
    // meet frozen opponents.
    let meets_frozen = |d: &Vec<(Opponent, f64)>| d.iter().any(|(o, _)| *o != Opponent::Latest);
    if !expected.iter().all(meets_frozen) {
        return;
    }
    let frozen: Vec<Side> = got
        .iter()
        .filter(|a| a.frozen_side().is_some())
        .map(|a| a.learning_side)
        .collect();
    let zeros = frozen.iter().filter(|s| **s == Side::Zero).count() as f64;
    let m = frozen.len() as f64;
    assert!(
        (zeros - m / 2.0).abs() < 4.0 * (m / 4.0).sqrt(),
        "{what}: learning side 0 in {zeros} of {m} frozen episodes"
    );
}

/// The pool of a run as the league reads it.
fn config_of(p: &v1::OpponentPool) -> PoolConfig {
    pool_from_wire(p).unwrap()
}

fn prob(d: &[(Opponent, f64)], o: Opponent) -> f64 {
    d.iter().find(|x| x.0 == o).map_or(0.0, |x| x.1)
}

/// The pool rows of a standings page, by (learning side, opponent).
fn pool_rows(s: &v1::StandingsResponse) -> HashMap<(i32, Opponent), v1::PoolRate> {
    s.pool_rates
        .iter()
        .map(|r| {
            let a = assignment_from_wire(&v1::OpponentAssignment {
                kind: r.kind,
                version: r.version,
                learning_side: r.learning_side,
            })
            .unwrap();
            ((r.learning_side, a.opponent), *r)
        })
        .collect()
}

#[tokio::test]
async fn sampled_opponents_match_the_configured_weights() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;

    // A window of the newest 3 snapshots of the frozen side, self-play a quarter of the rest,
    // scripted and random 10% each.
    let wire = window_pool(3, 0.25, &["scripted", "random"], 0.2);
    register_pool(&mut c, "win", 100, 1e9, wire.clone()).await;
    let (zero, one) = ([1u64, 3, 5, 7], [2u64, 4, 6, 8]);
    publish_all(&mut c, "win", &zero, &one).await;
    let cfg = config_of(&wire);
    // Learning side 0 meets side 1's snapshots, and the other way round.
    let expected = [
        distribution(&cfg, &one, &WinRates::default()),
        distribution(&cfg, &zero, &WinRates::default()),
    ];
    assert_eq!(expected[0].len(), 6, "{:?}", expected[0]);
    assert!((prob(&expected[0], Opponent::Snapshot(8)) - 0.2).abs() < 1e-12);
    let got = draw(&mut c, "win", 20_000).await;
    assert!(
        !got.iter()
            .any(|a| matches!(a.opponent, Opponent::Snapshot(1 | 2))),
        "outside the window"
    );
    assert!(
        got.iter()
            .filter_map(|a| match a.opponent {
                Opponent::Snapshot(v) => Some((v, a.learning_side)),
                _ => None,
            })
            .all(|(v, learning)| (v % 2 == 1) == (learning == Side::One)),
        "a snapshot plays the frozen side it was published for"
    );
    assert_fits(&got, &expected, "window + anchors");

    // PFSP (variance) with a scripted anchor, after results against side 1's snapshots from
    // learning side 0 and against side 0's from learning side 1.
    let mut wire = pfsp_pool("variance", 3, 0.2, 0.9);
    wire.anchors = vec!["scripted".into()];
    wire.anchor_ratio = 0.1;
    register_pool(&mut c, "pfsp", 100, 1e9, wire.clone()).await;
    publish_all(&mut c, "pfsp", &zero, &one).await;
    let cfg = config_of(&wire);
    let mut rates: [WinRates; 2] = Default::default();
    let mut id = 0;
    // (learning side, opponent, games, returns): side 0 mostly beats v8, is even with v6,
    // loses to v4; side 1 beats v7 and the scripted player.
    let plan: [(Side, Opponent, u64, (f64, f64)); 6] = [
        (Side::Zero, Opponent::Snapshot(8), 12, (3.0, 1.0)),
        (Side::Zero, Opponent::Snapshot(8), 2, (0.0, 1.0)),
        (Side::Zero, Opponent::Snapshot(6), 6, (1.0, 1.0)),
        (Side::Zero, Opponent::Snapshot(4), 9, (-1.0, 2.0)),
        (Side::One, Opponent::Snapshot(7), 10, (2.0, 0.0)),
        (Side::One, Opponent::Scripted, 5, (4.0, -4.0)),
    ];
    for (learning, opp, games, returns) in plan {
        for _ in 0..games {
            id += 1;
            let version = if learning == Side::Zero { 9 } else { 10 };
            let ack = report(
                &mut c,
                frozen_result("pfsp", id, learning, opp, version, returns),
            )
            .await;
            assert!(ack.replacement.is_none());
            rates[learning.index()].record(opp, score(returns), cfg.decay);
        }
    }
    let expected = [
        distribution(&cfg, &one, &rates[0]),
        distribution(&cfg, &zero, &rates[1]),
    ];
    // Standings show the same table the test computed, with the same probabilities.
    let s = standings(&mut c, "pfsp").await;
    let rows = pool_rows(&s);
    for side in Side::BOTH {
        for (o, p) in &expected[side.index()] {
            if *o == Opponent::Latest {
                continue;
            }
            let r = &rows[&(side.index() as i32, *o)];
            assert!((r.probability - p).abs() < 1e-12, "{o:?}: {r:?} vs {p}");
            assert!(
                (r.win_rate - rates[side.index()].rate(*o)).abs() < 1e-12,
                "{r:?}"
            );
        }
    }
    let v4 = &rows[&(0, Opponent::Snapshot(4))];
    assert_eq!(v4.games, 9);
    assert!(v4.win_rate < 0.1, "{v4:?}");
    let text = spac_league::client::format_standings(&s);
    assert!(text.contains("opponent pool: pfsp variance"), "{text}");
    assert!(text.contains("snapshot:4"), "{text}");
    eprintln!("{text}");
    let got = draw(&mut c, "pfsp", 20_000).await;
    assert_fits(&got, &expected, "pfsp + anchor");
    server.stop().await;
}

/// A `champions` pool draws the frozen side's gate champions only (never a snapshot the gate
/// did not promote), plays self-play while that side has none, and takes up a new champion as
/// soon as the gate promotes it.
#[tokio::test]
async fn a_champions_pool_draws_the_gates_champions_of_the_frozen_side() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    let wire = v1::OpponentPool {
        selection: "champions".into(),
        size: 4,
        latest_ratio: 0.5,
        ..Default::default()
    };
    register_pool(&mut c, "ch", 100, 1e9, wire.clone()).await;
    let cfg = config_of(&wire);
    publish_all(&mut c, "ch", &[1], &[]).await;
    // No champion yet: self-play only.
    let got = draw(&mut c, "ch", 2_000).await;
    assert!(got.iter().all(|a| a.opponent == Opponent::Latest));
    // v1 (side 0) passes the gate; v2 (side 1) and v3 (side 0) are stored, not promoted.
    play_out(&mut c, "ch", |g| g.version_a == 1).await;
    assert_eq!(standings(&mut c, "ch").await.champion.unwrap().version, 1);
    publish_all(&mut c, "ch", &[3], &[2]).await;
    let expected = |zero_champions: &[u64]| {
        [
            distribution_from(
                &cfg,
                Frozen {
                    stored: &[2],
                    champions: &[],
                },
                &WinRates::default(),
            ),
            distribution_from(
                &cfg,
                Frozen {
                    stored: &[1, 3],
                    champions: zero_champions,
                },
                &WinRates::default(),
            ),
        ]
    };
    let want = expected(&[1]);
    assert_eq!(want[0], [(Opponent::Latest, 1.0)], "side 1 has no champion");
    assert!((prob(&want[1], Opponent::Snapshot(1)) - 0.5).abs() < 1e-12);
    let got = draw(&mut c, "ch", 10_000).await;
    assert!(
        got.iter().all(|a| match a.opponent {
            Opponent::Latest => true,
            Opponent::Snapshot(v) => v == 1 && a.learning_side == Side::One,
            _ => false,
        }),
        "only the champion, by the side that meets side 0"
    );
    assert_fits(&got, &want, "champions");
    let text = spac_league::client::format_standings(&standings(&mut c, "ch").await);
    assert!(text.contains("opponent pool: champions"), "{text}");
    // v3 beats the champion: promoted, and drawn from at once.
    play_out(&mut c, "ch", |g| g.version_a == 3).await;
    assert_eq!(standings(&mut c, "ch").await.champion.unwrap().version, 3);
    let want = expected(&[1, 3]);
    assert!((prob(&want[1], Opponent::Snapshot(3)) - 0.25).abs() < 1e-12);
    let got = draw(&mut c, "ch", 10_000).await;
    assert!(got.iter().any(|a| a.opponent == Opponent::Snapshot(3)));
    assert_fits(&got, &want, "champions after a promotion");
    server.stop().await;
}

#[tokio::test]
async fn pfsp_assigns_the_opponents_the_learner_loses_to() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    register_pool(&mut c, "r", 100, 1e9, pfsp_pool("squared", 4, 0.0, 0.0)).await;
    // Side 1's snapshots A = v2 and B = v4 (side 0 stores none: its learning side 1 plays
    // self-play).
    publish_all(&mut c, "r", &[], &[2, 4]).await;
    let count = |got: &[Assignment], v: u64| {
        got.iter()
            .filter(|a| a.opponent == Opponent::Snapshot(v) && a.learning_side == Side::Zero)
            .count()
    };
    // Unplayed, both are even: assigned alike.
    let before = draw(&mut c, "r", 4000).await;
    let (a, b) = (count(&before, 2), count(&before, 4));
    assert!(
        a + b > 1800 && (a as f64 - b as f64).abs() < 200.0,
        "{a} {b}"
    );
    assert!(
        before
            .iter()
            .filter(|a| a.learning_side == Side::One)
            .all(|a| a.opponent == Opponent::Latest),
        "side 0 stores no snapshot"
    );
    // Learning side 0 loses to A every time and beats B every time.
    for id in 1..=30 {
        report(
            &mut c,
            frozen_result(
                "r",
                2 * id,
                Side::Zero,
                Opponent::Snapshot(2),
                5,
                (-1.0, 1.0),
            ),
        )
        .await;
        report(
            &mut c,
            frozen_result(
                "r",
                2 * id + 1,
                Side::Zero,
                Opponent::Snapshot(4),
                5,
                (1.0, -1.0),
            ),
        )
        .await;
    }
    let after = draw(&mut c, "r", 4000).await;
    let (a, b) = (count(&after, 2), count(&after, 4));
    eprintln!("after 30 losses to A and 30 wins over B: A {a}, B {b} of 4000");
    assert!(a > 1800 && a > 50 * (b + 1), "A {a}, B {b}");
    let s = standings(&mut c, "r").await;
    let rows = pool_rows(&s);
    assert!(rows[&(0, Opponent::Snapshot(2))].win_rate < 0.05);
    assert!(rows[&(0, Opponent::Snapshot(4))].win_rate > 0.95);
    assert!(rows[&(0, Opponent::Snapshot(2))].probability > 0.99);
    // Sixty episodes, none of them in the replacement window.
    assert_eq!(s.episodes, 60);
    assert_eq!(s.window_means, [0.0, 0.0]);
    server.stop().await;
}

#[tokio::test]
async fn frozen_results_never_replace_but_self_play_still_does() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    // Window 4, margin 1: four self-play episodes won by 5 replace.
    register_pool(&mut c, "r", 4, 1.0, window_pool(2, 0.5, &["scripted"], 0.1)).await;
    publish_all(&mut c, "r", &[1], &[2]).await;
    let mut watch = watch(&mut c, "r", 0).await;
    // Twenty wins by 20 over snapshot v2 and five over the scripted player: no replacement.
    for id in 1..=20 {
        let ack = report(
            &mut c,
            frozen_result("r", id, Side::Zero, Opponent::Snapshot(2), 1, (10.0, -10.0)),
        )
        .await;
        assert!(ack.replacement.is_none(), "episode {id}");
        assert_eq!(ack.episodes, id);
    }
    for id in 21..=25 {
        let ack = report(
            &mut c,
            frozen_result("r", id, Side::One, Opponent::Scripted, 2, (10.0, -10.0)),
        )
        .await;
        assert!(ack.replacement.is_none(), "episode {id}");
    }
    let s = standings(&mut c, "r").await;
    assert_eq!(s.episodes, 25);
    assert_eq!((s.side_wins.clone(), s.draws), (vec![20, 5], 0));
    assert!(s.history.is_empty());
    assert_eq!(
        s.window_means,
        [0.0, 0.0],
        "frozen games stay out of the window"
    );
    // The fit rates the snapshot games as v1 against v2, and not the scripted ones.
    let table = c
        .crosstable(v1::CrosstableRequest { run_id: "r".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(table.pairs.len(), 1, "{table:?}");
    let p = &table.pairs[0];
    assert_eq!(
        (p.version_a.min(p.version_b), p.version_a.max(p.version_b)),
        (1, 2)
    );
    assert_eq!(p.games, 20.0);
    let v2 = s.ratings.iter().find(|r| r.version == 2).unwrap();
    assert_eq!(
        (v2.games, v2.losses),
        (20, 20),
        "scripted games are not rated"
    );
    // Every frozen episode is a recorded result, with its opponent.
    let rows = spac_league::LeagueFile::open(&dir.path().join("league.db"))
        .unwrap()
        .results("r")
        .unwrap();
    assert_eq!(rows.len(), 25);
    assert_eq!(
        rows[0].opponent,
        Some(Assignment {
            opponent: Opponent::Snapshot(2),
            learning_side: Side::Zero
        })
    );
    assert_eq!(
        rows[24].opponent.map(|a| a.opponent),
        Some(Opponent::Scripted)
    );
    // Self-play with the margin replaces, on the window's fourth episode.
    for id in 26..=28 {
        assert!(
            report(&mut c, result("r", id, 5.0, 0.0, [1, 2]))
                .await
                .replacement
                .is_none()
        );
    }
    let ack = report(&mut c, result("r", 29, 5.0, 0.0, [1, 2])).await;
    let ev = ack.replacement.expect("self-play replaces");
    assert_eq!(
        (ev.sequence, ev.winner, ev.episodes, ev.at_episode),
        (1, v1::Side::Zero as i32, 4, 29)
    );
    assert_eq!(next(&mut watch).await, ev);
    // And after it, frozen results still do not: the window is self-play only.
    for id in 30..=40 {
        let ack = report(
            &mut c,
            frozen_result("r", id, Side::One, Opponent::Snapshot(1), 2, (9.0, 0.0)),
        )
        .await;
        assert!(ack.replacement.is_none());
    }
    assert_eq!(standings(&mut c, "r").await.total_replacements, 1);
    server.stop().await;
}

#[tokio::test]
async fn the_pool_and_its_win_rates_survive_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    let mut wire = pfsp_pool("linear", 3, 0.3, 0.95);
    wire.anchors = vec!["random".into(), "snapshot:3".into()];
    wire.anchor_ratio = 0.2;
    register_pool(&mut c, "r", 10, 1e9, wire.clone()).await;
    publish_all(&mut c, "r", &[1, 3], &[2, 4, 6]).await;
    let cfg = config_of(&wire);
    let mut rates: [WinRates; 2] = Default::default();
    let games: [(Side, Opponent, (f64, f64)); 5] = [
        (Side::Zero, Opponent::Snapshot(6), (1.0, 0.0)),
        (Side::Zero, Opponent::Snapshot(2), (0.0, 1.0)),
        (Side::One, Opponent::Snapshot(3), (1.0, 1.0)),
        (Side::One, Opponent::Random, (5.0, 0.0)),
        (Side::Zero, Opponent::Random, (0.0, 5.0)),
    ];
    for id in 1..=40u64 {
        let (learning, opp, returns) = games[(id as usize * 7) % games.len()];
        let version = 10 + learning.index() as u64;
        report(
            &mut c,
            frozen_result("r", id, learning, opp, version, returns),
        )
        .await;
        rates[learning.index()].record(opp, score(returns), cfg.decay);
    }
    let before = standings(&mut c, "r").await;
    assert!(!before.pool_rates.is_empty());
    let runs = c
        .list_runs(v1::ListRunsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(config_of(runs.runs[0].pool.as_ref().unwrap()), cfg);
    let addr = server.addr.clone();
    server.stop().await;

    let server = start_on(&addr, config(&db)).await;
    let mut c = connect(&server.addr).await;
    let after = standings(&mut c, "r").await;
    assert_eq!(
        after.pool_rates, before.pool_rates,
        "the same table and distribution"
    );
    assert_eq!(after.pool, before.pool);
    assert_eq!(config_of(after.pool.as_ref().unwrap()), cfg);
    // ... which is the test's: learning side 1 meets side 0's snapshots (and the anchor v3),
    // learning side 0 side 1's (v3 is not one of them: its anchor share goes to random).
    let expected = [
        distribution(
            &PoolConfig {
                anchors: vec![spac_core::pool::Anchor::Random],
                ..cfg.clone()
            },
            &[2, 4, 6],
            &rates[0],
        ),
        distribution(&cfg, &[1, 3], &rates[1]),
    ];
    let rows = pool_rows(&after);
    for side in Side::BOTH {
        for (o, p) in &expected[side.index()] {
            if *o != Opponent::Latest {
                let r = &rows[&(side.index() as i32, *o)];
                assert!((r.probability - p).abs() < 1e-12, "{o:?}: {r:?} vs {p}");
                assert!((r.win_rate - rates[side.index()].rate(*o)).abs() < 1e-12);
            }
        }
    }
    assert!((prob(&expected[0], Opponent::Random) - 0.2).abs() < 1e-12);
    let got = draw(&mut c, "r", 20_000).await;
    assert_fits(&got, &expected, "after a restart");
    // The table goes on from where it was.
    report(
        &mut c,
        frozen_result("r", 41, Side::Zero, Opponent::Snapshot(6), 10, (0.0, 2.0)),
    )
    .await;
    rates[0].record(Opponent::Snapshot(6), 0.0, cfg.decay);
    let rows = pool_rows(&standings(&mut c, "r").await);
    let r = &rows[&(0, Opponent::Snapshot(6))];
    assert!(
        (r.win_rate - rates[0].rate(Opponent::Snapshot(6))).abs() < 1e-12,
        "{r:?}"
    );

    // Registered again with another pool: updated (and the table kept).
    register_pool(&mut c, "r", 10, 1e9, window_pool(1, 0.0, &[], 0.0)).await;
    let got = draw(&mut c, "r", 200).await;
    assert!(
        got.iter().all(|a| match a.learning_side {
            Side::Zero => a.opponent == Opponent::Snapshot(6),
            Side::One => a.opponent == Opponent::Snapshot(3),
        }),
        "{got:?}"
    );
    let rows = pool_rows(&standings(&mut c, "r").await);
    assert_eq!(rows[&(0, Opponent::Snapshot(2))].probability, 0.0);
    assert_eq!(
        rows[&(0, Opponent::Snapshot(2))].games,
        8,
        "the table is kept"
    );
    server.stop().await;
}

/// A database from before opponent pools (no pool columns, no opponent columns, no win-rate
/// table): read-only it is the paper's self-play, and a league opening it migrates it and
/// assigns self-play.
#[tokio::test]
async fn an_older_database_opens_as_the_papers_self_play() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    register(&mut c, "r", 10, 1e9).await;
    for id in 1..=3 {
        report(&mut c, result("r", id, 1.0, 0.0, [0, 1])).await;
    }
    let served = standings(&mut c, "r").await;
    server.stop().await;
    let conn = rusqlite::Connection::open(&db).unwrap();
    for col in [
        "pool_selection",
        "pool_size",
        "pool_latest_ratio",
        "pool_weighting",
        "pool_anchors",
        "pool_anchor_ratio",
        "pool_decay",
    ] {
        conn.execute_batch(&format!("ALTER TABLE runs DROP COLUMN {col}"))
            .unwrap();
    }
    for col in ["opponent_kind", "opponent_version", "learning_side"] {
        conn.execute_batch(&format!("ALTER TABLE results DROP COLUMN {col}"))
            .unwrap();
    }
    conn.execute_batch("DROP TABLE pool_rates").unwrap();
    drop(conn);
    let file = spac_league::LeagueFile::open(&db).unwrap();
    let req = v1::StandingsRequest {
        run_id: "r".into(),
        ..Default::default()
    };
    assert_eq!(file.standings(&req).unwrap(), served);
    assert!(
        file.results("r")
            .unwrap()
            .iter()
            .all(|r| r.opponent.is_none())
    );
    drop(file);
    let server = start(&db).await;
    let mut c = connect(&server.addr).await;
    let s = standings(&mut c, "r").await;
    assert_eq!((s.episodes, s.pool.clone()), (3, served.pool.clone()));
    assert_eq!(config_of(s.pool.as_ref().unwrap()), PoolConfig::default());
    assert!(
        assign(&mut c, "r", 5)
            .await
            .unwrap()
            .iter()
            .all(|a| *a == Assignment::SELF_PLAY)
    );
    // Migrated: frozen results are recorded.
    publish_all(&mut c, "r", &[], &[7]).await;
    let ack = report(
        &mut c,
        frozen_result("r", 4, Side::Zero, Opponent::Snapshot(7), 0, (1.0, 0.0)),
    )
    .await;
    assert_eq!(ack.episodes, 4);
    server.stop().await;
}

#[tokio::test]
async fn bad_input_is_refused_with_a_clear_code_and_records_nothing() {
    use v1::report_outcome::Outcome;
    let dir = tempfile::tempdir().unwrap();
    let server = start(&dir.path().join("league.db")).await;
    let mut c = connect(&server.addr).await;
    assert_eq!(
        assign(&mut c, "ghost", 4).await.unwrap_err().code(),
        Code::NotFound
    );
    // A run without a pool answers self-play.
    register(&mut c, "plain", 10, 1.0).await;
    assert!(
        assign(&mut c, "plain", 64)
            .await
            .unwrap()
            .iter()
            .all(|a| *a == Assignment::SELF_PLAY)
    );
    for n in [0, 1025, 2000] {
        let e = assign(&mut c, "plain", n).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "count {n}: {e}");
        assert!(e.message().contains("count"), "{e}");
    }
    // Bad pools: nothing registered, and a registered run keeps its pool.
    for (pool, field) in [
        (
            v1::OpponentPool {
                selection: "league".into(),
                ..Default::default()
            },
            "selection",
        ),
        (window_pool(0, 0.5, &[], 0.0), "size"),
        (window_pool(3, 0.5, &["bot"], 0.1), "anchor"),
        (window_pool(3, 1.5, &[], 0.0), "latest_ratio"),
        (window_pool(3, 0.5, &[], 0.3), "anchor"),
    ] {
        let e = c
            .register_run(common::register_request("new", 10, 1.0, Some(pool.clone())))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{pool:?}: {e}");
        assert!(e.message().contains(field), "{field}: {e}");
        let e = c
            .register_run(common::register_request("plain", 10, 1.0, Some(pool)))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
    }
    let runs = c
        .list_runs(v1::ListRunsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(runs.runs.len(), 1, "{runs:?}");
    assert_eq!(
        config_of(runs.runs[0].pool.as_ref().unwrap()),
        PoolConfig::default()
    );

    // Results naming impossible opponents.
    register_pool(
        &mut c,
        "r",
        10,
        1.0,
        window_pool(3, 0.5, &["scripted", "snapshot:99"], 0.2),
    )
    .await;
    publish_all(&mut c, "r", &[1], &[2]).await;
    let mut bad: Vec<(&str, v1::ReportResultRequest, Code)> = Vec::new();
    bad.push((
        "unstored snapshot",
        frozen_result("r", 1, Side::Zero, Opponent::Snapshot(99), 1, (1.0, 0.0)),
        Code::FailedPrecondition,
    ));
    bad.push((
        "a snapshot of the learning side",
        frozen_result("r", 2, Side::One, Opponent::Snapshot(2), 4, (1.0, 0.0)),
        Code::FailedPrecondition,
    ));
    let mut m = frozen_result("r", 3, Side::Zero, Opponent::Snapshot(2), 1, (1.0, 0.0));
    m.versions[1] = 5;
    bad.push((
        "snapshot version differs from versions[]",
        m,
        Code::InvalidArgument,
    ));
    let mut m = frozen_result("r", 4, Side::Zero, Opponent::Scripted, 1, (1.0, 0.0));
    m.versions[1] = 3;
    bad.push(("scripted with a version", m, Code::InvalidArgument));
    let mut m = frozen_result("r", 5, Side::One, Opponent::Random, 2, (1.0, 0.0));
    m.versions[0] = 1;
    bad.push(("random with a version", m, Code::InvalidArgument));
    let mut m = frozen_result("r", 6, Side::Zero, Opponent::Scripted, 1, (1.0, 0.0));
    m.opponent.as_mut().unwrap().kind = 9;
    bad.push(("unknown kind", m, Code::InvalidArgument));
    let mut m = frozen_result("r", 7, Side::Zero, Opponent::Snapshot(2), 1, (1.0, 0.0));
    m.opponent.as_mut().unwrap().version = 0;
    m.versions[1] = 0;
    bad.push(("snapshot without a version", m, Code::InvalidArgument));
    for (what, m, want) in &bad {
        let e = c.report_result(m.clone()).await.unwrap_err();
        assert_eq!(e.code(), *want, "{what}: {e}");
        assert!(e.message().contains("opponent"), "{what}: {e}");
    }
    let out = c
        .report_results(v1::ReportResultsRequest {
            results: bad.iter().map(|b| b.1.clone()).collect(),
        })
        .await
        .unwrap()
        .into_inner()
        .outcomes;
    for ((what, _, want), o) in bad.iter().zip(&out) {
        match o.outcome.as_ref().unwrap() {
            Outcome::Refused(r) => assert_eq!(r.code, *want as i32, "{what}: {r:?}"),
            Outcome::Recorded(r) => panic!("{what} recorded: {r:?}"),
        }
    }
    let s = standings(&mut c, "r").await;
    assert_eq!(s.episodes, 0);
    assert_eq!(s.refused_reports, 2 * bad.len() as u64);
    assert!(
        s.pool_rates.iter().all(|r| r.games == 0),
        "{:?}",
        s.pool_rates
    );
    // The unstored anchor is never assigned; the scripted one takes its share.
    let got = draw(&mut c, "r", 2000).await;
    assert!(!got.iter().any(|a| a.opponent == Opponent::Snapshot(99)));
    let scripted = got
        .iter()
        .filter(|a| a.opponent == Opponent::Scripted)
        .count();
    assert!(
        (300..500).contains(&scripted),
        "scripted {scripted} of 2000 (0.2 expected)"
    );
    // Good ones are recorded; an explicit OPPONENT_LATEST is self-play.
    let mut latest = result("r", 20, 1.0, 0.0, [1, 2]);
    latest.opponent = Some(v1::OpponentAssignment::default());
    assert_eq!(report(&mut c, latest).await.episodes, 1);
    let ok = report(
        &mut c,
        frozen_result("r", 21, Side::One, Opponent::Scripted, 2, (1.0, 0.0)),
    )
    .await;
    assert_eq!(ok.episodes, 2);
    assert_eq!(standings(&mut c, "r").await.window_means, [1.0, 0.0]);

    // With version checks, the learning side's version must be announced; a scripted or
    // snapshot opponent's need not be.
    let mut strict =
        common::register_request("strict", 10, 1.0, Some(window_pool(2, 0.5, &[], 0.0)));
    strict.accept_unannounced_versions = false;
    c.register_run(strict).await.unwrap();
    publish_all(&mut c, "strict", &[1], &[2]).await;
    let e = c
        .report_result(frozen_result(
            "strict",
            1,
            Side::Zero,
            Opponent::Scripted,
            3,
            (1.0, 0.0),
        ))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e}");
    let ok = report(
        &mut c,
        frozen_result("strict", 2, Side::Zero, Opponent::Scripted, 1, (1.0, 0.0)),
    )
    .await;
    assert_eq!(ok.episodes, 1);
    let ok = report(
        &mut c,
        frozen_result("strict", 3, Side::One, Opponent::Snapshot(1), 2, (1.0, 0.0)),
    )
    .await;
    assert_eq!(ok.episodes, 2);
    server.stop().await;
}

/// Old result rows are folded into totals: frozen games stay counted, snapshot games stay
/// rated, scripted games stay unrated (their side folded as a version no snapshot is), and a
/// restarted league rebuilds the replacement window from self-play rows only.
#[tokio::test]
async fn folded_frozen_results_stay_counted_and_rated_as_before() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let cfg = || spac_league::LeagueConfig {
        retention: spac_league::Retention {
            result_rows: 100,
            result_min_age_s: 0,
            ..Default::default()
        },
        ..config(&db)
    };
    let server = start_on("127.0.0.1:0", cfg()).await;
    let mut c = connect(&server.addr).await;
    register_pool(
        &mut c,
        "r",
        10,
        1e9,
        window_pool(2, 0.5, &["scripted"], 0.1),
    )
    .await;
    publish_all(&mut c, "r", &[1], &[2]).await;
    for id in 1..=300u64 {
        let m = match id % 3 {
            // Self-play: side 0 wins by 1.
            0 => result("r", id, 1.0, 0.0, [1, 2]),
            // Learning side 0 loses to snapshot v2.
            1 => frozen_result("r", id, Side::Zero, Opponent::Snapshot(2), 1, (0.0, 2.0)),
            // Learning side 1 beats the scripted player.
            _ => frozen_result("r", id, Side::One, Opponent::Scripted, 2, (3.0, -3.0)),
        };
        report(&mut c, m).await;
    }
    let check = |s: &v1::StandingsResponse| {
        assert_eq!(s.episodes, 300);
        assert_eq!((s.side_wins.clone(), s.draws), (vec![100, 200], 0));
        assert_eq!(
            s.window_means,
            [1.0, 0.0],
            "the window holds self-play only"
        );
        let rows = pool_rows(s);
        assert_eq!(rows[&(0, Opponent::Snapshot(2))].games, 100);
        assert_eq!(rows[&(1, Opponent::Scripted)].games, 100);
    };
    let before = standings(&mut c, "r").await;
    check(&before);
    let pairs = |c: &mut LeagueClient<Channel>| {
        let mut c = c.clone();
        async move {
            c.crosstable(v1::CrosstableRequest { run_id: "r".into() })
                .await
                .unwrap()
                .into_inner()
                .pairs
        }
    };
    let p = pairs(&mut c).await;
    assert_eq!(p.len(), 1, "{p:?}");
    assert_eq!(
        p[0].games, 200.0,
        "self-play and snapshot games, not scripted ones"
    );
    let v1_points = if p[0].version_a == 1 {
        p[0].score_a
    } else {
        p[0].games - p[0].score_a
    };
    assert_eq!(v1_points, 100.0);
    server.stop().await;
    let conn = rusqlite::Connection::open(&db).unwrap();
    let (rows, folded_scripted): (i64, i64) = conn
        .query_row(
            "SELECT (SELECT COUNT(*) FROM results),
                    COALESCE((SELECT SUM(episodes) FROM result_totals WHERE version0 = -2), 0)",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert!(
        rows < 300 && folded_scripted > 0,
        "{rows} rows kept, {folded_scripted} folded"
    );
    drop(conn);
    let server = start_on("127.0.0.1:0", cfg()).await;
    let mut c = connect(&server.addr).await;
    let after = standings(&mut c, "r").await;
    check(&after);
    assert_eq!(after.pool_rates, before.pool_rates);
    assert_eq!(after.snapshot_ratings, before.snapshot_ratings);
    assert_eq!(pairs(&mut c).await, p);
    server.stop().await;
}
