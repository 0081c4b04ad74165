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

pub mod config;

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::Relaxed};
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use spac_core::{PolicySnapshot, PolicyVersion, tensor_file::write_atomic};
use spac_env::{EpisodeSummary, GameKind, derive_seed, head_to_head, pk_report};
use spac_model::{SelfPlay, SelfPlayConfig, inference::FastActor};

pub use config::{Arm, EXPERIMENTS, ExperimentConfig, Opponent, SeriesKind};

use crate::plot::{Band, Figure, Panel, Series};

/// `spac experiment` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ExperimentArgs {
    /// A preset (`fig3-push`, `fig3-pong`, `fig3-tennis`, `fig3-soccer`, `fig4-tennis`,
    /// `fig4-soccer`, `fig5-pong`, `fig6-soccer`) or a TOML file.
    pub config: String,
    /// Output directory (default `experiments/<name>`, `experiments/<name>-quick` with
    /// `--quick`). An existing one is resumed.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The preset's small variant: fewer seeds, steps and episodes (a few minutes).
    #[arg(long)]
    pub quick: bool,
    /// Parallel training runs and evaluations (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Override the number of seeds.
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Run seeds `S..S+seeds` instead of the preset's tuning seeds (default directory
    /// `experiments/<name>-seed<S>`).
    #[arg(long, value_name = "S", conflicts_with = "evaluation")]
    pub first_seed: Option<u64>,
    /// Run on the preset's declared evaluation seeds (`[evaluation]`, disjoint from the tuning
    /// seeds; default directory `experiments/<name>-eval`).
    #[arg(long)]
    pub evaluation: bool,
    /// Override the environment steps of every training run.
    #[arg(long, value_parser = crate::cli::parse_count, allow_negative_numbers = true)]
    pub env_steps: Option<u64>,
    /// No progress bars.
    #[arg(long)]
    pub no_progress: bool,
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
pub fn run(args: &ExperimentArgs) -> anyhow::Result<Outcome> {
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
    cfg.check()?;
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
    Experiment::open(cfg, dir, jobs, !args.no_progress)?.run()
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

/// One training run: an arm and a seed.
#[derive(Debug, Clone)]
struct RunJob {
    arm: Arm,
    game: GameKind,
    seed: u64,
}

/// What a finished training run recorded (`done.json`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct RunDone {
    env_steps: u64,
    updates: u64,
    episodes: usize,
    replacements: usize,
    wall_s: f64,
    /// The side saved at each checkpoint.
    leaders: Vec<usize>,
}

/// Everything that determines a training run (`run.json`): two experiments whose runs have
/// equal keys share them instead of training twice (Fig. 3 and Fig. 4 train the same arms).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct RunKey {
    game: String,
    algo: spac_model::Algo,
    model: spac_model::AlgoConfig,
    replacement: spac_core::ReplacementConfig,
    envs: usize,
    env_steps: u64,
    checkpoints: usize,
    seed: u64,
    /// Left out when 0, so that the keys of runs made before shaping existed still match.
    #[serde(default, skip_serializing_if = "is_zero")]
    shaping: f32,
}

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}

/// One evaluation: a series, a seed and a checkpoint.
#[derive(Debug, Clone)]
struct EvalJob {
    panel: usize,
    series: usize,
    seed: u64,
    checkpoint: usize,
}

/// One row of `results.csv`.
#[derive(Debug, Clone, PartialEq)]
struct Row {
    panel: usize,
    series: usize,
    seed: u64,
    checkpoint: usize,
    env_steps: u64,
    /// PK episodes, or training episodes in the checkpoint's interval.
    episodes: usize,
    arm_mean: f64,
    arm_ci95: f64,
    vs_mean: f64,
    vs_ci95: f64,
    margin: f64,
    margin_ci95: f64,
    wins: usize,
    draws: usize,
    losses: usize,
    bounces: f64,
}

const RESULTS_HEADER: &str = "panel,series,kind,arm,vs,seed,checkpoint,env_steps,episodes,\
arm_mean,arm_ci95,vs_mean,vs_ci95,margin,margin_ci95,wins,draws,losses,paddle_bounces";

/// `learning.csv`: per stage of a run, the means of what the learner reported.
const LEARNING_HEADER: &str = "env_steps,updates,replacements,critic_loss,actor_loss,q_mean";

const EPISODES_HEADER: &str =
    "env_steps,length,return0,return1,hits0,hits1,scores0,scores1,paddle_bounces";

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

    fn run_key(&self, job: &RunJob) -> RunKey {
        let mut model = self.cfg.model.clone();
        // Threads change speed, not results (the two-thread update is bit-identical).
        model.ddpg.update_threads = 1;
        RunKey {
            game: job.game.name().to_string(),
            algo: job.arm.algo,
            model,
            replacement: self.replacement_of(&job.arm),
            envs: self.cfg.envs,
            env_steps: self.cfg.env_steps,
            checkpoints: self.cfg.checkpoints,
            seed: job.seed,
            shaping: self.cfg.shaping,
        }
    }

    fn replacement_of(&self, arm: &Arm) -> spac_core::ReplacementConfig {
        arm.replacement
            .clone()
            .unwrap_or_else(|| self.cfg.replacement.clone())
    }

    /// Copies a finished run with the same key from a sibling experiment directory
    /// (`<out>/../*/runs/*/seed-<s>/`); true if one was found.
    fn reuse(&self, job: &RunJob, key: &str) -> anyhow::Result<bool> {
        let Some(parent) = self.dir.parent() else {
            return Ok(false);
        };
        let Ok(siblings) = std::fs::read_dir(parent) else {
            return Ok(false);
        };
        let me = std::fs::canonicalize(&self.dir).ok();
        for sib in siblings.flatten() {
            let runs = sib.path().join("runs");
            if std::fs::canonicalize(sib.path()).ok() == me || !runs.is_dir() {
                continue;
            }
            let Ok(arms) = std::fs::read_dir(&runs) else {
                continue;
            };
            for arm in arms.flatten() {
                let src = arm.path().join(format!("seed-{}", job.seed));
                let same = std::fs::read_to_string(src.join("run.json")).is_ok_and(|k| k == key);
                if !same || !src.join("done.json").is_file() {
                    continue;
                }
                let dst = self.run_dir(&job.arm.name, job.seed);
                std::fs::create_dir_all(&dst)
                    .with_context(|| format!("cannot create {}", dst.display()))?;
                let mut names = vec!["run.json".to_string(), "episodes.csv".to_string()];
                names.extend((1..=self.cfg.checkpoints).map(|k| format!("ckpt-{k}.safetensors")));
                for n in &names {
                    let bytes = std::fs::read(src.join(n))
                        .with_context(|| format!("cannot read {}", src.join(n).display()))?;
                    write_atomic(&dst.join(n), &bytes)?;
                }
                // done.json last: the copy counts only once complete.
                let done = std::fs::read(src.join("done.json"))?;
                write_atomic(&dst.join("done.json"), &done)?;
                tracing::info!(arm = %job.arm.name, seed = job.seed, from = %src.display(), "reused an identical training run");
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Trains, evaluates, aggregates and draws.
    pub fn run(&self) -> anyhow::Result<Outcome> {
        let t0 = Instant::now();
        let runs_trained = self.train_all()?;
        let t_train = t0.elapsed().as_secs_f64();
        let evaluations_done = self.evaluate_all()?;
        let t_eval = t0.elapsed().as_secs_f64() - t_train;
        let rows = self.read_results()?;
        let fig = self.figure(&rows)?;
        crate::plot::draw(
            &fig,
            &self.dir.join("figure.png"),
            &self.dir.join("figure.svg"),
        )?;
        write_atomic(&self.dir.join("figure.csv"), figure_csv(&fig).as_bytes())?;
        let summary = self.summary(&rows, runs_trained, t_train, t_eval)?;
        write_atomic(&self.dir.join("summary.md"), summary.as_bytes())?;
        Ok(Outcome {
            dir: self.dir.clone(),
            runs_trained,
            evaluations_done,
            summary,
        })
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

    /// Every (arm, seed) run not yet done; returns how many were trained.
    fn train_all(&self) -> anyhow::Result<usize> {
        let mut todo = Vec::new();
        for seed in self.cfg.seed_range() {
            for arm in &self.cfg.arms {
                if !self.run_dir(&arm.name, seed).join("done.json").is_file() {
                    todo.push(RunJob {
                        arm: arm.clone(),
                        game: self.cfg.game_of(arm)?,
                        seed,
                    });
                }
            }
        }
        let mut fresh = Vec::new();
        for job in todo {
            let key = serde_json::to_string_pretty(&self.run_key(&job))?;
            if !self.reuse(&job, &key)? {
                fresh.push(job);
            }
        }
        let todo = fresh;
        if todo.is_empty() {
            return Ok(0);
        }
        let bar = self.bar(todo.len() as u64 * self.cfg.env_steps, "training");
        // Runs in parallel each take one core: the DDPG update's helper thread would compete.
        let threads = if self.jobs > 1 { 1 } else { 2 };
        parallel(&todo, self.jobs, |job| self.train(job, threads, &bar))?;
        bar.finish_and_clear();
        Ok(todo.len())
    }

    fn train(&self, job: &RunJob, update_threads: usize, bar: &ProgressBar) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let cfg = &self.cfg;
        let dir = self.run_dir(&job.arm.name, job.seed);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let spec = job.game.spec();
        let mut model = cfg.model.clone();
        model.ddpg.update_threads = update_threads;
        let mut trainer = spac_model::new_trainer(job.arm.algo, &spec, &model, job.seed)
            .with_context(|| format!("arm `{}`", job.arm.name))?;
        let key = serde_json::to_string_pretty(&self.run_key(job))?;
        write_atomic(&dir.join("run.json"), key.as_bytes())?;
        let replacement = self.replacement_of(&job.arm);
        let recent_n = replacement.window.max(20);
        let sp_cfg = SelfPlayConfig {
            envs: cfg.envs,
            env_steps: cfg.env_steps,
            replacement,
            seed: derive_seed(job.seed, 0xe4a, 0),
            shaping: self.cfg.shaping,
        };
        let mut sp = SelfPlay::new(job.game, &spec, &sp_cfg)?;
        let mut episodes = String::from(EPISODES_HEADER);
        episodes.push('\n');
        let mut learning = String::from(LEARNING_HEADER);
        learning.push('\n');
        let (mut last_sums, mut last_calls) = ([0.0f64; 3], 0u64);
        let mut recent: std::collections::VecDeque<[f32; 2]> = Default::default();
        let mut leaders = Vec::with_capacity(cfg.checkpoints);
        // Small stages keep the progress bar moving; stages don't change the run. Episodes are
        // stamped with the step count at the end of the stage they finished in.
        let stage = (cfg.env_steps / 200).max(cfg.envs as u64);
        for k in 1..=cfg.checkpoints {
            let target = cfg.checkpoint_steps(k);
            while sp.env_steps() < target {
                let (before, seen) = (sp.env_steps(), sp.report().episodes.len());
                sp.advance(trainer.learner(), (before + stage).min(target), |_| {})?;
                let now = sp.env_steps();
                for e in &sp.report().episodes[seen..] {
                    let _ = writeln!(episodes, "{}", episode_line(now, e));
                    recent.push_back(e.returns);
                    if recent.len() > recent_n {
                        recent.pop_front();
                    }
                }
                let r = sp.report();
                let calls = r.learn_calls - last_calls;
                if calls > 0 {
                    let m = |i: usize| (r.learn_sums[i] - last_sums[i]) / calls as f64;
                    let _ = writeln!(
                        learning,
                        "{now},{},{},{},{},{}",
                        r.updates,
                        r.replacements.len(),
                        m(0),
                        m(1),
                        m(2)
                    );
                    (last_sums, last_calls) = (r.learn_sums, r.learn_calls);
                }
                bar.inc(now.min(cfg.env_steps) - before.min(cfg.env_steps));
            }
            // The side ahead over the recent training episodes represents the arm (after a
            // replacement both are the same policy).
            let lead = recent.iter().map(|r| (r[1] - r[0]) as f64).sum::<f64>();
            let leader = usize::from(lead > 0.0);
            leaders.push(leader);
            let snap = trainer.snapshot(spac_core::Side::BOTH[leader], PolicyVersion(k as u64))?;
            snap.save(&dir.join(format!("ckpt-{k}.safetensors")))?;
        }
        write_atomic(&dir.join("episodes.csv"), episodes.as_bytes())?;
        write_atomic(&dir.join("learning.csv"), learning.as_bytes())?;
        let r = sp.report();
        let done = RunDone {
            env_steps: r.env_steps,
            updates: r.updates,
            episodes: r.episodes.len(),
            replacements: r.replacements.len(),
            wall_s: t0.elapsed().as_secs_f64(),
            leaders,
        };
        write_atomic(&dir.join("done.json"), &serde_json::to_vec_pretty(&done)?)?;
        bar.set_message(format!("{} seed {} done", job.arm.name, job.seed));
        Ok(())
    }

    /// Every evaluation not yet in `results.csv`; returns how many were done.
    fn evaluate_all(&self) -> anyhow::Result<usize> {
        let rows = self.read_results()?;
        let have: BTreeSet<(usize, usize, u64, usize)> = rows
            .iter()
            .map(|r| (r.panel, r.series, r.seed, r.checkpoint))
            .collect();
        let mut todo = Vec::new();
        for (p, panel) in self.cfg.panels.iter().enumerate() {
            for s in 0..panel.series.len() {
                for seed in self.cfg.seed_range() {
                    for k in 1..=self.cfg.checkpoints {
                        if !have.contains(&(p, s, seed, k)) {
                            todo.push(EvalJob {
                                panel: p,
                                series: s,
                                seed,
                                checkpoint: k,
                            });
                        }
                    }
                }
            }
        }
        if todo.is_empty() {
            return Ok(0);
        }
        // Rewritten first without what could not be read (a torn last line), then appended to
        // as evaluations finish.
        let path = self.dir.join("results.csv");
        self.write_results(rows)?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        let out = Mutex::new(file);
        let bar = self.bar(todo.len() as u64, "evaluating");
        parallel(&todo, self.jobs, |job| {
            let row = self.evaluate(job)?;
            append_line(&out, &self.row_line(&row), &path)?;
            bar.inc(1);
            Ok(())
        })?;
        bar.finish_and_clear();
        // Sorted, so the file doesn't depend on which job finished first.
        self.write_results(self.read_results()?)?;
        Ok(todo.len())
    }

    fn write_results(&self, mut rows: Vec<Row>) -> anyhow::Result<()> {
        rows.sort_by_key(|r| (r.panel, r.series, r.seed, r.checkpoint));
        let mut text = String::from(RESULTS_HEADER);
        text.push('\n');
        for r in &rows {
            text += &self.row_line(r);
            text.push('\n');
        }
        Ok(write_atomic(
            &self.dir.join("results.csv"),
            text.as_bytes(),
        )?)
    }

    fn evaluate(&self, job: &EvalJob) -> anyhow::Result<Row> {
        let cfg = &self.cfg;
        let spec = &cfg.panels[job.panel].series[job.series];
        let arm = cfg.arm(&spec.arm)?;
        let game = cfg.game_of(arm)?;
        let env_steps = cfg.checkpoint_steps(job.checkpoint);
        let mut row = Row {
            panel: job.panel,
            series: job.series,
            seed: job.seed,
            checkpoint: job.checkpoint,
            env_steps,
            episodes: 0,
            arm_mean: f64::NAN,
            arm_ci95: f64::NAN,
            vs_mean: f64::NAN,
            vs_ci95: f64::NAN,
            margin: f64::NAN,
            margin_ci95: f64::NAN,
            wins: 0,
            draws: 0,
            losses: 0,
            bounces: f64::NAN,
        };
        match spec.kind {
            SeriesKind::Pk => {
                let load = |arm: &str, k: usize| -> anyhow::Result<FastActor> {
                    let p = self
                        .run_dir(arm, job.seed)
                        .join(format!("ckpt-{k}.safetensors"));
                    let s = PolicySnapshot::load(&p)
                        .with_context(|| format!("cannot load {}", p.display()))?;
                    Ok(FastActor::from_snapshot(&s)?)
                };
                let mut a = load(&arm.name, job.checkpoint)?;
                let opp_seed = derive_seed(job.seed, 0x0bb, job.checkpoint as u64);
                let mut b: Box<dyn spac_env::Policy> = match Opponent::parse(&spec.vs)? {
                    Opponent::Arm(o) => Box::new(load(&o, job.checkpoint)?),
                    Opponent::Final(o) => Box::new(load(&o, cfg.checkpoints)?),
                    Opponent::Random => Box::new(spac_env::RandomPolicy::new(opp_seed)),
                    Opponent::Scripted => game.scripted(),
                };
                let mut g = game.make();
                // The same episode seeds for every series of a seed and checkpoint: paired
                // comparisons.
                let pk_seed = derive_seed(job.seed, 0x9c, job.checkpoint as u64);
                let m = head_to_head(&mut *g, &mut a, &mut *b, cfg.episodes, pk_seed)?;
                let r = pk_report(&m, cfg.draw_margin);
                row.episodes = r.a.episodes;
                row.arm_mean = r.a.mean;
                row.arm_ci95 = r.a.ci95;
                row.vs_mean = r.b.mean;
                row.vs_ci95 = r.b.ci95;
                row.margin = r.margin;
                row.margin_ci95 = r.margin_ci95;
                row.wins = r.a.wins;
                row.draws = r.a.draws;
                row.losses = r.a.losses;
                row.bounces = r.paddle_bounces;
            }
            SeriesKind::Bounces | SeriesKind::TrainingReturn => {
                let lo = if job.checkpoint == 1 {
                    0
                } else {
                    cfg.checkpoint_steps(job.checkpoint - 1)
                };
                let eps = self.episodes_of(&arm.name, job.seed)?;
                let (bounces, returns): (Vec<f64>, Vec<f64>) = eps
                    .iter()
                    .filter(|e| e.0 > lo && e.0 <= env_steps)
                    .map(|e| (e.2, e.1))
                    .unzip();
                row.episodes = bounces.len();
                let (bm, bci) = spac_env::pk::mean_ci95(&bounces);
                let (rm, rci) = spac_env::pk::mean_ci95(&returns);
                row.bounces = bm;
                (row.arm_mean, row.arm_ci95) = match spec.kind {
                    SeriesKind::Bounces => (bm, bci),
                    _ => (rm, rci),
                };
            }
        }
        Ok(row)
    }

    /// A run's training episodes (`episodes.csv`), read on first use.
    fn episodes_of(&self, arm: &str, seed: u64) -> anyhow::Result<Arc<Episodes>> {
        let path = self.run_dir(arm, seed).join("episodes.csv");
        let mut cache = self
            .episodes
            .lock()
            .map_err(|_| anyhow::anyhow!("episode cache poisoned"))?;
        if let Some(e) = cache.get(&path) {
            return Ok(e.clone());
        }
        let eps = Arc::new(read_episodes(&path)?);
        cache.insert(path, eps.clone());
        Ok(eps)
    }

    fn row_line(&self, r: &Row) -> String {
        let s = &self.cfg.panels[r.panel].series[r.series];
        let kind = match s.kind {
            SeriesKind::Pk => "pk",
            SeriesKind::Bounces => "bounces",
            SeriesKind::TrainingReturn => "training-return",
        };
        format!(
            "{},{},{kind},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.panel,
            r.series,
            s.arm,
            s.vs,
            r.seed,
            r.checkpoint,
            r.env_steps,
            r.episodes,
            r.arm_mean,
            r.arm_ci95,
            r.vs_mean,
            r.vs_ci95,
            r.margin,
            r.margin_ci95,
            r.wins,
            r.draws,
            r.losses,
            r.bounces
        )
    }

    /// The rows of `results.csv` that belong to this experiment (a torn last line from an
    /// interrupted run is skipped: its evaluation is redone).
    fn read_results(&self) -> anyhow::Result<Vec<Row>> {
        let path = self.dir.join("results.csv");
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        };
        let mut rows = Vec::new();
        let mut seen = BTreeSet::new();
        for line in text.lines().skip(1) {
            let Some(r) = parse_row(line) else {
                tracing::warn!(%line, "skipping an unreadable results.csv line");
                continue;
            };
            let known = self
                .cfg
                .panels
                .get(r.panel)
                .is_some_and(|p| r.series < p.series.len())
                && self.cfg.seed_range().contains(&r.seed)
                && (1..=self.cfg.checkpoints).contains(&r.checkpoint);
            if known && seen.insert((r.panel, r.series, r.seed, r.checkpoint)) {
                rows.push(r);
            }
        }
        Ok(rows)
    }

    /// Means and 95% bands across seeds, per line and checkpoint.
    fn figure(&self, rows: &[Row]) -> anyhow::Result<Figure> {
        let mut panels = Vec::new();
        for (p, spec) in self.cfg.panels.iter().enumerate() {
            let mut series = Vec::new();
            for (i, s) in spec.series.iter().enumerate() {
                let mine: Vec<&Row> = rows
                    .iter()
                    .filter(|r| r.panel == p && r.series == i)
                    .collect();
                let line = |f: &dyn Fn(&Row) -> f64| -> Vec<Band> {
                    (1..=self.cfg.checkpoints)
                        .map(|k| {
                            let v: Vec<f64> = mine
                                .iter()
                                .filter(|r| r.checkpoint == k)
                                .map(|r| f(r))
                                .filter(|v| v.is_finite())
                                .collect();
                            Band::of(self.cfg.checkpoint_steps(k) as f64, &v)
                        })
                        .collect()
                };
                match s.kind {
                    SeriesKind::Pk => {
                        let opp = Opponent::parse(&s.vs)?;
                        series.push(Series {
                            name: format!("{} (vs {})", s.arm, opp.label()),
                            points: line(&|r| r.arm_mean),
                        });
                        if s.opponent_line {
                            series.push(Series {
                                name: format!("{} (vs {})", opp.label(), s.arm),
                                points: line(&|r| r.vs_mean),
                            });
                        }
                    }
                    SeriesKind::Bounces | SeriesKind::TrainingReturn => series.push(Series {
                        name: s.arm.clone(),
                        points: line(&|r| r.arm_mean),
                    }),
                }
            }
            let y_label = if !spec.y_label.is_empty() {
                spec.y_label.clone()
            } else {
                match spec.series[0].kind {
                    SeriesKind::Pk => "mean PK episode return".into(),
                    SeriesKind::Bounces => "paddle bounces per training episode".into(),
                    SeriesKind::TrainingReturn => "training episode return (side 0)".into(),
                }
            };
            panels.push(Panel {
                title: spec.title.clone(),
                x_label: "environment steps of self-play training".into(),
                y_label,
                hline: None,
                series,
            });
        }
        Ok(Figure {
            title: format!(
                "{} (seeds {}..{}, mean and 95% band)",
                if self.cfg.title.is_empty() {
                    &self.cfg.name
                } else {
                    &self.cfg.title
                },
                self.cfg.seed_range().start,
                self.cfg.seed_range().end
            ),
            panels,
        })
    }

    /// The final-checkpoint table, and how long it took.
    fn summary(
        &self,
        rows: &[Row],
        runs_trained: usize,
        t_train: f64,
        t_eval: f64,
    ) -> anyhow::Result<String> {
        let cfg = &self.cfg;
        let mut out = format!("# {}\n\n", cfg.name);
        if !cfg.title.is_empty() {
            out += &format!("{}\n\n", cfg.title);
        }
        if !cfg.claim.is_empty() {
            out += &format!("Paper's claim: {}\n\n", cfg.claim);
        }
        let seeds = cfg.seed_range();
        let eval = cfg.evaluation.range();
        let which = if !seeds.is_empty() && eval.start <= seeds.start && seeds.end <= eval.end {
            "evaluation seeds"
        } else if cfg.tuning().overlaps(&cfg.evaluation) {
            "**partly the evaluation seeds**"
        } else {
            "not the preset's evaluation seeds: a tuning or exploratory result"
        };
        out += &format!(
            "Seeds {}..{} ({which}) x {} env steps per run, {} checkpoints, {} PK episodes each. \
             Final checkpoint, mean ± 95% CI across seeds; for a PK series the arm − opponent \
             margins are paired by seed, with exact two-sided p-values of Wilcoxon's signed-rank \
             test and the sign test:\n\n",
            seeds.start, seeds.end, cfg.env_steps, cfg.checkpoints, cfg.episodes
        );
        out += "| panel | series | arm | opponent | arm − opponent | seeds arm ahead | Wilcoxon p | sign p | mean over checkpoints |\n|---|---|---|---|---|---|---|---|---|\n";
        let pm = |v: &[f64]| {
            let (m, ci) = spac_env::pk::mean_ci95(v);
            if v.len() > 1 {
                format!("{m:.3} ± {ci:.3}")
            } else {
                format!("{m:.3}")
            }
        };
        for (p, spec) in cfg.panels.iter().enumerate() {
            for (i, s) in spec.series.iter().enumerate() {
                let at = |k: usize| -> Vec<&Row> {
                    rows.iter()
                        .filter(|r| r.panel == p && r.series == i && r.checkpoint == k)
                        .collect()
                };
                let fin = at(cfg.checkpoints);
                let arm: Vec<f64> = fin.iter().map(|r| r.arm_mean).collect();
                // Per seed, the mean over all checkpoints (the area under the curve).
                let per_seed = |f: &dyn Fn(&Row) -> f64| -> Vec<f64> {
                    cfg.seed_range()
                        .filter_map(|seed| {
                            let v: Vec<f64> = rows
                                .iter()
                                .filter(|r| r.panel == p && r.series == i && r.seed == seed)
                                .map(f)
                                .collect();
                            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                        })
                        .collect()
                };
                match s.kind {
                    SeriesKind::Pk => {
                        let vs: Vec<f64> = fin.iter().map(|r| r.vs_mean).collect();
                        let margin: Vec<f64> = fin.iter().map(|r| r.margin).collect();
                        let paired = spac_env::Paired::of(&margin);
                        out += &format!(
                            "| {} | {} vs {} | {} | {} | {}{} | {}/{} | {:.3} | {:.3} | {} |\n",
                            spec.title,
                            s.arm,
                            s.vs,
                            pm(&arm),
                            pm(&vs),
                            pm(&margin),
                            if paired.significantly_positive() {
                                " (CI > 0)"
                            } else if paired.mean + paired.ci95 < 0.0 {
                                " (CI < 0)"
                            } else {
                                ""
                            },
                            paired.ahead,
                            paired.n,
                            paired.wilcoxon_p,
                            paired.sign_p,
                            pm(&per_seed(&|r| r.margin))
                        );
                    }
                    SeriesKind::Bounces | SeriesKind::TrainingReturn => {
                        out += &format!(
                            "| {} | {} ({}) | {} | | | | | | {} |\n",
                            spec.title,
                            s.arm,
                            if s.kind == SeriesKind::Bounces {
                                "paddle bounces"
                            } else {
                                "training return"
                            },
                            pm(&arm),
                            pm(&per_seed(&|r| r.arm_mean))
                        );
                    }
                }
            }
        }
        // Training time: every run's own wall clock (summed), whenever it ran.
        let mut train_s = 0.0;
        for seed in cfg.seed_range() {
            for arm in &cfg.arms {
                let p = self.run_dir(&arm.name, seed).join("done.json");
                if let Ok(text) = std::fs::read_to_string(&p)
                    && let Ok(d) = serde_json::from_str::<RunDone>(&text)
                {
                    train_s += d.wall_s;
                }
            }
        }
        out += &format!(
            "\nThis invocation: {runs_trained} training runs in {t_train:.0} s, evaluations in \
             {t_eval:.0} s, {} parallel jobs. All runs: {train_s:.0} s of training (one core each).\n",
            self.jobs
        );
        Ok(out)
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

fn append_line(out: &Mutex<std::fs::File>, line: &str, path: &Path) -> anyhow::Result<()> {
    use std::io::Write;
    let mut f = out
        .lock()
        .map_err(|_| anyhow::anyhow!("results writer poisoned"))?;
    writeln!(f, "{line}")
        .and_then(|()| f.flush())
        .with_context(|| format!("cannot write {}", path.display()))
}

fn episode_line(env_steps: u64, e: &EpisodeSummary) -> String {
    format!(
        "{env_steps},{},{},{},{},{},{},{},{}",
        e.length,
        e.returns[0],
        e.returns[1],
        e.events.hits[0],
        e.events.hits[1],
        e.events.scores[0],
        e.events.scores[1],
        e.events.paddle_bounces()
    )
}

/// `(env_steps, return of side 0, paddle bounces)` of every training episode.
fn read_episodes(path: &Path) -> anyhow::Result<Episodes> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let parsed = (|| -> Option<(u64, f64, f64)> {
            Some((
                f.first()?.parse().ok()?,
                f.get(2)?.parse().ok()?,
                f.get(8)?.parse().ok()?,
            ))
        })();
        out.push(parsed.with_context(|| format!("{}:{}: unreadable line", path.display(), i + 1))?);
    }
    Ok(out)
}

fn parse_row(line: &str) -> Option<Row> {
    let f: Vec<&str> = line.split(',').collect();
    if f.len() != RESULTS_HEADER.split(',').count() {
        return None;
    }
    let u = |i: usize| f[i].parse::<usize>().ok();
    let x = |i: usize| f[i].parse::<f64>().ok();
    Some(Row {
        panel: u(0)?,
        series: u(1)?,
        seed: f[5].parse().ok()?,
        checkpoint: u(6)?,
        env_steps: f[7].parse().ok()?,
        episodes: u(8)?,
        arm_mean: x(9)?,
        arm_ci95: x(10)?,
        vs_mean: x(11)?,
        vs_ci95: x(12)?,
        margin: x(13)?,
        margin_ci95: x(14)?,
        wins: u(15)?,
        draws: u(16)?,
        losses: u(17)?,
        bounces: x(18)?,
    })
}

/// `figure.csv`: one row per line and checkpoint.
fn figure_csv(fig: &Figure) -> String {
    let mut out = String::from("panel,line,env_steps,mean,lo,hi,seeds\n");
    for p in &fig.panels {
        for s in &p.series {
            for b in &s.points {
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{}",
                    csv_field(&p.title),
                    csv_field(&s.name),
                    b.x,
                    b.mean,
                    b.lo,
                    b.hi,
                    b.n
                );
            }
        }
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
