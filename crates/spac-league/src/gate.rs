//! The gate: when a challenger becomes the run's champion, as pure functions.
//!
//! The league keeps **one champion per run** (per side when the sides are fixed, below): the
//! last snapshot the gate promoted. Everything
//! that names "the champion" (`Standings`, `GetPolicy(champion)`, `league://…/champion`,
//! `RUN:champion`, `spac train`'s progress bar, summary and final PK, pruning) reads that one
//! record, so they cannot disagree, and it survives restarts and `--resume` (it is a row of
//! the league's database, not a computation over ratings that move).
//!
//! Why a gate and not "the best rating": self-play games only meet contemporaries, so every
//! snapshot's rating is uncertain by about the same ± 275 Elo, and a rule such as "best lower
//! bound" rewards whoever collected the most early games (measured: an untrained v1 stayed
//! champion after a 40k-step push run, losing 48 of 50 to the scripted player). As AlphaZero's
//! evaluator does, a challenger is promoted only after it has *beaten the incumbent* over
//! enough games played for that purpose:
//!
//! - the **challenger** is the newest stored snapshot (of either side: observations are
//!   mirrored, so any snapshot can play any seat) newer than every snapshot judged so far;
//!   snapshots published while one is judged are skipped, so the gate keeps up with training,
//!   and so are snapshots with the weights of one already judged (same content hash): the same
//!   policy tested again and again would pass by chance sooner or later;
//! - the **incumbent** is the champion, or the uniform random player while there is none: the
//!   first champion is the first snapshot that beats random, never an untrained v1 by default;
//! - it plays the incumbent in rounds of [`GateConfig::round_games`] games, seats alternating,
//!   every game from its own reset seed; after each round the mean score `m` (win 1, draw ½)
//!   is tested: `z = (m − ½) / se`, with one extra win and one extra loss added (so a round won
//!   in full has a finite `z`) and `se` the standard error of the per-game scores;
//! - it also plays [`GateConfig::gauntlet_games`] games against each of the
//!   [`GateConfig::gauntlet`] previous champions and the random player (the gauntlet); these
//!   rate it against the past (they tie the fit's population together, see `store::fit`) and
//!   veto it when one of them beats it significantly (a challenger that beats the champion but
//!   lost the ability the previous champion had, the cycle self-play is known for);
//! - **promote** when `z ≥ z_crit` and no gauntlet member beats it (`z_g > −z_crit`); **reject**
//!   when `z ≤ −z_crit`, when the gauntlet vetoes, or after [`GateConfig::max_rounds`] rounds.
//!
//! **Sides that are not mirror images** (`RegisterRunRequest.fixed_sides`: an outside
//! environment whose sides differ in shape): a snapshot plays only its own side, so a
//! challenger cannot meet its incumbent. Each side then has its own champion and its own
//! challenges (the sides take turns): the challenger and the incumbent of its side (the random
//! player before the first) each play that side against the **same opponent from the same
//! reset seed**, the other side's champion in even games and the random player in odd ones,
//! and the game's score is who of the two did better (a paired comparison: the seed's luck
//! cancels). The rule above then applies unchanged, gauntlet included (that side's earlier
//! champions and the random player).
//!
//! `z_crit` defaults to 2.4, a little above Pocock's constant for three looks at a one-sided
//! 2.5% level (2.289), because the scores are discrete: a challenger exactly as strong as the
//! champion (decisive games, rounds of 40) is then promoted with probability below 2.5% over
//! all its rounds (the exact figure, over every path, is computed by a test).

/// The gate's settings (`[league.gate]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateConfig {
    /// Games against the incumbent per round (even: seats alternate).
    pub round_games: u32,
    /// Rounds before a challenger that has not shown it is better is rejected.
    pub max_rounds: u32,
    /// Critical value of the test (both for promotion and for the early stops).
    pub z_crit: f64,
    /// Previous champions in the gauntlet (besides the random player).
    pub gauntlet: u32,
    /// Games against each gauntlet member (once per challenger).
    pub gauntlet_games: u32,
    /// How long a claimed game is reserved for its rater (ms) before it is handed out again.
    pub lease_ms: u32,
}

impl Default for GateConfig {
    fn default() -> Self {
        GateConfig {
            round_games: 40,
            max_rounds: 3,
            z_crit: 2.4,
            gauntlet: 2,
            gauntlet_games: 20,
            lease_ms: 30_000,
        }
    }
}

impl GateConfig {
    /// Checks the settings, naming the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        if self.round_games < 2 || !self.round_games.is_multiple_of(2) {
            return Err(format!(
                "gate.round_games must be even and at least 2 (seats alternate), not {}",
                self.round_games
            ));
        }
        if self.max_rounds == 0 || self.max_rounds > 100 {
            return Err(format!(
                "gate.max_rounds must be 1 to 100, not {}",
                self.max_rounds
            ));
        }
        if !(self.z_crit.is_finite() && self.z_crit > 0.0) {
            return Err(format!(
                "gate.z_crit must be a positive number, not {}",
                self.z_crit
            ));
        }
        if self.gauntlet > 16 {
            return Err(format!(
                "gate.gauntlet must be at most 16, not {}",
                self.gauntlet
            ));
        }
        if !self.gauntlet_games.is_multiple_of(2) || self.gauntlet_games > 1000 {
            return Err(format!(
                "gate.gauntlet_games must be even and at most 1000, not {}",
                self.gauntlet_games
            ));
        }
        if self.lease_ms < 100 {
            return Err(format!(
                "gate.lease_ms must be at least 100, not {}",
                self.lease_ms
            ));
        }
        Ok(())
    }
}

/// Games of the challenger against one opponent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Record {
    /// Won by the challenger.
    pub wins: u64,
    /// Drawn.
    pub draws: u64,
    /// Lost.
    pub losses: u64,
}

impl Record {
    /// Games played.
    pub fn games(&self) -> u64 {
        self.wins + self.draws + self.losses
    }

    /// The challenger's points (win 1, draw ½).
    pub fn points(&self) -> f64 {
        self.wins as f64 + 0.5 * self.draws as f64
    }

    /// Adds a game by the challenger's score (> ¾ a win, < ¼ a loss, else a draw).
    pub fn add(&mut self, score: f64) {
        if score > 0.75 {
            self.wins += 1;
        } else if score < 0.25 {
            self.losses += 1;
        } else {
            self.draws += 1;
        }
    }

    /// `z = (m − ½) / se` of the mean score with one win and one loss added (0 without
    /// games): how many standard errors the challenger is above an even match.
    pub fn z(&self) -> f64 {
        let (w, d, l) = (
            self.wins as f64 + 1.0,
            self.draws as f64,
            self.losses as f64 + 1.0,
        );
        let n = w + d + l;
        if self.games() == 0 {
            return 0.0;
        }
        let m = (w + 0.5 * d) / n;
        let var = (w * (1.0 - m).powi(2) + d * (0.5 - m).powi(2) + l * m * m) / n;
        let se = (var / n).sqrt();
        if se > 0.0 { (m - 0.5) / se } else { 0.0 }
    }
}

/// What the gate says after a look.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Not decided: play the next round (or finish this one).
    Continue,
    /// The challenger becomes the champion.
    Promote,
    /// The challenger is set aside.
    Reject,
}

/// The gate's decision from the challenger's record against the incumbent and against each
/// gauntlet member. Decides only at the end of a round (a whole number of rounds against the
/// incumbent and every gauntlet member's games played); otherwise [`Decision::Continue`].
pub fn decide(incumbent: &Record, gauntlet: &[Record], cfg: &GateConfig) -> Decision {
    let n = incumbent.games();
    let round = u64::from(cfg.round_games.max(1));
    if n == 0 || !n.is_multiple_of(round) {
        return Decision::Continue;
    }
    if gauntlet
        .iter()
        .any(|g| g.games() < u64::from(cfg.gauntlet_games))
    {
        return Decision::Continue;
    }
    if gauntlet.iter().any(|g| g.z() <= -cfg.z_crit) {
        return Decision::Reject;
    }
    let z = incumbent.z();
    if z >= cfg.z_crit {
        Decision::Promote
    } else if z <= -cfg.z_crit || n / round >= u64::from(cfg.max_rounds) {
        Decision::Reject
    } else {
        Decision::Continue
    }
}

/// Games wanted against the incumbent now: the rounds begun so far (the next one once the
/// last is complete), at most `max_rounds`.
pub fn incumbent_games_wanted(played: u64, cfg: &GateConfig) -> u64 {
    let round = u64::from(cfg.round_games.max(1));
    let rounds = (played / round + 1).min(u64::from(cfg.max_rounds));
    rounds * round
}

/// The reset seed of game `index` between `challenger` and `opponent` in run `run_id`: a
/// hash of all four, so every game of every pair has its own episode (splitmix64 over an
/// FNV-1a hash of the run id).
pub fn game_seed(run_id: &str, challenger: u64, opponent: u64, index: u64) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in run_id.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    let mut x = h;
    for v in [challenger, opponent, index] {
        x = splitmix(x ^ v);
    }
    x
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(wins: u64, draws: u64, losses: u64) -> Record {
        Record {
            wins,
            draws,
            losses,
        }
    }

    #[test]
    fn z_by_hand() {
        // 30 wins, 10 losses → with the added pair 31 / 11 of 42: m = 31/42,
        // var = (31 (11/42)² + 11 (31/42)²) / 42 = 31·11/42², se = √(31·11)/42^1.5,
        // z = (31/42 − 1/2) / se = (62 − 42)/84 · 42^1.5 / √341 = 20·√42 / (2·√341).
        let want = 20.0 * 42f64.sqrt() / (2.0 * 341f64.sqrt());
        assert!(
            (rec(30, 0, 10).z() - want).abs() < 1e-12,
            "{}",
            rec(30, 0, 10).z()
        );
        // Symmetric, zero at an even score, finite when every game is won.
        assert!((rec(10, 0, 30).z() + want).abs() < 1e-12);
        assert_eq!(rec(20, 0, 20).z(), 0.0);
        assert_eq!(rec(0, 40, 0).z(), 0.0);
        assert!(rec(40, 0, 0).z().is_finite() && rec(40, 0, 0).z() > 10.0);
        assert_eq!(rec(0, 0, 0).z(), 0.0);
    }

    #[test]
    fn promotes_a_clear_winner_at_the_end_of_a_round_only() {
        let cfg = GateConfig::default();
        let g = [rec(10, 0, 10), rec(20, 0, 0), rec(15, 0, 5)];
        assert_eq!(decide(&rec(30, 0, 9), &g, &cfg), Decision::Continue);
        assert_eq!(decide(&rec(30, 0, 10), &g, &cfg), Decision::Promote);
        // Not before the gauntlet is played.
        let short = [rec(5, 0, 5), rec(20, 0, 0), rec(15, 0, 5)];
        assert_eq!(decide(&rec(30, 0, 10), &short, &cfg), Decision::Continue);
    }

    #[test]
    fn an_even_match_continues_then_is_rejected_after_max_rounds() {
        let cfg = GateConfig::default();
        assert_eq!(decide(&rec(20, 0, 20), &[], &cfg), Decision::Continue);
        assert_eq!(decide(&rec(40, 0, 40), &[], &cfg), Decision::Continue);
        assert_eq!(decide(&rec(60, 0, 60), &[], &cfg), Decision::Reject);
        assert_eq!(incumbent_games_wanted(0, &cfg), 40);
        assert_eq!(incumbent_games_wanted(39, &cfg), 40);
        assert_eq!(incumbent_games_wanted(40, &cfg), 80);
        assert_eq!(incumbent_games_wanted(120, &cfg), 120);
    }

    #[test]
    fn a_clear_loser_or_a_gauntlet_veto_is_rejected() {
        let cfg = GateConfig::default();
        assert_eq!(decide(&rec(8, 0, 32), &[], &cfg), Decision::Reject);
        // Beats the champion, but an earlier champion beats it clearly.
        assert_eq!(
            decide(&rec(35, 0, 5), &[rec(2, 0, 18)], &cfg),
            Decision::Reject
        );
        assert_eq!(
            decide(&rec(35, 0, 5), &[rec(8, 0, 12)], &cfg),
            Decision::Promote
        );
    }

    #[test]
    fn an_equal_challenger_is_rarely_promoted() {
        // Exact probability, over every path of three rounds of fair coin flips (40 games
        // each), that the sequential test promotes: Pocock's boundary keeps it below 2.5%.
        let cfg = GateConfig::default();
        let binom = |n: u64, k: u64| -> f64 {
            (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64) * 0.5f64.powi(n as i32)
        };
        // dist[w] = probability of w wins after the rounds so far, among undecided paths.
        let mut dist = vec![1.0f64];
        let mut promoted = 0.0;
        for round in 1..=cfg.max_rounds as u64 {
            let mut next = vec![0.0; dist.len() + 40];
            for (w0, p0) in dist.iter().enumerate() {
                for k in 0..=40u64 {
                    next[w0 + k as usize] += p0 * binom(40, k);
                }
            }
            dist = vec![0.0; next.len()];
            for (w, p) in next.iter().enumerate() {
                let r = rec(w as u64, 0, round * 40 - w as u64);
                match decide(&r, &[], &cfg) {
                    Decision::Promote => promoted += p,
                    Decision::Continue => dist[w] = *p,
                    Decision::Reject => {}
                }
            }
        }
        assert!(promoted < 0.025, "false promotion probability {promoted}");
        assert!(
            promoted > 0.005,
            "the test is not absurdly strict: {promoted}"
        );
    }

    #[test]
    fn seeds_differ_by_every_input() {
        let s = game_seed("r", 5, 3, 0);
        assert_ne!(s, game_seed("r", 5, 3, 1));
        assert_ne!(s, game_seed("r", 3, 5, 0));
        assert_ne!(s, game_seed("q", 5, 3, 0));
        assert_eq!(s, game_seed("r", 5, 3, 0));
    }

    #[test]
    fn settings_are_checked() {
        assert!(GateConfig::default().validate().is_ok());
        let bad = GateConfig {
            round_games: 7,
            ..GateConfig::default()
        };
        assert!(bad.validate().unwrap_err().contains("round_games"));
    }
}
