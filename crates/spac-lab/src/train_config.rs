//! [`TrainConfig`]: one file describing a whole local run (`spac train`), read from a game's
//! preset ([`crate::presets`], [`Kind::Train`]) or a file; the same presets give the roles their
//! defaults ([`TrainConfig::role_defaults`]).

use std::path::PathBuf;

use spac_model::Algo;

use crate::presets::{self, Kind};

/// A local training run: the run's identity and budget, and each role's configuration. The
/// run-wide fields (run id, game, algorithm, seed, addresses, checkpoint directory) are copied
/// into the role configs, whatever those say.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Run id (empty: `<game>-<algo>-<unix time>`).
    pub run_id: String,
    /// Game name: a built-in game, a registered one, or an outside environment's server
    /// (`grpc://HOST:PORT`).
    pub game: String,
    /// An environment server the run starts itself and stops with the run: `ENTRY [serve
    /// options]` of `python -m spac_env_server serve` (`spac train --env python:ENTRY ...`);
    /// `game` is then set to its address at every start (also when resumed).
    pub env_server: Option<String>,
    /// Algorithm name.
    pub algo: Algo,
    /// Run seed (networks; worker `i` plays with `seed + 1 + i`).
    pub seed: u64,
    /// Rollout worker processes.
    pub workers: usize,
    /// Environment steps to play over all workers.
    pub env_steps: u64,
    /// Where run directories are created.
    pub runs_dir: PathBuf,
    /// Seconds between metric rows (CSV and TensorBoard).
    pub metrics_every_s: f64,
    /// Evaluation of the champion against random and scripted opponents during the run, on a
    /// thread of this process (metrics.csv, TensorBoard `eval/*`, the progress bar).
    pub eval: spac_model::EvalConfig,
    /// The learner (its `run_id`, `game`, `algo`, `seed`, `league` and `checkpoint_dir` are set
    /// from the run).
    pub learner: spac_learner::LearnerConfig,
    /// Every worker (its `run_id`, `game`, `learner`, `league`, `seed`, `env_steps` and noise are
    /// set from the run; the noise is the DDPG config's).
    pub worker: spac_worker::WorkerConfig,
    /// The league (its `db` is set to the run directory's `league.db`).
    pub league: spac_league::LeagueConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            run_id: String::new(),
            game: "push".into(),
            env_server: None,
            algo: Algo::SpacDdpg,
            seed: 0,
            workers: 2,
            env_steps: 100_000,
            runs_dir: PathBuf::from("runs"),
            metrics_every_s: 1.0,
            eval: spac_model::EvalConfig::default(),
            learner: spac_learner::LearnerConfig::default(),
            worker: spac_worker::WorkerConfig::default(),
            league: spac_league::LeagueConfig::default(),
        }
    }
}

impl TrainConfig {
    /// A preset by name, or a TOML file by path.
    pub fn load(what: &str) -> anyhow::Result<TrainConfig> {
        let text = presets::text(Kind::Train, what, "a preset")?;
        toml::from_str(&text).map_err(|e| {
            // `worker = 2` for `workers = 2` is the typo a person makes: `[worker]` is the
            // workers' table, so TOML reports a type error or a duplicate key.
            let top_level_worker = text
                .lines()
                .take_while(|l| !l.trim_start().starts_with('['))
                .any(|l| l.split('=').next().is_some_and(|k| k.trim() == "worker"));
            let hint = if top_level_worker {
                "\nhint: the number of worker processes is `workers = N`; `[worker]` is the table \
                 of the workers' settings"
            } else {
                ""
            };
            anyhow::anyhow!("bad config `{what}`: {e}{hint}")
        })
    }

    /// The preset for a game (its paper configuration), or the defaults.
    pub fn for_game(game: &str) -> anyhow::Result<TrainConfig> {
        if presets::find(Kind::Train, game).is_some() {
            TrainConfig::load(game)
        } else {
            Ok(TrainConfig {
                game: game.into(),
                ..TrainConfig::default()
            })
        }
    }

    /// Checks every section as the process that reads it would, before any process starts:
    /// the error names the section and the field (`[learner.model.ddpg] batch_size must be at
    /// least 1`), instead of a child dying behind a transport error.
    pub fn validate(&self) -> anyhow::Result<()> {
        // With a server the run starts itself, the game is its address, known only once it
        // runs: the roles' configs are checked with a stand-in.
        let game = if self.env_server.is_some() {
            "push".to_string()
        } else {
            spac_env::GameDef::check_name(&self.game).map_err(|e| anyhow::anyhow!("game: {e}"))?;
            self.game.clone()
        };
        anyhow::ensure!(self.workers >= 1, "workers must be at least 1");
        anyhow::ensure!(
            self.metrics_every_s.is_finite() && self.metrics_every_s > 0.0,
            "metrics_every_s must be a finite number > 0, got {}",
            self.metrics_every_s
        );
        self.eval.validate().map_err(|e| match e {
            spac_model::ModelError::Config(m) => anyhow::anyhow!("[eval] {m}"),
            other => anyhow::anyhow!("[eval] {other}"),
        })?;
        // The learner and workers as the run fills them in.
        let learner = spac_learner::LearnerConfig {
            run_id: self.run_id.clone(),
            game: game.clone(),
            algo: self.algo,
            ..self.learner.clone()
        };
        learner.validate().map_err(|m| match m.split_once(": ") {
            Some((section, rest)) if !section.contains(' ') => {
                anyhow::anyhow!("[learner.{section}] {rest}")
            }
            _ => anyhow::anyhow!("[learner] {m}"),
        })?;
        let worker = spac_worker::WorkerConfig {
            run_id: if self.run_id.is_empty() {
                "run".into()
            } else {
                self.run_id.clone()
            },
            game,
            ..self.worker.clone()
        };
        worker.validate().map_err(|e| match e {
            spac_worker::WorkerError::Config(m) => anyhow::anyhow!("[worker] {m}"),
            other => anyhow::anyhow!("[worker] {other}"),
        })?;
        self.league
            .validate()
            .map_err(|m| anyhow::anyhow!("[league] {m}"))?;
        Ok(())
    }

    /// What a role (`spac learner`, `spac worker`) starts from without a config file: its
    /// game's `spac train` preset (the same hyper-parameters `spac train --game G` uses: one
    /// source of per-game defaults), with the preset's game and algorithm filled in; `push`
    /// when no game is named.
    pub fn role_defaults(game: Option<&str>) -> anyhow::Result<TrainConfig> {
        let game = game.unwrap_or("push");
        let mut p = TrainConfig::for_game(game)?;
        p.learner.game = p.game.clone();
        p.learner.algo = p.algo;
        p.worker.game = p.game.clone();
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_parses_and_names_its_game() {
        for p in presets::of(Kind::Train) {
            let c = TrainConfig::load(p.name).unwrap();
            assert_eq!(c.game, p.name);
            let _: spac_env::GameKind = c.game.parse().unwrap();
            assert!(c.env_steps > 0 && c.workers > 0);
        }
        assert!(TrainConfig::load("no-such-preset").is_err());
        let dir = tempfile::tempdir().unwrap();
        for text in ["worker = 2\n", "worker = 2\n[worker]\nenvs = 2\n"] {
            let f = dir.path().join("w.toml");
            std::fs::write(&f, text).unwrap();
            let err = TrainConfig::load(f.to_str().unwrap())
                .unwrap_err()
                .to_string();
            assert!(err.contains("`workers = N`"), "{err}");
        }
        assert!(toml::from_str::<TrainConfig>("gmae = \"push\"").is_err());
    }

    #[test]
    fn the_readme_configuration_example_parses() {
        let readme = include_str!("../../../README.md");
        let start = readme.find("```toml\n").unwrap() + "```toml\n".len();
        let len = readme[start..].find("```").unwrap();
        let c: TrainConfig = toml::from_str(&readme[start..start + len]).unwrap();
        assert_eq!(
            (c.game.as_str(), c.workers, c.env_steps),
            ("push", 2, 60_000)
        );
        assert_eq!(c.worker.max_unacked, 8);
    }

    #[test]
    fn the_readme_security_example_parses_as_a_learner_config() {
        let readme = include_str!("../../../README.md");
        let section = readme.find("### Security").unwrap();
        let start = section + readme[section..].find("```toml\n").unwrap() + "```toml\n".len();
        let len = readme[start..].find("```").unwrap();
        let c: spac_learner::LearnerConfig = toml::from_str(&readme[start..start + len]).unwrap();
        assert_eq!(c.net.health_addr, Some("0.0.0.0:8081".parse().unwrap()));
        assert!(c.net.auth.worker_token_file.is_some() && c.net.auth.admin_token_file.is_some());
        assert!(c.net.tls.cert.is_some() && c.net.tls.key.is_some() && c.net.tls.ca.is_some());
    }
}
