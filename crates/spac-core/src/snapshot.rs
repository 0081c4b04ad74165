//! [`PolicySnapshot`]: an actor's weights with the metadata needed to rebuild and verify it, the
//! small artifact that workers run and the league stores. No tensor library needed.

use std::path::Path;

use sha2::{Digest, Sha256};

use crate::PolicyVersion;
use crate::tensor_file::{TensorFile, TensorFileError};

/// Format tag written into every snapshot.
pub const POLICY_FORMAT: &str = "spac-policy/1";

/// How the actor turns its network output into an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// `a = tanh(mlp(o))` (DDPG family).
    Deterministic,
    /// `a ~ N(tanh(mlp(o)), exp(log_std)^2)`; the mean is the deterministic action (PPO family).
    Gaussian,
}

/// An actor's weights plus shape metadata and a content hash.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySnapshot {
    /// Game the policy plays (registry name).
    pub game: String,
    /// Deterministic or Gaussian.
    pub kind: PolicyKind,
    /// Hidden activation (`relu` or `tanh`).
    pub activation: String,
    /// Layer sizes, input (observation) first, output (action) last.
    pub sizes: Vec<usize>,
    /// Per layer: weights `(in, out)` row-major, then bias `(out)`.
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
    /// Gaussian policies: log standard deviation per action dimension.
    pub log_std: Option<Vec<f32>>,
    /// Version of the weights (a label; not part of the content hash).
    pub version: PolicyVersion,
}

fn content(path: &str, reason: String) -> TensorFileError {
    TensorFileError::Content {
        path: path.into(),
        reason,
    }
}

impl PolicySnapshot {
    /// Observation size the policy expects.
    pub fn obs_dim(&self) -> usize {
        self.sizes.first().copied().unwrap_or(0)
    }

    /// Action size the policy produces.
    pub fn action_dim(&self) -> usize {
        self.sizes.last().copied().unwrap_or(0)
    }

    /// Checks that the tensors agree with `sizes` and `kind`.
    pub fn validate(&self, path: &str) -> Result<(), TensorFileError> {
        if self.sizes.len() < 2 || self.sizes.contains(&0) {
            return Err(content(
                path,
                format!("layer sizes {:?} are not a network", self.sizes),
            ));
        }
        if self.layers.len() != self.sizes.len() - 1 {
            return Err(content(
                path,
                format!("{} layers for sizes {:?}", self.layers.len(), self.sizes),
            ));
        }
        for (k, ((w, b), io)) in self.layers.iter().zip(self.sizes.windows(2)).enumerate() {
            if w.len() != io[0] * io[1] || b.len() != io[1] {
                return Err(content(
                    path,
                    format!(
                        "layer {k} has {} weights and {} biases, expected {} and {}",
                        w.len(),
                        b.len(),
                        io[0] * io[1],
                        io[1]
                    ),
                ));
            }
        }
        match (self.kind, &self.log_std) {
            (PolicyKind::Gaussian, Some(s)) if s.len() == self.action_dim() => {}
            (PolicyKind::Deterministic, None) => {}
            _ => {
                return Err(content(
                    path,
                    format!(
                        "a {:?} policy needs log_std only if Gaussian, one per action",
                        self.kind
                    ),
                ));
            }
        }
        if !matches!(self.activation.as_str(), "relu" | "tanh") {
            return Err(content(
                path,
                format!("unknown activation `{}`", self.activation),
            ));
        }
        Ok(())
    }

    /// SHA-256 (hex) of the architecture and every weight: two snapshots with the same hash
    /// act identically.
    pub fn content_hash(&self) -> String {
        let mut h = Sha256::new();
        h.update(self.game.as_bytes());
        h.update([0, self.kind as u8]);
        h.update(self.activation.as_bytes());
        for s in &self.sizes {
            h.update((*s as u64).to_le_bytes());
        }
        for (w, b) in &self.layers {
            for x in w.iter().chain(b) {
                h.update(x.to_le_bytes());
            }
        }
        for x in self.log_std.iter().flatten() {
            h.update(x.to_le_bytes());
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// As a tensor file (metadata includes the hash).
    pub fn to_file(&self) -> TensorFile {
        let mut f = TensorFile::default();
        for (k, ((w, b), io)) in self.layers.iter().zip(self.sizes.windows(2)).enumerate() {
            f.insert(format!("actor.{k}.w"), vec![io[0], io[1]], w.clone());
            f.insert(format!("actor.{k}.b"), vec![io[1]], b.clone());
        }
        if let Some(s) = &self.log_std {
            f.insert("actor.log_std", vec![s.len()], s.clone());
        }
        let m = &mut f.metadata;
        m.insert("format".into(), POLICY_FORMAT.into());
        m.insert("game".into(), self.game.clone());
        m.insert(
            "kind".into(),
            serde_json::to_string(&self.kind).unwrap_or_default(),
        );
        m.insert("activation".into(), self.activation.clone());
        m.insert(
            "sizes".into(),
            serde_json::to_string(&self.sizes).unwrap_or_default(),
        );
        m.insert("version".into(), self.version.0.to_string());
        m.insert("sha256".into(), self.content_hash());
        f
    }

    /// From a tensor file: checks the format tag, the exact tensor set, shapes, and the hash.
    pub fn from_file(f: &TensorFile, path: &str) -> Result<PolicySnapshot, TensorFileError> {
        let format = f.meta("format", path)?;
        if format != POLICY_FORMAT {
            return Err(content(
                path,
                format!("format `{format}` is not `{POLICY_FORMAT}`"),
            ));
        }
        let parse =
            |k: &str| -> Result<String, TensorFileError> { Ok(f.meta(k, path)?.to_string()) };
        let sizes: Vec<usize> = serde_json::from_str(&parse("sizes")?)
            .map_err(|e| content(path, format!("metadata `sizes`: {e}")))?;
        let kind: PolicyKind = serde_json::from_str(&parse("kind")?)
            .map_err(|e| content(path, format!("metadata `kind`: {e}")))?;
        let version = parse("version")?
            .parse::<u64>()
            .map_err(|e| content(path, format!("metadata `version`: {e}")))?;
        if sizes.len() < 2 || sizes.len() > 64 || sizes.iter().any(|&s| s == 0 || s > 1 << 16) {
            return Err(content(
                path,
                format!("layer sizes {sizes:?} are not a network"),
            ));
        }
        let mut layers = Vec::new();
        for (k, io) in sizes.windows(2).enumerate() {
            let w = f
                .expect(&format!("actor.{k}.w"), &[io[0], io[1]], path)?
                .data
                .clone();
            let b = f
                .expect(&format!("actor.{k}.b"), &[io[1]], path)?
                .data
                .clone();
            layers.push((w, b));
        }
        let action_dim = sizes[sizes.len() - 1];
        let log_std = match kind {
            PolicyKind::Gaussian => {
                Some(f.expect("actor.log_std", &[action_dim], path)?.data.clone())
            }
            PolicyKind::Deterministic => None,
        };
        let expected = 2 * layers.len() + usize::from(log_std.is_some());
        if f.tensors.len() != expected {
            let names: Vec<&String> = f.tensors.keys().collect();
            return Err(content(
                path,
                format!("unexpected tensor set {names:?} for sizes {sizes:?}"),
            ));
        }
        let snap = PolicySnapshot {
            game: parse("game")?,
            kind,
            activation: parse("activation")?,
            sizes,
            layers,
            log_std,
            version: PolicyVersion(version),
        };
        snap.validate(path)?;
        let want = f.meta("sha256", path)?;
        let got = snap.content_hash();
        if want != got {
            return Err(content(
                path,
                format!(
                    "content hash {got} does not match the recorded {want}: the file is corrupt"
                ),
            ));
        }
        Ok(snap)
    }

    /// Serialises to safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, TensorFileError> {
        self.to_file().to_bytes()
    }

    /// Parses and verifies safetensors bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<PolicySnapshot, TensorFileError> {
        PolicySnapshot::from_file(&TensorFile::from_bytes(bytes, "<memory>")?, "<memory>")
    }

    /// Writes atomically.
    pub fn save(&self, path: &Path) -> Result<(), TensorFileError> {
        self.to_file().save(path)
    }

    /// Reads and verifies a file.
    pub fn load(path: &Path) -> Result<PolicySnapshot, TensorFileError> {
        PolicySnapshot::from_file(&TensorFile::load(path)?, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap() -> PolicySnapshot {
        PolicySnapshot {
            game: "push".into(),
            kind: PolicyKind::Gaussian,
            activation: "relu".into(),
            sizes: vec![2, 3, 1],
            layers: vec![
                (vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6], vec![0.0, 0.1, 0.2]),
                (vec![1.0, -1.0, 0.5], vec![0.25]),
            ],
            log_std: Some(vec![-0.5]),
            version: PolicyVersion(7),
        }
    }

    #[test]
    fn round_trip_keeps_weights_and_hash() {
        let s = snap();
        let back = PolicySnapshot::from_bytes(&s.to_bytes().unwrap()).unwrap();
        assert_eq!(back, s);
        assert_eq!(back.content_hash(), s.content_hash());
        let mut other = s.clone();
        other.version = PolicyVersion(8);
        assert_eq!(
            other.content_hash(),
            s.content_hash(),
            "the version is a label, not content"
        );
        other.layers[1].1[0] = 0.26;
        assert_ne!(other.content_hash(), s.content_hash());
    }

    #[test]
    fn tampered_or_mismatched_files_are_rejected() {
        // A weight changed after the hash was written.
        let mut f = snap().to_file();
        if let Some(t) = f.tensors.get_mut("actor.1.b") {
            t.data[0] = 9.0;
        }
        let err = PolicySnapshot::from_file(&f, "x").unwrap_err().to_string();
        assert!(err.contains("corrupt"), "{err}");
        // A tensor with the wrong shape.
        let mut f = snap().to_file();
        f.insert("actor.0.w", vec![3, 2], vec![0.0; 6]);
        assert!(
            PolicySnapshot::from_file(&f, "x")
                .unwrap_err()
                .to_string()
                .contains("expected [2, 3]")
        );
        // An extra tensor.
        let mut f = snap().to_file();
        f.insert("evil", vec![1], vec![0.0]);
        assert!(
            PolicySnapshot::from_file(&f, "x")
                .unwrap_err()
                .to_string()
                .contains("unexpected tensor set")
        );
        // A missing tensor, a wrong format tag.
        let mut f = snap().to_file();
        f.tensors.remove("actor.log_std");
        assert!(
            PolicySnapshot::from_file(&f, "x")
                .unwrap_err()
                .to_string()
                .contains("missing")
        );
        let mut f = snap().to_file();
        f.metadata.insert("format".into(), "other/9".into());
        assert!(
            PolicySnapshot::from_file(&f, "x")
                .unwrap_err()
                .to_string()
                .contains("is not `spac-policy/1`")
        );
    }
}
