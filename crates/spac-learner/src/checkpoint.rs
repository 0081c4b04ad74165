//! Checkpoint directories: written beside their final place, verified by a manifest, renamed
//! into place, so a crash leaves either the old set or the new one.
//!
//! A checkpoint is a directory `ckpt-<env steps>-<updates>` holding the trainer's files
//! ([`spac_model::Trainer::save`], each written to a temporary file, fsynced and renamed),
//! `learner.json` ([`LearnerState`]) and `manifest.json` (size and sha256 of every other file).
//! It is written as `.tmp-<name>` (each file fsynced, then the directory), renamed into place
//! and the parent directory fsynced. Old checkpoints are pruned by renaming them to
//! `.del-<name>` before deleting them, so a crash mid-delete never leaves a torn `ckpt-*`
//! directory; a checkpoint re-written under the same name is first moved to `.old-<name>` and
//! restored from there by the next [`resume`] or [`save`] if the crash came before the new one
//! was in place. Resuming takes the newest checkpoint whose manifest verifies and whose files
//! load; a torn or corrupt one is skipped with a warning.
//!
//! Crash injection: with the `failpoints` feature, `SPAC_FAILPOINT=checkpoint:<stage>` aborts
//! the process at that stage of [`save`] (see [`STAGES`]); without the feature the hook is an
//! empty inline function.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use spac_model::Trainer;

use crate::LearnerError;

/// The manifest's file name.
const MANIFEST: &str = "manifest.json";
/// The learner state's file name.
const STATE: &str = "learner.json";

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

/// The stages of [`save`] where `SPAC_FAILPOINT=checkpoint:<stage>` aborts the process (with
/// the `failpoints` feature), in the order they are reached.
pub const STAGES: &[&str] = &[
    // The trainer's files are in the temporary directory.
    "after-trainer-files",
    // `learner.json` too.
    "after-state-file",
    // `manifest.json` written in the temporary directory, which is not yet fsynced.
    "after-manifest-temp",
    // The temporary directory is complete and fsynced.
    "before-rename",
    // Same name only: the previous checkpoint of that name moved to `.old-<name>`.
    "after-old-moved",
    // The new checkpoint is in place; the parent directory is not yet fsynced.
    "after-rename",
    // The parent directory is fsynced; old checkpoints not yet pruned.
    "before-prune",
    // The first old checkpoint moved to `.del-<name>`, not yet deleted.
    "mid-prune",
];

/// Aborts the process if `SPAC_FAILPOINT` is `checkpoint:<stage>` (crash-injection tests).
#[cfg(feature = "failpoints")]
fn failpoint(stage: &str) {
    if std::env::var("SPAC_FAILPOINT").is_ok_and(|v| v.strip_prefix("checkpoint:") == Some(stage)) {
        eprintln!("failpoint checkpoint:{stage}: aborting");
        std::process::abort();
    }
}

#[cfg(not(feature = "failpoints"))]
#[inline(always)]
fn failpoint(_stage: &str) {}

fn dir_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Finishes or undoes what a crashed [`save`] left under `root`: a `.old-<name>` whose
/// replacement never arrived is put back, and temporary, half-deleted and replaced directories
/// are removed. Problems are logged, not returned: recovery must not stop a resume.
fn recover(root: &Path) {
    let Ok(entries) = fs::read_dir(root) else {
        return;
    };
    let mut changed = false;
    for e in entries.filter_map(|e| e.ok()) {
        let path = e.path();
        let name = dir_name(&path);
        let result = if let Some(orig) = name.strip_prefix(".old-") {
            let target = root.join(orig);
            if target.exists() {
                fs::remove_dir_all(&path)
            } else {
                tracing::warn!(path = %path.display(), "restoring a checkpoint a crash left aside");
                fs::rename(&path, &target)
            }
        } else if name.starts_with(".tmp-ckpt-") || name.starts_with(".del-") {
            tracing::info!(path = %path.display(), "removing what a crashed checkpoint left");
            fs::remove_dir_all(&path)
        } else {
            continue;
        };
        changed = true;
        if let Err(err) = result {
            tracing::warn!(path = %path.display(), error = %err, "cannot clean up");
        }
    }
    if changed && let Err(e) = sync_dir(root) {
        tracing::warn!(error = %e, "cannot sync the checkpoint directory");
    }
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
    recover(root);
    let name = format!(
        "ckpt-{:014}-{:010}",
        state.env_steps,
        state.updates[0] + state.updates[1]
    );
    let tmp = root.join(format!(".tmp-{name}"));
    let fin = root.join(&name);
    fs::create_dir(&tmp).map_err(|e| io(&tmp, e))?;
    // A failed write (a full disk) leaves no half-written directory behind.
    if let Err(e) = trainer.save(&tmp) {
        let _ = fs::remove_dir_all(&tmp);
        return Err(e.into());
    }
    if let Err(e) = check_finite(&tmp) {
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
    failpoint("after-trainer-files");
    let json =
        serde_json::to_vec_pretty(state).map_err(|e| LearnerError::Checkpoint(e.to_string()))?;
    write_synced(&tmp.join(STATE), &json)?;
    failpoint("after-state-file");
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
    write_synced(&tmp.join(MANIFEST), &manifest)?;
    failpoint("after-manifest-temp");
    sync_dir(&tmp)?;
    failpoint("before-rename");
    let old = root.join(format!(".old-{name}"));
    if fin.exists() {
        // Rewritten under the same name (no training since): the previous one steps aside
        // until the new one is in place ([`recover`] puts it back after a crash here).
        fs::rename(&fin, &old).map_err(|e| io(&fin, e))?;
        failpoint("after-old-moved");
    }
    fs::rename(&tmp, &fin).map_err(|e| io(&fin, e))?;
    failpoint("after-rename");
    sync_dir(root)?;
    failpoint("before-prune");
    if old.exists() {
        fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
    }
    prune(root, keep, &fin);
    Ok(name)
}

/// How new a checkpoint is: env steps, updates of both sides, the manifest's write time.
type Age = (u64, u64, std::time::SystemTime);

/// The learner state a checkpoint directory records, if readable.
fn state_of(dir: &Path) -> Option<LearnerState> {
    serde_json::from_slice(&fs::read(dir.join(STATE)).ok()?).ok()
}

/// Checkpoint directories under `root`, newest first: by what their `learner.json` records
/// (env steps, then updates) and the manifest's write time, not by directory name, so a
/// leftover or hand-made `ckpt-99999999999999-...` cannot outrank the run's own. Directories
/// without a readable state come last (newest name first).
pub fn list(root: &Path) -> Vec<PathBuf> {
    let dirs = fs::read_dir(root)
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("ckpt-"))
        });
    let mut keyed: Vec<(Option<Age>, PathBuf)> = dirs
        .map(|d| {
            let key = state_of(&d).map(|s| {
                let written = fs::metadata(d.join(MANIFEST))
                    .and_then(|m| m.modified())
                    .unwrap_or(std::time::UNIX_EPOCH);
                (s.env_steps, s.updates[0] + s.updates[1], written)
            });
            (key, d)
        })
        .collect();
    // `Some` sorts above `None`; newest first.
    keyed.sort_by(|a, b| b.cmp(a));
    keyed.into_iter().map(|(_, d)| d).collect()
}

/// Deletes all but the newest `keep` checkpoints, except `written` (the one just saved) and
/// the newest one that verifies; directories without a readable state are not ours to delete
/// and stay.
fn prune(root: &Path, keep: usize, written: &Path) {
    let all = list(root);
    let newest_valid = all.iter().find(|d| verify(d).is_ok()).cloned();
    let mut pruned = false;
    for old in all.into_iter().skip(keep.max(1)) {
        if old == written || Some(&old) == newest_valid.as_ref() {
            continue;
        }
        if state_of(&old).is_none() {
            tracing::warn!(path = %old.display(), "not a checkpoint of this learner (no readable learner.json); left alone");
            continue;
        }
        // Renamed first (atomic), so a crash mid-delete leaves no torn `ckpt-*` directory.
        let doomed = root.join(format!(".del-{}", dir_name(&old)));
        let result = fs::rename(&old, &doomed).and_then(|()| {
            if !pruned {
                failpoint("mid-prune");
            }
            fs::remove_dir_all(&doomed)
        });
        pruned = true;
        if let Err(e) = result {
            tracing::warn!(path = %old.display(), error = %e, "cannot delete an old checkpoint");
        }
    }
    if pruned && let Err(e) = sync_dir(root) {
        tracing::warn!(error = %e, "cannot sync the checkpoint directory");
    }
}

/// Refuses trainer files holding a non-finite weight: such a checkpoint could never be resumed
/// from, and keeping it would rotate a good one out.
fn check_finite(dir: &Path) -> Result<(), LearnerError> {
    for e in fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(|e| e.ok())
    {
        let path = e.path();
        if path.extension().is_none_or(|x| x != "safetensors") {
            continue;
        }
        let bytes = fs::read(&path).map_err(|e| io(&path, e))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| LearnerError::Checkpoint(format!("{}: {e}", path.display())))?;
        for (name, t) in st.tensors() {
            let bad = match t.dtype() {
                safetensors::Dtype::F32 => t
                    .data()
                    .chunks_exact(4)
                    .any(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite()),
                safetensors::Dtype::F64 => t.data().chunks_exact(8).any(|c| {
                    !f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])
                        .is_finite()
                }),
                _ => false,
            };
            if bad {
                return Err(LearnerError::Checkpoint(format!(
                    "{}: tensor {name} holds a non-finite value; not written",
                    path.display()
                )));
            }
        }
    }
    Ok(())
}

/// Checks every file of checkpoint `dir` against its manifest.
pub fn verify(dir: &Path) -> Result<(), LearnerError> {
    let mpath = dir.join(MANIFEST);
    let raw = fs::read(&mpath).map_err(|e| io(&mpath, e))?;
    let entries: Vec<Entry> = serde_json::from_slice(&raw)
        .map_err(|e| LearnerError::Checkpoint(format!("{}: {e}", mpath.display())))?;
    if entries.is_empty() {
        return Err(LearnerError::Checkpoint(format!(
            "{}: empty manifest",
            mpath.display()
        )));
    }
    if !entries.iter().any(|e| e.name == STATE) {
        return Err(LearnerError::Checkpoint(format!(
            "{}: the manifest does not list {STATE}",
            mpath.display()
        )));
    }
    let mut seen = std::collections::BTreeSet::new();
    for e in &entries {
        if !seen.insert(e.name.as_str()) || e.name == MANIFEST {
            return Err(LearnerError::Checkpoint(format!(
                "{}: {:?} listed twice",
                mpath.display(),
                e.name
            )));
        }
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
    recover(root);
    let dirs = list(root);
    // Ordered last (their age is unknown), so name them now: a resume never passes over a
    // checkpoint silently.
    for dir in dirs.iter().filter(|d| state_of(d).is_none()) {
        tracing::warn!(path = %dir.display(), error = "no readable learner.json", "skipping checkpoint");
    }
    for dir in dirs {
        if state_of(&dir).is_none() {
            continue;
        }
        let attempt = (|| {
            verify(&dir)?;
            let sp = dir.join(STATE);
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

#[cfg(test)]
mod tests;
