//! [`ExperimentConfig`]: one paper figure as a TOML file, or one of the presets compiled into
//! the binary ([`crate::presets`], [`Kind::Experiment`]: `deploy/configs/paper/fig*.toml`).

use std::collections::{BTreeMap, BTreeSet};

use anyhow::Context;
use spac_core::ReplacementConfig;
use spac_env::GameDef;
use spac_model::{Algo, AlgoConfig};

use crate::presets::{self, Kind};

/// One figure: arms (training configurations) run for every seed, and panels of series
/// evaluated at evenly spaced checkpoints of those runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Short name (`fig3-push`): the default output directory's name.
    pub name: String,
    /// Figure title.
    pub title: String,
    /// The paper's claim this figure tests, for the summary.
    pub claim: String,
    /// Game every arm plays unless it names its own.
    pub game: String,
    /// Independent seeds (`first_seed..first_seed + seeds`), each training every arm once:
    /// the *tuning* seeds, on which the preset's hyper-parameters were chosen.
    pub seeds: u64,
    /// First tuning seed.
    pub first_seed: u64,
    /// The *evaluation* seeds, fixed before any result was looked at and disjoint from the
    /// tuning seeds: `spac experiment NAME --evaluation` runs on them, and the README's claims
    /// are read from those runs.
    pub evaluation: SeedRange,
    /// Environment steps of every training run.
    pub env_steps: u64,
    /// Game instances stepped together by a training run.
    pub envs: usize,
    /// Evaluations per run, evenly spaced (the last at the end of training).
    pub checkpoints: usize,
    /// Episodes of every PK evaluation (each policy on each side half the time).
    pub episodes: usize,
    /// Episodes of the PKs at the final checkpoint, where claims are read (never fewer than
    /// `episodes`): a final margin measured on 50 mostly drawn episodes is mostly noise.
    pub final_episodes: usize,
    /// Returns within this of each other count as a draw.
    pub draw_margin: f64,
    /// The replacement rule of every arm (an arm may override it).
    pub replacement: ReplacementConfig,
    /// Potential-based reward shaping of every arm's training rewards
    /// (`spac_env::VecGame::with_shaping`; 0: none). Evaluations always use the game's rewards.
    pub shaping: f32,
    /// Hyper-parameters of every arm (the critic input comes from the arm's algorithm).
    pub model: AlgoConfig,
    /// Smaller settings for `--quick` (a few minutes on 2 cores).
    pub quick: Quick,
    /// The training configurations compared.
    pub arms: Vec<Arm>,
    /// The figure's panels, drawn side by side.
    pub panels: Vec<PanelSpec>,
    /// Train through the service (league, learner and workers in one process over loopback
    /// gRPC) instead of the local loop (`spac experiment --service`; absent: the local loop).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub service: Option<ServiceOptions>,
}

/// How `spac experiment --service` trains each run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceOptions {
    /// Rollout workers; the run's `envs` are split among them (each gets at least one).
    pub workers: usize,
}

impl Default for ServiceOptions {
    fn default() -> Self {
        ServiceOptions { workers: 1 }
    }
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        ExperimentConfig {
            name: "experiment".into(),
            title: String::new(),
            claim: String::new(),
            game: "push".into(),
            seeds: 5,
            first_seed: 0,
            evaluation: SeedRange::default(),
            env_steps: 100_000,
            envs: 8,
            checkpoints: 10,
            episodes: 50,
            final_episodes: 200,
            draw_margin: 0.0,
            replacement: ReplacementConfig::default(),
            shaping: 0.0,
            model: AlgoConfig::default(),
            quick: Quick::default(),
            arms: Vec::new(),
            panels: Vec::new(),
            service: None,
        }
    }
}

/// A range of seeds, `first..first + seeds`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeedRange {
    /// First seed.
    pub first_seed: u64,
    /// How many (0: none declared).
    pub seeds: u64,
}

impl SeedRange {
    /// The seeds.
    pub fn range(&self) -> std::ops::Range<u64> {
        self.first_seed..self.first_seed.saturating_add(self.seeds)
    }

    /// Whether the two ranges share a seed.
    pub fn overlaps(&self, other: &SeedRange) -> bool {
        let (a, b) = (self.range(), other.range());
        !a.is_empty() && !b.is_empty() && a.start < b.end && b.start < a.end
    }
}

/// What `--quick` changes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Quick {
    /// Seeds.
    pub seeds: u64,
    /// Environment steps per run.
    pub env_steps: u64,
    /// Checkpoints per run.
    pub checkpoints: usize,
    /// PK episodes per evaluation.
    pub episodes: usize,
    /// PK episodes at the final checkpoint (0: `episodes`).
    pub final_episodes: usize,
}

impl Default for Quick {
    fn default() -> Self {
        Quick {
            seeds: 2,
            env_steps: 20_000,
            checkpoints: 3,
            episodes: 10,
            final_episodes: 0,
        }
    }
}

/// One training configuration.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Arm {
    /// Name in legends, tables and paths.
    pub name: String,
    /// Algorithm.
    pub algo: Algo,
    /// Game (empty: the experiment's).
    pub game: String,
    /// Replacement rule (absent: the experiment's).
    pub replacement: Option<ReplacementConfig>,
}

impl Default for Arm {
    fn default() -> Self {
        Arm {
            name: String::new(),
            algo: Algo::SpacDdpg,
            game: String::new(),
            replacement: None,
        }
    }
}

impl ExperimentConfig {
    /// A preset by name, or a TOML file by path, resolved on its `base` and checked.
    ///
    /// `base = "tennis"` (a `spac train` preset, or a run file by path, relative to the figure's
    /// own file) makes the figure start from that run's settings: the game, `[learner.model]`
    /// as `model`, `[learner.replacement]` as `replacement`, `[worker] envs` and `shaping`. The
    /// figure's own fields override them field by field (`[model.ddpg] n_step = 1` changes only
    /// `n_step`), so a figure and `spac train` cannot drift apart. The resolved configuration is
    /// what runs and what `experiment.toml` records.
    pub fn load(what: &str) -> anyhow::Result<ExperimentConfig> {
        let text = presets::text(Kind::Experiment, what, "an experiment preset")?;
        let bad = |e: &dyn std::fmt::Display| anyhow::anyhow!("bad experiment `{what}`: {e}");
        let mut table: toml::Table = toml::from_str(&text).map_err(|e| bad(&e))?;
        if let Some(base) = table.remove("base") {
            let base = base
                .as_str()
                .ok_or_else(|| bad(&"`base` must be a string: a train preset or a run file"))?
                .to_string();
            let here = presets::find(Kind::Experiment, what)
                .is_none()
                .then(|| std::path::Path::new(what).parent())
                .flatten();
            let mut resolved = base::table(&base, here).map_err(|e| bad(&format!("{e:#}")))?;
            base::merge(&mut resolved, table);
            table = resolved;
        }
        let c: ExperimentConfig = table.try_into().map_err(|e| bad(&e))?;
        c.check()
            .with_context(|| format!("bad experiment `{what}`"))?;
        // As written (before any `--first-seed`), evaluation seeds never reuse a tuning seed.
        anyhow::ensure!(
            !c.tuning().overlaps(&c.evaluation) && !c.quick_tuning().overlaps(&c.evaluation),
            "bad experiment `{what}`: the evaluation seeds {:?} overlap the tuning seeds {:?}",
            c.evaluation.range(),
            c.seed_range()
        );
        Ok(c)
    }

    /// The seeds of the `--quick` variant.
    fn quick_tuning(&self) -> SeedRange {
        SeedRange {
            first_seed: self.first_seed,
            seeds: self.quick.seeds,
        }
    }

    /// The `--quick` variant.
    pub fn quick(mut self) -> ExperimentConfig {
        self.seeds = self.quick.seeds;
        self.env_steps = self.quick.env_steps;
        self.checkpoints = self.quick.checkpoints;
        self.episodes = self.quick.episodes;
        self.final_episodes = self.quick.final_episodes;
        self
    }

    /// PK episodes at checkpoint `k`: `final_episodes` at the last, `episodes` before.
    pub fn episodes_at(&self, k: usize) -> usize {
        if k == self.checkpoints {
            self.final_episodes.max(self.episodes)
        } else {
            self.episodes
        }
    }

    /// The seeds every arm is trained on (`first_seed..first_seed + seeds`).
    pub fn seed_range(&self) -> std::ops::Range<u64> {
        self.tuning().range()
    }

    /// The seeds this configuration runs, as a range.
    pub fn tuning(&self) -> SeedRange {
        SeedRange {
            first_seed: self.first_seed,
            seeds: self.seeds,
        }
    }

    /// The variant that runs on the declared evaluation seeds.
    pub fn on_evaluation_seeds(mut self) -> anyhow::Result<ExperimentConfig> {
        anyhow::ensure!(
            self.evaluation.seeds > 0,
            "experiment `{}` declares no evaluation seeds (`[evaluation] first_seed, seeds`)",
            self.name
        );
        self.first_seed = self.evaluation.first_seed;
        self.seeds = self.evaluation.seeds;
        Ok(self)
    }

    /// The arm named `name`.
    pub fn arm(&self, name: &str) -> anyhow::Result<&Arm> {
        self.arms
            .iter()
            .find(|a| a.name == name)
            .with_context(|| format!("no arm named `{name}`"))
    }

    /// The name an arm's game is given by (a built-in or registered game, or an outside
    /// environment's `grpc://HOST:PORT`).
    pub fn game_ref<'a>(&'a self, arm: &'a Arm) -> &'a str {
        if arm.game.is_empty() {
            &self.game
        } else {
            &arm.game
        }
    }

    /// The game an arm plays, resolved once per process (an outside environment is asked
    /// for its spec once, not by every run and evaluation).
    pub fn game_of(&self, arm: &Arm) -> anyhow::Result<GameDef> {
        static RESOLVED: std::sync::Mutex<BTreeMap<String, GameDef>> =
            std::sync::Mutex::new(BTreeMap::new());
        let name = self.game_ref(arm);
        if let Some(g) = RESOLVED.lock().ok().and_then(|m| m.get(name).cloned()) {
            return Ok(g);
        }
        let g = GameDef::resolve(name).map_err(|e| anyhow::anyhow!("arm `{}`: {e}", arm.name))?;
        if let Ok(mut m) = RESOLVED.lock() {
            m.insert(name.to_string(), g.clone());
        }
        Ok(g)
    }

    /// The environment steps of checkpoint `k` (1-based): evenly spaced, the last at the end,
    /// rounded up to whole vector steps (`envs` at a time).
    pub fn checkpoint_steps(&self, k: usize) -> u64 {
        let n = self.envs.max(1) as u64;
        (self.env_steps * k as u64 / self.checkpoints.max(1) as u64).div_ceil(n) * n
    }

    /// Rejects what cannot run, with the reason.
    pub fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.seeds >= 1, "seeds must be at least 1");
        if let Some(svc) = &self.service {
            anyhow::ensure!(
                svc.workers >= 1 && svc.workers <= self.envs,
                "service.workers ({}) must be between 1 and envs ({})",
                svc.workers,
                self.envs
            );
        }
        anyhow::ensure!(
            self.first_seed.checked_add(self.seeds).is_some()
                && self
                    .evaluation
                    .first_seed
                    .checked_add(self.evaluation.seeds)
                    .is_some(),
            "seed ranges must end below 2^64"
        );
        anyhow::ensure!(self.checkpoints >= 1, "checkpoints must be at least 1");
        anyhow::ensure!(self.envs >= 1, "envs must be at least 1");
        anyhow::ensure!(self.episodes >= 2, "episodes must be at least 2");
        anyhow::ensure!(
            self.env_steps >= self.checkpoints as u64 * self.envs as u64,
            "env_steps ({}) must cover every checkpoint ({} x {} envs)",
            self.env_steps,
            self.checkpoints,
            self.envs
        );
        anyhow::ensure!(
            !self.arms.is_empty(),
            "an experiment needs at least one arm"
        );
        let mut names = BTreeSet::new();
        for a in &self.arms {
            anyhow::ensure!(
                !a.name.is_empty()
                    && a.name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
                "arm name `{}` must be non-empty ASCII letters, digits, `-`, `_` or `.`",
                a.name
            );
            anyhow::ensure!(names.insert(&a.name), "two arms are named `{}`", a.name);
            self.game_of(a)?;
        }
        anyhow::ensure!(
            !self.panels.is_empty(),
            "an experiment needs at least one panel"
        );
        for p in &self.panels {
            anyhow::ensure!(!p.series.is_empty(), "panel `{}` has no series", p.title);
            for s in &p.series {
                let arm = self.arm(&s.arm)?;
                match s.kind {
                    SeriesKind::Pk => {
                        let game = self.game_of(arm)?;
                        match Opponent::parse(&s.vs)? {
                            Opponent::Arm(o) | Opponent::Final(o) => {
                                let other = self.arm(&o)?;
                                anyhow::ensure!(
                                    self.game_of(other)?.name() == game.name(),
                                    "`{}` and `{o}` play different games",
                                    s.arm
                                );
                            }
                            Opponent::Scripted => anyhow::ensure!(
                                game.has_scripted(),
                                "series `{}` vs scripted: {} has no scripted player (an outside \
                                 environment has none; use `random` or another arm)",
                                s.arm,
                                game.name()
                            ),
                            Opponent::Random => {}
                        }
                    }
                    SeriesKind::Bounces | SeriesKind::TrainingReturn => anyhow::ensure!(
                        s.vs.is_empty(),
                        "a `{:?}` series has no opponent (`vs`)",
                        s.kind
                    ),
                }
            }
        }
        Ok(())
    }
}

mod base;
mod panels;

pub use panels::{Opponent, PanelSpec, SeriesKind, SeriesSpec};
#[cfg(test)]
mod tests;
