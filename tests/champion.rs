//! One champion per run (issue 26): after a default push run the gate has crowned a snapshot
//! that beats v1 and the scripted player, and every reader names the same one (the summary,
//! the final PK, `RUN:champion`, the league's standings, metrics.csv). `spac exploit` trains a
//! best response that beats what it can beat, and learns nothing with no budget. The champion
//! renders in its own game.

use crate::util::run_env;

fn pk(a: &str, b: &str, episodes: &str) -> serde_json::Value {
    let out = run_env(
        &["pk", a, b, "--episodes", episodes, "--seed", "31", "--json"],
        "warn",
    );
    assert!(
        out.status.success(),
        "pk {a} {b}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn margin(v: &serde_json::Value) -> (f64, f64) {
    (
        v["margin"].as_f64().unwrap(),
        v["margin_ci95"].as_f64().unwrap(),
    )
}

#[test]
fn a_default_push_run_crowns_one_champion_that_beats_v1_and_the_scripted_player() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().to_str().unwrap();
    let out = run_env(
        &[
            "train",
            "--runs-dir",
            runs,
            "--run-id",
            "c",
            "--seed",
            "7",
            "--no-progress",
        ],
        "info",
    );
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The standings' champion line and the final PK's name the same snapshot.
    let line = stdout
        .lines()
        .find(|l| l.starts_with("champion: side "))
        .unwrap_or_else(|| panic!("no champion crowned:\n{stdout}"));
    let version: u64 = line
        .split(" v")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .unwrap()
        .parse()
        .unwrap();
    assert!(version > 2, "an untrained snapshot was crowned: {line}");
    assert!(
        stdout.contains(&format!("champion (side {}, v{version})", &line[15..16])),
        "the final PK evaluates another policy than the champion:\n{stdout}"
    );
    assert!(stdout.contains("gate: "), "{stdout}");
    // metrics.csv's last champion is the same one.
    let csv = std::fs::read_to_string(dir.path().join("c/metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "champion_version")
        .unwrap();
    let last = csv.lines().last().unwrap().split(',').nth(col).unwrap();
    assert_eq!(last, version.to_string(), "metrics.csv: {csv}");

    let run = dir.path().join("c");
    let champion = format!("{}:champion", run.display());
    let vs_v1 = pk(&champion, &format!("{}:v1", run.display()), "100");
    let (m, ci) = margin(&vs_v1);
    assert!(m - ci > 0.0, "the champion does not beat v1: {vs_v1}");
    let vs_scripted = pk(&champion, "scripted", "100");
    let (m, ci) = margin(&vs_scripted);
    eprintln!("champion v{version} vs scripted: {m:+.2} ± {ci:.2}; vs v1 {vs_v1}");
    assert!(
        m > 0.0,
        "the champion loses to the scripted player: {vs_scripted}"
    );
    // `spac render RUN:champion` films the champion's own game (it once took pong).
    let gif = dir.path().join("champion.gif");
    let out = run_env(
        &[
            "render",
            &champion,
            "--vs",
            "scripted",
            "--out",
            gif.to_str().unwrap(),
        ],
        "warn",
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "render {champion}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("rendered push"), "{stdout}");
    assert!(std::fs::metadata(&gif).unwrap().len() > 0);
}

fn exploit(target: &str, steps: &str) -> serde_json::Value {
    let out = run_env(
        &[
            "exploit",
            target,
            "--game",
            "push",
            "--env-steps",
            steps,
            "--checkpoints",
            "2",
            "--curve-episodes",
            "10",
            "--episodes",
            "60",
            "--seed",
            "3",
            "--json",
        ],
        "warn",
    );
    assert!(
        out.status.success(),
        "exploit {target}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The pair: a best response trained for 16k steps beats the random player by far more than
/// one trained for 400 steps (before the learner's 1,000-step warm-up: no update, so its
/// untrained actor is what plays). Measured: +61 after 20k steps; untrained −13..+16.
#[test]
fn a_best_response_learns_to_exploit_and_not_without_a_budget() {
    let trained = exploit("random", "16k");
    let e = trained["exploitability"].as_f64().unwrap();
    assert!(e >= 30.0, "the best response did not learn: {trained}");
    assert_eq!(trained["report"]["curve"].as_array().unwrap().len(), 2);
    assert!(trained["report"]["updates"].as_u64().unwrap() > 1000);
    let untrained = exploit("random", "400");
    assert_eq!(untrained["report"]["updates"].as_u64().unwrap(), 0);
    let u = untrained["exploitability"].as_f64().unwrap();
    assert!(u < 30.0, "{untrained}");
    // Bad input is a clear error, not a panic.
    let out = run_env(
        &["exploit", "nope.safetensors", "--env-steps", "1k"],
        "warn",
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
}
