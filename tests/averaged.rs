//! `spac train` with an averaged actor (`average_actor_env_steps`, issue 26's third no-drift
//! recipe): every periodic evaluation also plays the average of the evaluated side's actor
//! (`averaged.csv`), both sides' averages are saved with the final policies, and the average of
//! a run that learns is itself a policy that beats the random player.

use crate::util::run_env;

#[test]
fn a_run_with_an_averaged_actor_evaluates_and_saves_it() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("push-average.toml");
    let preset = include_str!("../deploy/configs/paper/push.toml");
    assert!(preset.contains("[learner.model.ddpg]\n"));
    std::fs::write(
        &cfg,
        preset.replace(
            "[learner.model.ddpg]\n",
            "[learner.model.ddpg]\naverage_actor_env_steps = 4_000\n",
        ),
    )
    .unwrap();
    let out = run_env(
        &[
            "train",
            "--config",
            cfg.to_str().unwrap(),
            "--env-steps",
            "24000",
            "--seed",
            "5",
            "--runs-dir",
            dir.path().to_str().unwrap(),
            "--run-id",
            "avg",
            "--no-progress",
        ],
        "warn",
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("averaged policies: "), "{stdout}");
    // Both final averages are evaluated for the summary, on the final episodes.
    for side in 0..2 {
        assert!(
            stdout.contains(&format!(
                "averaged policy of side {side} (the moving average"
            )),
            "{stdout}"
        );
    }
    assert_eq!(
        stdout.matches("  vs random: margin ").count(),
        3,
        "{stdout}"
    );
    let run = dir.path().join("avg");
    // One row per periodic evaluation (ten over the budget; one may still be running at the
    // end), each with a finite margin against the random player.
    let csv = std::fs::read_to_string(run.join("averaged.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert!(rows.len() >= 5, "{csv}");
    for r in &rows {
        assert!(r[3].parse::<f64>().unwrap().is_finite(), "{csv}");
    }
    let pol = run.join("policies");
    let (avg, last) = (
        std::fs::read(pol.join("averaged-side0.safetensors")).unwrap(),
        std::fs::read(pol.join("side0.safetensors")).unwrap(),
    );
    assert!(pol.join("averaged-side1.safetensors").is_file());
    assert_ne!(avg, last, "the average is not the last iterate");
    // The average of a run that learns plays: it beats the random player (an untrained push
    // actor scores −13..+16 against it; measured here: see the eprintln).
    let p = pol.join("averaged-side0.safetensors");
    let out = run_env(
        &[
            "pk",
            p.to_str().unwrap(),
            "random",
            "--game",
            "push",
            "--episodes",
            "100",
            "--seed",
            "11",
            "--json",
        ],
        "warn",
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (m, ci) = (
        v["margin"].as_f64().unwrap(),
        v["margin_ci95"].as_f64().unwrap(),
    );
    eprintln!("averaged actor vs random: {m:+.2} ± {ci:.2}");
    assert!(
        m - ci > 20.0,
        "the averaged actor does not beat random by 20: {v}"
    );
}
