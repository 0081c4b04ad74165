//! A figure's `base`: the `spac train` run whose settings it starts from
//! ([`super::ExperimentConfig::load`]).

use anyhow::Context;

use crate::presets::{self, Kind};

/// The settings a figure takes from its `base` run (see [`ExperimentConfig::load`]).
pub(super) fn table(
    base: &str,
    figure_dir: Option<&std::path::Path>,
) -> anyhow::Result<toml::Table> {
    let what = match figure_dir {
        Some(d)
            if presets::find(Kind::Train, base).is_none()
                && std::path::Path::new(base).is_relative() =>
        {
            d.join(base).to_string_lossy().into_owned()
        }
        _ => base.to_string(),
    };
    let run = crate::TrainConfig::load(&what).with_context(|| format!("base `{base}`"))?;
    let mut t = toml::Table::new();
    t.insert("game".into(), run.game.into());
    t.insert("model".into(), toml::Value::try_from(&run.learner.model)?);
    t.insert(
        "replacement".into(),
        toml::Value::try_from(&run.learner.replacement)?,
    );
    t.insert("envs".into(), i64::try_from(run.worker.envs)?.into());
    t.insert("shaping".into(), f64::from(run.worker.shaping).into());
    Ok(t)
}

/// `over` on top of `base`, table by table (a value that is not a table replaces).
pub(super) fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use crate::TrainConfig;
    use crate::experiment::ExperimentConfig;
    use crate::presets::{self, Kind};

    /// Every leaf of `v` by its dotted path.
    fn leaves(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, toml::Value>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    leaves(&format!("{prefix}.{k}"), v, out);
                }
            }
            v => {
                out.insert(prefix.to_string(), v.clone());
            }
        }
    }

    /// The settings a figure shares with `spac train`, as leaves.
    fn shared(
        game: &str,
        model: &toml::Value,
        repl: &toml::Value,
        envs: usize,
        shaping: f32,
    ) -> BTreeMap<String, toml::Value> {
        let mut m = BTreeMap::new();
        leaves("model", model, &mut m);
        leaves("replacement", repl, &mut m);
        m.insert("game".into(), game.into());
        m.insert("envs".into(), (envs as i64).into());
        m.insert("shaping".into(), f64::from(shaping).into());
        m
    }

    #[test]
    fn every_figure_resolves_to_its_train_presets_settings_but_what_it_overrides() {
        for p in presets::of(Kind::Experiment) {
            let raw: toml::Table = toml::from_str(p.toml).unwrap();
            let base = raw.get("base").and_then(|b| b.as_str());
            let base = base.unwrap_or_else(|| {
                panic!(
                    "{}: no `base`: its settings could drift from spac train's",
                    p.name
                )
            });
            let fig = ExperimentConfig::load(p.name).unwrap();
            assert_eq!(fig.game, base, "{}: based on another game's preset", p.name);
            let run = TrainConfig::load(base).unwrap();
            let want = shared(
                &run.game,
                &toml::Value::try_from(&run.learner.model).unwrap(),
                &toml::Value::try_from(&run.learner.replacement).unwrap(),
                run.worker.envs,
                run.worker.shaping,
            );
            let got = shared(
                &fig.game,
                &toml::Value::try_from(&fig.model).unwrap(),
                &toml::Value::try_from(&fig.replacement).unwrap(),
                fig.envs,
                fig.shaping,
            );
            assert_eq!(
                want.keys().collect::<Vec<_>>(),
                got.keys().collect::<Vec<_>>()
            );
            // What the figure's own file sets under the shared keys.
            let mut own = BTreeMap::new();
            for k in ["model", "replacement", "game", "envs", "shaping"] {
                if let Some(v) = raw.get(k) {
                    leaves(k, v, &mut own);
                }
            }
            for (k, w) in &want {
                if own.contains_key(k) {
                    assert_eq!(
                        &got[k], &own[k],
                        "{}: {k} is not the figure's own value",
                        p.name
                    );
                } else {
                    assert_eq!(
                        &got[k], w,
                        "{}: {k} differs from spac train --game {base}",
                        p.name
                    );
                }
            }
        }
        // The ablations differ in exactly what they are about.
        for (name, base) in [
            ("fig3-tennis-n1", "fig3-tennis"),
            ("fig3-soccer-n1", "fig3-soccer"),
        ] {
            let (a, b) = (
                ExperimentConfig::load(name).unwrap(),
                ExperimentConfig::load(base).unwrap(),
            );
            assert_eq!((a.model.ddpg.n_step, b.model.ddpg.n_step), (1, 5), "{name}");
            let mut a2 = a.model.clone();
            a2.ddpg.n_step = b.model.ddpg.n_step;
            assert_eq!(a2, b.model, "{name}: more than n_step differs");
        }
    }

    #[test]
    fn a_figure_file_builds_on_a_run_file_beside_it_and_a_bad_base_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("mine.toml"),
            "game = \"push\"\n[learner.model.ddpg]\nbatch_size = 48\ngamma = 0.9\n[worker]\nenvs = 3\n",
        )
        .unwrap();
        let fig = dir.path().join("fig.toml");
        let arms = "[[arms]]\nname = \"A\"\nalgo = \"spac-ddpg\"\n[[panels]]\ntitle = \"p\"\n[[panels.series]]\nkind = \"pk\"\narm = \"A\"\nvs = \"random\"\n";
        std::fs::write(
            &fig,
            format!("base = \"mine.toml\"\n[model.ddpg]\ngamma = 0.8\n{arms}"),
        )
        .unwrap();
        let c = ExperimentConfig::load(fig.to_str().unwrap()).unwrap();
        assert_eq!((c.game.as_str(), c.envs), ("push", 3));
        assert_eq!(c.model.ddpg.batch_size, 48, "from the base");
        assert_eq!(c.model.ddpg.gamma, 0.8, "the figure's own value wins");
        std::fs::write(&fig, format!("base = \"nope\"\n{arms}")).unwrap();
        let e = format!(
            "{:#}",
            ExperimentConfig::load(fig.to_str().unwrap()).unwrap_err()
        );
        assert!(
            e.contains("base `nope`") && e.contains("neither a preset"),
            "{e}"
        );
        std::fs::write(&fig, format!("base = 3\n{arms}")).unwrap();
        let e = format!(
            "{:#}",
            ExperimentConfig::load(fig.to_str().unwrap()).unwrap_err()
        );
        assert!(e.contains("`base` must be a string"), "{e}");
    }
}
