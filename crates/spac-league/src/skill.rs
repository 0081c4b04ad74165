//! Ratings with uncertainty: a Bradley-Terry (Elo-scale) maximum a posteriori fit over every
//! game at once, as BayesElo and KataGo's rating tools do, instead of incremental Elo updates
//! whose order and step size decide the result.
//!
//! Player `i` has strength `θ_i`; it scores against `j` with probability
//! `σ(θ_i − θ_j) = 1 / (1 + e^{θ_j − θ_i})`. A game is worth 1 (win), ½ (draw) or 0, so a
//! pair's games enter the likelihood as `s_ij log σ(θ_i − θ_j) + (n_ij − s_ij) log σ(θ_j − θ_i)`.
//! A Gaussian prior `θ_i ~ N(0, τ²)` keeps players that won or lost every game finite and
//! fixes the scale's origin. The posterior is log-concave, so Newton's method (a Cholesky solve
//! per step) finds its maximum. The uncertainty is the Laplace approximation (the inverse
//! negative Hessian there is the covariance), taken *relative to the population's mean*:
//! games say nothing about where the whole population sits, only the prior does, so an
//! absolute deviation would be mostly that shared, meaningless offset (√(τ²/n) for n
//! players). `sd_i` is the deviation of `θ_i − mean θ`, which is what comparing two players'
//! bounds needs. Ratings are reported on the Elo scale (`1200 + θ · 400 / ln 10`: 400 points
//! are 10:1 odds), like the league's incremental Elo.

use nalgebra::{DMatrix, DVector};

/// Elo points per natural log-odds unit (`400 / ln 10`).
pub const ELO_PER_NAT: f64 = 400.0 / std::f64::consts::LN_10;
/// The rating of a player of prior-mean strength.
pub const ORIGIN: f64 = 1200.0;

/// Games between two players: `games` of them, of which `score` points went to `a` (a win
/// counts 1, a draw ½).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairGames {
    /// First player (an index below the fit's player count).
    pub a: usize,
    /// Second player.
    pub b: usize,
    /// Games played.
    pub games: f64,
    /// Points `a` scored in them (`0..=games`).
    pub score: f64,
}

/// A fitted rating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Skill {
    /// Rating on the Elo scale.
    pub rating: f64,
    /// Its standard deviation relative to the population's mean (Elo points).
    pub sd: f64,
}

impl Skill {
    /// The lower end of the two-sided 95% interval (`rating − 1.96 sd`).
    pub fn lower(&self) -> f64 {
        self.rating - 1.96 * self.sd
    }
}

/// The fit of `players` players to `games` with prior standard deviation `prior_sd` (Elo
/// points, > 0). Pairs naming a player out of range, or themselves, and non-finite or
/// impossible counts are ignored.
pub fn fit(players: usize, games: &[PairGames], prior_sd: f64) -> Vec<Skill> {
    if players == 0 {
        return Vec::new();
    }
    let tau = (prior_sd / ELO_PER_NAT).max(1e-6);
    let precision = 1.0 / (tau * tau);
    let valid: Vec<PairGames> = games
        .iter()
        .copied()
        .filter(|g| {
            g.a < players
                && g.b < players
                && g.a != g.b
                && g.games.is_finite()
                && g.score.is_finite()
                && g.games > 0.0
                && (0.0..=g.games).contains(&g.score)
        })
        .collect();
    let mut theta = DVector::<f64>::zeros(players);
    let mut neg_hessian = DMatrix::<f64>::zeros(players, players);
    for _ in 0..100 {
        let mut grad = -&theta * precision;
        neg_hessian.fill(0.0);
        neg_hessian.fill_diagonal(precision);
        for g in &valid {
            let p = sigmoid(theta[g.a] - theta[g.b]);
            let r = g.score - g.games * p;
            grad[g.a] += r;
            grad[g.b] -= r;
            let w = g.games * p * (1.0 - p);
            neg_hessian[(g.a, g.a)] += w;
            neg_hessian[(g.b, g.b)] += w;
            neg_hessian[(g.a, g.b)] -= w;
            neg_hessian[(g.b, g.a)] -= w;
        }
        // Positive definite (the prior's precision is on the diagonal): always solvable.
        let Some(chol) = neg_hessian.clone().cholesky() else {
            break;
        };
        let step = chol.solve(&grad);
        theta += &step;
        if step.amax() < 1e-10 {
            break;
        }
    }
    // The curvature at the optimum (recomputed: the loop's is one step old).
    neg_hessian.fill(0.0);
    neg_hessian.fill_diagonal(precision);
    for g in &valid {
        let p = sigmoid(theta[g.a] - theta[g.b]);
        let w = g.games * p * (1.0 - p);
        neg_hessian[(g.a, g.a)] += w;
        neg_hessian[(g.b, g.b)] += w;
        neg_hessian[(g.a, g.b)] -= w;
        neg_hessian[(g.b, g.a)] -= w;
    }
    let cov = neg_hessian
        .cholesky()
        .map(|c| c.inverse())
        .unwrap_or_else(|| DMatrix::from_diagonal_element(players, players, tau * tau));
    // Var(θ_i − mean θ) = C_ii − 2 mean_j C_ij + mean_jk C_jk.
    let n = players as f64;
    let row_means: Vec<f64> = (0..players).map(|i| cov.row(i).sum() / n).collect();
    let grand = row_means.iter().sum::<f64>() / n;
    (0..players)
        .map(|i| Skill {
            rating: ORIGIN + theta[i] * ELO_PER_NAT,
            sd: (cov[(i, i)] - 2.0 * row_means[i] + grand).max(0.0).sqrt() * ELO_PER_NAT,
        })
        .collect()
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Two players, 10 games, 7.5 points to the first. By symmetry θ_a = x = −θ_b, and the
    /// posterior's stationarity condition is `7.5 − 10 σ(2x) − x / τ² = 0`, solved here by
    /// bisection, independently of the Newton fit; its curvature matrix is
    /// `[[w + λ, −w], [−w, w + λ]]` with `w = 10 p (1 − p)`, so `Var(θ_a − θ_b) = 2 / (2w + λ)`
    /// and each player's deviation from the pair's mean has a quarter of that.
    #[test]
    fn two_players_match_the_hand_computed_posterior() {
        let games = [PairGames {
            a: 0,
            b: 1,
            games: 10.0,
            score: 7.5,
        }];
        let prior_sd = 400.0;
        let tau = prior_sd / ELO_PER_NAT;
        let lambda = 1.0 / (tau * tau);
        let (mut lo, mut hi) = (0.0f64, 5.0f64);
        for _ in 0..200 {
            let x = 0.5 * (lo + hi);
            if 7.5 - 10.0 * sigmoid(2.0 * x) - lambda * x > 0.0 {
                lo = x;
            } else {
                hi = x;
            }
        }
        let x = 0.5 * (lo + hi);
        let p = sigmoid(2.0 * x);
        let w = 10.0 * p * (1.0 - p);
        let var = 2.0 / (2.0 * w + lambda) / 4.0;
        let s = fit(2, &games, prior_sd);
        assert!(
            (s[0].rating - (ORIGIN + x * ELO_PER_NAT)).abs() < 1e-6,
            "{s:?}"
        );
        assert!(
            (s[1].rating - (ORIGIN - x * ELO_PER_NAT)).abs() < 1e-6,
            "{s:?}"
        );
        assert!((s[0].sd - var.sqrt() * ELO_PER_NAT).abs() < 1e-6, "{s:?}");
        assert!((s[0].sd - s[1].sd).abs() < 1e-9);

        // Without a prior to speak of, the gap is the classical 400 log10(7.5 / 2.5).
        let flat = fit(2, &games, 1e7);
        let gap = flat[0].rating - flat[1].rating;
        assert!((gap - 400.0 * 3f64.log10()).abs() < 1e-3, "{gap}");
    }

    #[test]
    fn no_games_leave_the_prior_and_a_clean_sweep_stays_finite() {
        // Three unknown players: each one's deviation from their mean is τ √(2/3).
        let s = fit(3, &[], 350.0);
        for k in &s {
            assert!((k.rating - ORIGIN).abs() < 1e-12);
            assert!((k.sd - 350.0 * (2.0f64 / 3.0).sqrt()).abs() < 1e-9, "{k:?}");
        }
        let sweep = [PairGames {
            a: 0,
            b: 1,
            games: 50.0,
            score: 50.0,
        }];
        let s = fit(2, &sweep, 400.0);
        assert!(
            s[0].rating.is_finite() && s[0].rating > s[1].rating + 400.0,
            "{s:?}"
        );
        // Junk pairs are ignored, not trusted.
        let junk = [
            PairGames {
                a: 0,
                b: 0,
                games: 5.0,
                score: 5.0,
            },
            PairGames {
                a: 0,
                b: 7,
                games: 5.0,
                score: 5.0,
            },
            PairGames {
                a: 0,
                b: 1,
                games: f64::NAN,
                score: 1.0,
            },
            PairGames {
                a: 0,
                b: 1,
                games: 2.0,
                score: 3.0,
            },
        ];
        assert_eq!(fit(2, &junk, 400.0), fit(2, &[], 400.0));
    }

    /// Eight players 100 Elo apart play 150 games per pair (draws when a uniform draw lands
    /// near the win probability); the fit recovers their order exactly and every strength,
    /// centred, within three of its standard deviations. More games, smaller deviations.
    #[test]
    fn a_synthetic_population_is_rated_in_its_true_order() {
        let truth: Vec<f64> = (0..8).map(|i| (i as f64 - 3.5) * 100.0).collect();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
        let mut games = Vec::new();
        let mut few = Vec::new();
        for a in 0..8 {
            for b in (a + 1)..8 {
                let p = sigmoid((truth[a] - truth[b]) / ELO_PER_NAT);
                let mut score = 0.0;
                let mut first = 0.0;
                for g in 0..150 {
                    let u: f64 = rng.random();
                    let pts = if (u - p).abs() < 0.02 {
                        0.5
                    } else if u < p {
                        1.0
                    } else {
                        0.0
                    };
                    score += pts;
                    if g < 15 {
                        first += pts;
                    }
                }
                games.push(PairGames {
                    a,
                    b,
                    games: 150.0,
                    score,
                });
                few.push(PairGames {
                    a,
                    b,
                    games: 15.0,
                    score: first,
                });
            }
        }
        let s = fit(8, &games, 400.0);
        let mut order: Vec<usize> = (0..8).collect();
        order.sort_by(|&i, &j| s[i].rating.total_cmp(&s[j].rating));
        assert_eq!(order, (0..8).collect::<Vec<_>>(), "{s:?}");
        let mean = s.iter().map(|k| k.rating).sum::<f64>() / 8.0;
        for (k, t) in s.iter().zip(&truth) {
            let err = (k.rating - mean) - t;
            assert!(err.abs() < 3.0 * k.sd, "error {err:.1} vs sd {:.1}", k.sd);
        }
        let sparse = fit(8, &few, 400.0);
        for (a, b) in sparse.iter().zip(&s) {
            assert!(a.sd > 2.0 * b.sd, "{} vs {}", a.sd, b.sd);
        }
    }
}
