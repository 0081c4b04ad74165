//! Property tests ("fuzzing" on stable Rust) of the safetensors loaders, [`TensorFile`] and
//! [`PolicySnapshot`], fed (a) arbitrary bytes, (b) files with a generated header (random
//! dtypes, shapes with huge or overflowing dims, offsets consistent or perturbed, header lengths
//! off by a few bytes, data of the wrong size, NaN/Inf), (c) valid snapshots with flipped,
//! dropped or inserted bytes and (d) valid snapshots with one semantic edit.
//!
//! The properties: loading never panics; an accepted file holds only F32 tensors whose data
//! matches their shape, all finite; an accepted snapshot validates and is the original up to
//! its version label (which the content hash does not cover); files built consistently are
//! accepted; valid files round-trip exactly.
//!
//! Cases per property: proptest's `PROPTEST_CASES` (256 by default, well under a second each).
//! A long run: `PROPTEST_CASES=200000 cargo test --release -p spac-core --test fuzz_loaders --
//! --nocapture` (each property prints how many inputs it ran).
#![allow(clippy::unwrap_used)]

use std::cell::Cell;
use std::fmt::Debug;
use std::time::Instant;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use spac_core::{PolicyKind, PolicySnapshot, PolicyVersion, TensorFile};

thread_local! {
    /// Inputs accepted as tensor files and as snapshots on this thread (each property runs on
    /// its own test thread).
    static ACCEPTED: Cell<(u64, u64)> = const { Cell::new((0, 0)) };
}

/// Runs `test` on `PROPTEST_CASES` inputs from `strategy` and prints how many ran (and how many
/// the loaders accepted).
fn check<S: Strategy>(name: &str, strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S::Value: Debug,
{
    let config = Config {
        failure_persistence: None,
        ..Config::default()
    };
    let runs = Cell::new(0u64);
    ACCEPTED.set((0, 0));
    let start = Instant::now();
    let result = TestRunner::new(config).run(&strategy, |v| {
        runs.set(runs.get() + 1);
        test(v)
    });
    eprintln!(
        "fuzz {name}: {} inputs ({} accepted as tensor files, {} as snapshots) in {:.2?}, {}",
        runs.get(),
        ACCEPTED.get().0,
        ACCEPTED.get().1,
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

/// Loads `bytes` both ways and checks what an accepted file must satisfy.
fn load_checked(
    bytes: &[u8],
) -> Result<(Option<TensorFile>, Option<PolicySnapshot>), TestCaseError> {
    let file = TensorFile::from_bytes(bytes, "fuzz").ok();
    if let Some(f) = &file {
        ACCEPTED.set((ACCEPTED.get().0 + 1, ACCEPTED.get().1));
        for (name, t) in &f.tensors {
            let n = t.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
            prop_assert_eq!(
                n,
                Some(t.data.len()),
                "tensor {} shape {:?}",
                name,
                &t.shape
            );
            prop_assert!(t.data.iter().all(|x| x.is_finite()), "tensor {}", name);
        }
        // Whatever was accepted re-serialises to a file that loads to the same thing.
        let again = TensorFile::from_bytes(&f.to_bytes().unwrap(), "again").unwrap();
        prop_assert_eq!(&again, f);
    }
    let snap = PolicySnapshot::from_bytes(bytes).ok();
    if let Some(s) = &snap {
        ACCEPTED.set((ACCEPTED.get().0, ACCEPTED.get().1 + 1));
        prop_assert!(file.is_some(), "a snapshot is a valid tensor file");
        prop_assert!(s.validate("fuzz").is_ok());
        let back = PolicySnapshot::from_bytes(&s.to_bytes().unwrap()).unwrap();
        prop_assert_eq!(&back, s);
    }
    Ok((file, snap))
}

fn finite() -> impl Strategy<Value = f32> {
    use proptest::num::f32 as f;
    f::POSITIVE | f::NEGATIVE | f::NORMAL | f::SUBNORMAL | f::ZERO
}

fn text(max: usize) -> impl Strategy<Value = String> {
    proptest::collection::vec(any::<char>(), 0..max).prop_map(|c| c.into_iter().collect())
}

/// A valid snapshot of a small random network.
fn valid_snapshot() -> impl Strategy<Value = PolicySnapshot> {
    (
        proptest::collection::vec(1usize..5, 2..5),
        any::<bool>(),
        prop_oneof![Just("relu"), Just("tanh")],
        text(8),
        any::<u64>(),
    )
        .prop_flat_map(|(sizes, gaussian, activation, game, version)| {
            let layers: Vec<_> = sizes
                .windows(2)
                .map(|io| {
                    (
                        proptest::collection::vec(finite(), io[0] * io[1]),
                        proptest::collection::vec(finite(), io[1]),
                    )
                })
                .collect();
            let actions = sizes[sizes.len() - 1];
            let log_std = proptest::collection::vec(-5.0f32..2.0, actions);
            (
                Just((sizes, gaussian, activation, game, version)),
                layers,
                log_std.prop_map(move |v| gaussian.then_some(v)),
            )
        })
        .prop_map(
            |((sizes, gaussian, activation, game, version), layers, log_std)| PolicySnapshot {
                game,
                kind: if gaussian {
                    PolicyKind::Gaussian
                } else {
                    PolicyKind::Deterministic
                },
                activation: activation.into(),
                sizes,
                layers,
                log_std,
                version: PolicyVersion(version),
            },
        )
}

/// A valid tensor file: random names, shapes (including scalars and empty tensors), metadata.
fn valid_file() -> impl Strategy<Value = TensorFile> {
    let tensor = proptest::collection::vec(0usize..4, 0..4).prop_flat_map(|shape| {
        let n: usize = shape.iter().product();
        (Just(shape), proptest::collection::vec(finite(), n))
    });
    (
        proptest::collection::btree_map(text(6), tensor, 0..5),
        proptest::collection::btree_map(text(6), text(12), 0..4),
    )
        .prop_map(|(tensors, metadata)| {
            let mut f = TensorFile {
                metadata,
                ..TensorFile::default()
            };
            for (name, (shape, data)) in tensors {
                if name != "__metadata__" {
                    f.insert(name, shape, data);
                }
            }
            f
        })
}

#[test]
fn fuzz_valid_files_round_trip() {
    check("valid tensor files round-trip", valid_file(), |f| {
        let bytes = f.to_bytes().unwrap();
        let (back, _) = load_checked(&bytes)?;
        prop_assert_eq!(back, Some(f));
        Ok(())
    });
    check("valid snapshots round-trip", valid_snapshot(), |s| {
        let bytes = s.to_bytes().unwrap();
        let (_, back) = load_checked(&bytes)?;
        prop_assert_eq!(back, Some(s));
        Ok(())
    });
}

#[test]
fn fuzz_arbitrary_bytes() {
    check(
        "arbitrary bytes",
        proptest::collection::vec(any::<u8>(), 0..1024),
        |bytes| {
            load_checked(&bytes)?;
            Ok(())
        },
    );
    // Bytes behind a plausible (small) header length, so the JSON parser gets exercised.
    check(
        "arbitrary bytes behind a small header length",
        (0u64..300, proptest::collection::vec(any::<u8>(), 0..400)),
        |(n, rest)| {
            let mut bytes = n.to_le_bytes().to_vec();
            bytes.extend_from_slice(&rest);
            load_checked(&bytes)?;
            Ok(())
        },
    );
}

#[derive(Debug, Clone)]
struct Entry {
    name: String,
    dtype: &'static str,
    shape: Vec<u64>,
    /// Perturbation of the offsets from the consistent ones (0: consistent).
    start_delta: i64,
    end_delta: i64,
}

fn entry() -> impl Strategy<Value = Entry> {
    let dim = prop_oneof![
        8 => 0u64..4,
        1 => Just(1u64 << 32),
        1 => Just(u64::MAX),
        1 => Just(u64::MAX / 4 + 1),
        1 => any::<u64>(),
    ];
    let delta = prop_oneof![6 => Just(0i64), 1 => -4i64..=4, 1 => Just(i64::MAX / 2)];
    (
        prop_oneof![
            Just("a".to_string()),
            Just("b".to_string()),
            Just("__metadata__".to_string()),
            text(4)
        ],
        prop_oneof![
            8 => Just("F32"),
            1 => Just("F64"),
            1 => Just("I32"),
            1 => Just("F16"),
            1 => Just("U8"),
            1 => Just("BOOL"),
            1 => Just("F4"),
            1 => Just("F99"),
        ],
        proptest::collection::vec(dim, 0..4),
        delta.clone(),
        delta,
    )
        .prop_map(|(name, dtype, shape, start_delta, end_delta)| Entry {
            name,
            dtype,
            shape,
            start_delta,
            end_delta,
        })
}

fn bytes_per(dtype: &str) -> u64 {
    match dtype {
        "F64" => 8,
        "F32" | "I32" => 4,
        "F16" => 2,
        _ => 1,
    }
}

#[test]
fn fuzz_generated_headers() {
    let value_bits = prop_oneof![
        6 => finite().prop_map(f32::to_bits),
        1 => Just(f32::NAN.to_bits()),
        1 => Just(f32::INFINITY.to_bits()),
        1 => any::<u32>(),
    ];
    check(
        "generated headers",
        (
            proptest::collection::vec(entry(), 0..4),
            proptest::option::of(proptest::collection::btree_map(text(4), text(6), 0..3)),
            prop_oneof![4 => Just(0i64), 1 => -3i64..=3, 1 => Just(i64::MAX)],
            prop_oneof![4 => Just(0i64), 1 => -3i64..=3],
            proptest::collection::vec(value_bits, 0..64),
        ),
        |(entries, metadata, header_delta, data_delta, values)| {
            let mut header = serde_json::Map::new();
            if let Some(m) = &metadata {
                header.insert("__metadata__".into(), serde_json::to_value(m).unwrap());
            }
            let mut offset = 0u64;
            let mut consistent = true;
            let mut names = std::collections::BTreeSet::new();
            for e in &entries {
                let size = e
                    .shape
                    .iter()
                    .try_fold(bytes_per(e.dtype), |a, &d| a.checked_mul(d));
                let size = size.filter(|&s| s <= 4096);
                consistent &= size.is_some()
                    && e.dtype == "F32"
                    && e.start_delta == 0
                    && e.end_delta == 0
                    && e.name != "__metadata__"
                    && names.insert(e.name.clone());
                let size = size.unwrap_or(4);
                let start = offset.saturating_add_signed(e.start_delta);
                let end = (offset + size).saturating_add_signed(e.end_delta);
                offset += size;
                header.insert(
                    e.name.clone(),
                    serde_json::json!({
                        "dtype": e.dtype,
                        "shape": e.shape,
                        "data_offsets": [start, end],
                    }),
                );
            }
            let json = serde_json::to_vec(&header).unwrap();
            let mut bytes = (json.len() as u64)
                .saturating_add_signed(header_delta)
                .to_le_bytes()
                .to_vec();
            bytes.extend_from_slice(&json);
            let total = (offset as usize).saturating_add_signed(data_delta as isize);
            let data: Vec<u8> = (0..total)
                .map(|i| {
                    let bits = values
                        .get(i / 4 % values.len().max(1))
                        .copied()
                        .unwrap_or(0);
                    bits.to_le_bytes()[i % 4]
                })
                .collect();
            consistent &= header_delta == 0 && data_delta == 0;
            consistent &= data
                .chunks_exact(4)
                .all(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite());
            bytes.extend_from_slice(&data);
            let (file, _) = load_checked(&bytes)?;
            if consistent {
                let f = file.unwrap_or_else(|| {
                    panic!(
                        "a consistent file was refused: {:?}",
                        TensorFile::from_bytes(&bytes, "fuzz")
                    )
                });
                prop_assert_eq!(f.tensors.len(), entries.len());
                prop_assert_eq!(f.metadata, metadata.unwrap_or_default());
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
    /// Copies a run of bytes from one place over another.
    Splice(usize, usize, usize),
}

/// A snapshot equal to `want` but for its version label.
fn same_content(got: &PolicySnapshot, want: &PolicySnapshot) -> bool {
    let mut w = want.clone();
    w.version = got.version;
    *got == w
}

#[test]
fn fuzz_mutated_snapshot_bytes() {
    let edit = prop_oneof![
        4 => (any::<usize>(), 1u8..=255).prop_map(|(i, x)| ByteEdit::Flip(i, x)),
        1 => any::<usize>().prop_map(ByteEdit::Remove),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(i, x)| ByteEdit::Insert(i, x)),
        1 => any::<usize>().prop_map(ByteEdit::Truncate),
        1 => (any::<usize>(), any::<usize>(), 1usize..16)
            .prop_map(|(a, b, n)| ByteEdit::Splice(a, b, n)),
    ];
    check(
        "mutated snapshot bytes",
        (valid_snapshot(), proptest::collection::vec(edit, 1..4)),
        |(s, edits)| {
            let mut bytes = s.to_bytes().unwrap();
            for e in &edits {
                let n = bytes.len().max(1);
                match *e {
                    ByteEdit::Flip(i, x) if !bytes.is_empty() => bytes[i % n] ^= x,
                    ByteEdit::Remove(i) if !bytes.is_empty() => {
                        bytes.remove(i % n);
                    }
                    ByteEdit::Insert(i, x) => bytes.insert(i % (bytes.len() + 1), x),
                    ByteEdit::Truncate(i) => bytes.truncate(i % n),
                    ByteEdit::Splice(a, b, len) if bytes.len() > len => {
                        let (a, b) = (a % (bytes.len() - len), b % (bytes.len() - len));
                        bytes.copy_within(a..a + len, b);
                    }
                    _ => {}
                }
            }
            let (_, snap) = load_checked(&bytes)?;
            if let Some(got) = snap {
                prop_assert!(
                    same_content(&got, &s),
                    "the edits changed the policy undetected"
                );
            }
            Ok(())
        },
    );
}

#[derive(Debug, Clone)]
enum Edit {
    /// Gives tensor `k` (in name order) a different shape with matching data.
    Reshape(usize, Vec<usize>),
    /// Drops tensor `k`.
    Drop(usize),
    /// Adds a tensor.
    Add(String, usize),
    /// Writes these bits into value `i` of tensor `k`.
    Poison(usize, usize, u32),
    /// Sets a metadata entry.
    Meta(&'static str, String),
    /// Removes a metadata entry.
    Unmeta(&'static str),
}

fn edit() -> impl Strategy<Value = Edit> {
    let key = prop_oneof![
        Just("format"),
        Just("game"),
        Just("kind"),
        Just("activation"),
        Just("sizes"),
        Just("version"),
        Just("sha256"),
    ];
    let value = prop_oneof![
        Just("[2,3,1]".to_string()),
        Just("[1,1]".to_string()),
        Just("[18446744073709551615,1]".to_string()),
        Just("[4294967296,4294967296]".to_string()),
        Just("[]".to_string()),
        Just("\"gaussian\"".to_string()),
        Just("\"deterministic\"".to_string()),
        Just("relu".to_string()),
        Just("tanh".to_string()),
        Just("18446744073709551615".to_string()),
        Just("spac-policy/1".to_string()),
        text(10),
    ];
    prop_oneof![
        (any::<usize>(), proptest::collection::vec(0usize..6, 0..4))
            .prop_map(|(k, s)| Edit::Reshape(k, s)),
        any::<usize>().prop_map(Edit::Drop),
        (
            prop_oneof![
                Just("actor.9.w".to_string()),
                Just("actor.log_std".to_string()),
                text(5)
            ],
            0usize..4
        )
            .prop_map(|(n, len)| Edit::Add(n, len)),
        (
            any::<usize>(),
            any::<usize>(),
            prop_oneof![
                Just(f32::NAN.to_bits()),
                Just(f32::INFINITY.to_bits()),
                Just(f32::NEG_INFINITY.to_bits()),
                any::<u32>()
            ]
        )
            .prop_map(|(k, i, b)| Edit::Poison(k, i, b)),
        (key.clone(), value).prop_map(|(k, v)| Edit::Meta(k, v)),
        key.prop_map(Edit::Unmeta),
    ]
}

#[test]
fn fuzz_edited_snapshots() {
    check(
        "edited snapshots",
        (valid_snapshot(), proptest::collection::vec(edit(), 1..3)),
        |(s, edits)| {
            let mut f = s.to_file();
            for e in &edits {
                let names: Vec<String> = f.tensors.keys().cloned().collect();
                let pick = |k: usize| names.get(k % names.len().max(1)).cloned();
                match e {
                    Edit::Reshape(k, shape) => {
                        if let Some(n) = pick(*k) {
                            let len = shape.iter().product();
                            f.insert(n, shape.clone(), vec![0.5; len]);
                        }
                    }
                    Edit::Drop(k) => {
                        if let Some(n) = pick(*k) {
                            f.tensors.remove(&n);
                        }
                    }
                    Edit::Add(n, len) => f.insert(n.clone(), vec![*len], vec![0.0; *len]),
                    Edit::Poison(k, i, bits) => {
                        if let Some(t) = pick(*k).and_then(|n| f.tensors.get_mut(&n))
                            && !t.data.is_empty()
                        {
                            let at = i % t.data.len();
                            t.data[at] = f32::from_bits(*bits);
                        }
                    }
                    Edit::Meta(k, v) => {
                        f.metadata.insert((*k).into(), v.clone());
                    }
                    Edit::Unmeta(k) => {
                        f.metadata.remove(*k);
                    }
                }
            }
            let bytes = f.to_bytes().unwrap();
            let (_, snap) = load_checked(&bytes)?;
            if let Some(got) = snap {
                prop_assert!(
                    same_content(&got, &s),
                    "the edits changed the policy undetected"
                );
            }
            Ok(())
        },
    );
}
