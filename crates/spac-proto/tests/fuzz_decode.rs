//! Property tests ("fuzzing" on stable Rust) of the transition-batch decoder,
//! [`Transitions::decode`], fed (a) arbitrary bytes through prost, (b) valid batches with
//! mutated fields (absurd or overflowing dims, columns off by a few bytes, NaN/Inf, unknown
//! done bits, missing versions) and (c) valid wire bytes with flipped, dropped or inserted bytes.
//!
//! The properties: decoding never panics; it succeeds exactly when an independent reference
//! check of the documented invariants says the message is valid; an accepted batch has columns
//! of the declared lengths, finite values and known done flags, and re-encodes to itself; an
//! unmutated batch round-trips exactly.
//!
//! Cases per property: proptest's `PROPTEST_CASES` (256 by default, well under a second each).
//! A long run: `PROPTEST_CASES=200000 cargo test --release -p spac-proto --test fuzz_decode --
//! --nocapture` (each property prints how many inputs it ran).
#![allow(clippy::unwrap_used)]

use std::cell::Cell;
use std::fmt::Debug;
use std::time::Instant;

use bytes::Bytes;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use prost::Message;
use spac_core::{BatchShape, MAX_BATCH_TRANSITIONS, Transitions};
use spac_proto::v1::TransitionBatch;
use spac_proto::{DONE_TERMINATED, DONE_TRUNCATED};

thread_local! {
    /// Inputs the decoder accepted on this thread (each property runs on its own test thread).
    static ACCEPTED: Cell<u64> = const { Cell::new(0) };
}

/// Runs `test` on `PROPTEST_CASES` inputs from `strategy` and prints how many ran (and how many
/// the decoder accepted).
fn check<S: Strategy>(name: &str, strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S::Value: Debug,
{
    let config = Config {
        failure_persistence: None,
        ..Config::default()
    };
    let runs = Cell::new(0u64);
    ACCEPTED.set(0);
    let start = Instant::now();
    let result = TestRunner::new(config).run(&strategy, |v| {
        runs.set(runs.get() + 1);
        test(v)
    });
    eprintln!(
        "fuzz {name}: {} inputs ({} accepted) in {:.2?}, {}",
        runs.get(),
        ACCEPTED.get(),
        start.elapsed(),
        if result.is_ok() {
            "no failure"
        } else {
            "FAILED"
        }
    );
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
}

const COLUMNS: usize = 9;

fn column(m: &mut TransitionBatch, i: usize) -> &mut Bytes {
    match i % COLUMNS {
        0 => &mut m.obs,
        1 => &mut m.extra,
        2 => &mut m.actions,
        3 => &mut m.rewards,
        4 => &mut m.next_obs,
        5 => &mut m.next_extra,
        6 => &mut m.done,
        7 => &mut m.log_probs,
        _ => &mut m.means,
    }
}

fn dim(m: &mut TransitionBatch, i: usize) -> &mut u32 {
    match i % 6 {
        0 => &mut m.steps,
        1 => &mut m.envs,
        2 => &mut m.players,
        3 => &mut m.obs_dim,
        4 => &mut m.action_dim,
        _ => &mut m.extra_dim,
    }
}

/// The documented invariants, checked independently of the decoder (in u64, no shortcuts).
fn reference_ok(m: &TransitionBatch) -> bool {
    let [steps, envs, players, obs, act, extra] = [
        m.steps,
        m.envs,
        m.players,
        m.obs_dim,
        m.action_dim,
        m.extra_dim,
    ]
    .map(u64::from);
    let rows = steps * envs;
    if rows == 0 || players == 0 || obs == 0 || act == 0 {
        return false;
    }
    if rows > MAX_BATCH_TRANSITIONS as u64 || players > 64 || obs.max(act).max(extra) > 4096 {
        return false;
    }
    if m.policy_versions.len() != 2 || m.sequence == 0 {
        return false;
    }
    let floats = |b: &Bytes, n: u64| {
        b.len() as u64 == 4 * n
            && b.chunks_exact(4)
                .all(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite())
    };
    let stochastic = !m.log_probs.is_empty() || !m.means.is_empty();
    floats(&m.obs, rows * players * obs)
        && floats(&m.next_obs, rows * players * obs)
        && floats(&m.extra, rows * 2 * extra)
        && floats(&m.next_extra, rows * 2 * extra)
        && floats(&m.actions, rows * players * act)
        && floats(&m.rewards, rows * players)
        && m.done.len() as u64 == rows
        && m.done
            .iter()
            .all(|&d| d <= DONE_TERMINATED | DONE_TRUNCATED)
        && (!stochastic
            || (floats(&m.log_probs, rows * players) && floats(&m.means, rows * players * act)))
}

/// Decodes `m` and checks every property against the reference.
fn decode_checked(m: &TransitionBatch) -> Result<Option<Transitions>, TestCaseError> {
    let got = Transitions::try_from(m);
    let want = reference_ok(m);
    prop_assert_eq!(
        got.is_ok(),
        want,
        "decoder says {:?}, reference says {}",
        got.as_ref().err(),
        want
    );
    let Ok(t) = got else { return Ok(None) };
    ACCEPTED.set(ACCEPTED.get() + 1);
    let s = t.shape;
    prop_assert_eq!(
        [
            s.steps,
            s.envs,
            s.players,
            s.obs_dim,
            s.action_dim,
            s.extra_dim
        ],
        [
            m.steps,
            m.envs,
            m.players,
            m.obs_dim,
            m.action_dim,
            m.extra_dim
        ]
        .map(|d| d as usize)
    );
    prop_assert!(s.rows() <= MAX_BATCH_TRANSITIONS);
    prop_assert_eq!(t.obs.len(), s.obs_len());
    prop_assert_eq!(t.next_obs.len(), s.obs_len());
    prop_assert_eq!(t.extra.len(), s.extra_len());
    prop_assert_eq!(t.next_extra.len(), s.extra_len());
    prop_assert_eq!(t.actions.len(), s.action_len());
    prop_assert_eq!(t.rewards.len(), s.player_len());
    prop_assert_eq!(t.terminated.len(), s.rows());
    prop_assert_eq!(t.truncated.len(), s.rows());
    if t.is_stochastic() {
        prop_assert_eq!(t.log_probs.len(), s.player_len());
        prop_assert_eq!(t.means.len(), s.action_len());
    } else {
        prop_assert!(t.log_probs.is_empty() && t.means.is_empty());
    }
    for col in [
        &t.obs,
        &t.next_obs,
        &t.extra,
        &t.next_extra,
        &t.actions,
        &t.rewards,
        &t.log_probs,
        &t.means,
    ] {
        prop_assert!(col.iter().all(|x| x.is_finite()));
    }
    // The two episode-end flags come from the done byte's two known bits.
    for (r, &d) in m.done.iter().enumerate() {
        prop_assert_eq!(t.terminated[r], d & DONE_TERMINATED != 0);
        prop_assert_eq!(t.truncated[r], d & DONE_TRUNCATED != 0);
    }
    prop_assert_eq!(t.sequence, m.sequence);
    prop_assert!(t.sequence > 0);
    prop_assert_eq!(t.policy_versions.to_vec(), m.policy_versions.clone());
    // Accepted batches re-encode to an identical message and decode to themselves.
    let again = spac_proto::v1::TransitionBatch::from(&t);
    prop_assert_eq!(&again, m);
    prop_assert_eq!(Transitions::try_from(&again), Ok(t.clone()));
    Ok(Some(t))
}

/// Finite f32s of every magnitude (subnormals, zeros of both signs, up to f32::MAX).
fn finite() -> impl Strategy<Value = f32> {
    use proptest::num::f32 as f;
    f::POSITIVE | f::NEGATIVE | f::NORMAL | f::SUBNORMAL | f::ZERO
}

fn name() -> impl Strategy<Value = String> {
    proptest::collection::vec(any::<char>(), 0..6).prop_map(|c| c.into_iter().collect())
}

/// A valid batch of a small random shape, stochastic or not.
fn valid_batch() -> impl Strategy<Value = Transitions> {
    (
        (
            1usize..4,
            1usize..4,
            1usize..4,
            1usize..5,
            1usize..4,
            0usize..3,
        ),
        any::<bool>(),
        (name(), name(), 1u64..=u64::MAX, any::<[u64; 2]>()),
    )
        .prop_flat_map(
            |((steps, envs, players, obs_dim, action_dim, extra_dim), stochastic, ids)| {
                let shape = BatchShape {
                    steps,
                    envs,
                    players,
                    obs_dim,
                    action_dim,
                    extra_dim,
                };
                let col = |n: usize| proptest::collection::vec(finite(), n);
                let opt = |n: usize| col(if stochastic { n } else { 0 });
                (
                    Just((shape, ids)),
                    (
                        col(shape.obs_len()),
                        col(shape.extra_len()),
                        col(shape.action_len()),
                        col(shape.player_len()),
                        col(shape.obs_len()),
                        col(shape.extra_len()),
                    ),
                    proptest::collection::vec(0u8..4, shape.rows()),
                    (opt(shape.player_len()), opt(shape.action_len())),
                )
            },
        )
        .prop_map(
            |(
                (shape, (run_id, worker_id, sequence, policy_versions)),
                (obs, extra, actions, rewards, next_obs, next_extra),
                done,
                (log_probs, means),
            )| Transitions {
                run_id,
                worker_id,
                sequence,
                session: "fuzz-session-0001".into(),
                policy_versions,
                shape,
                obs,
                extra,
                actions,
                rewards,
                next_obs,
                next_extra,
                terminated: done.iter().map(|d| d & DONE_TERMINATED != 0).collect(),
                truncated: done.iter().map(|d| d & DONE_TRUNCATED != 0).collect(),
                log_probs,
                means,
                frozen: vec![],
                frozen_next_actions: vec![],
            },
        )
}

#[derive(Debug, Clone)]
enum Mutation {
    /// Sets a shape field (steps, envs, players, obs, action, extra) to a value.
    SetDim(usize, u32),
    /// Moves a shape field by -1 or +1 (wrapping).
    NudgeDim(usize, bool),
    /// Shortens (negative) or lengthens a column by a few bytes.
    Resize(usize, i8),
    /// Empties a column.
    Clear(usize),
    /// Overwrites the f32 at an index of a column with these bits.
    Poison(usize, usize, u32),
    /// Sets a done flag byte.
    Done(usize, u8),
    /// Makes the policy-version list this long.
    Versions(usize),
    /// Sets the sequence number.
    Sequence(u64),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let dim_value = prop_oneof![
        Just(0u32),
        Just(1),
        Just(64),
        Just(65),
        Just(4096),
        Just(4097),
        Just(1 << 10),
        Just(1 << 16),
        Just(1 << 20),
        Just((1 << 20) + 1),
        Just(u32::MAX),
        Just(u32::MAX / 2 + 1),
        0u32..8,
        any::<u32>(),
    ];
    let bits = prop_oneof![
        Just(f32::NAN.to_bits()),
        Just(f32::INFINITY.to_bits()),
        Just(f32::NEG_INFINITY.to_bits()),
        Just(0x7f80_0001), // signalling NaN
        Just(0xffc0_0000), // negative quiet NaN
        Just(f32::MAX.to_bits()),
        any::<u32>(),
    ];
    prop_oneof![
        (0usize..6, dim_value).prop_map(|(i, v)| Mutation::SetDim(i, v)),
        (0usize..6, any::<bool>()).prop_map(|(i, up)| Mutation::NudgeDim(i, up)),
        (0usize..COLUMNS, -5i8..=5).prop_map(|(c, d)| Mutation::Resize(c, d)),
        (0usize..COLUMNS).prop_map(Mutation::Clear),
        (0usize..COLUMNS, any::<usize>(), bits).prop_map(|(c, i, b)| Mutation::Poison(c, i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, d)| Mutation::Done(i, d)),
        (0usize..4).prop_map(Mutation::Versions),
        prop_oneof![Just(0u64), any::<u64>()].prop_map(Mutation::Sequence),
    ]
}

fn apply(m: &mut TransitionBatch, mutation: &Mutation) {
    match *mutation {
        Mutation::SetDim(i, v) => *dim(m, i) = v,
        Mutation::NudgeDim(i, up) => {
            let d = dim(m, i);
            *d = if up {
                d.wrapping_add(1)
            } else {
                d.wrapping_sub(1)
            };
        }
        Mutation::Resize(c, delta) => {
            let col = column(m, c);
            let mut v = col.to_vec();
            let len = (v.len() as i64 + i64::from(delta)).max(0) as usize;
            v.resize(len, 0x3f);
            *col = Bytes::from(v);
        }
        Mutation::Clear(c) => *column(m, c) = Bytes::new(),
        Mutation::Poison(c, i, bits) => {
            let col = column(m, c);
            if col.len() >= 4 {
                let mut v = col.to_vec();
                let at = (i % (v.len() / 4)) * 4;
                v[at..at + 4].copy_from_slice(&bits.to_le_bytes());
                *col = Bytes::from(v);
            }
        }
        Mutation::Done(i, d) => {
            if !m.done.is_empty() {
                let mut v = m.done.to_vec();
                let at = i % v.len();
                v[at] = d;
                m.done = Bytes::from(v);
            }
        }
        Mutation::Versions(n) => m.policy_versions.resize(n, 1),
        Mutation::Sequence(s) => m.sequence = s,
    }
}

#[test]
fn fuzz_valid_batches_round_trip() {
    check("valid batches round-trip", valid_batch(), |t| {
        let m = spac_proto::v1::TransitionBatch::from(&t);
        let back = decode_checked(&m)?;
        prop_assert_eq!(back.as_ref(), Some(&t));
        // And through the wire bytes.
        let wire = TransitionBatch::decode(m.encode_to_vec().as_slice()).unwrap();
        prop_assert_eq!(Transitions::try_from(&wire), Ok(t));
        Ok(())
    });
}

#[test]
fn fuzz_mutated_batches() {
    check(
        "mutated batches",
        (valid_batch(), proptest::collection::vec(mutation(), 1..4)),
        |(t, mutations)| {
            let mut m = spac_proto::v1::TransitionBatch::from(&t);
            for mu in &mutations {
                apply(&mut m, mu);
            }
            decode_checked(&m)?;
            Ok(())
        },
    );
}

#[test]
fn fuzz_arbitrary_bytes() {
    check(
        "arbitrary bytes",
        proptest::collection::vec(any::<u8>(), 0..600),
        |bytes| {
            if let Ok(m) = TransitionBatch::decode(bytes.as_slice()) {
                decode_checked(&m)?;
            }
            Ok(())
        },
    );
}

#[derive(Debug, Clone)]
enum ByteEdit {
    Flip(usize, u8),
    Remove(usize),
    Insert(usize, u8),
    Truncate(usize),
}

#[test]
fn fuzz_mutated_wire_bytes() {
    let edit = prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(i, x)| ByteEdit::Flip(i, x)),
        any::<usize>().prop_map(ByteEdit::Remove),
        (any::<usize>(), any::<u8>()).prop_map(|(i, x)| ByteEdit::Insert(i, x)),
        any::<usize>().prop_map(ByteEdit::Truncate),
    ];
    check(
        "mutated wire bytes",
        (valid_batch(), proptest::collection::vec(edit, 1..5)),
        |(t, edits)| {
            let mut bytes = spac_proto::v1::TransitionBatch::from(&t).encode_to_vec();
            for e in &edits {
                let n = bytes.len().max(1);
                match *e {
                    ByteEdit::Flip(i, x) if !bytes.is_empty() => bytes[i % n] ^= x,
                    ByteEdit::Remove(i) if !bytes.is_empty() => {
                        bytes.remove(i % n);
                    }
                    ByteEdit::Insert(i, x) => bytes.insert(i % (bytes.len() + 1), x),
                    ByteEdit::Truncate(i) => bytes.truncate(i % n),
                    _ => {}
                }
            }
            if let Ok(m) = TransitionBatch::decode(bytes.as_slice()) {
                decode_checked(&m)?;
            }
            Ok(())
        },
    );
}

/// The worst shapes are refused from the shape alone, before any column is looked at.
#[test]
fn fuzz_huge_shapes_are_cheap() {
    check(
        "huge shapes",
        (
            any::<[u32; 6]>(),
            proptest::collection::vec(any::<u8>(), 0..64),
        ),
        |(dims, column)| {
            let col = Bytes::from(column);
            let m = TransitionBatch {
                steps: dims[0],
                envs: dims[1],
                players: dims[2],
                obs_dim: dims[3],
                action_dim: dims[4],
                extra_dim: dims[5],
                sequence: 1,
                policy_versions: vec![0, 0],
                obs: col.clone(),
                extra: col.clone(),
                actions: col.clone(),
                rewards: col.clone(),
                next_obs: col.clone(),
                next_extra: col.clone(),
                done: col.clone(),
                log_probs: col.clone(),
                means: col,
                ..TransitionBatch::default()
            };
            decode_checked(&m)?;
            Ok(())
        },
    );
}
