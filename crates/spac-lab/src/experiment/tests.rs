//! Unit tests of the experiment runner.

use super::results::{RESULTS_HEADER, Row, parse_row};
use super::*;
use spac_env::GameDef;

#[test]
fn a_results_line_round_trips_and_a_torn_one_is_skipped() {
    let cfg: ExperimentConfig = toml::from_str(
        r#"
        name = "t"
        [[arms]]
        name = "a"
        [[panels]]
        title = "p"
        [[panels.series]]
        arm = "a"
        vs = "random"
        "#,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let e = Experiment::open(cfg, dir.path().to_path_buf(), 1, false).unwrap();
    let r = Row {
        panel: 0,
        series: 0,
        seed: 3,
        checkpoint: 2,
        env_steps: 20_000,
        episodes: 50,
        arm_mean: 1.5,
        arm_ci95: 0.25,
        vs_mean: -1.5,
        vs_ci95: 0.5,
        margin: 3.0,
        margin_ci95: 0.75,
        wins: 40,
        draws: 2,
        losses: 8,
        bounces: f64::NAN,
    };
    let line = e.row_line(&r);
    let back = parse_row(&line).unwrap();
    assert_eq!(back.margin, 3.0);
    assert!(back.bounces.is_nan());
    assert_eq!((back.seed, back.checkpoint, back.wins), (3, 2, 40));
    let torn = &line[..line.len() - 6];
    std::fs::write(
        dir.path().join("results.csv"),
        format!("{RESULTS_HEADER}\n{line}\n{line}\n{torn}"),
    )
    .unwrap();
    // The duplicate and the torn line are dropped.
    assert_eq!(e.read_results().unwrap().len(), 1);
}

#[test]
fn a_directory_of_another_experiment_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let c = ExperimentConfig::load("fig3-push").unwrap();
    Experiment::open(c.clone(), dir.path().to_path_buf(), 1, false).unwrap();
    Experiment::open(c.clone(), dir.path().to_path_buf(), 1, false).unwrap();
    let e = Experiment::open(c.quick(), dir.path().to_path_buf(), 1, false)
        .err()
        .unwrap();
    assert!(e.to_string().contains("different experiment"), "{e}");
}

#[test]
fn parallel_runs_everything_once_and_returns_the_first_error() {
    let hits = Mutex::new(Vec::new());
    parallel(&[1, 2, 3, 4, 5], 2, |i| {
        hits.lock().unwrap().push(*i);
        Ok(())
    })
    .unwrap();
    let mut h = hits.into_inner().unwrap();
    h.sort();
    assert_eq!(h, [1, 2, 3, 4, 5]);
    let e = parallel(&[1, 2, 3], 1, |i| {
        anyhow::ensure!(*i != 2, "item {i} failed");
        Ok(())
    })
    .unwrap_err();
    assert_eq!(e.to_string(), "item 2 failed");
}

/// Runs are keyed by what produced them: a finished run is copied into a sibling experiment
/// with the same configuration, but not when the game's version or the training code differs.
#[test]
fn a_run_is_reused_only_for_the_same_game_version_and_code() {
    let cfg: ExperimentConfig = toml::from_str(
        r#"
        name = "reuse"
        game = "push"
        seeds = 1
        env_steps = 400
        envs = 4
        checkpoints = 1
        episodes = 4
        [[arms]]
        name = "DDPG"
        algo = "ddpg"
        [[panels]]
        title = "p"
        [[panels.series]]
        arm = "DDPG"
        vs = "random"
        "#,
    )
    .unwrap();
    let parent = tempfile::tempdir().unwrap();
    let first = Experiment::open(cfg.clone(), parent.path().join("a"), 1, false).unwrap();
    assert_eq!(first.train_all().unwrap(), 1);
    let second = Experiment::open(cfg.clone(), parent.path().join("b"), 1, false).unwrap();
    let arm = cfg.arms[0].clone();
    let seed = cfg.seed_range().start;
    let job = |game: GameDef| super::training::RunJob {
        arm: arm.clone(),
        game,
        game_ref: "push".into(),
        seed,
    };
    let push = GameDef::from(spac_env::GameKind::Push);
    // The same game, a new version (its rules changed): trained again, not copied.
    let bumped = GameDef::builder(push.spec().clone(), || spac_env::GameKind::Push.make())
        .unwrap()
        .version("2")
        .build();
    assert_eq!(bumped.spec(), push.spec());
    assert!(!second.reused(&job(bumped)).unwrap());
    assert!(!second.run_dir("DDPG", seed).join("done.json").exists());
    // The same game and code: copied.
    assert!(second.reused(&job(push.clone())).unwrap());
    assert!(second.run_dir("DDPG", seed).join("done.json").is_file());
    // A run trained by other code (its key's digest differs): not copied.
    for e in [&first, &second] {
        let src = e.run_dir("DDPG", seed).join("run.json");
        let key = std::fs::read_to_string(&src).unwrap();
        assert!(key.contains(TRAINING_CODE), "{key}");
        std::fs::write(&src, key.replace(TRAINING_CODE, "0123456789abcdef")).unwrap();
    }
    let third = Experiment::open(cfg, parent.path().join("c"), 1, false).unwrap();
    assert!(!third.reused(&job(push)).unwrap());
}
