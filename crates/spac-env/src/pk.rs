//! The paper's "PK" (head-to-head) statistics: per-policy mean episode return with a 95%
//! confidence interval, win / draw / loss counts and game metrics, from a [`Matchup`].
//!
//! The interval is Student's t: `mean ± t(0.975, n-1) · s / sqrt(n)` with the sample standard
//! deviation `s`. An episode is a win for the policy whose return is higher by more than the draw
//! margin.

use crate::play::Matchup;

/// One policy's side of a PK series.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct PkSide {
    /// Mean episode return.
    pub mean: f64,
    /// Half-width of the 95% confidence interval of the mean.
    pub ci95: f64,
    /// Episodes won.
    pub wins: usize,
    /// Episodes drawn.
    pub draws: usize,
    /// Episodes lost.
    pub losses: usize,
    /// Episodes played.
    pub episodes: usize,
    /// Mean ball contacts per episode by this policy's players (paddle bounces, hits, kicks).
    pub hits: f64,
    /// Mean points or goals per episode scored by this policy.
    pub scores: f64,
}

/// Both policies' results and the shared metrics.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct PkReport {
    /// Policy A.
    pub a: PkSide,
    /// Policy B.
    pub b: PkSide,
    /// Mean of A's return minus B's, per episode.
    pub margin: f64,
    /// 95% confidence half-width of that margin (paired).
    pub margin_ci95: f64,
    /// Mean paddle bounces per episode (both sides; the paper's pong metric).
    pub paddle_bounces: f64,
}

impl PkReport {
    /// Whether A's margin over B is positive beyond its 95% interval.
    pub fn a_significantly_better(&self) -> bool {
        self.margin - self.margin_ci95 > 0.0
    }
}

/// Two-sided 97.5% quantile of Student's t with `df` degrees of freedom.
pub fn t975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        // Cornish-Fisher expansion around the normal quantile 1.959964.
        _ => {
            let z = 1.959_964f64;
            let d = df as f64;
            z + (z.powi(3) + z) / (4.0 * d)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * d * d)
        }
    }
}

/// Mean and 95% confidence half-width of `x` (infinite for fewer than two values).
pub fn mean_ci95(x: &[f64]) -> (f64, f64) {
    let n = x.len();
    if n == 0 {
        return (0.0, f64::INFINITY);
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::INFINITY);
    }
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, t975(n - 1) * (var / n as f64).sqrt())
}

/// The PK report of a series; `draw_margin` is the return difference at or below which an
/// episode is a draw.
pub fn pk_report(m: &Matchup, draw_margin: f64) -> PkReport {
    let a: Vec<f64> = m.a_returns.iter().map(|&v| f64::from(v)).collect();
    let b: Vec<f64> = m.b_returns.iter().map(|&v| f64::from(v)).collect();
    let diff: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
    let (mut wa, mut wb, mut d) = (0, 0, 0);
    for x in &diff {
        if x.abs() <= draw_margin {
            d += 1;
        } else if *x > 0.0 {
            wa += 1;
        } else {
            wb += 1;
        }
    }
    let n = diff.len();
    let per = |f: &dyn Fn(&crate::Events) -> u32| -> f64 {
        if n == 0 {
            0.0
        } else {
            m.events.iter().map(|e| f64::from(f(e))).sum::<f64>() / n as f64
        }
    };
    let (margin, margin_ci95) = mean_ci95(&diff);
    // One policy's line; `i` is its side in the events (A = 0, B = 1).
    let side = |returns: &[f64], wins, losses, i: usize| {
        let (mean, ci95) = mean_ci95(returns);
        PkSide {
            mean,
            ci95,
            wins,
            draws: d,
            losses,
            episodes: n,
            hits: per(&|e| e.hits[i]),
            scores: per(&|e| e.scores[i]),
        }
    };
    PkReport {
        a: side(&a, wa, wb, 0),
        b: side(&b, wb, wa, 1),
        margin,
        margin_ci95,
        paddle_bounces: per(&|e| e.paddle_bounces()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Events;

    #[test]
    fn mean_and_interval_by_hand() {
        // mean 2, sample sd 1, t(0.975, 2) = 4.303: half-width 4.303 / sqrt(3) = 2.4843.
        let (m, c) = mean_ci95(&[1.0, 2.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-12);
        assert!((c - 4.303 / 3f64.sqrt()).abs() < 1e-9, "{c}");
        assert!(mean_ci95(&[5.0]).1.is_infinite());
        // Large df approaches the normal quantile; df 49 is ~2.0096.
        assert!((t975(49) - 2.0096).abs() < 2e-3, "{}", t975(49));
        assert!((t975(10_000) - 1.96).abs() < 1e-3);
        assert!(t975(31) < t975(30) && t975(31) > t975(1000));
    }

    #[test]
    fn wins_draws_losses_and_metrics_with_sides_swapped_back() {
        let ev = |h0, h1, s0| Events {
            hits: [h0, h1],
            scores: [s0, 0],
            ..Events::default()
        };
        let m = Matchup {
            a_returns: vec![1.0, 0.5, -1.0, 2.0],
            b_returns: vec![0.0, 0.5, 1.0, -2.0],
            events: vec![ev(2, 1, 1), ev(0, 0, 0), ev(1, 3, 0), ev(4, 0, 1)],
        };
        let r = pk_report(&m, 0.0);
        assert_eq!((r.a.wins, r.a.draws, r.a.losses), (2, 1, 1));
        assert_eq!((r.b.wins, r.b.draws, r.b.losses), (1, 1, 2));
        assert!((r.a.mean - 0.625).abs() < 1e-12 && (r.b.mean + 0.125).abs() < 1e-12);
        assert!((r.margin - 0.75).abs() < 1e-12);
        assert!((r.a.hits - 7.0 / 4.0).abs() < 1e-12 && (r.b.hits - 1.0).abs() < 1e-12);
        assert!((r.paddle_bounces - 11.0 / 4.0).abs() < 1e-12);
        assert!((r.a.scores - 0.5).abs() < 1e-12);
        // With a draw margin of 1, only the 4-point and the 2-point gaps count.
        let r = pk_report(&m, 1.0);
        assert_eq!((r.a.wins, r.a.draws, r.a.losses), (1, 2, 1));
        assert!(!r.a_significantly_better());
    }
}
