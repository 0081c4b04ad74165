//! Checkpoint directories: written beside their final place, verified by a manifest, renamed
//! into place, so a crash leaves either the old set or the new one.
//!
//! A checkpoint is a directory `ckpt-<env steps>-<updates>` holding the trainer's files
//! ([`spac_model::Trainer::save`]), `learner.json` ([`LearnerState`]) and `manifest.json`
//! (size and sha256 of every other file). It is written as `.tmp-<name>` (each file fsynced),
//! then renamed and the parent directory fsynced. Resuming takes the newest checkpoint whose
//! manifest verifies and whose files load; a torn or corrupt one is skipped with a warning.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use spac_model::Trainer;

use crate::LearnerError;

/// The learner's own counters, saved with the networks.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LearnerState {
    /// Run trained.
    pub run_id: String,
    /// Game name.
    pub game: String,
    /// Algorithm name.
    pub algo: String,
    /// Environment steps ingested over the run (including before earlier resumes).
    pub env_steps: u64,
    /// Next policy version to publish.
    pub next_version: u64,
    /// Sequence number of the last league replacement applied.
    pub applied_replacement: u64,
    /// Gradient steps per side.
    pub updates: [u64; 2],
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Entry {
    name: String,
    bytes: u64,
    sha256: String,
}

fn io(path: &Path, e: std::io::Error) -> LearnerError {
    LearnerError::Checkpoint(format!("{}: {e}", path.display()))
}

fn digest(path: &Path) -> Result<(u64, String), LearnerError> {
    let bytes = fs::read(path).map_err(|e| io(path, e))?;
    let hash = Sha256::digest(&bytes);
    Ok((
        bytes.len() as u64,
        hash.iter().map(|b| format!("{b:02x}")).collect(),
    ))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), LearnerError> {
    let mut f = fs::File::create(path).map_err(|e| io(path, e))?;
    f.write_all(bytes).map_err(|e| io(path, e))?;
    f.sync_all().map_err(|e| io(path, e))
}

fn sync_dir(dir: &Path) -> Result<(), LearnerError> {
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| io(dir, e))
}

/// Writes a checkpoint of `trainer` and `state` into `root`; returns its directory name.
/// Keeps the newest `keep` checkpoints.
pub fn save(
    root: &Path,
    trainer: &dyn Trainer,
    state: &LearnerState,
    keep: usize,
) -> Result<String, LearnerError> {
    fs::create_dir_all(root).map_err(|e| io(root, e))?;
    let name = format!(
        "ckpt-{:014}-{:010}",
        state.env_steps,
        state.updates[0] + state.updates[1]
    );
    let tmp = root.join(format!(".tmp-{name}"));
    let fin = root.join(&name);
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    }
    fs::create_dir(&tmp).map_err(|e| io(&tmp, e))?;
    trainer.save(&tmp)?;
    let json =
        serde_json::to_vec_pretty(state).map_err(|e| LearnerError::Checkpoint(e.to_string()))?;
    write_synced(&tmp.join("learner.json"), &json)?;
    let mut entries = Vec::new();
    let mut names: Vec<_> = fs::read_dir(&tmp)
        .map_err(|e| io(&tmp, e))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for n in names {
        let (bytes, sha256) = digest(&tmp.join(&n))?;
        entries.push(Entry {
            name: n,
            bytes,
            sha256,
        });
    }
    let manifest =
        serde_json::to_vec_pretty(&entries).map_err(|e| LearnerError::Checkpoint(e.to_string()))?;
    write_synced(&tmp.join("manifest.json"), &manifest)?;
    sync_dir(&tmp)?;
    if fin.exists() {
        fs::remove_dir_all(&fin).map_err(|e| io(&fin, e))?;
    }
    fs::rename(&tmp, &fin).map_err(|e| io(&fin, e))?;
    sync_dir(root)?;
    prune(root, keep);
    Ok(name)
}

/// Checkpoint directories under `root`, newest first.
pub fn list(root: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(root)
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("ckpt-"))
        })
        .collect();
    v.sort();
    v.reverse();
    v
}

fn prune(root: &Path, keep: usize) {
    for old in list(root).into_iter().skip(keep.max(1)) {
        if let Err(e) = fs::remove_dir_all(&old) {
            tracing::warn!(path = %old.display(), error = %e, "cannot delete an old checkpoint");
        }
    }
}

/// Checks every file of checkpoint `dir` against its manifest.
pub fn verify(dir: &Path) -> Result<(), LearnerError> {
    let mpath = dir.join("manifest.json");
    let raw = fs::read(&mpath).map_err(|e| io(&mpath, e))?;
    let entries: Vec<Entry> = serde_json::from_slice(&raw)
        .map_err(|e| LearnerError::Checkpoint(format!("{}: {e}", mpath.display())))?;
    if entries.is_empty() {
        return Err(LearnerError::Checkpoint(format!(
            "{}: empty manifest",
            mpath.display()
        )));
    }
    for e in &entries {
        if e.name.contains('/') || e.name.contains("..") {
            return Err(LearnerError::Checkpoint(format!(
                "bad file name {:?}",
                e.name
            )));
        }
        let (bytes, sha256) = digest(&dir.join(&e.name))?;
        if bytes != e.bytes || sha256 != e.sha256 {
            return Err(LearnerError::Checkpoint(format!(
                "{}/{}: size or hash differs from the manifest",
                dir.display(),
                e.name
            )));
        }
    }
    Ok(())
}

/// Loads the newest valid checkpoint under `root` into `trainer`; `None` if there is none.
/// Checkpoints that fail verification or loading are skipped with a warning.
pub fn resume(
    root: &Path,
    trainer: &mut dyn Trainer,
) -> Result<Option<(String, LearnerState)>, LearnerError> {
    for dir in list(root) {
        let attempt = (|| {
            verify(&dir)?;
            let sp = dir.join("learner.json");
            let raw = fs::read(&sp).map_err(|e| io(&sp, e))?;
            let state: LearnerState = serde_json::from_slice(&raw)
                .map_err(|e| LearnerError::Checkpoint(format!("{}: {e}", sp.display())))?;
            if state.game != trainer.spec().name || state.algo != trainer.algo().name() {
                return Err(LearnerError::Checkpoint(format!(
                    "{} holds {} {}, not {} {}",
                    dir.display(),
                    state.algo,
                    state.game,
                    trainer.algo(),
                    trainer.spec().name
                )));
            }
            trainer.load(&dir)?;
            Ok(state)
        })();
        match attempt {
            Ok(state) => {
                let name = dir
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                return Ok(Some((name, state)));
            }
            Err(e) => tracing::warn!(path = %dir.display(), error = %e, "skipping checkpoint"),
        }
    }
    Ok(None)
}
