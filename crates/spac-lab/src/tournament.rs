//! A round-robin PK among stored policies (`spac league tournament`): every pair plays the same
//! number of episodes on seeds derived from the pair's *versions* (so the same `seed` replays
//! the same games of a pair, whatever the entrants' order, and the league recognises them), and
//! the entrants are rated by the league's own fit ([`spac_league::skill::fit`], Bradley-Terry
//! with the league's prior), not by an incremental Elo whose result depends on the order the
//! games were played in.

use spac_core::PolicySnapshot;
use spac_league::skill::{self, PairGames};

/// One entrant: a stored policy and its league version.
#[derive(Debug, Clone)]
pub struct Entrant {
    /// Its version in the league (the pair seeds derive from it).
    pub version: u64,
    /// Its weights.
    pub snapshot: PolicySnapshot,
}

/// The games of one pair, entrants `a < b`: A's score per game in the order played (1 a win,
/// ½ a draw), and each game's reset seed.
#[derive(Debug, Clone, PartialEq)]
pub struct PairResult {
    /// First entrant (index into the entrants).
    pub a: usize,
    /// Second entrant.
    pub b: usize,
    /// A's score in each game.
    pub scores_a: Vec<f32>,
    /// Each game's reset seed (the league counts a (pair, seed) game once).
    pub seeds: Vec<u64>,
}

/// One entrant's result: its fitted rating over the tournament's games and its record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Standing {
    /// Rating on the Elo scale (the league's fit over these games alone).
    pub rating: f64,
    /// Its standard deviation relative to the entrants' mean.
    pub sd: f64,
    /// Wins, draws, losses.
    pub record: [u32; 3],
}

/// A played tournament.
#[derive(Debug, Clone, PartialEq)]
pub struct Tournament {
    /// Every pair's games, pairs in order (0, 1), (0, 2), ..., (1, 2), ...
    pub pairs: Vec<PairResult>,
    /// Per entrant, in the entrants' order.
    pub standings: Vec<Standing>,
}

/// Plays every pair of `entrants` (all of one game) for `episodes` episodes each, sides
/// alternating, and rates them. CPU-bound: call it off any async runtime.
pub fn play(entrants: &[Entrant], episodes: usize, seed: u64) -> anyhow::Result<Tournament> {
    anyhow::ensure!(entrants.len() >= 2, "a tournament needs 2 entrants");
    anyhow::ensure!(
        episodes >= 2,
        "a tournament needs at least 2 episodes per pair"
    );
    let game: spac_env::GameKind = entrants[0]
        .snapshot
        .game
        .parse()
        .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
    if let Some(other) = entrants
        .iter()
        .find(|e| e.snapshot.game != entrants[0].snapshot.game)
    {
        anyhow::bail!(
            "v{} is a {} policy and v{} a {} policy: a tournament is of one game",
            entrants[0].version,
            entrants[0].snapshot.game,
            other.version,
            other.snapshot.game
        );
    }
    let mut g = game.make();
    let mut pairs = Vec::new();
    let mut records = vec![[0u32; 3]; entrants.len()];
    for i in 0..entrants.len() {
        for j in i + 1..entrants.len() {
            // The lower version plays first: a pair's games are the same whatever the
            // entrants' order (the league's ranking, which moves between runs).
            let flip = entrants[j].version < entrants[i].version;
            let (x, y) = if flip { (j, i) } else { (i, j) };
            let mut a = spac_model::inference::FastActor::from_snapshot(&entrants[x].snapshot)?;
            let mut b = spac_model::inference::FastActor::from_snapshot(&entrants[y].snapshot)?;
            let pair_seed = spac_env::derive_seed(seed, entrants[x].version, entrants[y].version);
            let m = spac_env::head_to_head(&mut *g, &mut a, &mut b, episodes, pair_seed)?;
            let seeds = (0..episodes as u64)
                .map(|e| spac_env::derive_seed(pair_seed, 0x5eed, e))
                .collect();
            let scores_a: Vec<f32> = m
                .a_returns
                .iter()
                .zip(&m.b_returns)
                .map(|(ra, rb)| {
                    let s = match ra.partial_cmp(rb) {
                        Some(std::cmp::Ordering::Greater) => 1.0,
                        Some(std::cmp::Ordering::Less) => 0.0,
                        _ => 0.5,
                    };
                    if flip { 1.0 - s } else { s }
                })
                .collect();
            for &s in &scores_a {
                let (wi, wj) = match s {
                    s if s > 0.75 => (0, 2),
                    s if s < 0.25 => (2, 0),
                    _ => (1, 1),
                };
                records[i][wi] += 1;
                records[j][wj] += 1;
            }
            pairs.push(PairResult {
                a: i,
                b: j,
                scores_a,
                seeds,
            });
        }
    }
    let games: Vec<PairGames> = pairs
        .iter()
        .map(|p| PairGames {
            a: p.a,
            b: p.b,
            games: p.scores_a.len() as f64,
            score: p.scores_a.iter().map(|&s| f64::from(s)).sum(),
        })
        .collect();
    let prior = spac_league::RatingModel::default().prior_sd;
    let standings = skill::fit(entrants.len(), &games, prior)
        .into_iter()
        .zip(records)
        .map(|(s, record)| Standing {
            rating: s.rating,
            sd: s.sd,
            record,
        })
        .collect();
    Ok(Tournament { pairs, standings })
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_core::{PolicyVersion, Side};
    use spac_env::GameKind;
    use spac_model::{AlgoConfig, new_trainer};

    fn entrant(version: u64, seed: u64) -> Entrant {
        let t = new_trainer(
            spac_model::Algo::SpacDdpg,
            &GameKind::Push.spec(),
            &AlgoConfig::default(),
            seed,
        )
        .unwrap();
        Entrant {
            version,
            snapshot: t.snapshot(Side::Zero, PolicyVersion(version)).unwrap(),
        }
    }

    #[test]
    fn every_pair_plays_its_games_and_the_fit_follows_the_scores() {
        let es = [entrant(3, 1), entrant(8, 2), entrant(12, 3)];
        let t = play(&es, 6, 5).unwrap();
        assert_eq!(t.pairs.len(), 3);
        for (p, (a, b)) in t.pairs.iter().zip([(0, 1), (0, 2), (1, 2)]) {
            assert_eq!((p.a, p.b, p.scores_a.len(), p.seeds.len()), (a, b, 6, 6));
        }
        // Each entrant played 2 opponents x 6 games.
        for s in &t.standings {
            assert_eq!(s.record.iter().sum::<u32>(), 12, "{s:?}");
            assert!(s.rating.is_finite() && s.sd > 0.0, "{s:?}");
        }
        // With as many games per pair, a higher total score is a higher fitted rating.
        let points: Vec<f64> = t
            .standings
            .iter()
            .map(|s| f64::from(s.record[0]) + 0.5 * f64::from(s.record[1]))
            .collect();
        for i in 0..3 {
            for j in 0..3 {
                if points[i] > points[j] {
                    assert!(t.standings[i].rating > t.standings[j].rating, "{t:?}");
                }
            }
        }
    }

    #[test]
    fn a_pairs_games_depend_on_the_versions_not_the_order() {
        let (x, y, z) = (entrant(3, 1), entrant(8, 2), entrant(12, 3));
        let t1 = play(&[x.clone(), y.clone(), z.clone()], 4, 9).unwrap();
        assert_eq!(
            t1,
            play(&[x.clone(), y.clone(), z.clone()], 4, 9).unwrap(),
            "the same seed replays the same games"
        );
        // In another order, pair (x, y) is the same games seen from y's side.
        let t2 = play(&[z, y.clone(), x.clone()], 4, 9).unwrap();
        let (p1, p2) = (&t1.pairs[0], &t2.pairs[2]);
        assert_eq!((p1.a, p1.b, p2.a, p2.b), (0, 1, 1, 2));
        assert_eq!(p1.seeds, p2.seeds);
        let mirrored: Vec<f32> = p2.scores_a.iter().map(|s| 1.0 - s).collect();
        assert_eq!(p1.scores_a, mirrored);
        let t3 = play(&[x, y], 4, 10).unwrap();
        assert_ne!(
            t3.pairs[0].seeds, t1.pairs[0].seeds,
            "another seed, other games"
        );
    }

    #[test]
    fn bad_tournaments_are_errors() {
        assert!(play(&[entrant(1, 1)], 4, 0).is_err());
        assert!(play(&[entrant(1, 1), entrant(2, 2)], 1, 0).is_err());
        let mut other = entrant(2, 2);
        other.snapshot.game = "tennis".into();
        let e = play(&[entrant(1, 1), other], 4, 0).unwrap_err().to_string();
        assert!(e.contains("a tournament is of one game"), "{e}");
    }
}
