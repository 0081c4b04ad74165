//! Opponent pools on the wire: a run's [`PoolConfig`] as `OpponentPool`, an episode's
//! [`Assignment`] as `OpponentAssignment`.

use spac_core::pool::{Anchor, Assignment, Opponent, PoolConfig, Selection, Weighting};

use crate::ProtoError;
use crate::convert::{side_from_wire, side_to_wire};
use crate::v1;

/// A pool as its message.
pub fn pool_to_wire(p: &PoolConfig) -> v1::OpponentPool {
    let mut m = v1::OpponentPool {
        anchors: p.anchors.iter().map(ToString::to_string).collect(),
        anchor_ratio: p.anchor_ratio,
        decay: p.decay,
        ..Default::default()
    };
    match &p.selection {
        Selection::Latest => m.selection = "latest".into(),
        Selection::Window { size, latest_ratio } => {
            m.selection = "window".into();
            m.size = u32::try_from(*size).unwrap_or(u32::MAX);
            m.latest_ratio = *latest_ratio;
        }
        Selection::Champions { size, latest_ratio } => {
            m.selection = "champions".into();
            m.size = u32::try_from(*size).unwrap_or(u32::MAX);
            m.latest_ratio = *latest_ratio;
        }
        Selection::Pfsp {
            weighting,
            size,
            latest_ratio,
        } => {
            m.selection = "pfsp".into();
            m.size = u32::try_from(*size).unwrap_or(u32::MAX);
            m.latest_ratio = *latest_ratio;
            m.weighting = match weighting {
                Weighting::Squared => "squared",
                Weighting::Variance => "variance",
                Weighting::Linear => "linear",
            }
            .into();
        }
    }
    m
}

/// The pool a message describes, checked ([`PoolConfig::check`]). An empty selection is
/// `latest`; a decay of 0 is the default.
pub fn pool_from_wire(m: &v1::OpponentPool) -> Result<PoolConfig, ProtoError> {
    let bad = |field: &'static str, why: String| ProtoError::Field { field, why };
    let selection = match m.selection.as_str() {
        "" | "latest" => Selection::Latest,
        "window" => Selection::Window {
            size: m.size as usize,
            latest_ratio: m.latest_ratio,
        },
        "champions" => Selection::Champions {
            size: m.size as usize,
            latest_ratio: m.latest_ratio,
        },
        "pfsp" => Selection::Pfsp {
            weighting: match m.weighting.as_str() {
                "squared" => Weighting::Squared,
                "variance" => Weighting::Variance,
                "linear" => Weighting::Linear,
                w => {
                    return Err(bad(
                        "pool.weighting",
                        format!("`{w}`: squared, variance or linear"),
                    ));
                }
            },
            size: m.size as usize,
            latest_ratio: m.latest_ratio,
        },
        s => {
            return Err(bad(
                "pool.selection",
                format!("`{s}`: latest, window, pfsp or champions"),
            ));
        }
    };
    if m.anchors.len() > 64 {
        return Err(bad(
            "pool.anchors",
            format!("at most 64, got {}", m.anchors.len()),
        ));
    }
    let anchors = m
        .anchors
        .iter()
        .map(|a| a.parse::<Anchor>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad("pool.anchors", e))?;
    let p = PoolConfig {
        selection,
        anchors,
        anchor_ratio: m.anchor_ratio,
        decay: if m.decay == 0.0 {
            PoolConfig::default().decay
        } else {
            m.decay
        },
    };
    p.check().map_err(|e| bad("pool", e))?;
    Ok(p)
}

/// An assignment as its message.
pub fn assignment_to_wire(a: &Assignment) -> v1::OpponentAssignment {
    let (kind, version) = match a.opponent {
        Opponent::Latest => (v1::OpponentKind::OpponentLatest, 0),
        Opponent::Snapshot(v) => (v1::OpponentKind::OpponentSnapshot, v),
        Opponent::Scripted => (v1::OpponentKind::OpponentScripted, 0),
        Opponent::Random => (v1::OpponentKind::OpponentRandom, 0),
    };
    v1::OpponentAssignment {
        kind: kind as i32,
        version,
        learning_side: side_to_wire(a.learning_side) as i32,
    }
}

/// The assignment a message carries (a snapshot needs a version from 1).
pub fn assignment_from_wire(m: &v1::OpponentAssignment) -> Result<Assignment, ProtoError> {
    let opponent = match v1::OpponentKind::try_from(m.kind) {
        Ok(v1::OpponentKind::OpponentLatest) => Opponent::Latest,
        Ok(v1::OpponentKind::OpponentSnapshot) if m.version > 0 => Opponent::Snapshot(m.version),
        Ok(v1::OpponentKind::OpponentSnapshot) => {
            return Err(ProtoError::Field {
                field: "opponent.version",
                why: "a snapshot opponent needs its version".into(),
            });
        }
        Ok(v1::OpponentKind::OpponentScripted) => Opponent::Scripted,
        Ok(v1::OpponentKind::OpponentRandom) => Opponent::Random,
        Err(_) => {
            return Err(ProtoError::Field {
                field: "opponent.kind",
                why: format!("{} is not an opponent kind (0 to 3)", m.kind),
            });
        }
    };
    Ok(Assignment {
        opponent,
        learning_side: side_from_wire(m.learning_side)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pools_and_assignments_round_trip_and_bad_ones_are_named() {
        let pools = [
            PoolConfig::default(),
            PoolConfig {
                selection: Selection::Pfsp {
                    weighting: Weighting::Variance,
                    size: 8,
                    latest_ratio: 0.25,
                },
                anchors: vec![Anchor::Scripted, Anchor::Snapshot(12)],
                anchor_ratio: 0.1,
                decay: 0.95,
            },
            PoolConfig {
                selection: Selection::Champions {
                    size: 16,
                    latest_ratio: 0.5,
                },
                ..Default::default()
            },
            PoolConfig {
                selection: Selection::Window {
                    size: 3,
                    latest_ratio: 0.5,
                },
                ..Default::default()
            },
        ];
        for p in pools {
            assert_eq!(pool_from_wire(&pool_to_wire(&p)).unwrap(), p);
        }
        let absent = pool_from_wire(&v1::OpponentPool::default()).unwrap();
        assert_eq!(absent, PoolConfig::default());
        for (m, field) in [
            (
                v1::OpponentPool {
                    selection: "league".into(),
                    ..Default::default()
                },
                "pool.selection",
            ),
            (
                v1::OpponentPool {
                    selection: "pfsp".into(),
                    size: 4,
                    weighting: "cubic".into(),
                    ..Default::default()
                },
                "pool.weighting",
            ),
            (
                v1::OpponentPool {
                    anchors: vec!["bot".into()],
                    anchor_ratio: 0.1,
                    ..Default::default()
                },
                "pool.anchors",
            ),
            (
                v1::OpponentPool {
                    selection: "window".into(),
                    size: 0,
                    ..Default::default()
                },
                "pool",
            ),
        ] {
            match pool_from_wire(&m) {
                Err(ProtoError::Field { field: f, .. }) => assert_eq!(f, field, "{m:?}"),
                other => panic!("{m:?}: {other:?}"),
            }
        }
        for a in [
            Assignment::SELF_PLAY,
            Assignment {
                opponent: Opponent::Snapshot(7),
                learning_side: spac_core::Side::One,
            },
            Assignment {
                opponent: Opponent::Random,
                learning_side: spac_core::Side::Zero,
            },
        ] {
            assert_eq!(assignment_from_wire(&assignment_to_wire(&a)).unwrap(), a);
        }
        assert!(
            assignment_from_wire(&v1::OpponentAssignment {
                kind: 1,
                version: 0,
                learning_side: 0
            })
            .is_err()
        );
        assert!(
            assignment_from_wire(&v1::OpponentAssignment {
                kind: 9,
                version: 0,
                learning_side: 0
            })
            .is_err()
        );
    }
}
