//! `spac pk` and `spac eval`: the paper's head-to-head ("PK") evaluation and its complementary
//! evaluations (vs random, vs scripted, vs a well-trained policy).
//!
//! A policy is named by a [`PolicyRef`]: `random`, `scripted`, a policy snapshot file
//! (`*.safetensors`), or a run directory (`runs/<id>`, its final `policies/side0.safetensors`;
//! `runs/<id>:1` for side 1), or a snapshot stored in a league:
//! `league://HOST:PORT/RUN/champion`, `.../RUN/side0` (latest of a side) or `.../RUN/v12`, or
//! one stored in a run directory's own league database: `RUN:champion`, `RUN:side1`, `RUN:v12`
//! (RUN a run directory or a run id under `runs/`).
//!
//! # Layout
//! - [`policy`]: [`PolicyRef`], what names a policy, and loading it;
//! - `league`: snapshots fetched from a league server or a run's own league database;
//! - [`report`]: a series' report as a table or JSON.
//!
//! The series themselves ([`pk`], [`pairs`]) are here.

mod league;
pub mod policy;
pub mod report;

use anyhow::Context;
use spac_env::{GameDef, GameKind, PkReport, head_to_head, pk_report};

pub use league::LEAGUE_TOKEN_FILE;
pub use policy::PolicyRef;
pub use report::{format, format_pairs, json};

/// The game of a series: `--game`, else the first snapshot's game; snapshots must agree.
pub fn resolve_game(game: Option<GameDef>, refs: &[&PolicyRef]) -> anyhow::Result<GameDef> {
    resolve_game_or(game, refs, None)
}

/// [`resolve_game`], with `default` when neither `--game` nor any policy names one (only
/// built-in players): `spac render` films pong then. A policy of an outside environment names
/// its environment (`mpe2.simple_push_v3:parallel_env`), not where it is served: such a series
/// needs `--env grpc://HOST:PORT`.
pub fn resolve_game_or(
    game: Option<GameDef>,
    refs: &[&PolicyRef],
    default: Option<GameKind>,
) -> anyhow::Result<GameDef> {
    let mut named: Option<(String, String)> = game
        .as_ref()
        .map(|g| (g.name().to_string(), "--game".to_string()));
    for r in refs {
        if let Some(g) = r.game()? {
            match &named {
                None => named = Some((g, r.label())),
                Some((f, by)) if *f != g => anyhow::bail!(
                    "{} is a {g} policy, but the series is {f} ({by})",
                    r.label()
                ),
                _ => {}
            }
        }
    }
    if let Some(g) = game {
        return Ok(g);
    }
    match named {
        Some((name, by)) => GameDef::resolve(&name).map_err(|e| {
            anyhow::anyhow!(
                "{by} plays `{name}`: {e}\nhint: a policy of an outside environment needs the \
                 environment's server: --env grpc://HOST:PORT"
            )
        }),
        None => default
            .map(GameDef::from)
            .context("name the game with --game (no policy file to take it from)"),
    }
}

/// Plays `episodes` PK episodes of A against B: A on each side half the time, or on side
/// `a_side` in every episode. A game whose sides are not mirror images needs `a_side` (a
/// policy plays only the side it learned).
pub fn pk(
    game: &GameDef,
    a: &PolicyRef,
    b: &PolicyRef,
    episodes: usize,
    seed: u64,
    draw_margin: f64,
    a_side: Option<usize>,
) -> anyhow::Result<PkReport> {
    anyhow::ensure!(episodes >= 2, "--episodes must be at least 2");
    anyhow::ensure!(a_side.is_none_or(|s| s < 2), "--a-side is 0 or 1");
    anyhow::ensure!(
        a_side.is_some() || game.mirrored(),
        "the sides of {game} are not mirror images, so a policy plays only the side it learned: \
         say which side A plays with --a-side 0 or --a-side 1 (B plays the other)"
    );
    let mut pa = a.load(game, spac_env::derive_seed(seed, 0xa, 0))?;
    let mut pb = b.load(game, spac_env::derive_seed(seed, 0xb, 0))?;
    let mut g = game.make();
    let m = spac_env::head_to_head_seated(&mut *g, &mut *pa, &mut *pb, episodes, seed, a_side)?;
    Ok(pk_report(&m, draw_margin))
}

/// One pair of a cooperative game (both paddles on the same team): its rally.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairStats {
    /// `A + A`, `B + B` or `A + B`, with the policies' labels.
    pub pair: String,
    /// Episodes played.
    pub episodes: usize,
    /// Paddle bounces per episode.
    pub bounces: f64,
    /// Misses per episode (each ends a rally; the ball is served again).
    pub misses: f64,
    /// Bounces per rally: per episode bounces / (misses + 1) (a rally runs from a serve to a
    /// miss or the episode's end), averaged over the episodes, with its 95% CI.
    pub rally: f64,
    /// Half-width of the 95% CI of `rally`.
    pub rally_ci95: f64,
}

/// A cooperative game's evaluation: A with itself, B with itself, and A with B (A on each
/// paddle half the time). Wins and margins mean nothing between partners; the rally does.
pub fn pairs(
    game: &GameDef,
    a: &PolicyRef,
    b: &PolicyRef,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<Vec<PairStats>> {
    anyhow::ensure!(episodes >= 2, "--episodes must be at least 2");
    let mut out = Vec::with_capacity(3);
    for (k, (x, y)) in [(a, a), (b, b), (a, b)].into_iter().enumerate() {
        let k = k as u64;
        let mut px = x.load(game, spac_env::derive_seed(seed, 0xa0 + k, 0))?;
        let mut py = y.load(game, spac_env::derive_seed(seed, 0xb0 + k, 0))?;
        let mut g = game.make();
        // The same episode seeds for every pair: the pairs differ only in who plays.
        let m = head_to_head(&mut *g, &mut *px, &mut *py, episodes, seed)?;
        let n = m.events.len().max(1) as f64;
        let per = |f: &dyn Fn(&spac_env::Events) -> f64| m.events.iter().map(f).sum::<f64>() / n;
        let misses = |e: &spac_env::Events| f64::from(e.misses[0] + e.misses[1]);
        let rallies: Vec<f64> = m
            .events
            .iter()
            .map(|e| f64::from(e.paddle_bounces()) / (misses(e) + 1.0))
            .collect();
        let (rally, rally_ci95) = mean_ci95(&rallies);
        let name = |p: &PolicyRef| p.label();
        out.push(PairStats {
            pair: format!("{} + {}", name(x), name(y)),
            episodes: m.events.len(),
            bounces: per(&|e| f64::from(e.paddle_bounces())),
            misses: per(&misses),
            rally,
            rally_ci95,
        });
    }
    Ok(out)
}

/// Mean and 95% CI half-width (normal approximation) of `xs`.
fn mean_ci95(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, f64::NAN);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, 1.96 * (var / n).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_core::{PolicyVersion, Side};
    use spac_model::{AlgoConfig, new_trainer};

    fn stored(game: GameKind) -> PolicyRef {
        let t = new_trainer(
            spac_model::Algo::SpacDdpg,
            &game.spec(),
            &AlgoConfig::default(),
            3,
        )
        .unwrap();
        let snap = t.snapshot(Side::Zero, PolicyVersion(7)).unwrap();
        PolicyRef::Stored(Box::new(snap), "RUN:champion".into())
    }

    /// A policy from a league or a run's database names its game (the render of a tennis
    /// champion once defaulted to pong); built-in players alone take the default.
    #[test]
    fn a_stored_policy_names_the_game_and_built_in_players_take_the_default() {
        for game in GameKind::ALL {
            let champion = stored(game);
            let got = resolve_game_or(
                None,
                &[&champion, &PolicyRef::Scripted],
                Some(GameKind::Pong),
            );
            assert_eq!(got.unwrap().kind(), Some(game));
        }
        let only = [&PolicyRef::Random, &PolicyRef::Scripted];
        assert_eq!(
            resolve_game_or(None, &only, Some(GameKind::Pong))
                .unwrap()
                .kind(),
            Some(GameKind::Pong)
        );
        assert!(resolve_game(None, &only).is_err());
        let e = resolve_game_or(
            Some(GameKind::Pong.into()),
            &[&stored(GameKind::Tennis)],
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("tennis policy") && e.contains("pong"), "{e}");
    }
}
