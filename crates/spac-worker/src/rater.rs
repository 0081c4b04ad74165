//! Rating games for the league's gate (`spac_league::gate`): the league decides which games
//! must be played to judge its challenger (`ClaimRatingGames`), a worker plays them with the
//! snapshots' deterministic actions (the random player for version 0) and reports each
//! episode's returns (`ReportRatingGames`); the league turns them into scores with its own
//! draw margin and decides.
//!
//! It runs beside the training loop, never in it: the games are played on the blocking pool
//! (CPU work off the async runtime), use their own game instance, and none of their steps
//! reach the learner. A batch of claimed games is small (at most [`MAX_CLAIM`] episodes, a few
//! milliseconds of push or a fraction of a second of tennis), so the stepping thread barely
//! notices it. A report the league refuses (a lease lost to its restart) is dropped: the
//! league hands the games out again.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use spac_core::PolicySnapshot;
use spac_env::{GameDef, Policy, RandomPolicy, derive_seed, play_episode};
use spac_model::inference::FastActor;
use spac_proto::v1::{self, league_client::LeagueClient};
use spac_rpc::{Backoff, Channel, NetConfig};
use tonic::Code;

use crate::WorkerStats;

/// Games claimed per call.
const MAX_CLAIM: u32 = 64;

/// Plays the league's rating games for `run_id` until aborted.
pub(crate) async fn rate(
    addr: String,
    net: NetConfig,
    run_id: String,
    rater_id: String,
    game: GameDef,
    stats: Arc<WorkerStats>,
) {
    let mut backoff = Backoff::default();
    let mut client: Option<LeagueClient<Channel>> = None;
    let mut cache: HashMap<u64, Arc<PolicySnapshot>> = HashMap::new();
    loop {
        let Some(c) = crate::results::connected(&mut client, &addr, &net).await else {
            backoff.wait().await;
            continue;
        };
        let mut req = tonic::Request::new(v1::ClaimRatingGamesRequest {
            run_id: run_id.clone(),
            rater_id: rater_id.clone(),
            max_games: MAX_CLAIM,
        });
        req.set_timeout(net.call_timeout());
        let claim = match c.claim_rating_games(req).await {
            Ok(r) => r.into_inner(),
            Err(s) if s.code() == Code::Unimplemented => {
                tracing::info!("the league has no gate: this worker plays no rating games");
                return;
            }
            Err(s) => {
                tracing::debug!(code = ?s.code(), message = s.message(), "ClaimRatingGames failed; retrying");
                if matches!(s.code(), Code::Unavailable) {
                    client = None;
                }
                backoff.wait().await;
                continue;
            }
        };
        backoff = Backoff::default();
        if claim.games.is_empty() {
            let wait = u64::from(claim.retry_after_ms).clamp(50, 5_000);
            tokio::time::sleep(Duration::from_millis(wait)).await;
            continue;
        }
        // The snapshots the games need, fetched and verified once.
        let mut snaps = HashMap::new();
        let mut missing = false;
        for v in claim
            .games
            .iter()
            .flat_map(|g| [g.version_a, g.version_b, g.opponent])
            .filter(|&v| v != 0)
        {
            if snaps.contains_key(&v) {
                continue;
            }
            match crate::opponents::snapshot(c, &net, &run_id, v, None, &mut cache).await {
                Ok(s) => {
                    snaps.insert(v, s);
                }
                Err(why) => {
                    tracing::warn!(version = v, %why, "rating game's snapshot not playable; skipped");
                    missing = true;
                }
            }
        }
        if missing && snaps.is_empty() {
            backoff.wait().await;
            continue;
        }
        let games = claim.games;
        let g = game.clone();
        let played = tokio::task::spawn_blocking(move || play(&g, &games, &snaps)).await;
        let played = match played {
            Ok(Ok(p)) => p,
            Ok(Err(e)) => {
                tracing::warn!(error = %e, "rating games failed to play");
                backoff.wait().await;
                continue;
            }
            Err(e) => {
                tracing::warn!(error = %e, "the rating task failed");
                backoff.wait().await;
                continue;
            }
        };
        if played.is_empty() {
            continue;
        }
        let n = played.len() as u64;
        let mut req = tonic::Request::new(v1::ReportRatingGamesRequest {
            run_id: run_id.clone(),
            rater_id: rater_id.clone(),
            games: played,
        });
        req.set_timeout(net.call_timeout());
        match c.report_rating_games(req).await {
            Ok(r) => {
                let r = r.into_inner();
                WorkerStats::add(&stats.rating_games, u64::from(r.recorded));
                WorkerStats::add(&stats.rating_games_refused, u64::from(r.refused));
            }
            Err(s) => {
                // The games are handed out again once their leases expire.
                tracing::debug!(code = ?s.code(), message = s.message(), games = n,
                    "ReportRatingGames failed; the league will hand the games out again");
                WorkerStats::add(&stats.rating_games_refused, n);
                if matches!(s.code(), Code::Unavailable) {
                    client = None;
                }
                backoff.wait().await;
            }
        }
    }
}

/// A paired game of a run with fixed sides: A and then B (the random player for version 0)
/// play `a_seat` against the same opponent from the same reset seed; the returns are A's and
/// B's on that side.
fn play_paired(
    g: &mut dyn spac_env::Game,
    rg: &v1::RatingGame,
    actors: &mut HashMap<u64, FastActor>,
) -> Result<v1::RatingGame, String> {
    let seat = usize::from(rg.a_seat == v1::Side::One as i32);
    let mut returns = [0.0f64; 2];
    for (k, v) in [rg.version_a, rg.version_b].into_iter().enumerate() {
        let mut own_random = RandomPolicy::new(derive_seed(rg.seed, 0x7a4d, 1 + k as u64));
        let mut opp_random = RandomPolicy::new(derive_seed(rg.seed, 0x7a4d, 0));
        let mut own = if v == 0 { None } else { actors.remove(&v) };
        let mut opp = if rg.opponent == 0 {
            None
        } else {
            actors.remove(&rg.opponent)
        };
        let result = {
            let p: &mut dyn Policy = match own.as_mut() {
                Some(p) => p,
                None => &mut own_random,
            };
            let o: &mut dyn Policy = match opp.as_mut() {
                Some(p) => p,
                None => &mut opp_random,
            };
            let players: [&mut dyn Policy; 2] = if seat == 0 { [p, o] } else { [o, p] };
            play_episode(g, players, rg.seed, |_| {})
        };
        if let Some(a) = own {
            actors.insert(v, a);
        }
        if let Some(o) = opp {
            actors.insert(rg.opponent, o);
        }
        let s = result.map_err(|e| format!("rating game: {e}"))?;
        returns[k] = f64::from(s.returns[seat]);
    }
    Ok(v1::RatingGame {
        return_a: returns[0],
        return_b: returns[1],
        ..*rg
    })
}

/// Rating games played at once on a game that steps elsewhere (each episode waits on its
/// server's replies; these wait together).
const REMOTE_PARALLEL: usize = 4;

/// Plays each claimed game whose players are at hand; the played games with their returns.
fn play(
    game: &GameDef,
    games: &[v1::RatingGame],
    snaps: &HashMap<u64, Arc<PolicySnapshot>>,
) -> Result<Vec<v1::RatingGame>, String> {
    if !game.steps_elsewhere() || games.len() < 2 {
        return play_some(game, games, snaps);
    }
    // Each thread its own instance (its own session) and actors; the order of the games is
    // kept (each game comes from its own seed, so the results do not depend on the split).
    let chunk = games.len().div_ceil(REMOTE_PARALLEL);
    std::thread::scope(|s| {
        let handles: Vec<_> = games
            .chunks(chunk)
            .map(|part| s.spawn(move || play_some(game, part, snaps)))
            .collect();
        let mut out = Vec::with_capacity(games.len());
        for h in handles {
            out.extend(
                h.join()
                    .map_err(|_| "a rating thread panicked".to_string())??,
            );
        }
        Ok(out)
    })
}

/// Plays `games` one after the other on one instance.
fn play_some(
    game: &GameDef,
    games: &[v1::RatingGame],
    snaps: &HashMap<u64, Arc<PolicySnapshot>>,
) -> Result<Vec<v1::RatingGame>, String> {
    let mut actors: HashMap<u64, FastActor> = HashMap::new();
    for (&v, s) in snaps {
        actors.insert(
            v,
            FastActor::from_snapshot(s).map_err(|e| format!("snapshot v{v}: {e}"))?,
        );
    }
    let mut g = game.make();
    let mut out = Vec::with_capacity(games.len());
    for rg in games {
        if !actors.contains_key(&rg.version_a)
            || (rg.version_b != 0 && !actors.contains_key(&rg.version_b))
            || (rg.paired && rg.opponent != 0 && !actors.contains_key(&rg.opponent))
        {
            continue;
        }
        if rg.paired {
            out.push(play_paired(&mut *g, rg, &mut actors)?);
            continue;
        }
        let mut random = RandomPolicy::new(derive_seed(rg.seed, 0x7a4d, 0));
        // Two distinct actors (a != b is checked by the league), or one and random.
        let (mut a, mut b) = (
            actors.remove(&rg.version_a).expect("checked above"),
            if rg.version_b == 0 {
                None
            } else {
                actors.remove(&rg.version_b)
            },
        );
        let a_first = rg.a_seat != v1::Side::One as i32;
        let result = {
            let pb: &mut dyn Policy = match b.as_mut() {
                Some(p) => p,
                None => &mut random,
            };
            if a_first {
                play_episode(&mut *g, [&mut a, pb], rg.seed, |_| {})
            } else {
                play_episode(&mut *g, [pb, &mut a], rg.seed, |_| {})
            }
        };
        actors.insert(rg.version_a, a);
        if let Some(b) = b {
            actors.insert(rg.version_b, b);
        }
        let s = result.map_err(|e| format!("rating game: {e}"))?;
        let (ra, rb) = if a_first {
            (s.returns[0], s.returns[1])
        } else {
            (s.returns[1], s.returns[0])
        };
        out.push(v1::RatingGame {
            return_a: f64::from(ra),
            return_b: f64::from(rb),
            ..*rg
        });
    }
    Ok(out)
}
