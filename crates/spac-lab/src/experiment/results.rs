//! `results.csv`: one row per (series, seed, checkpoint), written sorted and read back
//! tolerantly (a torn last line from an interrupted run is skipped and its evaluation redone).

use std::collections::BTreeSet;

use anyhow::Context;
use spac_core::tensor_file::write_atomic;

use super::{Experiment, SeriesKind};

/// One row of `results.csv`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Row {
    pub(super) panel: usize,
    pub(super) series: usize,
    pub(super) seed: u64,
    pub(super) checkpoint: usize,
    pub(super) env_steps: u64,
    /// PK episodes, or training episodes in the checkpoint's interval.
    pub(super) episodes: usize,
    pub(super) arm_mean: f64,
    pub(super) arm_ci95: f64,
    pub(super) vs_mean: f64,
    pub(super) vs_ci95: f64,
    pub(super) margin: f64,
    pub(super) margin_ci95: f64,
    pub(super) wins: usize,
    pub(super) draws: usize,
    pub(super) losses: usize,
    pub(super) bounces: f64,
}

pub(super) const RESULTS_HEADER: &str = "panel,series,kind,arm,vs,seed,checkpoint,env_steps,episodes,\
arm_mean,arm_ci95,vs_mean,vs_ci95,margin,margin_ci95,wins,draws,losses,paddle_bounces";

impl Experiment {
    pub(super) fn write_results(&self, mut rows: Vec<Row>) -> anyhow::Result<()> {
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

    pub(super) fn row_line(&self, r: &Row) -> String {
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
    pub(super) fn read_results(&self) -> anyhow::Result<Vec<Row>> {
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
}

pub(super) fn parse_row(line: &str) -> Option<Row> {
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
