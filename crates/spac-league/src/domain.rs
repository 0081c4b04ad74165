//! The league's own records: what the store is asked to apply and what it answers, as plain
//! types (no wire messages). The service turns requests into these and these into replies
//! (`convert`); the store never sees `spac_proto`.

use spac_core::pool::{Assignment, Opponent, PoolConfig};
use spac_core::{MatchResult, Side};

/// The replacement rule as a run registers it. Kept as sent (the margin in f64, the window in
/// u32) so a re-registration compares exactly; [`crate::run::rule_config`] makes the rule's
/// configuration of it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct ReplacementRule {
    /// Episodes in the window the rule looks at.
    pub(crate) window: u32,
    /// Mean return margin (winner minus loser) that triggers a replacement.
    pub(crate) margin: f64,
    /// Off: results are recorded and rated, nobody is replaced.
    pub(crate) enabled: bool,
    /// A replacement needs results from this many distinct workers (updated, not compared, on
    /// re-registration).
    pub(crate) min_workers: u32,
}

/// Plausible results of a run's game.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ResultBounds {
    /// Lowest return an episode can score.
    pub(crate) min_return: f64,
    /// Highest return an episode can score.
    pub(crate) max_return: f64,
    /// Longest episode in steps (0: unbounded).
    pub(crate) max_length: u32,
}

/// A registration of a run (new, or again with updated settings).
#[derive(Debug, Clone)]
pub(crate) struct NewRun {
    /// Run.
    pub(crate) run_id: String,
    /// Game name.
    pub(crate) game: String,
    /// Algorithm name.
    pub(crate) algo: String,
    /// The replacement rule.
    pub(crate) rule: ReplacementRule,
    /// The game's result bounds (None: only finiteness is checked).
    pub(crate) bounds: Option<ResultBounds>,
    /// Results must name versions announced for their side.
    pub(crate) check_versions: bool,
    /// The opponent pool (checked; updated on re-registration).
    pub(crate) pool: PoolConfig,
    /// The sides are not mirror images: one champion per side (updated on re-registration).
    pub(crate) fixed_sides: bool,
}

/// What a registration did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Registered {
    /// The run was new.
    pub(crate) created: bool,
    /// Sequence number of the run's last replacement (0: none).
    pub(crate) last_sequence: u64,
}

/// One validated episode report.
#[derive(Debug, Clone)]
pub(crate) struct Report {
    /// Run.
    pub(crate) run_id: String,
    /// Reporting worker.
    pub(crate) worker_id: String,
    /// Per-worker id.
    pub(crate) report_id: u64,
    /// Returns as sent (f64).
    pub(crate) returns: [f64; 2],
    /// The result the rule sees.
    pub(crate) result: MatchResult,
    /// Game metrics, encoded as sent (a `GameEvents` message), stored as they are.
    pub(crate) events: Option<Vec<u8>>,
    /// The frozen opponent the episode was played against (None: self-play; never
    /// [`Opponent::Latest`]).
    pub(crate) opponent: Option<Assignment>,
}

/// What the league answers a report.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ReportAck {
    /// The report was applied before (a retry): nothing was recorded now.
    pub(crate) duplicate: bool,
    /// Episodes the run has recorded.
    pub(crate) episodes: u64,
    /// The replacement the report triggered (the first time it was applied).
    pub(crate) replacement: Option<ReplacementEvent>,
}

/// A replacement: the loser's learner continues from a copy of the winner.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ReplacementEvent {
    /// Run.
    pub(crate) run_id: String,
    /// The run's replacement sequence number (1, 2, ...).
    pub(crate) sequence: u64,
    /// The side that won the window.
    pub(crate) winner: Side,
    /// The side replaced.
    pub(crate) loser: Side,
    /// The winner's mean margin over the window.
    pub(crate) margin: f64,
    /// Episodes in the window.
    pub(crate) episodes: u32,
    /// The winner's version in the deciding episode.
    pub(crate) winner_version: u64,
    /// The run's episode that decided it.
    pub(crate) at_episode: u64,
    /// Content hash of the winner's newest stored snapshot then ("" without one).
    pub(crate) winner_hash: String,
    /// When it was decided.
    pub(crate) unix_ms: i64,
    /// The version of the snapshot `winner_hash` names (0 without one).
    pub(crate) winner_hash_version: u64,
}

/// A version's rating.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Rating {
    /// The side the version plays.
    pub(crate) side: Side,
    /// Version.
    pub(crate) version: u64,
    /// Elo.
    pub(crate) elo: f64,
    /// Games played (self-play episodes and rated games outside it).
    pub(crate) games: u64,
    /// Games won.
    pub(crate) wins: u64,
    /// Games drawn.
    pub(crate) draws: u64,
    /// Games lost.
    pub(crate) losses: u64,
    /// Content hash of its stored snapshot ("" without one).
    pub(crate) content_hash: String,
}

/// A stored snapshot's fitted rating ([`crate::skill`]): its games are its own version's and
/// those of the unstored versions published after it on its side.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SnapshotRating {
    /// The side the snapshot was published for.
    pub(crate) side: Side,
    /// Its version.
    pub(crate) version: u64,
    /// Its content hash.
    pub(crate) content_hash: String,
    /// Fitted rating, Elo scale.
    pub(crate) rating: f64,
    /// Standard deviation relative to the population's mean.
    pub(crate) sd: f64,
    /// `rating − 1.96 sd`.
    pub(crate) lower: f64,
    /// Games credited to it.
    pub(crate) games: u64,
    /// ... won, drawn and lost.
    pub(crate) wins: u64,
    /// Drawn.
    pub(crate) draws: u64,
    /// Lost.
    pub(crate) losses: u64,
}

/// Games between two stored snapshots (versions), as credited for the fit.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Pairing {
    /// One snapshot's version.
    pub(crate) a: u64,
    /// The other's.
    pub(crate) b: u64,
    /// Games between them.
    pub(crate) games: f64,
    /// Points `a` scored (a win 1, a draw ½).
    pub(crate) score_a: f64,
}

/// The rated snapshots of a run and the games among them.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Crosstable {
    /// Every stored snapshot with games, best lower bound first.
    pub(crate) snapshots: Vec<SnapshotRating>,
    /// Every pair of them that played.
    pub(crate) pairs: Vec<Pairing>,
}

/// One validated `ReportRatings` request: games between two stored versions, outside self-play.
#[derive(Debug, Clone)]
pub(crate) struct RatingsReport {
    /// Run.
    pub(crate) run_id: String,
    /// Who played the games.
    pub(crate) evaluator_id: String,
    /// Per-evaluator id.
    pub(crate) report_id: u64,
    /// Versions A and B (different).
    pub(crate) versions: [u64; 2],
    /// A's score per game, in order: each exactly 0, 0.5 or 1.
    pub(crate) scores_a: Vec<f32>,
    /// Each game's seed (empty, or one per score).
    pub(crate) seeds: Vec<u64>,
}

/// What the league answers a `ReportRatings`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RatingsAck {
    /// The report was applied before (a retry): nothing was rated now.
    pub(crate) duplicate: bool,
    /// Version A's rating after the report.
    pub(crate) a: Rating,
    /// Version B's rating after the report.
    pub(crate) b: Rating,
    /// Games of the report rated before (by seed), not counted again.
    pub(crate) seen_before: u32,
}

/// A checked snapshot to store.
#[derive(Debug, Clone)]
pub(crate) struct NewSnapshot {
    /// Run.
    pub(crate) run_id: String,
    /// Version (checked against the file's).
    pub(crate) version: u64,
    /// Side.
    pub(crate) side: Side,
    /// Game named in the file.
    pub(crate) game: String,
    /// Hash the league computed.
    pub(crate) hash: String,
    /// The `spac-policy/1` safetensors file, as received.
    pub(crate) bytes: Vec<u8>,
    /// The learner's updates when it published.
    pub(crate) learner_updates: u64,
    /// The learner's environment steps when it published.
    pub(crate) env_steps: u64,
}

/// What the league answers a publication.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Published {
    /// The stored snapshot's content hash.
    pub(crate) content_hash: String,
    /// The same snapshot was stored before.
    pub(crate) duplicate: bool,
}

/// A stored snapshot.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StoredSnapshot {
    /// Run.
    pub(crate) run_id: String,
    /// Side it was published for.
    pub(crate) side: Side,
    /// Version.
    pub(crate) version: u64,
    /// Content hash.
    pub(crate) content_hash: String,
    /// The `spac-policy/1` safetensors file.
    pub(crate) bytes: Vec<u8>,
    /// The learner's updates when it published.
    pub(crate) learner_updates: u64,
    /// The learner's environment steps when it published.
    pub(crate) env_steps: u64,
}

/// Which stored snapshot `GetPolicy` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PolicyQuery {
    /// That version.
    Version(u64),
    /// The newest of a side.
    LatestOf(Side),
    /// The champion (the gate's last promotion).
    Champion,
    /// The champion of a side (a fixed-sides run's own champion of that side).
    ChampionOf(Side),
}

/// A page of standings to read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct StandingsQuery {
    /// Run.
    pub(crate) run_id: String,
    /// Ratings in the page (0: the default).
    pub(crate) max_ratings: u32,
    /// Ratings skipped before the page.
    pub(crate) ratings_offset: u32,
    /// Latest replacements listed (0: the default).
    pub(crate) max_history: u32,
    /// Only versions with a stored snapshot.
    pub(crate) stored_only: bool,
}

/// A run's standings: totals, a page of ratings and its latest replacements.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Standings {
    /// Run.
    pub(crate) run_id: String,
    /// Game name.
    pub(crate) game: String,
    /// Algorithm name.
    pub(crate) algo: String,
    /// Episodes recorded.
    pub(crate) episodes: u64,
    /// The side ahead over the rule's current window.
    pub(crate) leader: Side,
    /// By how much (mean return, absolute).
    pub(crate) leader_margin: f64,
    /// The champion (the gate's last promotion), with `elo` its fitted rating.
    pub(crate) champion: Option<Rating>,
    /// The champion's fitted rating.
    pub(crate) fitted_champion: Option<SnapshotRating>,
    /// The sides are fixed: `champion` is absent and each side has its own.
    pub(crate) fixed_sides: bool,
    /// A fixed-sides run's champion of each side (version 0: none yet).
    pub(crate) side_champions: Vec<SnapshotRating>,
    /// Every stored snapshot with games, fitted, best lower bound first.
    pub(crate) snapshot_ratings: Vec<SnapshotRating>,
    /// The gate's latest decisions, oldest first.
    pub(crate) gate: Vec<GateDecision>,
    /// The challenger being judged (0: none).
    pub(crate) challenger: u64,
    /// Rating games recorded (with seeds).
    pub(crate) rating_games: u64,
    /// The page of ratings, best first.
    pub(crate) ratings: Vec<Rating>,
    /// The latest replacements, in order.
    pub(crate) history: Vec<ReplacementEvent>,
    /// Episodes won by side 0 and by side 1.
    pub(crate) side_wins: [u64; 2],
    /// Episodes drawn.
    pub(crate) draws: u64,
    /// Mean return of each side over the rule's current window.
    pub(crate) window_means: [f64; 2],
    /// Ratings in all pages.
    pub(crate) total_ratings: u64,
    /// Replacements of the run.
    pub(crate) total_replacements: u64,
    /// Offset of the next page (0: this is the last).
    pub(crate) next_ratings_offset: u32,
    /// Reports refused over this league process's life.
    pub(crate) refused_reports: u64,
    /// The workers with the most refused reports, most first.
    pub(crate) refused_by_worker: Vec<WorkerRefusals>,
    /// Stored snapshots of the run.
    pub(crate) stored_snapshots: u64,
    /// The run's opponent pool.
    pub(crate) pool: PoolConfig,
    /// The pool's win-rate table and assignment probabilities, by learning side.
    pub(crate) pool_rates: Vec<PoolRate>,
}

/// One learning side's record against a frozen opponent, and how often it is assigned now.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PoolRate {
    /// The side that learns from these games.
    pub(crate) learning_side: Side,
    /// The frozen opponent (never [`Opponent::Latest`]).
    pub(crate) opponent: Opponent,
    /// The decayed win rate (with its prior).
    pub(crate) win_rate: f64,
    /// Games recorded.
    pub(crate) games: u64,
    /// Their decayed weight.
    pub(crate) weight: f64,
    /// The probability of this opponent in an assignment with this learning side.
    pub(crate) probability: f64,
}

/// Refused reports of one worker.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct WorkerRefusals {
    /// Worker.
    pub(crate) worker_id: String,
    /// Reports refused.
    pub(crate) count: u64,
    /// Why the last one was.
    pub(crate) last_reason: String,
}

/// A run, for listing.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RunInfo {
    /// Run.
    pub(crate) run_id: String,
    /// Game name.
    pub(crate) game: String,
    /// Algorithm name.
    pub(crate) algo: String,
    /// Episodes recorded.
    pub(crate) episodes: u64,
    /// Replacements decided.
    pub(crate) replacements: u64,
    /// Its opponent pool.
    pub(crate) pool: PoolConfig,
}

/// A rating game the league hands out (claims) or a rater reports back (with returns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RatingGame {
    /// The challenger's version.
    pub(crate) a: u64,
    /// Its opponent's version (0: the random player).
    pub(crate) b: u64,
    /// The episode's reset seed.
    pub(crate) seed: u64,
    /// The seat A plays.
    pub(crate) a_seat: Side,
    /// Reports: A's and B's returns.
    pub(crate) returns: [f64; 2],
    /// Fixed sides: A and B both play `a_seat` against `opponent`, one episode each.
    pub(crate) paired: bool,
    /// The paired games' common opponent (0: the random player).
    pub(crate) opponent: u64,
}

/// Games handed to a rater.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RatingClaim {
    /// The games.
    pub(crate) games: Vec<RatingGame>,
    /// How long they are reserved for the rater (ms).
    pub(crate) lease_ms: u32,
    /// With no games: when to ask again (ms).
    pub(crate) retry_after_ms: u32,
}

/// What the league answers a report of rating games.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RatingGamesAck {
    /// Recorded now.
    pub(crate) recorded: u32,
    /// Recorded before (repeats).
    pub(crate) duplicates: u32,
    /// Refused (not handed out, or outside the bounds).
    pub(crate) refused: u32,
    /// The champion after the report.
    pub(crate) champion: Option<SnapshotRating>,
}

/// One decision of the gate.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct GateDecision {
    /// The challenger.
    pub(crate) version: u64,
    /// Its side.
    pub(crate) side: Side,
    /// Whom it had to beat (0: the random player).
    pub(crate) incumbent: u64,
    /// Promoted (else rejected).
    pub(crate) promoted: bool,
    /// Games against the incumbent.
    pub(crate) games: u64,
    /// Points in them.
    pub(crate) points: f64,
    /// The test statistic.
    pub(crate) z: f64,
    /// Order of decisions in the run (1, 2, ...).
    pub(crate) sequence: u64,
    /// When.
    pub(crate) unix_ms: i64,
    /// The challenger's learner env steps at publication.
    pub(crate) env_steps: u64,
}
