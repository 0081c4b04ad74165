//! A game of one's own (issue 28): `crates/spac/examples/custom_game.rs` registers `duel` and
//! then is spac; its `train` runs the whole system (league, learner, workers as child processes
//! of the example) on the new game, and the trained champion beats random.

use std::path::PathBuf;
use std::process::Command;

/// The example's executable beside the `spac` binary, built (or brought up to date) first: a
/// full `cargo test` builds examples, a filtered one (`--test integration`) does not.
fn example() -> PathBuf {
    static BUILT: std::sync::Once = std::sync::Once::new();
    BUILT.call_once(|| {
        let status = Command::new(env!("CARGO"))
            .args(["build", "--quiet", "--example", "custom_game"])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .status()
            .expect("cargo runs");
        assert!(status.success(), "cargo build --example custom_game failed");
    });
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_spac"));
    let dir = bin.parent().unwrap();
    let exe = dir
        .join("examples")
        .join(format!("custom_game{}", std::env::consts::EXE_SUFFIX));
    assert!(
        exe.exists(),
        "{} is missing after `cargo build --example custom_game`",
        exe.display()
    );
    exe
}

#[test]
fn a_registered_rust_game_trains_through_spac_train_and_its_champion_beats_random() {
    let dir = tempfile::tempdir().unwrap();
    let games = Command::new(example()).arg("games").output().unwrap();
    let listed = String::from_utf8_lossy(&games.stdout);
    assert!(listed.contains("duel"), "{listed}");
    let out = Command::new(example())
        .args([
            "train",
            "--game",
            "duel",
            "--env-steps",
            "8000",
            "--run-id",
            "d",
        ])
        .args(["--no-progress", "--seed", "1", "--runs-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    let all = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{all}");
    assert!(all.contains("finished run d (spac-ddpg duel)"), "{all}");
    let (m, ci) = crate::env_train::vs_random(&all);
    // Random runners drift; a trained one runs to the target: several points an episode.
    assert!(m - ci > 3.0, "champion vs random {m:+.2} ± {ci:.2}:\n{all}");
}
