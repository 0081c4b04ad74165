//! Conversions between the league's records ([`crate::domain`]) and `spac.v1` messages, used by
//! the service only: requests become records the store applies, the store's answers become
//! replies. (The league's records are its own, so these live here rather than in spac-proto,
//! which must not depend on the league.)

use spac_core::pool::{Assignment, PoolConfig};
use spac_proto::v1;

use crate::LeagueError;
use crate::domain::{
    Crosstable, GateDecision, NewRun, PolicyQuery, PoolRate, Published, Rating, RatingClaim,
    RatingGame, RatingGamesAck, RatingsAck, Registered, ReplacementEvent, ReplacementRule,
    ReportAck, ResultBounds, RunInfo, SnapshotRating, Standings, StandingsQuery, StoredSnapshot,
    WorkerRefusals,
};

impl From<v1::ReplacementRule> for ReplacementRule {
    fn from(r: v1::ReplacementRule) -> Self {
        ReplacementRule {
            window: r.window,
            margin: r.margin,
            enabled: r.enabled,
            min_workers: r.min_workers,
        }
    }
}

impl From<v1::ResultBounds> for ResultBounds {
    fn from(b: v1::ResultBounds) -> Self {
        ResultBounds {
            min_return: b.min_return,
            max_return: b.max_return,
            max_length: b.max_length,
        }
    }
}

/// The registration a `RegisterRun` asks for, with its (already present) rule and its checked
/// pool.
pub(crate) fn new_run(
    m: v1::RegisterRunRequest,
    rule: ReplacementRule,
    pool: PoolConfig,
) -> NewRun {
    NewRun {
        run_id: m.run_id,
        game: m.game,
        algo: m.algo,
        rule,
        bounds: m.bounds.map(ResultBounds::from),
        check_versions: !m.accept_unannounced_versions,
        pool,
        fixed_sides: m.fixed_sides,
    }
}

impl From<PoolRate> for v1::PoolRate {
    fn from(r: PoolRate) -> Self {
        let a = spac_proto::pool::assignment_to_wire(&Assignment {
            opponent: r.opponent,
            learning_side: r.learning_side,
        });
        v1::PoolRate {
            learning_side: a.learning_side,
            kind: a.kind,
            version: a.version,
            win_rate: r.win_rate,
            games: r.games,
            weight: r.weight,
            probability: r.probability,
        }
    }
}

impl From<Registered> for v1::RegisterRunResponse {
    fn from(r: Registered) -> Self {
        v1::RegisterRunResponse {
            created: r.created,
            last_sequence: r.last_sequence,
        }
    }
}

impl From<ReplacementEvent> for v1::ReplacementEvent {
    fn from(e: ReplacementEvent) -> Self {
        v1::ReplacementEvent {
            run_id: e.run_id,
            sequence: e.sequence,
            winner: spac_proto::side_to_wire(e.winner) as i32,
            loser: spac_proto::side_to_wire(e.loser) as i32,
            margin: e.margin,
            episodes: e.episodes,
            winner_version: e.winner_version,
            at_episode: e.at_episode,
            winner_hash: e.winner_hash,
            unix_ms: e.unix_ms,
            winner_hash_version: e.winner_hash_version,
        }
    }
}

impl From<ReportAck> for v1::ReportResultResponse {
    fn from(a: ReportAck) -> Self {
        v1::ReportResultResponse {
            duplicate: a.duplicate,
            episodes: a.episodes,
            replacement: a.replacement.map(Into::into),
        }
    }
}

impl From<Rating> for v1::Rating {
    fn from(r: Rating) -> Self {
        v1::Rating {
            side: spac_proto::side_to_wire(r.side) as i32,
            version: r.version,
            elo: r.elo,
            games: r.games,
            wins: r.wins,
            draws: r.draws,
            losses: r.losses,
            content_hash: r.content_hash,
        }
    }
}

impl From<RatingsAck> for v1::ReportRatingsResponse {
    fn from(a: RatingsAck) -> Self {
        v1::ReportRatingsResponse {
            duplicate: a.duplicate,
            a: Some(a.a.into()),
            b: Some(a.b.into()),
            games_seen_before: a.seen_before,
        }
    }
}

/// A reported rating game, checked (its seat a side, its returns finite).
pub(crate) fn rating_game(g: &v1::RatingGame) -> Result<RatingGame, LeagueError> {
    if g.version_a == 0 || g.version_a == g.version_b {
        return Err(LeagueError::InvalidArgument(format!(
            "a rating game needs a snapshot (version_a > 0) against another player, got {} \
             against {}",
            g.version_a, g.version_b
        )));
    }
    Ok(RatingGame {
        a: g.version_a,
        b: g.version_b,
        seed: g.seed,
        a_seat: spac_proto::side_from_wire(g.a_seat)?,
        returns: [g.return_a, g.return_b],
        paired: g.paired,
        opponent: g.opponent,
    })
}

impl From<RatingGame> for v1::RatingGame {
    fn from(g: RatingGame) -> Self {
        v1::RatingGame {
            version_a: g.a,
            version_b: g.b,
            seed: g.seed,
            a_seat: spac_proto::side_to_wire(g.a_seat) as i32,
            return_a: g.returns[0],
            return_b: g.returns[1],
            paired: g.paired,
            opponent: g.opponent,
        }
    }
}

impl From<RatingClaim> for v1::ClaimRatingGamesResponse {
    fn from(c: RatingClaim) -> Self {
        v1::ClaimRatingGamesResponse {
            games: c.games.into_iter().map(Into::into).collect(),
            lease_ms: c.lease_ms,
            retry_after_ms: c.retry_after_ms,
        }
    }
}

impl From<RatingGamesAck> for v1::ReportRatingGamesResponse {
    fn from(a: RatingGamesAck) -> Self {
        v1::ReportRatingGamesResponse {
            recorded: a.recorded,
            duplicates: a.duplicates,
            refused: a.refused,
            champion: a.champion.map(Into::into),
        }
    }
}

impl From<GateDecision> for v1::GateDecision {
    fn from(d: GateDecision) -> Self {
        v1::GateDecision {
            version: d.version,
            side: spac_proto::side_to_wire(d.side) as i32,
            incumbent: d.incumbent,
            promoted: d.promoted,
            games: d.games,
            points: d.points,
            z: d.z,
            sequence: d.sequence,
            unix_ms: d.unix_ms,
            env_steps: d.env_steps,
        }
    }
}

impl From<Published> for v1::PublishPolicyResponse {
    fn from(p: Published) -> Self {
        v1::PublishPolicyResponse {
            content_hash: p.content_hash,
            duplicate: p.duplicate,
        }
    }
}

impl From<StoredSnapshot> for v1::PolicySnapshot {
    fn from(s: StoredSnapshot) -> Self {
        v1::PolicySnapshot {
            run_id: s.run_id,
            side: spac_proto::side_to_wire(s.side) as i32,
            version: s.version,
            content_hash: s.content_hash,
            safetensors: s.bytes.into(),
            learner_updates: s.learner_updates,
            env_steps: s.env_steps,
        }
    }
}

/// The snapshot a `GetPolicy` asks for.
pub(crate) fn policy_query(
    which: Option<&v1::get_policy_request::Which>,
) -> Result<PolicyQuery, LeagueError> {
    use v1::get_policy_request::Which;
    match which {
        None => Err(LeagueError::InvalidArgument(
            "GetPolicy needs `version`, `latest_of` or `champion`".into(),
        )),
        Some(Which::Version(v)) => Ok(PolicyQuery::Version(*v)),
        Some(Which::LatestOf(s)) => Ok(PolicyQuery::LatestOf(spac_proto::side_from_wire(*s)?)),
        Some(Which::Champion(_)) => Ok(PolicyQuery::Champion),
        Some(Which::ChampionOf(s)) => Ok(PolicyQuery::ChampionOf(spac_proto::side_from_wire(*s)?)),
    }
}

impl From<v1::StandingsRequest> for StandingsQuery {
    fn from(r: v1::StandingsRequest) -> Self {
        StandingsQuery {
            run_id: r.run_id,
            max_ratings: r.max_ratings,
            ratings_offset: r.ratings_offset,
            max_history: r.max_history,
            stored_only: r.stored_only,
        }
    }
}

impl From<WorkerRefusals> for v1::RefusedReports {
    fn from(r: WorkerRefusals) -> Self {
        v1::RefusedReports {
            worker_id: r.worker_id,
            count: r.count,
            last_reason: r.last_reason,
        }
    }
}

impl From<Standings> for v1::StandingsResponse {
    fn from(s: Standings) -> Self {
        v1::StandingsResponse {
            run_id: s.run_id,
            game: s.game,
            algo: s.algo,
            episodes: s.episodes,
            leader: spac_proto::side_to_wire(s.leader) as i32,
            leader_margin: s.leader_margin,
            champion: s.champion.map(Into::into),
            ratings: s.ratings.into_iter().map(Into::into).collect(),
            history: s.history.into_iter().map(Into::into).collect(),
            side_wins: s.side_wins.to_vec(),
            draws: s.draws,
            window_means: s.window_means.to_vec(),
            total_ratings: s.total_ratings,
            total_replacements: s.total_replacements,
            next_ratings_offset: s.next_ratings_offset,
            refused_reports: s.refused_reports,
            refused_by_worker: s.refused_by_worker.into_iter().map(Into::into).collect(),
            stored_snapshots: s.stored_snapshots,
            snapshot_ratings: s.snapshot_ratings.into_iter().map(Into::into).collect(),
            fitted_champion: s.fitted_champion.map(Into::into),
            fixed_sides: s.fixed_sides,
            side_champions: s.side_champions.into_iter().map(Into::into).collect(),
            champion_min_games: 0,
            gate: s.gate.into_iter().map(Into::into).collect(),
            challenger: s.challenger,
            rating_games: s.rating_games,
            pool: Some(spac_proto::pool::pool_to_wire(&s.pool)),
            pool_rates: s.pool_rates.into_iter().map(Into::into).collect(),
        }
    }
}

/// A run's crosstable as its message.
pub(crate) fn crosstable(run_id: &str, c: Crosstable) -> v1::CrosstableResponse {
    v1::CrosstableResponse {
        run_id: run_id.to_string(),
        snapshots: c.snapshots.into_iter().map(Into::into).collect(),
        pairs: c
            .pairs
            .into_iter()
            .map(|p| v1::Pairing {
                version_a: p.a,
                version_b: p.b,
                games: p.games,
                score_a: p.score_a,
            })
            .collect(),
    }
}

impl From<SnapshotRating> for v1::SnapshotRating {
    fn from(r: SnapshotRating) -> Self {
        v1::SnapshotRating {
            side: spac_proto::side_to_wire(r.side) as i32,
            version: r.version,
            content_hash: r.content_hash,
            rating: r.rating,
            sd: r.sd,
            lower: r.lower,
            games: r.games,
            wins: r.wins,
            draws: r.draws,
            losses: r.losses,
        }
    }
}

impl From<RunInfo> for v1::RunInfo {
    fn from(r: RunInfo) -> Self {
        v1::RunInfo {
            run_id: r.run_id,
            game: r.game,
            algo: r.algo,
            episodes: r.episodes,
            replacements: r.replacements,
            pool: Some(spac_proto::pool::pool_to_wire(&r.pool)),
        }
    }
}

#[cfg(test)]
mod tests {
    use spac_core::Side;

    use super::*;

    /// The stored sides are indices; the wire's are `SIDE_ZERO = 0`, `SIDE_ONE = 1`: replies
    /// read from the database and live events must carry the same numbers.
    #[test]
    fn sides_keep_their_wire_numbers() {
        let ev = ReplacementEvent {
            run_id: "r".into(),
            sequence: 3,
            winner: Side::One,
            loser: Side::Zero,
            margin: 0.5,
            episodes: 10,
            winner_version: 7,
            at_episode: 40,
            winner_hash: "h".into(),
            unix_ms: 1,
            winner_hash_version: 6,
        };
        let wire = v1::ReplacementEvent::from(ev);
        assert_eq!((wire.winner, wire.loser), (1, 0));
        assert_eq!((wire.sequence, wire.winner_hash_version), (3, 6));
    }

    #[test]
    fn a_policy_request_needs_a_choice() {
        use v1::get_policy_request::Which;
        assert!(matches!(
            policy_query(None),
            Err(LeagueError::InvalidArgument(_))
        ));
        assert_eq!(
            policy_query(Some(&Which::LatestOf(1))).ok(),
            Some(PolicyQuery::LatestOf(Side::One))
        );
        assert!(matches!(
            policy_query(Some(&Which::LatestOf(5))),
            Err(LeagueError::Proto(_))
        ));
    }
}
