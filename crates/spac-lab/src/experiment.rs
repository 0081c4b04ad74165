//! `spac experiment CONFIG`: one of the paper's figures, end to end.
//!
//! An experiment ([`ExperimentConfig`], presets in `deploy/configs/paper/fig*.toml`) trains each
//! of its arms once per seed with the local self-play loop ([`spac_model::SelfPlay`]: the same
//! learners, replacement rule and games as the service, on one thread and deterministic per
//! seed), saving the leading side's policy at evenly spaced checkpoints. It then evaluates each
//! series at every checkpoint (PK episodes, or statistics of the training episodes), and
//! aggregates across seeds: mean and Student-t 95% band per checkpoint.
//!
//! Output directory (`experiments/<name>/`, `-quick` appended under `--quick`):
//! ```text
//! experiment.toml            the resolved configuration (a resume must match it)
//! runs/<arm>/seed-<s>/       ckpt-<k>.safetensors, episodes.csv, learning.csv, done.json
//! results.csv                one row per (series, seed, checkpoint): the raw evaluations
//! figure.csv                 one row per (line, checkpoint): mean, 95% band, seeds
//! summary.md                 the final-checkpoint table and the wall-clock time
//! figure.png, figure.svg     the figure
//! ```
//! Runs and evaluations already on disk are not redone, so an interrupted experiment resumes
//! where it stopped (a training run interrupted midway restarts from its beginning).
//!
//! With [`ExperimentConfig::service`] (`spac experiment --service`) every run is trained by the
//! service itself instead: a league, a learner and workers in this process over loopback gRPC
//! (`served`; each run directory then also holds the league's `league.db`). Its runs are not
//! bit-reproducible (the workers act with whichever policy version has reached them).
//!
//! # Layout
//! - [`config`]: [`ExperimentConfig`], one figure as TOML;
//! - `training`: the training runs (`runs/<arm>/seed-<s>/`, reused across experiments);
//! - `served`: a training run trained through the service (`--service`);
//! - `evaluation`: PK episodes or training-episode statistics at every checkpoint;
//! - `results`: `results.csv`, one row per evaluation;
//! - `report`: the figure, `figure.csv` and `summary.md`.

pub mod config;
mod evaluation;
mod report;
mod results;
mod served;
mod training;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::Relaxed};
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use spac_core::tensor_file::write_atomic;

pub use config::{Arm, ExperimentConfig, Opponent, SeriesKind, ServiceOptions};
pub use training::TRAINING_CODE;

use report::figure_csv;

/// What to run: a configuration and the overrides of `spac experiment`'s flags.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// A preset name or a TOML file.
    pub config: String,
    /// Output directory (default `experiments/<name>`, with `-eval`, `-seed<S>` and `-quick`
    /// appended as those options ask). An existing one is resumed.
    pub out: Option<PathBuf>,
    /// The preset's small variant ([`ExperimentConfig::quick`]).
    pub quick: bool,
    /// Parallel training runs and evaluations (default: the machine's cores).
    pub jobs: Option<usize>,
    /// Override the number of seeds.
    pub seeds: Option<u64>,
    /// Run seeds `S..S+seeds` instead of the preset's tuning seeds.
    pub first_seed: Option<u64>,
    /// Run on the preset's declared evaluation seeds.
    pub evaluation: bool,
    /// Override the environment steps of every training run.
    pub env_steps: Option<u64>,
    /// Draw progress bars.
    pub progress: bool,
    /// Train through the service with this many workers (`--service`, see
    /// [`ServiceOptions`]) instead of the local loop.
    pub service: Option<usize>,
    /// Play every arm on this game instead of the preset's (a game name, or an outside
    /// environment's `grpc://HOST:PORT`).
    pub game: Option<String>,
    /// `config` names an experiment directory: write its figure and summary again from its
    /// `experiment.toml` and `results.csv`, training and evaluating nothing ([`redraw`]).
    pub redraw: bool,
}

/// What an experiment wrote.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The output directory.
    pub dir: PathBuf,
    /// Training runs done by this invocation (the others were on disk).
    pub runs_trained: usize,
    /// Evaluations done by this invocation.
    pub evaluations_done: usize,
    /// The summary table (also in `summary.md`).
    pub summary: String,
}

/// Runs (or resumes) the experiment.
pub fn run(args: &Options) -> anyhow::Result<Outcome> {
    if args.redraw {
        return redraw(std::path::Path::new(&args.config));
    }
    let mut cfg = ExperimentConfig::load(&args.config)?;
    let quick = args.quick;
    if quick {
        cfg = cfg.quick();
    }
    let mut suffix = String::new();
    if args.evaluation {
        cfg = cfg.on_evaluation_seeds()?;
        suffix += "-eval";
    }
    if let Some(s) = args.first_seed {
        cfg.first_seed = s;
        suffix += &format!("-seed{s}");
    }
    if let Some(s) = args.seeds {
        cfg.seeds = s;
    }
    if let Some(n) = args.env_steps {
        cfg.env_steps = n;
    }
    if let Some(workers) = args.service {
        cfg.service = Some(ServiceOptions { workers });
    }
    if let Some(g) = &args.game {
        let def = spac_env::GameDef::resolve(g).map_err(|e| anyhow::anyhow!("--env {g}: {e}"))?;
        cfg.game = g.clone();
        for a in &mut cfg.arms {
            a.game.clear();
        }
        suffix += &format!("-{}", path_safe(def.name()));
    }
    cfg.check()?;
    if cfg.service.is_some() {
        suffix += "-service";
    }
    if quick {
        suffix += "-quick";
    }
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("experiments").join(format!("{}{suffix}", cfg.name)));
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    Experiment::open(cfg, dir, jobs, args.progress)?.run()
}

/// The figure and summary of the experiment in `dir` written again from what it holds
/// (`experiment.toml`, `results.csv`): a directory whose runs are gone (as committed under
/// `docs/results/`) gets the current report (e.g. its rows' minimum detectable effects). The
/// previous summary's account of its time is kept.
pub fn redraw(dir: &std::path::Path) -> anyhow::Result<Outcome> {
    let path = dir.join("experiment.toml");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "cannot read {}: --redraw takes an experiment's output directory",
            path.display()
        )
    })?;
    let cfg: ExperimentConfig = toml::from_str(&text)
        .with_context(|| format!("{} is not an experiment config", path.display()))?;
    cfg.check()
        .with_context(|| format!("{} is not a valid experiment", path.display()))?;
    anyhow::ensure!(
        dir.join("results.csv").is_file(),
        "{} has no results.csv: nothing to redraw",
        dir.display()
    );
    let ex = Experiment {
        cfg,
        dir: dir.to_path_buf(),
        jobs: 1,
        progress: false,
        episodes: Mutex::default(),
    };
    let rows = ex.read_results()?;
    anyhow::ensure!(
        !rows.is_empty(),
        "{}: results.csv holds no rows",
        dir.display()
    );
    let old = std::fs::read_to_string(dir.join("summary.md")).unwrap_or_default();
    let summary = ex.report(&rows, Some(&old), 0, 0.0, 0.0)?;
    Ok(Outcome {
        dir: dir.to_path_buf(),
        runs_trained: 0,
        evaluations_done: 0,
        summary,
    })
}

/// `s` with every character but ASCII letters, digits, `-`, `_` and `.` replaced by `_` (a
/// directory or run name).
pub(crate) fn path_safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// An experiment bound to its output directory.
pub struct Experiment {
    cfg: ExperimentConfig,
    dir: PathBuf,
    jobs: usize,
    progress: bool,
    /// Training episodes per run, read once for all the checkpoints that bin them.
    episodes: Mutex<BTreeMap<PathBuf, Arc<Episodes>>>,
}

/// `(env_steps, return of side 0, paddle bounces)` of a run's training episodes.
type Episodes = Vec<(u64, f64, f64)>;

impl Experiment {
    /// Binds `cfg` to `dir`, creating it, or checking that an existing one holds the same
    /// experiment.
    pub fn open(
        cfg: ExperimentConfig,
        dir: PathBuf,
        jobs: usize,
        progress: bool,
    ) -> anyhow::Result<Experiment> {
        cfg.check()?;
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let resolved = toml::to_string(&cfg).context("cannot serialise the configuration")?;
        let path = dir.join("experiment.toml");
        match std::fs::read_to_string(&path) {
            Ok(old) => {
                let old: ExperimentConfig = toml::from_str(&old)
                    .with_context(|| format!("{} is not an experiment config", path.display()))?;
                // Texts and the `--quick` settings don't change what is on disk.
                let old = ExperimentConfig {
                    title: cfg.title.clone(),
                    claim: cfg.claim.clone(),
                    quick: cfg.quick.clone(),
                    ..old
                };
                anyhow::ensure!(
                    old == cfg,
                    "{} holds a different experiment (another preset, `--quick` or overrides); \
                     choose another --out or delete it",
                    dir.display()
                );
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                write_atomic(&path, resolved.as_bytes())?;
            }
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        }
        Ok(Experiment {
            cfg,
            dir,
            jobs,
            progress,
            episodes: Mutex::default(),
        })
    }

    fn run_dir(&self, arm: &str, seed: u64) -> PathBuf {
        self.dir.join("runs").join(arm).join(format!("seed-{seed}"))
    }

    /// Trains, evaluates, aggregates and draws.
    pub fn run(&self) -> anyhow::Result<Outcome> {
        let t0 = Instant::now();
        let runs_trained = self.train_all()?;
        let t_train = t0.elapsed().as_secs_f64();
        let evaluations_done = self.evaluate_all()?;
        let t_eval = t0.elapsed().as_secs_f64() - t_train;
        let rows = self.read_results()?;
        let summary = self.report(&rows, None, runs_trained, t_train, t_eval)?;
        Ok(Outcome {
            dir: self.dir.clone(),
            runs_trained,
            evaluations_done,
            summary,
        })
    }

    /// Draws the figure and writes `figure.csv` and `summary.md`; returns the summary. With
    /// `previous` (a redraw), that summary's account of time replaces this invocation's.
    fn report(
        &self,
        rows: &[results::Row],
        previous: Option<&str>,
        runs_trained: usize,
        t_train: f64,
        t_eval: f64,
    ) -> anyhow::Result<String> {
        let fig = self.figure(rows)?;
        crate::plot::draw(
            &fig,
            &self.dir.join("figure.png"),
            &self.dir.join("figure.svg"),
        )?;
        write_atomic(&self.dir.join("figure.csv"), figure_csv(&fig).as_bytes())?;
        let mut summary = self.summary(rows, runs_trained, t_train, t_eval)?;
        if let Some(old) = previous {
            const TIME: &str = "\nThis invocation: ";
            if let (Some(i), Some(j)) = (summary.find(TIME), old.find(TIME)) {
                summary.truncate(i);
                summary += &old[j..];
            }
        }
        write_atomic(&self.dir.join("summary.md"), summary.as_bytes())?;
        Ok(summary)
    }

    fn bar(&self, len: u64, what: &str) -> ProgressBar {
        let bar = if self.progress {
            ProgressBar::new(len)
        } else {
            ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden())
        };
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{what:<10} [{{elapsed_precise}}] {{bar:40}} {{human_pos}}/{{human_len}} ({{eta}} left) {{msg}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar
    }
}

/// Runs `f` on every item with `jobs` threads; the first error stops the others picking new
/// items and is returned (what finished is kept).
fn parallel<T: Sync>(
    items: &[T],
    jobs: usize,
    f: impl Fn(&T) -> anyhow::Result<()> + Sync,
) -> anyhow::Result<()> {
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let first_err = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..jobs.min(items.len()) {
            s.spawn(|| {
                while !failed.load(Relaxed) {
                    let i = next.fetch_add(1, Relaxed);
                    let Some(item) = items.get(i) else { break };
                    if let Err(e) = f(item) {
                        failed.store(true, Relaxed);
                        if let Ok(mut g) = first_err.lock() {
                            g.get_or_insert(e);
                        }
                    }
                }
            });
        }
    });
    match first_err.into_inner() {
        Ok(Some(e)) => Err(e),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests;
