//! Hand-crafted hostile safetensors files against [`TensorFile`] and [`PolicySnapshot`]: every
//! one is refused with a clear error, none panics or allocates more than the input's size.
//!
//! Policy on non-finite values: a snapshot (or any tensor file) holding NaN or an infinity is
//! refused. Such a policy would act with NaN actions, and its content hash would still verify,
//! so the hash alone cannot catch it.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use spac_core::tensor_file::MAX_FILE_BYTES;
use spac_core::{PolicyKind, PolicySnapshot, PolicyVersion, TensorFile, TensorFileError};

fn snap() -> PolicySnapshot {
    PolicySnapshot {
        game: "push".into(),
        kind: PolicyKind::Gaussian,
        activation: "tanh".into(),
        sizes: vec![2, 3, 1],
        layers: vec![
            (vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6], vec![0.0, 0.1, 0.2]),
            (vec![1.0, -1.0, 0.5], vec![0.25]),
        ],
        log_std: Some(vec![-0.5]),
        version: PolicyVersion(3),
    }
}

/// A file from a literal header and data section.
fn raw(header: &str, data: &[u8]) -> Vec<u8> {
    let mut f = (header.len() as u64).to_le_bytes().to_vec();
    f.extend_from_slice(header.as_bytes());
    f.extend_from_slice(data);
    f
}

/// A file whose header length field says `n`, followed by `rest`.
fn with_len(n: u64, rest: &[u8]) -> Vec<u8> {
    let mut f = n.to_le_bytes().to_vec();
    f.extend_from_slice(rest);
    f
}

#[track_caller]
fn format_err(bytes: &[u8], want: &str) -> String {
    match TensorFile::from_bytes(bytes, "evil.safetensors") {
        Err(e @ TensorFileError::Format { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("evil.safetensors"),
                "error names the file: {msg}"
            );
            assert!(
                msg.to_lowercase().contains(&want.to_lowercase()),
                "`{msg}` should mention `{want}`"
            );
            // The snapshot loader refuses it too.
            assert!(PolicySnapshot::from_bytes(bytes).is_err());
            msg
        }
        other => panic!("expected a format error mentioning `{want}`, got {other:?}"),
    }
}

#[track_caller]
fn content_err(bytes: &[u8], want: &str) -> String {
    match TensorFile::from_bytes(bytes, "evil.safetensors") {
        Err(e @ TensorFileError::Content { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(want), "`{msg}` should mention `{want}`");
            assert!(PolicySnapshot::from_bytes(bytes).is_err());
            msg
        }
        other => panic!("expected a content error mentioning `{want}`, got {other:?}"),
    }
}

#[track_caller]
fn snapshot_err(bytes: &[u8], want: &str) -> String {
    let msg = PolicySnapshot::from_bytes(bytes).unwrap_err().to_string();
    assert!(msg.contains(want), "`{msg}` should mention `{want}`");
    msg
}

/// Replaces the first occurrence of `from` in the file's bytes by `to` (same length).
fn patch(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    let at = bytes
        .windows(from.len())
        .position(|w| w == from.as_bytes())
        .unwrap_or_else(|| panic!("`{from}` not in the file"));
    let mut out = bytes.to_vec();
    out[at..at + to.len()].copy_from_slice(to.as_bytes());
    out
}

#[test]
fn empty_and_tiny_files() {
    format_err(b"", "header");
    format_err(&[0; 7], "header");
    // A zero-length header: not JSON.
    format_err(&[0; 8], "JSON");
}

#[test]
fn header_length_absurd_or_past_the_end() {
    let good = snap().to_bytes().unwrap();
    let body = &good[8..];
    format_err(&with_len(u64::MAX, body), "header");
    format_err(&with_len(u64::MAX / 2, body), "header");
    format_err(&with_len(100_000_001, body), "header");
    format_err(&with_len(body.len() as u64 + 1, body), "header");
    format_err(&with_len(body.len() as u64 * 1000, body), "header");
    // One byte short or long: a header byte becomes data (the header may end in padding
    // spaces, so it can still parse: then the data section is one byte off), or the first data
    // byte joins the header.
    let n = u64::from_le_bytes(good[..8].try_into().unwrap());
    for m in [n - 1, n + 1] {
        let msg = TensorFile::from_bytes(&with_len(m, body), "t")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("header") || msg.contains("incomplete"),
            "{msg}"
        );
    }
}

#[test]
fn header_not_json_or_not_utf8() {
    format_err(&raw("not json at all", &[]), "JSON");
    format_err(&raw("[1,2,3]", &[]), "JSON");
    format_err(
        &raw(r#"{"a":{"dtype":"F32","shape":[1]}}"#, &[0; 4]),
        "JSON",
    );
    format_err(
        &raw(
            r#"{"a":{"dtype":"F99","shape":[1],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
        "JSON",
    );
    format_err(
        &raw(
            r#"{"__metadata__":{"format":7},"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
        "JSON",
    );
    let mut f = 4u64.to_le_bytes().to_vec();
    f.extend_from_slice(&[b'{', 0xff, 0xfe, b'}']);
    format_err(&f, "header");
}

#[test]
fn offsets_overlapping_out_of_bounds_or_with_gaps() {
    let two = |a: [u64; 2], b: [u64; 2]| {
        format!(
            r#"{{"a":{{"dtype":"F32","shape":[1],"data_offsets":[{},{}]}},"b":{{"dtype":"F32","shape":[1],"data_offsets":[{},{}]}}}}"#,
            a[0], a[1], b[0], b[1]
        )
    };
    // Overlapping (the same bytes twice, and partly).
    format_err(&raw(&two([0, 4], [0, 4]), &[0; 4]), "offset");
    format_err(&raw(&two([0, 4], [2, 6]), &[0; 6]), "offset");
    // A gap between tensors.
    format_err(&raw(&two([0, 4], [8, 12]), &[0; 12]), "offset");
    // Past the end of the data.
    format_err(&raw(&two([0, 4], [4, 8]), &[0; 4]), "incomplete");
    format_err(
        &raw(
            r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4000000000]}}"#,
            &[0; 4],
        ),
        "tensor",
    );
    // Reversed, and at u64::MAX.
    format_err(
        &raw(
            r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[4,0]}}"#,
            &[0; 4],
        ),
        "offset",
    );
    format_err(
        &raw(
            r#"{"a":{"dtype":"F32","shape":[0],"data_offsets":[18446744073709551615,18446744073709551615]}}"#,
            &[],
        ),
        "offset",
    );
    // Bytes left after the last tensor.
    format_err(&raw(&two([0, 4], [4, 8]), &[0; 9]), "incomplete");
}

#[test]
fn offsets_disagreeing_with_dtype_times_shape() {
    format_err(
        &raw(
            r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
        "invalid shape",
    );
    format_err(
        &raw(
            r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,8]}}"#,
            &[0; 8],
        ),
        "invalid shape",
    );
    // Overflowing element counts.
    format_err(
        &raw(
            r#"{"a":{"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
        "overflow",
    );
    format_err(
        &raw(
            r#"{"a":{"dtype":"F32","shape":[18446744073709551615],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
        "overflow",
    );
}

#[test]
fn wrong_dtypes() {
    for (dtype, bytes) in [("F64", 8), ("I32", 4), ("F16", 2), ("BF16", 2), ("U8", 1)] {
        let h = format!(r#"{{"a":{{"dtype":"{dtype}","shape":[1],"data_offsets":[0,{bytes}]}}}}"#);
        let msg = content_err(&raw(&h, &vec![0; bytes]), "expected F32");
        assert!(msg.contains(dtype), "{msg}");
    }
    // A snapshot whose first layer's weights became I32 (same size, so the offsets still agree).
    let good = snap().to_bytes().unwrap();
    let evil = patch(
        &good,
        r#""dtype":"F32","shape":[2,3]"#,
        r#""dtype":"I32","shape":[2,3]"#,
    );
    content_err(&evil, "expected F32");
}

#[test]
fn non_finite_values_are_refused() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut f = snap().to_file();
        f.tensors.get_mut("actor.0.w").unwrap().data[4] = bad;
        let msg = content_err(&f.to_bytes().unwrap(), "non-finite");
        assert!(
            msg.contains("actor.0.w") && msg.contains("index 4"),
            "{msg}"
        );
    }
    // A NaN whose payload is not the canonical one, written by hand.
    let h = r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}"#;
    let mut data = 1.0f32.to_le_bytes().to_vec();
    data.extend_from_slice(&0x7fc0_1234u32.to_le_bytes());
    content_err(&raw(h, &data), "non-finite");
}

#[test]
fn missing_extra_or_misshapen_tensors() {
    let good = snap();
    let bytes_of = |edit: &dyn Fn(&mut TensorFile)| {
        let mut f = good.to_file();
        edit(&mut f);
        f.to_bytes().unwrap()
    };
    snapshot_err(
        &bytes_of(&|f| {
            f.tensors.remove("actor.1.w");
        }),
        "`actor.1.w` is missing",
    );
    snapshot_err(
        &bytes_of(&|f| {
            f.tensors.remove("actor.log_std");
        }),
        "`actor.log_std` is missing",
    );
    snapshot_err(
        &bytes_of(&|f| f.insert("actor.2.w", vec![1, 1], vec![0.0])),
        "unexpected tensor set",
    );
    snapshot_err(
        &bytes_of(&|f| f.insert("__evil", vec![0], vec![])),
        "unexpected tensor set",
    );
    // A deterministic policy must not carry log_std.
    snapshot_err(
        &bytes_of(&|f| {
            f.metadata.insert("kind".into(), "\"deterministic\"".into());
        }),
        "unexpected tensor set",
    );
    // Shapes that disagree with the declared network (transposed, wider, flattened, empty).
    for shape in [vec![3, 2], vec![2, 4], vec![6], vec![2, 3, 1], vec![0, 3]] {
        let n = shape.iter().product();
        snapshot_err(
            &bytes_of(&|f| f.insert("actor.0.w", shape.clone(), vec![0.5; n])),
            "expected [2, 3]",
        );
    }
    // The declared network itself is wrong or absurd.
    for sizes in [
        "[2,4,1]",
        "[2,3]",
        "[2,3,1,1]",
        "[]",
        "[5]",
        "[2,0,1]",
        "[2,3,1000000]",
        "[-1,3,1]",
        "\"2,3,1\"",
        "[18446744073709551615,3,1]",
    ] {
        let bytes = bytes_of(&|f| {
            f.metadata.insert("sizes".into(), sizes.into());
        });
        assert!(PolicySnapshot::from_bytes(&bytes).is_err(), "sizes {sizes}");
    }
    let huge = format!("[{}]", vec!["1"; 100].join(","));
    snapshot_err(
        &bytes_of(&|f| {
            f.metadata.insert("sizes".into(), huge.clone());
        }),
        "not a network",
    );
    // Metadata that is missing or unknown.
    for (key, value, want) in [
        ("format", "spac-policy/2", "is not `spac-policy/1`"),
        ("kind", "\"stochastic\"", "metadata `kind`"),
        ("activation", "gelu", "unknown activation"),
        ("version", "-1", "metadata `version`"),
        ("version", "18446744073709551616", "metadata `version`"),
    ] {
        snapshot_err(
            &bytes_of(&|f| {
                f.metadata.insert(key.into(), value.into());
            }),
            want,
        );
    }
    for key in ["format", "sizes", "kind", "version", "game", "sha256"] {
        snapshot_err(
            &bytes_of(&|f| {
                f.metadata.remove(key);
            }),
            &format!("metadata `{key}` is missing"),
        );
    }
}

#[test]
fn content_hash_mismatch() {
    let good = snap().to_bytes().unwrap();
    assert_eq!(PolicySnapshot::from_bytes(&good).unwrap(), snap());
    // One bit of one weight flipped in the data section (the last bytes are actor.log_std...
    // whichever tensor is last, its value stays finite).
    let mut evil = good.clone();
    let last = evil.len() - 4;
    evil[last] ^= 1;
    snapshot_err(&evil, "the file is corrupt");
    // The recorded hash edited.
    let h = snap().content_hash();
    let mut other = h.clone().into_bytes();
    other[0] = if other[0] == b'0' { b'1' } else { b'0' };
    let evil = patch(&good, &h, std::str::from_utf8(&other).unwrap());
    snapshot_err(&evil, "the file is corrupt");
    // Architecture metadata edited after the fact (the hash covers it).
    let evil = patch(&good, "\"tanh\"", "\"relu\"");
    snapshot_err(&evil, "the file is corrupt");
    let evil = patch(&good, "push", "pong");
    snapshot_err(&evil, "the file is corrupt");
}

#[test]
fn every_truncation_and_every_single_byte_flip_is_refused_or_harmless() {
    let good = snap().to_bytes().unwrap();
    for n in 0..good.len() {
        assert!(
            PolicySnapshot::from_bytes(&good[..n]).is_err(),
            "prefix of {n} bytes"
        );
        assert!(TensorFile::from_bytes(&good[..n], "t").is_err(), "{n}");
    }
    let mut extended = good.clone();
    extended.push(0);
    format_err(&extended, "incomplete");
    // A flipped byte is either refused, or only touches the version label (not content).
    for i in 0..good.len() {
        for bit in [0x01, 0x80] {
            let mut evil = good.clone();
            evil[i] ^= bit;
            if let Ok(s) = PolicySnapshot::from_bytes(&evil) {
                let mut want = snap();
                want.version = s.version;
                assert_eq!(
                    s, want,
                    "byte {i} bit {bit:#x} changed the policy undetected"
                );
            }
        }
    }
}

/// JSON allows a key twice; serde keeps the last one. The duplicate must at least not yield a
/// tensor whose bytes overlap another's, and the snapshot check still sees one consistent set.
#[test]
fn duplicate_keys_keep_a_consistent_file() {
    let h = r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
    let f = TensorFile::from_bytes(&raw(h, &1.5f32.to_le_bytes()), "t").unwrap();
    assert_eq!(f.tensors.len(), 1);
    assert_eq!(f.tensors["a"].data, vec![1.5]);
    let h = r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}"#;
    format_err(&raw(h, &[0; 8]), "offset");
}

#[test]
fn files_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let good = snap().to_bytes().unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    assert_eq!(
        PolicySnapshot::load(&write("good.safetensors", &good)).unwrap(),
        snap()
    );
    let msg = PolicySnapshot::load(&write("empty.safetensors", b""))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("empty.safetensors"), "{msg}");
    let msg = PolicySnapshot::load(&write("short.safetensors", &good[..good.len() / 2]))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("short.safetensors"), "{msg}");
    // A directory, a missing file.
    let msg = TensorFile::load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("not a regular file"), "{msg}");
    assert!(matches!(
        TensorFile::load(&dir.path().join("missing")),
        Err(TensorFileError::Io { .. })
    ));
    // A (sparse) file over the cap is refused from its size, without reading it.
    let big = dir.path().join("big.safetensors");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(MAX_FILE_BYTES + 1)
        .unwrap();
    let msg = TensorFile::load(&big).unwrap_err().to_string();
    assert!(msg.contains("more than"), "{msg}");
    // A device that reports 0 bytes and never ends must not be read forever.
    if Path::new("/dev/zero").exists() {
        let msg = TensorFile::load(Path::new("/dev/zero"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("not a regular file"), "{msg}");
    }
}
