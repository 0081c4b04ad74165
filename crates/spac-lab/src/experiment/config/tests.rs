//! Unit tests of the experiment configuration.

use super::*;

#[test]
fn every_experiment_preset_parses_checks_and_has_a_quick_variant() {
    for p in presets::of(Kind::Experiment) {
        let name = p.name;
        let c = ExperimentConfig::load(name).unwrap();
        assert_eq!(c.name, name);
        assert_eq!(c.seeds, 5, "{name}: the paper's five seeds");
        assert_eq!(c.episodes, 50, "{name}: the paper's 50 PK episodes");
        assert!(
            c.evaluation.seeds >= 10 && !c.tuning().overlaps(&c.evaluation),
            "{name}: at least 10 evaluation seeds, disjoint from the tuning seeds"
        );
        // Claims are read at the final checkpoint: at least 200 PK episodes there.
        assert_eq!(c.episodes_at(1), 50, "{name}");
        assert!(c.episodes_at(c.checkpoints) >= 200, "{name}");
        let q = c.clone().quick();
        q.check().unwrap();
        assert!(q.env_steps < c.env_steps && q.seeds <= c.seeds, "{name}");
        // `--quick` stays quick: its final PKs are as long as the others.
        assert_eq!(q.episodes_at(q.checkpoints), q.episodes, "{name}");
    }
}

#[test]
fn bad_experiments_are_refused_with_the_reason() {
    let base = r#"
        name = "x"
        [[arms]]
        name = "a"
        algo = "ddpg"
        [[panels]]
        title = "p"
        [[panels.series]]
        arm = "a"
        vs = "random"
    "#;
    let ok: ExperimentConfig = toml::from_str(base).unwrap();
    ok.check().unwrap();
    for (bad, why) in [
        (
            base.replace("vs = \"random\"", "vs = \"arm:b\""),
            "no arm named `b`",
        ),
        (
            base.replace("vs = \"random\"", "vs = \"best\""),
            "is not `arm:NAME`",
        ),
        (
            base.replace("name = \"a\"", "name = \"a b\""),
            "must be non-empty",
        ),
        (
            base.replace("algo = \"ddpg\"", "algo = \"ddpg\"\ngame = \"chess\""),
            "chess",
        ),
    ] {
        let c: ExperimentConfig = toml::from_str(&bad).unwrap();
        let e = format!("{:#}", c.check().unwrap_err());
        assert!(e.contains(why), "{e}");
    }
    assert!(toml::from_str::<ExperimentConfig>("seedz = 3").is_err());
    // Evaluation seeds that reuse a tuning seed are refused when the preset is loaded.
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("overlap.toml");
    std::fs::write(
        &f,
        format!("seeds = 5\n{base}\n[evaluation]\nfirst_seed = 4\nseeds = 10\n"),
    )
    .unwrap();
    let e = format!(
        "{:#}",
        ExperimentConfig::load(f.to_str().unwrap()).unwrap_err()
    );
    assert!(e.contains("overlap the tuning seeds"), "{e}");
    let c: ExperimentConfig = toml::from_str(base).unwrap();
    assert!(c.on_evaluation_seeds().is_err(), "none declared");
    assert!(ExperimentConfig::load("fig9-nothing").is_err());
}

#[test]
fn seed_ranges() {
    let c = ExperimentConfig {
        seeds: 3,
        first_seed: 7,
        evaluation: SeedRange {
            first_seed: 100,
            seeds: 10,
        },
        ..Default::default()
    };
    assert_eq!(c.seed_range(), 7..10);
    let e = c.clone().on_evaluation_seeds().unwrap();
    assert_eq!(e.seed_range(), 100..110);
    let r = |first_seed, seeds| SeedRange { first_seed, seeds };
    assert!(r(0, 5).overlaps(&r(4, 1)) && !r(0, 5).overlaps(&r(5, 10)));
    assert!(
        !r(0, 0).overlaps(&r(0, 5)),
        "an empty range overlaps nothing"
    );
}

#[test]
fn checkpoints_are_evenly_spaced_and_end_at_the_budget() {
    let c = ExperimentConfig {
        env_steps: 1000,
        checkpoints: 4,
        envs: 10,
        ..Default::default()
    };
    let s: Vec<_> = (1..=4).map(|k| c.checkpoint_steps(k)).collect();
    assert_eq!(s, [250, 500, 750, 1000]);
    let c = ExperimentConfig { envs: 8, ..c };
    let s: Vec<_> = (1..=4).map(|k| c.checkpoint_steps(k)).collect();
    assert_eq!(s, [256, 504, 752, 1000]);
}

#[test]
fn the_n_step_ablation_differs_from_its_recipe_only_in_n_and_its_seeds() {
    for g in ["tennis", "soccer"] {
        let five = ExperimentConfig::load(&format!("fig3-{g}")).unwrap();
        let one = ExperimentConfig::load(&format!("fig3-{g}-n1")).unwrap();
        assert_eq!((five.model.ddpg.n_step, one.model.ddpg.n_step), (5, 1));
        let mut same = one.model.clone();
        same.ddpg.n_step = 5;
        assert_eq!(same, five.model, "{g}: only n_step differs");
        assert_eq!(
            (one.env_steps, one.envs, one.shaping),
            (five.env_steps, five.envs, five.shaping)
        );
        assert!(!one.evaluation.overlaps(&five.evaluation), "{g}: new seeds");
    }
}
