//! `TRAINING_CODE`: a digest of the code a training run depends on, so an experiment never
//! reuses a run trained by other code. It covers every library crate's `src/` (games, models,
//! learner, workers, league, this crate's training loop) and `Cargo.lock` (dependency versions
//! change numerics); not the `spac` binary's glue, the Python server, docs or tests. Outside a
//! workspace checkout it falls back to the crate version.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

const CRATES: &[&str] = &[
    "spac-core",
    "spac-env",
    "spac-model",
    "spac-proto",
    "spac-rpc",
    "spac-bridge",
    "spac-learner",
    "spac-worker",
    "spac-league",
    "spac-lab",
];

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            files(&p, out);
        } else {
            out.push(p);
        }
    }
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let crates = manifest.parent().expect("crates/").to_path_buf();
    let root = crates.parent().expect("the workspace").to_path_buf();
    let mut all = Vec::new();
    for c in CRATES {
        let src = crates.join(c).join("src");
        println!("cargo:rerun-if-changed={}", src.display());
        files(&src, &mut all);
    }
    let lock = root.join("Cargo.lock");
    println!("cargo:rerun-if-changed={}", lock.display());
    if lock.is_file() {
        all.push(lock);
    }
    all.sort();
    let digest = if all.is_empty() {
        format!(
            "v{}",
            std::env::var("CARGO_PKG_VERSION").unwrap_or_default()
        )
    } else {
        let mut h = Sha256::new();
        for f in &all {
            let rel = f.strip_prefix(&root).unwrap_or(f);
            h.update(rel.to_string_lossy().as_bytes());
            h.update([0]);
            h.update(std::fs::read(f).unwrap_or_default());
            h.update([0]);
        }
        let d = h.finalize();
        d.iter().take(8).map(|b| format!("{b:02x}")).collect()
    };
    println!("cargo:rustc-env=SPAC_TRAINING_CODE={digest}");
}
