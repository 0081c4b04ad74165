//! The checks of requests that need no database, and requests turned into the league's records.

use prost::Message;
use spac_proto::{ProtoError, v1};

use super::{MAX_ID_LEN, MAX_RATED_GAMES};
use crate::LeagueError;
use crate::domain::{RatingsReport, Report};

pub(super) fn check_id(field: &str, id: &str) -> Result<(), LeagueError> {
    if id.is_empty() || id.len() > MAX_ID_LEN || id.chars().any(char::is_control) {
        return Err(LeagueError::InvalidArgument(format!(
            "{field} must be 1 to {MAX_ID_LEN} printable characters, got {id:?}"
        )));
    }
    Ok(())
}

/// A result report as the league's record, if its message passes spac-proto's checks (the
/// result, and its opponent when it names one; an `OPPONENT_LATEST` opponent is self-play).
/// The rest is checked by the store, against the run. A malformed one is returned as its run,
/// its worker and why (the refusal is counted for them).
pub(super) fn report_of(
    m: v1::ReportResultRequest,
) -> Result<Report, Box<(String, String, ProtoError)>> {
    let checked = spac_proto::match_result_from_wire(&m).and_then(|result| {
        let opponent = m
            .opponent
            .as_ref()
            .map(spac_proto::pool::assignment_from_wire)
            .transpose()?
            .filter(|a| a.opponent != spac_core::pool::Opponent::Latest);
        Ok((result, opponent))
    });
    match checked {
        Ok((result, opponent)) => Ok(Report {
            returns: [m.returns[0], m.returns[1]],
            events: m.events.as_ref().map(Message::encode_to_vec),
            run_id: m.run_id,
            worker_id: m.worker_id,
            report_id: m.report_id,
            result,
            opponent,
        }),
        Err(e) => Err(Box::new((m.run_id, m.worker_id, e))),
    }
}

/// The checks of a `ReportRatings` request that need no database.
pub(super) fn ratings_report(m: v1::ReportRatingsRequest) -> Result<RatingsReport, LeagueError> {
    check_id("evaluator_id", &m.evaluator_id)?;
    if m.version_a == m.version_b {
        return Err(LeagueError::InvalidArgument(format!(
            "version_a and version_b are both {}: a version cannot be rated against itself",
            m.version_a
        )));
    }
    if m.scores_a.is_empty() || m.scores_a.len() > MAX_RATED_GAMES {
        return Err(LeagueError::InvalidArgument(format!(
            "scores_a must hold 1 to {MAX_RATED_GAMES} games, has {}",
            m.scores_a.len()
        )));
    }
    if let Some((i, s)) = m
        .scores_a
        .iter()
        .enumerate()
        .find(|(_, s)| !(**s == 0.0 || **s == 0.5 || **s == 1.0))
    {
        return Err(LeagueError::InvalidArgument(format!(
            "scores_a[{i}] is {s}; a score is 1 (win), 0.5 (draw) or 0 (loss)"
        )));
    }
    if !m.seeds.is_empty() && m.seeds.len() != m.scores_a.len() {
        return Err(LeagueError::InvalidArgument(format!(
            "seeds has {} entries for {} scores: give none, or one per game",
            m.seeds.len(),
            m.scores_a.len()
        )));
    }
    Ok(RatingsReport {
        run_id: m.run_id,
        evaluator_id: m.evaluator_id,
        report_id: m.report_id,
        versions: [m.version_a, m.version_b],
        scores_a: m.scores_a,
        seeds: m.seeds,
    })
}
