//! What an experiment reports: the figure (means and 95% bands across seeds), `figure.csv`
//! and the final-checkpoint table of `summary.md`.

use std::collections::BTreeSet;
use std::fmt::Write as _;

use crate::plot::{Band, Figure, Panel, Series};

use super::results::Row;
use super::training::RunDone;
use super::{Experiment, Opponent, SeriesKind};

impl Experiment {
    /// Means and 95% bands across seeds, per line and checkpoint.
    pub(super) fn figure(&self, rows: &[Row]) -> anyhow::Result<Figure> {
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
    pub(super) fn summary(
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
        // What was played, read from the rows (a directory evaluated before `final_episodes`
        // existed played `episodes` at its final checkpoint too).
        let played = |fin: bool| -> String {
            let n: BTreeSet<usize> = rows
                .iter()
                .filter(|r| (r.checkpoint == cfg.checkpoints) == fin && r.episodes > 0)
                .filter(|r| cfg.panels[r.panel].series[r.series].kind == SeriesKind::Pk)
                .map(|r| r.episodes)
                .collect();
            let v: Vec<String> = n.iter().map(|e| e.to_string()).collect();
            if v.is_empty() {
                "no".into()
            } else {
                v.join("/")
            }
        };
        out += &format!(
            "Seeds {}..{} ({which}) x {} env steps per run, {} checkpoints, {} PK episodes each \
             before the final checkpoint and {} at it. Final checkpoint, mean ± 95% CI across \
             seeds; for a PK series the arm − opponent margins are paired by seed, with exact \
             two-sided p-values of Wilcoxon's signed-rank test and the sign test, and the \
             minimum detectable effect (MDE: the true mean margin a paired t-test at the 5% level \
             finds with 80% power at this spread and number of seeds; a smaller effect can hide). \
             The last column is each seed's mean over all checkpoints, averaged over seeds, with \
             its own MDE:\n\n",
            seeds.start,
            seeds.end,
            cfg.env_steps,
            cfg.checkpoints,
            played(false),
            played(true)
        );
        out += "| panel | series | arm | opponent | arm − opponent | seeds arm ahead | Wilcoxon p | sign p | MDE | mean over checkpoints (MDE) |\n|---|---|---|---|---|---|---|---|---|---|\n";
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
                        let over = per_seed(&|r| r.margin);
                        out += &format!(
                            "| {} | {} vs {} | {} | {} | {}{} | {}/{} | {:.3} | {:.3} | {:.3} | {} ({:.3}) |\n",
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
                            paired.mde,
                            pm(&over),
                            spac_env::Paired::of(&over).mde
                        );
                    }
                    SeriesKind::Bounces | SeriesKind::TrainingReturn => {
                        out += &format!(
                            "| {} | {} ({}) | {} | | | | | | | {} |\n",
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

/// `figure.csv`: one row per line and checkpoint.
pub(super) fn figure_csv(fig: &Figure) -> String {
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
