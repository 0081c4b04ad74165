//! The evaluations: each series at each checkpoint of each seed, PK episodes against its
//! opponent or statistics of the training episodes between checkpoints; appended to
//! `results.csv` as they finish.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use spac_core::PolicySnapshot;
use spac_env::{derive_seed, head_to_head, pk_report};
use spac_model::inference::FastActor;

use super::results::Row;
use super::{Episodes, Experiment, Opponent, SeriesKind, parallel};

/// One evaluation: a series, a seed and a checkpoint.
#[derive(Debug, Clone)]
struct EvalJob {
    panel: usize,
    series: usize,
    seed: u64,
    checkpoint: usize,
}

impl Experiment {
    /// Every evaluation not yet in `results.csv`; returns how many were done.
    pub(super) fn evaluate_all(&self) -> anyhow::Result<usize> {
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
                let load = |arm: &str, k: usize, side: usize| -> anyhow::Result<FastActor> {
                    let p = self.checkpoint_file(arm, job.seed, k, side);
                    let s = PolicySnapshot::load(&p)
                        .with_context(|| format!("cannot load {}", p.display()))?;
                    Ok(FastActor::from_snapshot(&s)?)
                };
                // A player per side: the same policy on both where the sides are mirror
                // images, else each side's own (`ckpt-k-side1`).
                let sides = if game.mirrored() { 1 } else { 2 };
                let opp_seed = derive_seed(job.seed, 0x0bb, job.checkpoint as u64);
                let player = |who: Option<(&str, usize)>,
                              side: usize|
                 -> anyhow::Result<Box<dyn spac_env::Policy>> {
                    Ok(match who {
                        Some((arm, k)) => Box::new(load(arm, k, side)?),
                        None => Box::new(spac_env::RandomPolicy::new(derive_seed(
                            opp_seed,
                            0x51de,
                            side as u64,
                        ))),
                    })
                };
                // Only the sides a player needs: one policy where the sides are mirror images.
                let players =
                    |who: Option<(&str, usize)>| -> anyhow::Result<Vec<Box<dyn spac_env::Policy>>> {
                        (0..sides).map(|side| player(who, side)).collect()
                    };
                let mut a = players(Some((&arm.name, job.checkpoint)))?;
                let mut b: Vec<Box<dyn spac_env::Policy>> = match Opponent::parse(&spec.vs)? {
                    Opponent::Arm(o) => players(Some((&o, job.checkpoint)))?,
                    Opponent::Final(o) => players(Some((&o, cfg.checkpoints)))?,
                    // One random player on the mirrored games (as before), one per side else.
                    Opponent::Random if sides == 1 => {
                        vec![Box::new(spac_env::RandomPolicy::new(opp_seed))]
                    }
                    Opponent::Random => players(None)?,
                    Opponent::Scripted => (0..sides)
                        .map(|_| game.scripted())
                        .collect::<Result<_, _>>()?,
                };
                let mut g = game.make();
                // The same episode seeds for every series of a seed and checkpoint: paired
                // comparisons.
                let pk_seed = derive_seed(job.seed, 0x9c, job.checkpoint as u64);
                let episodes = cfg.episodes_at(job.checkpoint);
                let m = match (&mut a[..], &mut b[..]) {
                    ([a0], [b0]) => head_to_head(&mut *g, &mut **a0, &mut **b0, episodes, pk_seed)?,
                    ([a0, a1], [b0, b1]) => spac_env::head_to_head_sides(
                        &mut *g,
                        [&mut **a0, &mut **a1],
                        [&mut **b0, &mut **b1],
                        episodes,
                        pk_seed,
                    )?,
                    _ => anyhow::bail!("a PK needs one policy per side of each player"),
                };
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
