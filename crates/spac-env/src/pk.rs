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

/// One-sided 80% quantile of Student's t with `df` degrees of freedom (the power term of a
/// minimum detectable effect at 80% power).
pub fn t80(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        1.376, 1.061, 0.978, 0.941, 0.920, 0.906, 0.896, 0.889, 0.883, 0.879, 0.876, 0.873, 0.870,
        0.868, 0.866, 0.865, 0.863, 0.862, 0.861, 0.860, 0.859, 0.858, 0.858, 0.857, 0.856, 0.856,
        0.855, 0.855, 0.854, 0.854,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        _ => {
            let z = 0.841_621f64;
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

/// Paired comparison of two arms over seeds: the per-seed differences `d`, their mean with a
/// Student-t 95% interval, and two distribution-free two-sided p-values.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Paired {
    /// Seeds compared.
    pub n: usize,
    /// Mean difference.
    pub mean: f64,
    /// Half-width of its 95% interval (Student t; infinite below two seeds).
    pub ci95: f64,
    /// Seeds with a positive difference.
    pub ahead: usize,
    /// Exact two-sided p-value of Wilcoxon's signed-rank test (zeros dropped, ties averaged).
    pub wilcoxon_p: f64,
    /// Exact two-sided p-value of the sign test (zeros dropped).
    pub sign_p: f64,
    /// Minimum detectable effect: the true mean difference a paired t-test at the 5% level
    /// (two-sided) detects with 80% power given this spread and `n`,
    /// `(t(0.975, n-1) + t(0.80, n-1)) · s / sqrt(n)`. An effect smaller than this can hide.
    pub mde: f64,
}

impl Paired {
    /// Compares per-seed differences `d` (e.g. arm A's PK margin over arm B, one per seed).
    pub fn of(d: &[f64]) -> Paired {
        let (mean, ci95) = mean_ci95(d);
        let df = d.len().saturating_sub(1);
        Paired {
            mde: if df == 0 {
                f64::INFINITY
            } else {
                ci95 * (1.0 + t80(df) / t975(df))
            },
            n: d.len(),
            mean,
            ci95,
            ahead: d.iter().filter(|v| **v > 0.0).count(),
            wilcoxon_p: wilcoxon_signed_rank_p(d),
            sign_p: sign_test_p(d),
        }
    }

    /// Whether the 95% interval excludes zero on the positive side (A better than B).
    pub fn significantly_positive(&self) -> bool {
        self.mean - self.ci95 > 0.0
    }
}

/// Exact two-sided p-value of Wilcoxon's signed-rank test that the differences `d` are
/// symmetric about zero. Zero differences are dropped (Wilcoxon's convention); tied magnitudes
/// get their average rank. The null distribution of `W+` is enumerated exactly (every sign
/// pattern equally likely), so the value is right for the handful of seeds experiments use.
pub fn wilcoxon_signed_rank_p(d: &[f64]) -> f64 {
    let mut v: Vec<f64> = d
        .iter()
        .copied()
        .filter(|x| x.is_finite() && *x != 0.0)
        .collect();
    let n = v.len();
    if n == 0 {
        return 1.0;
    }
    v.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Doubled ranks stay integers with ties averaged: ranks i+1..=j share (i+1+j)/2.
    let mut rank2 = vec![0usize; n];
    let mut i = 0;
    while i < n {
        let mut j = i + 1;
        while j < n && v[j].abs() == v[i].abs() {
            j += 1;
        }
        for r in &mut rank2[i..j] {
            *r = i + 1 + j;
        }
        i = j;
    }
    let w: usize = (0..n).filter(|&k| v[k] > 0.0).map(|k| rank2[k]).sum();
    let total: usize = rank2.iter().sum();
    // counts[s]: sign patterns whose positive doubled ranks sum to s.
    let mut counts = vec![0f64; total + 1];
    counts[0] = 1.0;
    for &r in &rank2 {
        for s in (r..=total).rev() {
            counts[s] += counts[s - r];
        }
    }
    let all = 2f64.powi(n as i32);
    let lower: f64 = counts[..=w].iter().sum::<f64>() / all;
    let upper: f64 = counts[w..].iter().sum::<f64>() / all;
    (2.0 * lower.min(upper)).min(1.0)
}

/// Exact two-sided p-value of the sign test on the differences `d` (zeros dropped): the
/// binomial(n, 1/2) probability of a split at least as uneven as the one seen.
pub fn sign_test_p(d: &[f64]) -> f64 {
    let pos = d.iter().filter(|x| **x > 0.0).count();
    let n = pos + d.iter().filter(|x| **x < 0.0).count();
    if n == 0 {
        return 1.0;
    }
    let k = pos.min(n - pos);
    // P(X <= k) for X ~ Binomial(n, 1/2), by the running binomial coefficient.
    let (mut c, mut tail) = (1f64, 0f64);
    for i in 0..=k {
        if i > 0 {
            c *= (n - i + 1) as f64 / i as f64;
        }
        tail += c;
    }
    (2.0 * tail / 2f64.powi(n as i32)).min(1.0)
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
        assert!((t80(10_000) - 0.8416).abs() < 1e-3);
        assert!(t80(31) < t80(30) && t80(31) > t80(1000));
    }

    #[test]
    fn paired_tests_by_hand() {
        // Five positive differences: W+ = 15 is the largest of 32 equally likely sign patterns,
        // p = 2/32; the sign test's 5-0 split has the same probability.
        let all_up = [0.5, 1.0, 1.5, 2.0, 2.5];
        assert!((wilcoxon_signed_rank_p(&all_up) - 2.0 / 32.0).abs() < 1e-12);
        assert!((sign_test_p(&all_up) - 2.0 / 32.0).abs() < 1e-12);
        // Ranks 1..5 with rank 2 negative: W+ = 13; W+ >= 13 iff the negative ranks sum to at
        // most 2: {}, {1}, {2}, so p = 2 * 3/32.
        let one_down = [1.0, -2.0, 3.0, 4.0, 5.0];
        assert!((wilcoxon_signed_rank_p(&one_down) - 6.0 / 32.0).abs() < 1e-12);
        // Sign test 4-1: P(X <= 1) = 6/32, p = 12/32.
        assert!((sign_test_p(&one_down) - 12.0 / 32.0).abs() < 1e-12);
        // Ten seeds all ahead: 2/1024 for both.
        let ten = [1.0; 10].map(|v| v * 0.3);
        assert!((sign_test_p(&ten) - 2.0 / 1024.0).abs() < 1e-12);
        // Ties (all magnitudes equal: doubled rank 11 each) still give the extreme pattern.
        assert!((wilcoxon_signed_rank_p(&ten) - 2.0 / 1024.0).abs() < 1e-12);
        // Zeros are dropped; nothing left means no evidence.
        assert_eq!(wilcoxon_signed_rank_p(&[0.0, 0.0]), 1.0);
        assert_eq!(sign_test_p(&[]), 1.0);
        // Symmetric evidence: p = 1.
        assert!((wilcoxon_signed_rank_p(&[1.0, -1.0]) - 1.0).abs() < 1e-12);
        let p = Paired::of(&one_down);
        assert_eq!((p.n, p.ahead), (5, 4));
        assert!((p.mean - 2.2).abs() < 1e-12 && !p.significantly_positive());
        assert!(Paired::of(&all_up).significantly_positive());
        // Ten seeds of sd 1: (2.262 + 0.883) / sqrt(10) = 0.9945.
        let sd_one: Vec<f64> = (0..10)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let s = (10.0f64 / 9.0).sqrt();
        let m = Paired::of(&sd_one).mde;
        assert!((m - 3.145 * s / 10f64.sqrt()).abs() < 1e-9, "{m}");
        assert!(Paired::of(&[1.0]).mde.is_infinite());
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
