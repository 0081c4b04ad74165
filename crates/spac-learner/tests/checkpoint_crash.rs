//! A checkpoint write killed at each of its stages (`SPAC_FAILPOINT=checkpoint:<stage>`, an
//! `abort()` in a child process): after the restart [`checkpoint::resume`] finds exactly the
//! previous checkpoint or the new complete one, every directory [`checkpoint::list`] shows
//! verifies, and the next save cleans up. Also: checkpoints torn or corrupted after the fact
//! (a flipped byte, a truncated file, a missing or garbled manifest) are skipped with a warning
//! and the previous valid one is used.
//!
//! The process to kill is this test binary re-run as a child with only the ignored
//! `checkpoint_child_process` test selected (the pattern of `spac-league/tests/crash.rs`).
#![allow(clippy::unwrap_used)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};

use spac_env::GameKind;
use spac_learner::LearnerState;
use spac_learner::checkpoint::{self, STAGES};
use spac_model::{Algo, AlgoConfig, Trainer};

fn trainer() -> Box<dyn Trainer> {
    spac_model::new_trainer(
        Algo::SpacDdpg,
        &GameKind::Push.spec(),
        &AlgoConfig::default(),
        7,
    )
    .unwrap()
}

/// The state saved with checkpoint number `k`: its own env steps and next version.
fn state(k: u64, next_version: u64) -> LearnerState {
    LearnerState {
        run_id: "r".into(),
        game: "push".into(),
        algo: Algo::SpacDdpg.name().into(),
        env_steps: 100 * k,
        next_version,
        applied_replacement: 0,
        updates: [0, 0],
    }
}

const KEEP: usize = 2;

/// The child: writes checkpoint `SPAC_CKPT_CHILD_K` (next version `SPAC_CKPT_CHILD_NEXT`) into
/// `SPAC_CKPT_CHILD_ROOT`; `SPAC_FAILPOINT` makes it abort part-way.
#[test]
#[ignore = "run by crash_at_every_stage_leaves_the_old_or_the_new_checkpoint as a child process"]
fn checkpoint_child_process() {
    let (Ok(root), Ok(k), Ok(next)) = (
        std::env::var("SPAC_CKPT_CHILD_ROOT"),
        std::env::var("SPAC_CKPT_CHILD_K"),
        std::env::var("SPAC_CKPT_CHILD_NEXT"),
    ) else {
        return;
    };
    let t = trainer();
    let s = state(k.parse().unwrap(), next.parse().unwrap());
    checkpoint::save(Path::new(&root), t.as_ref(), &s, KEEP).unwrap();
}

/// Runs the child; panics unless it died of the injected abort.
fn crash_child(root: &Path, stage: &str, k: u64, next: u64) {
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "checkpoint_child_process",
            "--exact",
            "--ignored",
            "--quiet",
            "--nocapture",
        ])
        .env("SPAC_CKPT_CHILD_ROOT", root)
        .env("SPAC_CKPT_CHILD_K", k.to_string())
        .env("SPAC_CKPT_CHILD_NEXT", next.to_string())
        .env("SPAC_FAILPOINT", format!("checkpoint:{stage}"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains(&format!("failpoint checkpoint:{stage}: aborting")),
        "stage {stage}: the child should have aborted there ({}): {err}",
        out.status
    );
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(out.status.signal(), Some(6), "stage {stage}: SIGABRT");
    }
}

fn names(root: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn ckpt_name(k: u64) -> String {
    format!("ckpt-{:014}-{:010}", 100 * k, 0)
}

/// Resumes from `root`; returns the checkpoint's name and state, and the warnings logged.
fn resume(root: &Path) -> (Option<(String, LearnerState)>, String) {
    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);
    impl Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let buf = Buf::default();
    let sink = buf.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || sink.clone())
        .with_ansi(false)
        .with_max_level(tracing::Level::WARN)
        .finish();
    let mut t = trainer();
    let got = tracing::subscriber::with_default(subscriber, || {
        checkpoint::resume(root, t.as_mut()).unwrap()
    });
    let logs = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
    (got, logs)
}

/// Every checkpoint `list` shows verifies: no torn directory is ever visible.
fn all_listed_verify(root: &Path, stage: &str) -> Vec<String> {
    checkpoint::list(root)
        .iter()
        .map(|d| {
            checkpoint::verify(d).unwrap_or_else(|e| panic!("stage {stage}: {e}"));
            d.file_name().unwrap().to_string_lossy().into_owned()
        })
        .collect()
}

#[test]
fn crash_at_every_stage_leaves_the_old_or_the_new_checkpoint() {
    // Stages before the rename leave the old set; from the rename on, the new checkpoint.
    let before_rename = [
        "after-trainer-files",
        "after-state-file",
        "after-manifest-temp",
    ];
    for &stage in STAGES {
        if stage == "after-old-moved" {
            continue; // Reached only when a name is rewritten: the next test.
        }
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let t = trainer();
        for k in 1..=2 {
            checkpoint::save(root, t.as_ref(), &state(k, k), KEEP).unwrap();
        }
        crash_child(root, stage, 3, 3);
        let new_in_place = !before_rename.contains(&stage) && stage != "before-rename";
        let listed = all_listed_verify(root, stage);
        let (got, logs) = resume(root);
        let (name, s) = got.unwrap();
        if new_in_place {
            assert_eq!(name, ckpt_name(3), "stage {stage}");
            assert_eq!(s, state(3, 3), "stage {stage}");
        } else {
            assert_eq!(name, ckpt_name(2), "stage {stage}");
            assert_eq!(s, state(2, 2), "stage {stage}");
            assert_eq!(listed, [ckpt_name(2), ckpt_name(1)], "stage {stage}");
        }
        assert!(!logs.contains("skipping"), "stage {stage}: {logs}");
        // The next save completes and leaves no debris.
        checkpoint::save(root, t.as_ref(), &state(4, 4), KEEP).unwrap();
        let want_prev = if new_in_place { 3 } else { 2 };
        assert_eq!(
            names(root),
            [ckpt_name(want_prev), ckpt_name(4)],
            "stage {stage}"
        );
        all_listed_verify(root, stage);
        assert_eq!(resume(root).0.unwrap().1, state(4, 4), "stage {stage}");
    }
}

#[test]
fn crash_while_rewriting_a_name_keeps_the_old_or_the_new_one() {
    for stage in [
        "before-rename",
        "after-old-moved",
        "after-rename",
        "before-prune",
    ] {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let t = trainer();
        checkpoint::save(root, t.as_ref(), &state(1, 1), KEEP).unwrap();
        checkpoint::save(root, t.as_ref(), &state(2, 5), KEEP).unwrap();
        // Same counters, a different state: the same directory name.
        crash_child(root, stage, 2, 6);
        all_listed_verify(root, stage);
        let (name, s) = resume(root).0.unwrap();
        assert_eq!(name, ckpt_name(2), "stage {stage}");
        let want = if matches!(stage, "after-rename" | "before-prune") {
            6
        } else {
            5
        };
        assert_eq!(s, state(2, want), "stage {stage}");
        // The resume put things back in order: only checkpoints remain.
        assert_eq!(names(root), [ckpt_name(1), ckpt_name(2)], "stage {stage}");
    }
}

/// Copies of the newest of three good checkpoints, damaged in one way each.
fn damaged(how: &str, damage: impl Fn(&Path)) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let t = trainer();
    for k in 1..=3 {
        checkpoint::save(root, t.as_ref(), &state(k, k), 3).unwrap();
    }
    let newest: PathBuf = root.join(ckpt_name(3));
    damage(&newest);
    assert!(
        checkpoint::verify(&newest).is_err(),
        "{how}: verify refuses"
    );
    let (got, logs) = resume(root);
    let (name, s) = got.unwrap();
    assert_eq!(name, ckpt_name(2), "{how}: the previous valid one is used");
    assert_eq!(s, state(2, 2), "{how}");
    assert!(
        logs.contains("skipping checkpoint") && logs.contains(&ckpt_name(3)),
        "{how}: a warning names the skipped checkpoint: {logs}"
    );
}

fn trainer_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    v.sort();
    assert!(!v.is_empty());
    v
}

#[test]
fn corrupt_or_truncated_checkpoints_are_skipped() {
    damaged("a flipped byte in a trainer file", |d| {
        let f = &trainer_files(d)[0];
        let mut b = std::fs::read(f).unwrap();
        let i = b.len() / 2;
        b[i] ^= 0x10;
        std::fs::write(f, b).unwrap();
    });
    damaged("a truncated trainer file", |d| {
        let f = trainer_files(d).pop().unwrap();
        let len = std::fs::metadata(&f).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(&f)
            .unwrap()
            .set_len(len - 1)
            .unwrap();
    });
    damaged("a missing trainer file", |d| {
        std::fs::remove_file(&trainer_files(d)[0]).unwrap();
    });
    damaged("a flipped byte in learner.json", |d| {
        let f = d.join("learner.json");
        let mut b = std::fs::read(&f).unwrap();
        b[3] ^= 0x01;
        std::fs::write(&f, b).unwrap();
    });
    damaged("an empty learner.json", |d| {
        std::fs::write(d.join("learner.json"), b"").unwrap();
    });
    damaged("no manifest", |d| {
        std::fs::remove_file(d.join("manifest.json")).unwrap();
    });
    damaged("a truncated manifest", |d| {
        let f = d.join("manifest.json");
        let b = std::fs::read(&f).unwrap();
        std::fs::write(&f, &b[..b.len() / 2]).unwrap();
    });
    damaged("a manifest without learner.json", |d| {
        let f = d.join("manifest.json");
        let entries: Vec<serde_json::Value> =
            serde_json::from_slice(&std::fs::read(&f).unwrap()).unwrap();
        let kept: Vec<_> = entries
            .into_iter()
            .filter(|e| e["name"] != "learner.json")
            .collect();
        std::fs::write(&f, serde_json::to_vec(&kept).unwrap()).unwrap();
    });
    damaged("an empty directory", |d| {
        std::fs::remove_dir_all(d).unwrap();
        std::fs::create_dir(d).unwrap();
    });
}

#[test]
fn nothing_valid_means_no_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    checkpoint::save(root, trainer().as_ref(), &state(1, 1), 3).unwrap();
    std::fs::write(root.join(ckpt_name(1)).join("learner.json"), b"{}").unwrap();
    let (got, logs) = resume(root);
    assert!(got.is_none());
    assert!(logs.contains("skipping checkpoint"), "{logs}");
    // A missing root is no checkpoint either, not an error.
    assert!(resume(&root.join("absent")).0.is_none());
}
