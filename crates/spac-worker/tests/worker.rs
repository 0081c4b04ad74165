//! The worker against in-process fake learners and leagues: batches flow and are consistent,
//! new policies tag later batches, a dropped stream is resumed without gaps, a wrong game is
//! refused, PPO segments are whole and carry log-probabilities.

#![allow(clippy::unwrap_used)]

mod support;

use std::sync::Arc;
use std::time::Duration;

use spac_core::Side;
use spac_core::{BatchShape, Transitions};
use spac_env::{GameKind, GameSpec};
use spac_model::Algo;
use spac_proto::snapshot_from_wire;
use spac_worker::{WorkerConfig, WorkerError, WorkerStats};
use support::{FakeLeague, FakeLearner, RUN, initial, serve_league, serve_learner, wait_for};

const ENVS: usize = 4;
const LIMIT: Duration = Duration::from_secs(15);

fn config(learner: std::net::SocketAddr) -> WorkerConfig {
    WorkerConfig {
        run_id: RUN.into(),
        worker_id: "w1".into(),
        learner: learner.to_string(),
        envs: ENVS,
        batch_steps: 16,
        seed: 7,
        give_up_ms: 5_000,
        ..WorkerConfig::default()
    }
}

/// Every batch has the game's shape and `steps` steps, sequences are consecutive, and consecutive
/// steps (across batch boundaries too) chain: where an env's episode did not end, `next_obs`
/// and `next_extra` of step t are `obs` and `extra` of step t+1. Push episodes are truncated
/// after exactly 25 steps.
fn check_batches(batches: &[Transitions], spec: &GameSpec, steps: usize) {
    assert!(!batches.is_empty());
    let shape = BatchShape {
        steps,
        envs: ENVS,
        players: spec.players,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        extra_dim: spec.extra_state_dim,
    };
    let first = batches[0].sequence;
    assert!(first > 1, "sequences start at the clock, not at 1");
    for (i, b) in batches.iter().enumerate() {
        assert_eq!(b.sequence, first + i as u64, "sequence numbers have a gap");
        assert_eq!(b.shape, shape);
        assert_eq!((b.run_id.as_str(), b.worker_id.as_str()), (RUN, "w1"));
        assert!(b.rewards.iter().all(|r| r.is_finite()));
    }
    let od = spec.players * spec.obs_dim;
    let ed = 2 * spec.extra_state_dim;
    // Rows (global step, env) over the whole run.
    let row = |g: usize, e: usize| (&batches[g / steps], (g % steps) * ENVS + e);
    let total = batches.len() * steps;
    for g in 0..total {
        for e in 0..ENVS {
            let (b, r) = row(g, e);
            let ended = (g + 1) % 25 == 0;
            assert_eq!(
                (b.terminated[r], b.truncated[r]),
                (false, ended),
                "step {g} env {e}"
            );
            if g + 1 == total {
                continue;
            }
            let (b2, r2) = row(g + 1, e);
            if ended {
                // next_obs is the episode's final observation, not the reset one after it.
                assert_ne!(
                    &b.next_obs[r * od..(r + 1) * od],
                    &b2.obs[r2 * od..(r2 + 1) * od],
                    "next_obs of the last step of an episode is the next episode's start"
                );
                continue;
            }
            assert_eq!(
                &b.next_obs[r * od..(r + 1) * od],
                &b2.obs[r2 * od..(r2 + 1) * od],
                "next_obs of step {g} env {e} is not the next obs"
            );
            assert_eq!(
                &b.next_extra[r * ed..(r + 1) * ed],
                &b2.extra[r2 * ed..(r2 + 1) * ed]
            );
        }
    }
}

/// Issue 14 item 5, worker side: a league that cannot write (UNAVAILABLE, as on a full disk)
/// and one that does not know a version yet (FAILED_PRECONDITION) delay results, never lose
/// them; a result refused for good (INVALID_ARGUMENT) is dropped and counted.
#[tokio::test]
async fn results_wait_out_a_full_disk_and_an_unannounced_version() {
    use tonic::Code;
    let fake = FakeLearner::new(initial(Algo::SpacDdpg));
    let learner = serve_learner(fake.clone()).await;
    let league_fake = FakeLeague::default();
    league_fake.refuse.lock().unwrap().extend(
        [Code::Unavailable; 5]
            .into_iter()
            .chain([Code::FailedPrecondition; 3])
            .chain([Code::InvalidArgument]),
    );
    let league = serve_league(league_fake.clone()).await;
    let cfg = WorkerConfig {
        league: Some(league.addr.to_string()),
        env_steps: (ENVS * 16 * 4) as u64,
        // The backoff through 8 refusals takes about 8 s.
        flush_ms: 40_000,
        ..config(learner.addr)
    };
    let report = tokio::time::timeout(4 * LIMIT, spac_worker::run(cfg, std::future::pending()))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(report.episodes, 8);
    let refused = league_fake.refused.lock().unwrap().clone();
    assert_eq!(refused.len(), 9, "{refused:?}");
    // The first result was retried through 8 refusals, then refused for good: dropped.
    assert!(refused.iter().all(|&id| id == refused[0]), "{refused:?}");
    let results = league_fake.results.lock().unwrap().clone();
    assert_eq!((report.results_reported, report.results_dropped), (7, 1));
    assert_eq!(results.len(), 7);
    assert!(results.iter().all(|r| r.report_id != refused[0]));
}

#[tokio::test]
async fn batches_flow_and_episodes_are_reported() {
    let fake = FakeLearner::new(initial(Algo::SpacDdpg));
    let learner = serve_learner(fake.clone()).await;
    let league_fake = FakeLeague::default();
    let league = serve_league(league_fake.clone()).await;
    let cfg = WorkerConfig {
        league: Some(league.addr.to_string()),
        env_steps: (ENVS * 16 * 4) as u64,
        ..config(learner.addr)
    };
    let report = tokio::time::timeout(LIMIT, spac_worker::run(cfg, std::future::pending()))
        .await
        .unwrap()
        .unwrap();
    let spec = GameKind::Push.spec();
    let batches = fake.batches();
    assert_eq!(batches.len(), 4);
    check_batches(&batches, &spec, 16);
    assert!(batches.iter().all(|b| !b.is_stochastic()));
    assert!(batches.iter().all(|b| b.policy_versions == [1, 2]));
    assert_eq!(report.env_steps, 256);
    assert_eq!((report.batches_sent, report.batches_acked), (4, 4));
    assert_eq!((report.batches_rejected, report.reconnects), (0, 0));
    // 64 steps per env: every env finished two 25-step episodes.
    assert_eq!(report.episodes, 8);
    assert_eq!(report.results_reported, 8);
    let results = league_fake.results.lock().unwrap().clone();
    assert_eq!(results.len(), 8);
    let mut ids: Vec<_> = results.iter().map(|r| r.report_id).collect();
    ids.sort_unstable();
    // Consecutive from the wall clock in µs at the worker's start (not from 1: a restarted
    // worker with the same id must not repeat its predecessor's ids).
    assert!(ids[0] > 1_700_000_000_000_000, "{ids:?}");
    assert_eq!(ids, (ids[0]..ids[0] + 8).collect::<Vec<_>>());
    for r in &results {
        assert_eq!((r.run_id.as_str(), r.worker_id.as_str()), (RUN, "w1"));
        assert_eq!((r.length, r.versions.as_slice()), (25, &[1u64, 2][..]));
        assert!(r.returns.len() == 2 && r.returns.iter().all(|x| x.is_finite()));
        let ev = r.events.as_ref().unwrap();
        assert_eq!((ev.hits.len(), ev.misses.len(), ev.scores.len()), (2, 2, 2));
    }
}

#[tokio::test]
async fn a_new_policy_tags_later_batches_and_a_corrupt_one_is_refused() {
    let fake = FakeLearner::new(initial(Algo::SpacDdpg));
    let learner = serve_learner(fake.clone()).await;
    let stats = Arc::new(WorkerStats::default());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let worker = tokio::spawn(spac_worker::run_with_stats(
        config(learner.addr),
        stats.clone(),
        async {
            let _ = stopped.await;
        },
    ));
    wait_for("two batches", LIMIT, || fake.count() >= 2).await;
    wait_for("acks counted while running", LIMIT, || {
        stats.report().batches_acked >= 2
    })
    .await;
    // Version 3 with a content hash that does not match its weights: never applied.
    let mut corrupt = support::wire_snapshot(Algo::SpacDdpg, GameKind::Push, 9, Side::Zero, 3);
    corrupt.content_hash = "0".repeat(64);
    assert!(snapshot_from_wire(&corrupt).is_err());
    fake.push_raw(corrupt);
    fake.publish(support::wire_snapshot(
        Algo::SpacDdpg,
        GameKind::Push,
        5,
        Side::Zero,
        4,
    ));
    wait_for("a batch played by version 4", LIMIT, || {
        fake.batches().iter().any(|b| b.policy_versions[0] == 4)
    })
    .await;
    stop.send(()).unwrap();
    let report = tokio::time::timeout(LIMIT, worker)
        .await
        .unwrap()
        .unwrap()
        .unwrap();

    let batches = fake.batches();
    check_batches(&batches, &GameKind::Push.spec(), 16);
    assert_eq!(batches[0].policy_versions, [1, 2]);
    assert_eq!(batches[1].policy_versions, [1, 2]);
    assert!(batches.iter().all(|b| b.policy_versions[1] == 2));
    assert!(
        batches
            .windows(2)
            .all(|w| w[0].policy_versions[0] <= w[1].policy_versions[0]),
        "versions went backwards"
    );
    assert!(batches.iter().all(|b| b.policy_versions[0] != 3));
    assert_eq!(report.versions, [4, 2]);
    assert_eq!(report.policy_updates, 1);
    assert!(report.policies_rejected >= 1);
    assert_eq!(report.batches_acked, report.batches_sent);
    assert_eq!(report.batches_acked as usize, batches.len());
}

#[tokio::test]
async fn a_dropped_stream_is_resumed_with_the_unacked_batches() {
    let mut fake = FakeLearner::new(initial(Algo::SpacDdpg));
    fake.fail_after = Some(3);
    let learner = serve_learner(fake.clone()).await;
    let cfg = WorkerConfig {
        env_steps: (ENVS * 16 * 10) as u64,
        ..config(learner.addr)
    };
    let report = tokio::time::timeout(LIMIT, spac_worker::run(cfg, std::future::pending()))
        .await
        .unwrap()
        .unwrap();
    let batches = fake.batches();
    assert_eq!(batches.len(), 10);
    check_batches(&batches, &GameKind::Push.spec(), 16);
    let seen = fake.seen.lock().unwrap();
    assert!(seen.streams >= 2, "the worker did not reconnect");
    // Batch 3 was ingested but its ack was lost with the stream: it came again.
    assert!(seen.duplicates >= 1);
    assert_eq!(seen.invalid, 0);
    assert!(report.reconnects >= 1);
    assert!(report.duplicates >= 1);
    assert_eq!((report.batches_sent, report.batches_acked), (10, 10));
}

#[tokio::test]
async fn a_learner_of_another_game_is_refused_clearly() {
    let mut fake = FakeLearner::new(initial(Algo::SpacDdpg));
    fake.game = "pong".into();
    let learner = serve_learner(fake.clone()).await;
    let err = spac_worker::run(config(learner.addr), std::future::pending())
        .await
        .unwrap_err();
    assert!(matches!(err, WorkerError::WrongGame { .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("`pong`") && msg.contains("`push`"), "{msg}");
    assert_eq!(fake.count(), 0);
}

#[tokio::test]
async fn an_unreachable_learner_gives_up_after_the_configured_time() {
    let addr = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap()
    };
    let cfg = WorkerConfig {
        give_up_ms: 200,
        ..config(addr)
    };
    let err = tokio::time::timeout(LIMIT, spac_worker::run(cfg, std::future::pending()))
        .await
        .unwrap()
        .unwrap_err();
    assert!(matches!(err, WorkerError::Connect { .. }), "{err}");
    // Shutdown while still trying to connect ends the worker at once, without an error.
    let cfg = WorkerConfig {
        give_up_ms: 60_000,
        ..config(addr)
    };
    let report = tokio::time::timeout(LIMIT, spac_worker::run(cfg, std::future::ready(())))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(report.batches_sent, 0);
}

#[tokio::test]
async fn ppo_batches_are_whole_segments_with_log_probs() {
    let policies = initial(Algo::SpacPpo);
    let log_std: Vec<Vec<f32>> = policies
        .iter()
        .map(|m| snapshot_from_wire(m).unwrap().1.log_std.unwrap())
        .collect();
    let mut fake = FakeLearner::new(policies);
    fake.segment_steps = 8;
    fake.stochastic = true;
    let learner = serve_learner(fake.clone()).await;
    let cfg = WorkerConfig {
        env_steps: (ENVS * 8 * 3) as u64,
        // The fake learner never publishes: do not wait long for a newer policy.
        on_policy_wait_ms: 50,
        ..config(learner.addr)
    };
    let report = tokio::time::timeout(LIMIT, spac_worker::run(cfg, std::future::pending()))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(report.batch_steps, 8);
    let batches = fake.batches();
    assert_eq!(batches.len(), 3);
    check_batches(&batches, &GameKind::Push.spec(), 8);
    let spec = GameKind::Push.spec();
    let ad = spec.action_dim;
    for b in &batches {
        assert!(b.is_stochastic());
        assert_eq!(b.log_probs.len(), b.shape.player_len());
        assert_eq!(b.means.len(), b.shape.action_len());
        // Each log-probability is that of the action under the recorded mean.
        for (p, &lp) in b.log_probs.iter().enumerate() {
            let side = (p % spec.players) / spec.players_per_side;
            let (a, mu) = (
                &b.actions[p * ad..(p + 1) * ad],
                &b.means[p * ad..(p + 1) * ad],
            );
            let want = spac_model::ppo::gaussian_log_prob(a, mu, &log_std[side]);
            assert!((lp - want).abs() < 1e-4, "player row {p}: {lp} vs {want}");
        }
        assert_ne!(b.actions, b.means, "actions were not sampled");
    }
}

/// A worker restarted with the same explicit id numbers its batches above its predecessor's, so
/// the learner's deduplication by (worker id, sequence) takes none of them for a retry.
#[tokio::test]
async fn a_restarted_worker_with_the_same_id_continues_above_the_old_sequences() {
    let fake = FakeLearner::new(initial(Algo::SpacDdpg));
    let learner = serve_learner(fake.clone()).await;
    let cfg = WorkerConfig {
        env_steps: (ENVS * 16 * 3) as u64,
        ..config(learner.addr)
    };
    for _ in 0..2 {
        let r = tokio::time::timeout(LIMIT, spac_worker::run(cfg.clone(), std::future::pending()))
            .await
            .unwrap()
            .unwrap();
        assert_eq!((r.batches_acked, r.duplicates), (3, 0));
    }
    let b = fake.batches();
    assert_eq!(
        b.len(),
        6,
        "the second process's batches were taken for retries"
    );
    assert!(b[2].sequence < b[3].sequence);
    assert!(b.iter().all(|t| t.worker_id == "w1"));
}

/// Opponent pools, worker side: each episode plays the league's assignment. A snapshot
/// opponent's seat takes that snapshot's deterministic actions, a scripted one the game's
/// scripted player's; the rows are tagged with the frozen side, the frozen player's action at
/// the next observation is recorded (and is the one it plays next), and each result names
/// its opponent with the frozen side's version (the snapshot's, 0 for the scripted player).
#[tokio::test]
async fn assigned_frozen_opponents_play_their_seat_and_tag_the_rows() {
    use spac_model::inference::FastActor;
    use spac_proto::v1;
    use v1::OpponentKind;
    let fake = FakeLearner::new(initial(Algo::SpacDdpg));
    let learner = serve_learner(fake.clone()).await;
    let league_fake = FakeLeague::default();
    // A frozen snapshot of side one with weights unlike the current ones (another seed).
    let frozen = support::wire_snapshot(Algo::SpacDdpg, GameKind::Push, 99, Side::One, 7);
    league_fake
        .snapshots
        .lock()
        .unwrap()
        .insert(7, frozen.clone());
    let assign = |kind: OpponentKind, version: u64, learning: Side| v1::OpponentAssignment {
        kind: kind as i32,
        version,
        learning_side: spac_proto::side_to_wire(learning) as i32,
    };
    *league_fake.assignments.lock().unwrap() = Some(vec![
        assign(OpponentKind::OpponentSnapshot, 7, Side::Zero),
        assign(OpponentKind::OpponentScripted, 0, Side::One),
        assign(OpponentKind::OpponentLatest, 0, Side::Zero),
    ]);
    let league = serve_league(league_fake.clone()).await;
    let cfg = WorkerConfig {
        league: Some(league.addr.to_string()),
        env_steps: (ENVS * 16 * 8) as u64,
        ..config(learner.addr)
    };
    let report = tokio::time::timeout(LIMIT, spac_worker::run(cfg, std::future::pending()))
        .await
        .unwrap()
        .unwrap();
    let spec = GameKind::Push.spec();
    let batches = fake.batches();
    check_batches(&batches, &spec, 16);
    let mut actor =
        FastActor::from_snapshot(&spac_proto::snapshot_from_wire(&frozen).unwrap().1).unwrap();
    let (od, ad) = (spec.obs_dim, spec.action_dim);
    let mut counts = [0usize; 3];
    let mut out = vec![0.0; ad];
    // Every row of every env in play order: (batch, step).
    let rows: Vec<(usize, usize)> = (0..batches.len())
        .flat_map(|b| (0..16).map(move |t| (b, t)))
        .collect();
    for (i, &(b, t)) in rows.iter().enumerate() {
        let x = batches[b].step(t);
        let f = batches[b]
            .step_frozen(t)
            .expect("every batch has frozen rows");
        for e in 0..ENVS {
            let code = f.frozen[e];
            counts[code as usize] += 1;
            // Player p of env e: rows e * 2 + p.
            let next = |p: usize| &f.next_actions[(e * 2 + p) * ad..(e * 2 + p + 1) * ad];
            let act = |p: usize| &x.actions[(e * 2 + p) * ad..(e * 2 + p + 1) * ad];
            match code {
                0 => assert!(
                    f.next_actions[e * 2 * ad..(e + 1) * 2 * ad]
                        .iter()
                        .all(|v| *v == 0.0)
                ),
                2 => {
                    // Side one frozen: the snapshot plays it, without noise.
                    actor.act_into(&x.obs[(e * 2 + 1) * od..(e * 2 + 2) * od], &mut out);
                    assert_eq!(act(1), &out[..], "batch {b} step {t} env {e}");
                    actor.act_into(&x.next_obs[(e * 2 + 1) * od..(e * 2 + 2) * od], &mut out);
                    assert_eq!(next(1), &out[..]);
                    assert!(
                        next(0).iter().all(|v| *v == 0.0),
                        "the learning side's slot"
                    );
                }
                1 => assert!(next(1).iter().all(|v| *v == 0.0)),
                c => panic!("code {c}"),
            }
            // The recorded next action is the action played at the next step of the episode.
            let ended = x.terminated[e] || x.truncated[e];
            let next_row = rows.get(i + 1).filter(|_| code != 0 && !ended);
            if let Some(&(b2, t2)) = next_row {
                let y = batches[b2].step(t2);
                let p = if code == 1 { 0 } else { 1 };
                assert_eq!(
                    &y.actions[(e * 2 + p) * ad..(e * 2 + p + 1) * ad],
                    next(p),
                    "batch {b} step {t} env {e}: next action not played"
                );
            }
        }
    }
    assert!(counts.iter().all(|&c| c > 0), "rows per code {counts:?}");
    wait_for("results", LIMIT, || {
        league_fake.results.lock().unwrap().len() >= 16
    })
    .await;
    let results = league_fake.results.lock().unwrap().clone();
    let mut kinds = [0usize; 3];
    for r in &results {
        match &r.opponent {
            None => {
                kinds[0] += 1;
                assert_eq!(r.versions, [1, 2]);
            }
            Some(o) if o.kind == OpponentKind::OpponentSnapshot as i32 => {
                kinds[1] += 1;
                assert_eq!((o.version, o.learning_side), (7, 0));
                assert_eq!(
                    r.versions,
                    [1, 7],
                    "the frozen side's version is the snapshot's"
                );
            }
            Some(o) => {
                kinds[2] += 1;
                assert_eq!(o.kind, OpponentKind::OpponentScripted as i32);
                assert_eq!(o.learning_side, 1);
                assert_eq!(r.versions, [0, 2]);
            }
        }
    }
    assert!(
        kinds.iter().all(|&k| k > 0),
        "results per opponent {kinds:?}"
    );
    assert_eq!(report.frozen_episodes as usize, kinds[1] + kinds[2]);
    assert_eq!(report.unassigned_episodes, 0);
}

/// The rater: the league's rating games are played beside training with the snapshots'
/// deterministic actions (the random player for version 0, seeded from the game's seed), each
/// from its seed and seat, and reported with both returns, exactly as a replay of the same
/// games gives them.
#[tokio::test]
async fn claimed_rating_games_are_played_from_their_seed_and_seat_and_reported() {
    use spac_env::{Policy, RandomPolicy, derive_seed, play_episode};
    use spac_model::inference::FastActor;
    use spac_proto::v1;
    let fake = FakeLearner::new(initial(Algo::SpacDdpg));
    let learner = serve_learner(fake.clone()).await;
    let league_fake = FakeLeague::default();
    let snaps = [
        support::wire_snapshot(Algo::SpacDdpg, GameKind::Push, 11, Side::Zero, 5),
        support::wire_snapshot(Algo::SpacDdpg, GameKind::Push, 12, Side::One, 8),
    ];
    for s in &snaps {
        league_fake
            .snapshots
            .lock()
            .unwrap()
            .insert(s.version, s.clone());
    }
    let game = |a: u64, b: u64, seed: u64, seat: Side| v1::RatingGame {
        version_a: a,
        version_b: b,
        seed,
        a_seat: spac_proto::side_to_wire(seat) as i32,
        ..Default::default()
    };
    let games = vec![
        game(8, 5, 101, Side::Zero),
        game(8, 5, 102, Side::One),
        game(8, 0, 103, Side::Zero),
        game(8, 0, 104, Side::One),
    ];
    *league_fake.rating_games.lock().unwrap() = Some(games.clone());
    let league = serve_league(league_fake.clone()).await;
    let cfg = WorkerConfig {
        league: Some(league.addr.to_string()),
        ..config(learner.addr)
    };
    let stats = Arc::new(WorkerStats::default());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let worker = tokio::spawn(spac_worker::run_with_stats(cfg, stats.clone(), async {
        let _ = stopped.await;
    }));
    // The league records the games before its answer reaches the worker: wait for both, or the
    // stop can abort the rater between the two (the race CI hit).
    wait_for("four rated games, acknowledged", LIMIT, || {
        league_fake.rated.lock().unwrap().len() == 4
            && stats
                .rating_games
                .load(std::sync::atomic::Ordering::Relaxed)
                == 4
    })
    .await;
    stop.send(()).unwrap();
    let report = tokio::time::timeout(LIMIT, worker)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert_eq!(report.rating_games, 4);
    let rated = league_fake.rated.lock().unwrap().clone();
    let actor = |v: u64| {
        let s = snaps.iter().find(|s| s.version == v).unwrap();
        FastActor::from_snapshot(&snapshot_from_wire(s).unwrap().1).unwrap()
    };
    let mut g = GameKind::Push.make();
    for want in &games {
        let got = rated.iter().find(|r| r.seed == want.seed).unwrap();
        assert_eq!(
            (got.version_a, got.version_b, got.a_seat),
            (want.version_a, want.version_b, want.a_seat)
        );
        let mut a = actor(want.version_a);
        let mut random = RandomPolicy::new(derive_seed(want.seed, 0x7a4d, 0));
        let mut b_actor = (want.version_b != 0).then(|| actor(want.version_b));
        let b: &mut dyn Policy = match b_actor.as_mut() {
            Some(p) => p,
            None => &mut random,
        };
        let a_first = want.a_seat == v1::Side::Zero as i32;
        let s = if a_first {
            play_episode(&mut *g, [&mut a, b], want.seed, |_| {}).unwrap()
        } else {
            play_episode(&mut *g, [b, &mut a], want.seed, |_| {}).unwrap()
        };
        let (ra, rb) = if a_first {
            (s.returns[0], s.returns[1])
        } else {
            (s.returns[1], s.returns[0])
        };
        assert_eq!(
            (got.return_a, got.return_b),
            (f64::from(ra), f64::from(rb)),
            "game {want:?}"
        );
    }
    // The rating games' steps never reached the learner: every batch is a training batch of
    // the configured environments.
    check_batches(&fake.batches(), &GameKind::Push.spec(), 16);
}
