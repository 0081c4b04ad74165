//! [`TensorFile`]: named f32 tensors plus string metadata in the safetensors format, with the
//! checks every loader needs (dtype, shapes, finiteness, atomic writes). Checkpoints and policy
//! snapshots are built on it; it needs no tensor library.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

/// Largest file accepted (1 GiB): a corrupt header cannot make a loader allocate without bound.
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// Errors reading or writing tensor files.
#[derive(Debug, thiserror::Error)]
pub enum TensorFileError {
    /// Not a valid safetensors file (bad header length, overlapping offsets, truncated data...).
    #[error("{path}: not a valid safetensors file: {reason}")]
    Format {
        /// File (or `<memory>`).
        path: String,
        /// What the parser found.
        reason: String,
    },
    /// Valid safetensors, but not what the loader expected.
    #[error("{path}: {reason}")]
    Content {
        /// File (or `<memory>`).
        path: String,
        /// What was expected and what was found.
        reason: String,
    },
    /// File-system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// One f32 tensor: shape and row-major values.
#[derive(Debug, Clone, PartialEq)]
pub struct F32Tensor {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Values, row-major; `shape.iter().product()` of them.
    pub data: Vec<f32>,
}

/// Named tensors and metadata, in memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TensorFile {
    /// Tensors by name.
    pub tensors: BTreeMap<String, F32Tensor>,
    /// String metadata (format tag, shapes, counters, config).
    pub metadata: BTreeMap<String, String>,
}

impl TensorFile {
    /// Adds a tensor.
    pub fn insert(&mut self, name: impl Into<String>, shape: Vec<usize>, data: Vec<f32>) {
        self.tensors.insert(name.into(), F32Tensor { shape, data });
    }

    /// Serialises to safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, TensorFileError> {
        let fmt = |reason: String| TensorFileError::Format {
            path: "<memory>".into(),
            reason,
        };
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                (
                    n.clone(),
                    t.data.iter().flat_map(|x| x.to_le_bytes()).collect(),
                    t.shape.clone(),
                )
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(n, b, s)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (n.clone(), v)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| fmt(e.to_string()))?;
        // No metadata is written as none: safetensors 0.8 declares a JSON map of
        // `tensors + metadata entries` keys, so an empty map with no tensors came out as the
        // invalid header `{},"__metadata__":{}}` (found by the property tests).
        let meta = (!self.metadata.is_empty()).then(|| {
            self.metadata
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect()
        });
        safetensors::serialize(views, meta).map_err(|e| fmt(e.to_string()))
    }

    /// Parses safetensors bytes; every tensor must be F32 with finite values. `path` names the
    /// source in errors.
    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<TensorFile, TensorFileError> {
        if bytes.len() as u64 > MAX_FILE_BYTES {
            return Err(too_big(path, bytes.len() as u64));
        }
        let st = SafeTensors::deserialize(bytes).map_err(|e| TensorFileError::Format {
            path: path.into(),
            reason: e.to_string(),
        })?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| TensorFileError::Format {
            path: path.into(),
            reason: e.to_string(),
        })?;
        let mut out = TensorFile::default();
        if let Some(m) = meta.metadata() {
            out.metadata = m.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        }
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(TensorFileError::Content {
                    path: path.into(),
                    reason: format!("tensor `{name}` has dtype {:?}, expected F32", view.dtype()),
                });
            }
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            if let Some(i) = data.iter().position(|x| !x.is_finite()) {
                return Err(TensorFileError::Content {
                    path: path.into(),
                    reason: format!("tensor `{name}` holds a non-finite value at index {i}"),
                });
            }
            out.tensors.insert(
                name,
                F32Tensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(out)
    }

    /// Writes atomically: a temporary file in the same directory, fsync, rename, fsync of the
    /// directory. A crash leaves either the old file or the new one.
    pub fn save(&self, path: &Path) -> Result<(), TensorFileError> {
        let bytes = self.to_bytes()?;
        write_atomic(path, &bytes)
    }

    /// Reads and parses a file (at most [`MAX_FILE_BYTES`]). Only regular files are read, and
    /// never more than the cap, even if the file grows or its size was misreported (a FIFO or
    /// a device such as `/dev/zero` reports 0 bytes and never ends).
    pub fn load(path: &Path) -> Result<TensorFile, TensorFileError> {
        let p = path.display().to_string();
        let io = |source| TensorFileError::Io {
            path: p.clone(),
            source,
        };
        let f = std::fs::File::open(path).map_err(io)?;
        let meta = f.metadata().map_err(io)?;
        if !meta.is_file() {
            return Err(TensorFileError::Content {
                path: p,
                reason: "not a regular file".into(),
            });
        }
        let len = meta.len();
        if len > MAX_FILE_BYTES {
            return Err(too_big(&p, len));
        }
        let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
        f.take(MAX_FILE_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        if bytes.len() as u64 > MAX_FILE_BYTES {
            return Err(too_big(&p, bytes.len() as u64));
        }
        TensorFile::from_bytes(&bytes, &p)
    }

    /// The tensor `name` with exactly `shape`, or a clear error.
    pub fn expect(
        &self,
        name: &str,
        shape: &[usize],
        path: &str,
    ) -> Result<&F32Tensor, TensorFileError> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| TensorFileError::Content {
                path: path.into(),
                reason: format!("tensor `{name}` is missing"),
            })?;
        if t.shape != shape {
            return Err(TensorFileError::Content {
                path: path.into(),
                reason: format!(
                    "tensor `{name}` has shape {:?}, expected {shape:?}",
                    t.shape
                ),
            });
        }
        Ok(t)
    }

    /// Metadata entry `key`, or a clear error.
    pub fn meta(&self, key: &str, path: &str) -> Result<&str, TensorFileError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| TensorFileError::Content {
                path: path.into(),
                reason: format!("metadata `{key}` is missing"),
            })
    }
}

fn too_big(path: &str, len: u64) -> TensorFileError {
    TensorFileError::Content {
        path: path.into(),
        reason: format!("file is {len} bytes or more, more than the {MAX_FILE_BYTES} accepted"),
    }
}

/// Writes `bytes` to `path` atomically (temp file, fsync, rename, fsync directory).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TensorFileError> {
    let p = path.display().to_string();
    let io = |source| TensorFileError::Io {
        path: p.clone(),
        source,
    };
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = std::fs::File::create(&tmp)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        })
        .and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        // Best effort: leave no temporary file behind.
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    if let Ok(d) = std::fs::File::open(dir) {
        d.sync_all().map_err(io)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> TensorFile {
        let mut f = TensorFile::default();
        f.insert("a", vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        f.insert("b", vec![1], vec![-0.5]);
        f.metadata.insert("format".into(), "test/1".into());
        f
    }

    #[test]
    fn round_trip_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.safetensors");
        sample().save(&path).unwrap();
        assert_eq!(TensorFile::load(&path).unwrap(), sample());
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "no temporary file left behind: {names:?}");
    }

    #[test]
    fn an_empty_file_round_trips() {
        let empty = TensorFile::default();
        let back = TensorFile::from_bytes(&empty.to_bytes().unwrap(), "t").unwrap();
        assert_eq!(back, empty);
    }

    #[test]
    fn corrupt_and_hostile_inputs_are_rejected() {
        let good = sample().to_bytes().unwrap();
        // Truncated data.
        assert!(matches!(
            TensorFile::from_bytes(&good[..good.len() - 3], "t"),
            Err(TensorFileError::Format { .. })
        ));
        // Absurd header length.
        let mut bad = good.clone();
        bad[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(matches!(
            TensorFile::from_bytes(&bad, "t"),
            Err(TensorFileError::Format { .. })
        ));
        // Garbage.
        assert!(TensorFile::from_bytes(b"hello", "t").is_err());
        // Overlapping offsets: a hand-written header whose two tensors share bytes.
        let header = br#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        let mut f = (header.len() as u64).to_le_bytes().to_vec();
        f.extend_from_slice(header);
        f.extend_from_slice(&[0; 4]);
        assert!(matches!(
            TensorFile::from_bytes(&f, "t"),
            Err(TensorFileError::Format { .. })
        ));
        // NaN values.
        let mut n = sample();
        n.insert("c", vec![1], vec![f32::NAN]);
        let err = TensorFile::from_bytes(&n.to_bytes().unwrap(), "t")
            .unwrap_err()
            .to_string();
        assert!(err.contains("non-finite"), "{err}");
        // Missing file.
        let err = TensorFile::load(Path::new("/nonexistent/x.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("/nonexistent/x.safetensors"), "{err}");
    }

    #[test]
    fn expect_checks_presence_and_shape() {
        let f = sample();
        assert!(f.expect("a", &[2, 3], "t").is_ok());
        assert!(
            f.expect("a", &[3, 2], "t")
                .unwrap_err()
                .to_string()
                .contains("expected [3, 2]")
        );
        assert!(
            f.expect("z", &[1], "t")
                .unwrap_err()
                .to_string()
                .contains("missing")
        );
    }
}
