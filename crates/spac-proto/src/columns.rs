//! The `TransitionBatch` message and [`Transitions`], the columnar batch it carries: f32 columns
//! as raw little-endian `bytes`, the two episode-end flags packed in one `done` byte per row.
//!
//! Measured on loopback, raw `bytes` columns carry 2.5-4.5x more transitions per second than
//! packed `repeated float`: decoding is a length check and a copy. Decoding
//! (`Transitions::try_from(&TransitionBatch)`) checks the declared shape (overflow-checked
//! products, a size cap), every column's length and every value's finiteness: the one place a
//! batch is validated, where it enters the learner process.

use bytes::Bytes;
use spac_core::{BatchShape, Transitions};

use crate::ProtoError;
use crate::v1::TransitionBatch;

/// `done` flag bit: the episode terminated at this step (no bootstrapping).
pub const DONE_TERMINATED: u8 = 1;
/// `done` flag bit: the episode was cut by the time limit (bootstrap from the next observation).
pub const DONE_TRUNCATED: u8 = 2;

/// The f32 slice as little-endian bytes.
fn f32_bytes(values: &[f32]) -> Bytes {
    let mut out = Vec::with_capacity(values.len() * 4);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Bytes::from(out)
}

/// Decodes little-endian f32 bytes into `out` (cleared first), checking the length and that
/// every value is finite.
fn read_f32s(
    column: &'static str,
    bytes: &[u8],
    expected: usize,
    out: &mut Vec<f32>,
) -> Result<(), ProtoError> {
    if bytes.len() != expected * 4 {
        return Err(ProtoError::Length {
            column,
            expected: expected * 4,
            got: bytes.len(),
        });
    }
    out.clear();
    out.reserve(expected);
    for (index, c) in bytes.chunks_exact(4).enumerate() {
        let value = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        if !value.is_finite() {
            return Err(ProtoError::NonFinite {
                column,
                index,
                value,
            });
        }
        out.push(value);
    }
    Ok(())
}

impl From<&Transitions> for TransitionBatch {
    fn from(t: &Transitions) -> TransitionBatch {
        let s = &t.shape;
        let done = t
            .terminated
            .iter()
            .zip(&t.truncated)
            .map(|(&term, &cut)| {
                let term = if term { DONE_TERMINATED } else { 0 };
                term | if cut { DONE_TRUNCATED } else { 0 }
            })
            .collect::<Vec<u8>>();
        TransitionBatch {
            run_id: t.run_id.clone(),
            worker_id: t.worker_id.clone(),
            sequence: t.sequence,
            session: t.session.clone(),
            policy_versions: t.policy_versions.to_vec(),
            envs: s.envs as u32,
            steps: s.steps as u32,
            players: s.players as u32,
            obs_dim: s.obs_dim as u32,
            action_dim: s.action_dim as u32,
            extra_dim: s.extra_dim as u32,
            obs: f32_bytes(&t.obs),
            extra: f32_bytes(&t.extra),
            actions: f32_bytes(&t.actions),
            rewards: f32_bytes(&t.rewards),
            next_obs: f32_bytes(&t.next_obs),
            next_extra: f32_bytes(&t.next_extra),
            done: Bytes::from(done),
            log_probs: f32_bytes(&t.log_probs),
            means: f32_bytes(&t.means),
            frozen: Bytes::copy_from_slice(&t.frozen),
            frozen_next_actions: f32_bytes(&t.frozen_next_actions),
        }
    }
}

impl TryFrom<&TransitionBatch> for Transitions {
    type Error = ProtoError;

    /// Decodes and validates a wire message: shape sane, every column the declared length,
    /// every value finite, done flags known, two policy versions, a sequence number from 1.
    fn try_from(m: &TransitionBatch) -> Result<Transitions, ProtoError> {
        let shape = BatchShape {
            steps: m.steps as usize,
            envs: m.envs as usize,
            players: m.players as usize,
            obs_dim: m.obs_dim as usize,
            action_dim: m.action_dim as usize,
            extra_dim: m.extra_dim as usize,
        };
        shape.check().map_err(|e| ProtoError::Shape(e.0))?;
        let policy_versions: [u64; 2] =
            m.policy_versions
                .as_slice()
                .try_into()
                .map_err(|_| ProtoError::Field {
                    field: "policy_versions",
                    why: format!("needs 2 entries, has {}", m.policy_versions.len()),
                })?;
        if m.sequence == 0 {
            return Err(ProtoError::Field {
                field: "sequence",
                why: "sequence numbers start at 1".into(),
            });
        }
        let mut t = Transitions {
            run_id: m.run_id.clone(),
            worker_id: m.worker_id.clone(),
            sequence: m.sequence,
            session: m.session.clone(),
            policy_versions,
            shape,
            ..Transitions::default()
        };
        read_f32s("obs", &m.obs, shape.obs_len(), &mut t.obs)?;
        read_f32s("extra", &m.extra, shape.extra_len(), &mut t.extra)?;
        read_f32s("actions", &m.actions, shape.action_len(), &mut t.actions)?;
        read_f32s("rewards", &m.rewards, shape.player_len(), &mut t.rewards)?;
        read_f32s("next_obs", &m.next_obs, shape.obs_len(), &mut t.next_obs)?;
        read_f32s(
            "next_extra",
            &m.next_extra,
            shape.extra_len(),
            &mut t.next_extra,
        )?;
        if m.done.len() != shape.rows() {
            return Err(ProtoError::Length {
                column: "done",
                expected: shape.rows(),
                got: m.done.len(),
            });
        }
        if let Some(i) = m
            .done
            .iter()
            .position(|&d| d & !(DONE_TERMINATED | DONE_TRUNCATED) != 0)
        {
            return Err(ProtoError::Field {
                field: "done",
                why: format!("unknown flag bits {:#x} at row {i}", m.done[i]),
            });
        }
        t.terminated = m.done.iter().map(|d| d & DONE_TERMINATED != 0).collect();
        t.truncated = m.done.iter().map(|d| d & DONE_TRUNCATED != 0).collect();
        if !m.log_probs.is_empty() || !m.means.is_empty() {
            read_f32s(
                "log_probs",
                &m.log_probs,
                shape.player_len(),
                &mut t.log_probs,
            )?;
            read_f32s("means", &m.means, shape.action_len(), &mut t.means)?;
        }
        if !m.frozen.is_empty() || !m.frozen_next_actions.is_empty() {
            if m.frozen.len() != shape.rows() {
                return Err(ProtoError::Length {
                    column: "frozen",
                    expected: shape.rows(),
                    got: m.frozen.len(),
                });
            }
            if let Some(i) = m
                .frozen
                .iter()
                .position(|&c| !spac_core::transitions::frozen_code_valid(c))
            {
                return Err(ProtoError::Field {
                    field: "frozen",
                    why: format!(
                        "code {} at row {i}: 0 (self-play), 1 or 2 (the frozen side + 1)",
                        m.frozen[i]
                    ),
                });
            }
            t.frozen = m.frozen.to_vec();
            read_f32s(
                "frozen_next_actions",
                &m.frozen_next_actions,
                shape.action_len(),
                &mut t.frozen_next_actions,
            )?;
        }
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Transitions {
        let shape = BatchShape {
            steps: 2,
            envs: 3,
            players: 2,
            obs_dim: 4,
            action_dim: 2,
            extra_dim: 1,
        };
        let col = |n: usize, k: f32| (0..n).map(|i| i as f32 * k).collect::<Vec<_>>();
        Transitions {
            run_id: "r".into(),
            worker_id: "w".into(),
            sequence: 7,
            session: "0123456789abcdef".into(),
            policy_versions: [3, 4],
            shape,
            obs: col(shape.obs_len(), 0.5),
            extra: col(shape.extra_len(), -1.0),
            actions: col(shape.action_len(), 0.1),
            rewards: col(shape.player_len(), 2.0),
            next_obs: col(shape.obs_len(), 0.25),
            next_extra: col(shape.extra_len(), 1.0),
            terminated: vec![false, true, false, false, false, false],
            truncated: vec![false, false, false, true, false, false],
            log_probs: vec![],
            means: vec![],
            frozen: vec![],
            frozen_next_actions: vec![],
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let t = sample();
        assert_eq!(
            Transitions::try_from(&TransitionBatch::from(&t)).unwrap(),
            t
        );
        let mut s = sample();
        s.log_probs = vec![-1.5; s.shape.player_len()];
        s.means = vec![0.3; s.shape.action_len()];
        let back = Transitions::try_from(&TransitionBatch::from(&s)).unwrap();
        assert!(back.is_stochastic());
        assert_eq!(back, s);
        let mut f = sample();
        f.frozen = vec![0, 1, 2, 0, 0, 1];
        f.frozen_next_actions = vec![0.5; f.shape.action_len()];
        let back = Transitions::try_from(&TransitionBatch::from(&f)).unwrap();
        assert!(back.has_frozen());
        assert_eq!(back, f);
    }

    #[test]
    fn bad_frozen_columns_are_named() {
        let mut f = sample();
        f.frozen = vec![0, 1, 2, 0, 0, 1];
        f.frozen_next_actions = vec![0.5; f.shape.action_len()];
        let mut m = TransitionBatch::from(&f);
        m.frozen = Bytes::from(vec![0, 3, 0, 0, 0, 0]);
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Field {
                field: "frozen",
                ..
            })
        ));
        let mut m = TransitionBatch::from(&f);
        m.frozen = m.frozen.slice(1..);
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Length {
                column: "frozen",
                ..
            })
        ));
        let mut m = TransitionBatch::from(&f);
        m.frozen_next_actions = Bytes::new();
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Length {
                column: "frozen_next_actions",
                ..
            })
        ));
        f.frozen_next_actions[2] = f32::NAN;
        assert!(matches!(
            Transitions::try_from(&TransitionBatch::from(&f)),
            Err(ProtoError::NonFinite {
                column: "frozen_next_actions",
                ..
            })
        ));
    }

    #[test]
    fn bad_columns_are_named() {
        let mut m = TransitionBatch::from(&sample());
        m.obs = m.obs.slice(4..);
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Length { column: "obs", .. })
        ));
        let mut t = sample();
        t.rewards[3] = f32::NAN;
        assert!(matches!(
            Transitions::try_from(&TransitionBatch::from(&t)),
            Err(ProtoError::NonFinite {
                column: "rewards",
                index: 3,
                ..
            })
        ));
        t = sample();
        t.next_obs[0] = f32::INFINITY;
        assert!(matches!(
            Transitions::try_from(&TransitionBatch::from(&t)),
            Err(ProtoError::NonFinite {
                column: "next_obs",
                ..
            })
        ));
        let mut m = TransitionBatch::from(&sample());
        m.done = Bytes::from(vec![0, 4, 0, 0, 0, 0]);
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Field { field: "done", .. })
        ));
        let mut m = TransitionBatch::from(&sample());
        m.policy_versions.pop();
        assert!(Transitions::try_from(&m).is_err());
        let mut m = TransitionBatch::from(&sample());
        m.sequence = 0;
        assert!(Transitions::try_from(&m).is_err());
    }

    #[test]
    fn absurd_shapes_are_refused_before_allocating() {
        let mut m = TransitionBatch::from(&sample());
        m.steps = u32::MAX;
        m.envs = u32::MAX;
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Shape(_))
        ));
        let mut m = TransitionBatch::from(&sample());
        m.envs = 0;
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Shape(_))
        ));
        let mut m = TransitionBatch::from(&sample());
        m.obs_dim = 1 << 30;
        assert!(matches!(
            Transitions::try_from(&m),
            Err(ProtoError::Shape(_))
        ));
    }
}
