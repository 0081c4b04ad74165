//! Conversions between wire messages and spac's plain types.

use spac_core::{MatchResult, PolicySnapshot, PolicyVersion, Side};

use crate::ProtoError;
use crate::v1;

/// The wire enum of a side.
pub fn side_to_wire(side: Side) -> v1::Side {
    match side {
        Side::Zero => v1::Side::Zero,
        Side::One => v1::Side::One,
    }
}

/// A side from its wire value (an `i32` in prost messages).
pub fn side_from_wire(value: i32) -> Result<Side, ProtoError> {
    match v1::Side::try_from(value) {
        Ok(v1::Side::Zero) => Ok(Side::Zero),
        Ok(v1::Side::One) => Ok(Side::One),
        Err(_) => Err(ProtoError::Field {
            field: "side",
            why: format!("{value} is not a side (0 or 1)"),
        }),
    }
}

/// A snapshot as its message: the weights as a `spac-policy/1` safetensors file.
pub fn snapshot_to_wire(
    run_id: &str,
    side: Side,
    snap: &PolicySnapshot,
    learner_updates: u64,
    env_steps: u64,
) -> Result<v1::PolicySnapshot, ProtoError> {
    let bytes = snap
        .to_bytes()
        .map_err(|e| ProtoError::Snapshot(e.to_string()))?;
    Ok(v1::PolicySnapshot {
        run_id: run_id.to_string(),
        side: side_to_wire(side) as i32,
        version: snap.version.0,
        content_hash: snap.content_hash(),
        safetensors: bytes.into(),
        learner_updates,
        env_steps,
    })
}

/// The snapshot a message carries, after every check of [`PolicySnapshot::from_bytes`]
/// (format, exact tensor set, shapes, finiteness) and a comparison of the declared content hash
/// and version with the file's.
pub fn snapshot_from_wire(m: &v1::PolicySnapshot) -> Result<(Side, PolicySnapshot), ProtoError> {
    let side = side_from_wire(m.side)?;
    let snap = PolicySnapshot::from_bytes(&m.safetensors)
        .map_err(|e| ProtoError::Snapshot(e.to_string()))?;
    let hash = snap.content_hash();
    if !m.content_hash.is_empty() && m.content_hash != hash {
        return Err(ProtoError::Snapshot(format!(
            "declared content hash {} but the weights hash to {hash}",
            m.content_hash
        )));
    }
    if snap.version.0 != m.version {
        return Err(ProtoError::Snapshot(format!(
            "message says version {} but the file holds version {}",
            m.version, snap.version.0
        )));
    }
    Ok((side, snap))
}

/// The match result a report carries; returns must be finite.
pub fn match_result_from_wire(m: &v1::ReportResultRequest) -> Result<MatchResult, ProtoError> {
    let returns: [f64; 2] = m
        .returns
        .as_slice()
        .try_into()
        .map_err(|_| ProtoError::Field {
            field: "returns",
            why: format!("needs 2 entries, has {}", m.returns.len()),
        })?;
    let versions: [u64; 2] = m
        .versions
        .as_slice()
        .try_into()
        .map_err(|_| ProtoError::Field {
            field: "versions",
            why: format!("needs 2 entries, has {}", m.versions.len()),
        })?;
    if let Some(r) = returns.iter().find(|r| !r.is_finite() || r.abs() > 1e9) {
        return Err(ProtoError::Field {
            field: "returns",
            why: format!("{r} is not a plausible episode return"),
        });
    }
    if let Some(e) = &m.events {
        check_events(e, m.length)?;
    }
    Ok(MatchResult {
        returns: [returns[0] as f32, returns[1] as f32],
        versions: [PolicyVersion(versions[0]), PolicyVersion(versions[1])],
        length: m.length,
    })
}

/// Events a step can produce at most, per counter (hits of every player, a bounce or two):
/// generous for every game, and what keeps a report's events from growing without bound.
pub const MAX_EVENTS_PER_STEP: u64 = 16;

/// An episode's events: one count per side (at most two entries per repeated field), each
/// count at most [`MAX_EVENTS_PER_STEP`] per step of the episode.
fn check_events(e: &v1::GameEvents, length: u32) -> Result<(), ProtoError> {
    let limit = MAX_EVENTS_PER_STEP * u64::from(length.max(1));
    for (field, v) in [
        ("events.hits", &e.hits),
        ("events.misses", &e.misses),
        ("events.scores", &e.scores),
    ] {
        if v.len() > 2 {
            return Err(ProtoError::Field {
                field,
                why: format!("one count per side, not {} entries", v.len()),
            });
        }
        if let Some(n) = v.iter().find(|&&n| u64::from(n) > limit) {
            return Err(ProtoError::Field {
                field,
                why: format!("{n} in an episode of {length} steps (at most {limit})"),
            });
        }
    }
    for (field, n) in [
        ("events.wall_bounces", e.wall_bounces),
        ("events.collisions", e.collisions),
    ] {
        if u64::from(n) > limit {
            return Err(ProtoError::Field {
                field,
                why: format!("{n} in an episode of {length} steps (at most {limit})"),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sides_round_trip_and_unknown_is_refused() {
        for s in Side::BOTH {
            assert_eq!(side_from_wire(side_to_wire(s) as i32).unwrap(), s);
        }
        assert!(side_from_wire(7).is_err());
    }

    #[test]
    fn results_are_checked() {
        let mut m = v1::ReportResultRequest {
            returns: vec![1.0, -2.0],
            versions: vec![3, 4],
            length: 25,
            ..Default::default()
        };
        let r = match_result_from_wire(&m).unwrap();
        assert_eq!(r.returns, [1.0, -2.0]);
        assert_eq!(r.versions, [PolicyVersion(3), PolicyVersion(4)]);
        m.returns[1] = f64::NAN;
        assert!(match_result_from_wire(&m).is_err());
        m.returns = vec![1.0];
        assert!(match_result_from_wire(&m).is_err());
    }

    #[test]
    fn events_are_bounded_by_the_episode() {
        let mut m = v1::ReportResultRequest {
            returns: vec![1.0, -1.0],
            versions: vec![3, 4],
            length: 25,
            events: Some(v1::GameEvents {
                hits: vec![3, 5],
                scores: vec![1, 0],
                ..Default::default()
            }),
            ..Default::default()
        };
        match_result_from_wire(&m).unwrap();
        // 16 MiB of hits, the attack of issue 14: refused.
        m.events.as_mut().unwrap().hits = vec![1; 4 << 20];
        let e = match_result_from_wire(&m).unwrap_err().to_string();
        assert!(
            e.contains("events.hits") && e.contains("one count per side"),
            "{e}"
        );
        m.events.as_mut().unwrap().hits = vec![0, 25 * 16 + 1];
        assert!(match_result_from_wire(&m).is_err());
        m.events.as_mut().unwrap().hits = vec![0, 25 * 16];
        match_result_from_wire(&m).unwrap();
        m.events.as_mut().unwrap().wall_bounces = 1_000_000;
        assert!(match_result_from_wire(&m).is_err());
    }
}
