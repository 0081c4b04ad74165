//! Elo ratings as pure functions (the ghost trainer of Unity ML-Agents rates its snapshots the
//! same way, with K = 16 and a starting rating of 1200).
//!
//! Who starts where is the league's policy, documented with the store (and in the crate docs): a new version of a
//! side starts at the rating of that side's latest rated version, except that the loser's first
//! version after a replacement starts at the winner's rating (it *is* a copy of the winner).

/// Rating of a version that has nothing to inherit.
pub const INITIAL_ELO: f64 = 1200.0;

/// Expected score of a player rated `ra` against one rated `rb` (between 0 and 1).
pub fn expected(ra: f64, rb: f64) -> f64 {
    1.0 / (1.0 + 10f64.powf((rb - ra) / 400.0))
}

/// New ratings of A and B after a game in which A scored `score_a` (1 win, 0.5 draw, 0 loss),
/// with step size `k`. The sum of both ratings is unchanged.
pub fn update(ra: f64, rb: f64, score_a: f64, k: f64) -> (f64, f64) {
    let delta = k * (score_a - expected(ra, rb));
    (ra + delta, rb - delta)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-3
    }

    #[test]
    fn equal_ratings_win_moves_half_of_k() {
        // E = 1 / (1 + 10^0) = 0.5; 1200 + 32 * (1 - 0.5) = 1216, 1200 - 16 = 1184.
        assert!(close(expected(1200.0, 1200.0), 0.5));
        let (a, b) = update(1200.0, 1200.0, 1.0, 32.0);
        assert!(close(a, 1216.0) && close(b, 1184.0), "{a} {b}");
        // A draw between equals changes nothing.
        assert_eq!(update(1200.0, 1200.0, 0.5, 32.0), (1200.0, 1200.0));
    }

    #[test]
    fn favourite_losing_drops_more() {
        // E_A = 1 / (1 + 10^(-200/400)) = 1 / (1 + 0.316228) = 0.759747.
        // A (1400) loses with K = 16: 1400 + 16 * (0 - 0.759747) = 1387.844;
        // B: 1200 + 16 * 0.759747 = 1212.156.
        assert!(close(expected(1400.0, 1200.0), 0.759747));
        let (a, b) = update(1400.0, 1200.0, 0.0, 16.0);
        assert!(close(a, 1387.844) && close(b, 1212.156), "{a} {b}");
    }
}
