//! Learning curves of run directories, from their `metrics.csv` (`spac plot RUN...`): one panel
//! per metric (x = env steps), one series per run, named by the run directory.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::plot::{Band, Figure, Panel, Series};

/// Metrics drawn when no `--metric` is given: what shows learning. The self-play returns
/// (`mean_return_side0`) are zero-sum and reset at every replacement, so they are not among them.
pub const DEFAULT_METRICS: [&str; 4] = [
    "vs_scripted_margin",
    "vs_random_margin",
    "critic_loss",
    "replacements",
];

/// The default panels that every table has; runs from before the evaluation columns existed get
/// their self-play return instead.
pub fn default_metrics<'a>(tables: impl Iterator<Item = &'a Table> + Clone) -> Vec<String> {
    let everywhere = |c: &str| tables.clone().all(|t| t.column(c).is_ok());
    let mut m: Vec<String> = DEFAULT_METRICS
        .iter()
        .filter(|c| everywhere(c))
        .map(|c| c.to_string())
        .collect();
    if !everywhere("vs_scripted_margin") && everywhere("mean_return_side0") {
        m.insert(0, "mean_return_side0".to_string());
    }
    m
}

/// Loss columns: a row without training since the learner (re)started reports 0, not a loss.
const LOSSES: [&str; 2] = ["critic_loss", "actor_loss"];

/// A parsed `metrics.csv`: column names and rows of values (NaN for empty cells).
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Column names from the header.
    pub columns: Vec<String>,
    /// Rows, each as long as `columns`.
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    /// Parses CSV text (header, then comma-separated numbers; empty cells are NaN). An
    /// unterminated last line that does not parse is dropped: the run may be writing it.
    pub fn parse(text: &str) -> anyhow::Result<Table> {
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(text.as_bytes());
        let columns: Vec<String> = reader
            .headers()
            .context("reading the header")?
            .iter()
            .map(str::to_string)
            .collect();
        anyhow::ensure!(columns.iter().any(|c| !c.is_empty()), "the file is empty");
        anyhow::ensure!(
            columns.iter().all(|c| !c.is_empty()),
            "the header `{}` has an empty column name",
            columns.join(",")
        );
        let records: Vec<(u64, csv::StringRecord)> = reader
            .records()
            .map(|r| {
                let r = r.context("reading a row")?;
                let line = r.position().map_or(0, |p| p.line());
                Ok((line, r))
            })
            .collect::<anyhow::Result<_>>()?;
        let partial_last = !text.ends_with('\n');
        let mut rows = Vec::with_capacity(records.len());
        for (k, (line, r)) in records.iter().enumerate() {
            if r.len() == 1 && r[0].is_empty() {
                continue; // a blank line
            }
            match parse_row(r, columns.len()) {
                Ok(v) => rows.push(v),
                Err(_) if partial_last && k + 1 == records.len() => {}
                Err(e) => return Err(e.context(format!("line {line}"))),
            }
        }
        anyhow::ensure!(!rows.is_empty(), "no data rows (only a header)");
        Ok(Table { columns, rows })
    }

    /// Reads and parses `path`.
    pub fn read(path: &Path) -> anyhow::Result<Table> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Table::parse(&text).with_context(|| format!("bad metrics file {}", path.display()))
    }

    /// Index of column `name`, or an error listing the columns.
    pub fn column(&self, name: &str) -> anyhow::Result<usize> {
        self.columns
            .iter()
            .position(|c| c == name)
            .with_context(|| {
                format!(
                    "unknown metric `{name}`; available columns: {}",
                    self.columns.join(", ")
                )
            })
    }
}

fn parse_row(cells: &csv::StringRecord, width: usize) -> anyhow::Result<Vec<f64>> {
    anyhow::ensure!(
        cells.len() == width,
        "{} cells where the header has {width}",
        cells.len()
    );
    cells
        .iter()
        .map(|c| {
            if c.is_empty() {
                Ok(f64::NAN)
            } else {
                c.parse::<f64>()
                    .with_context(|| format!("`{c}` is not a number"))
            }
        })
        .collect()
}

/// Trailing moving average over `n` values (the finite ones in each window; NaN if none).
pub fn smooth(values: &[f64], n: usize) -> Vec<f64> {
    let n = n.max(1);
    (0..values.len())
        .map(|i| {
            let window = &values[(i + 1).saturating_sub(n)..=i];
            let (sum, count) = window
                .iter()
                .filter(|v| v.is_finite())
                .fold((0.0, 0usize), |(s, c), v| (s + v, c + 1));
            if count == 0 {
                f64::NAN
            } else {
                sum / count as f64
            }
        })
        .collect()
}

/// The directory of `run`: a directory path, or a run id under `runs_dir`.
pub fn resolve_run(run: &str, runs_dir: &Path) -> anyhow::Result<PathBuf> {
    let direct = PathBuf::from(run);
    if direct.is_dir() {
        return Ok(direct);
    }
    let under = runs_dir.join(run);
    if under.is_dir() {
        return Ok(under);
    }
    anyhow::bail!(
        "run `{run}` not found: neither {} nor {} is a directory",
        direct.display(),
        under.display()
    )
}

/// The name of a run directory (its last component).
pub fn run_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .or_else(|| {
            std::fs::canonicalize(dir)
                .ok()
                .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
        })
        .unwrap_or_else(|| dir.display().to_string())
}

/// The figure of `runs` (name, table): one panel per metric, one series per run.
pub fn figure(runs: &[(String, Table)], metrics: &[String], smooth_n: usize) -> Figure {
    let panels = metrics
        .iter()
        .map(|m| Panel {
            title: m.clone(),
            x_label: "env steps".to_string(),
            y_label: m.clone(),
            series: runs
                .iter()
                .map(|(name, t)| {
                    // An evaluation column repeats its last value on every row until the next
                    // evaluation: drawn at the steps it was measured at, once each (a repeat at
                    // a later row's steps drew a vertical spike where the next one differed).
                    let eval = m.starts_with("vs_") && t.column("eval_env_steps").is_ok();
                    let x_col = if eval { "eval_env_steps" } else { "env_steps" };
                    let (xi, yi) = (t.column(x_col), t.column(m));
                    let points = match (xi, yi) {
                        (Ok(xi), Ok(yi)) => {
                            // Real samples only, in env-step order: no empty cells (evaluation
                            // columns between evaluations), no loss of 0 from a row without
                            // training, no placeholder row before the first step.
                            let loss = LOSSES.contains(&m.as_str());
                            let mut rows: Vec<(f64, f64)> = t
                                .rows
                                .iter()
                                .map(|r| (r[xi], r[yi]))
                                .filter(|&(x, y)| {
                                    x.is_finite() && y.is_finite() && !(loss && y == 0.0)
                                })
                                .collect();
                            if m != "env_steps" && rows.len() > 1 {
                                rows.retain(|&(x, _)| x > 0.0);
                            }
                            // Stable: rows of one step keep the file's order, and the last
                            // (a final evaluation after a periodic one) is kept.
                            rows.sort_by(|a, b| a.0.total_cmp(&b.0));
                            if eval {
                                let mut kept: Vec<(f64, f64)> = Vec::with_capacity(rows.len());
                                for r in rows {
                                    match kept.last_mut() {
                                        Some(last) if last.0 == r.0 => *last = r,
                                        _ => kept.push(r),
                                    }
                                }
                                rows = kept;
                            }
                            let ys: Vec<f64> = rows.iter().map(|r| r.1).collect();
                            rows.iter()
                                .zip(smooth(&ys, smooth_n))
                                .map(|(r, y)| Band::of(r.0, &[y]))
                                .collect()
                        }
                        _ => Vec::new(),
                    };
                    Series {
                        name: name.clone(),
                        points,
                    }
                })
                .collect(),
            hline: (m.starts_with("mean_return") || m.ends_with("_margin")).then_some(0.0),
        })
        .collect();
    let names: Vec<&str> = runs.iter().map(|(n, _)| n.as_str()).collect();
    let title = if names.len() <= 3 {
        format!("Learning curves: {}", names.join(", "))
    } else {
        format!("Learning curves: {} runs", names.len())
    };
    Figure { title, panels }
}

/// What [`plot`] draws.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotRequest {
    /// Run directories, or run ids under `runs_dir`.
    pub runs: Vec<String>,
    /// Output PNG file; the SVG is written next to it.
    pub out: PathBuf,
    /// `metrics.csv` columns, one panel each (empty: [`default_metrics`]).
    pub metrics: Vec<String>,
    /// Trailing moving average over this many rows.
    pub smooth: usize,
    /// Where run ids are looked up.
    pub runs_dir: PathBuf,
}

/// `spac plot`: reads the runs' metrics, draws the figure, and returns (PNG, SVG) paths.
pub fn plot(a: &PlotRequest) -> anyhow::Result<(PathBuf, PathBuf)> {
    anyhow::ensure!(a.smooth >= 1, "--smooth must be at least 1");
    let png = a.out.clone();
    anyhow::ensure!(
        png.extension().is_none_or(|e| e != "svg"),
        "--out {} should name the PNG file (the SVG is written next to it)",
        png.display()
    );
    let svg = png.with_extension("svg");
    let mut runs = Vec::with_capacity(a.runs.len());
    for run in &a.runs {
        let dir = resolve_run(run, &a.runs_dir)?;
        let path = dir.join("metrics.csv");
        anyhow::ensure!(
            path.is_file(),
            "run `{run}` has no metrics file {}",
            path.display()
        );
        let table = Table::read(&path)?;
        table
            .column("env_steps")
            .with_context(|| path.display().to_string())?;
        runs.push((run_name(&dir), table, path));
    }
    let metrics: Vec<String> = if a.metrics.is_empty() {
        default_metrics(runs.iter().map(|(_, t, _)| t))
    } else {
        a.metrics.clone()
    };
    for (_, table, path) in &runs {
        for col in &metrics {
            table
                .column(col)
                .with_context(|| path.display().to_string())?;
        }
    }
    let runs: Vec<(String, Table)> = runs.into_iter().map(|(n, t, _)| (n, t)).collect();
    let fig = figure(&runs, &metrics, a.smooth);
    crate::plot::draw(&fig, &png, &svg)?;
    Ok((png, svg))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn parses_header_rows_empty_cells_and_nan() {
        let t = Table::parse("a,b,c\n1,2,3\n4,,NaN\n").unwrap();
        assert_eq!(t.columns, ["a", "b", "c"]);
        assert_eq!(t.rows[0], [1.0, 2.0, 3.0]);
        assert_eq!(t.rows[1][0], 4.0);
        assert!(t.rows[1][1].is_nan() && t.rows[1][2].is_nan());
        assert_eq!(t.column("c").unwrap(), 2);
        let e = format!("{:#}", t.column("zz").unwrap_err());
        assert!(
            e.contains("unknown metric `zz`") && e.contains("a, b, c"),
            "{e}"
        );
    }

    #[test]
    fn a_partial_last_line_is_dropped_but_other_bad_lines_are_errors() {
        let t = Table::parse("a,b\n1,2\n3,").unwrap();
        // "3," is complete (an empty cell), so it is kept.
        assert_eq!(t.rows.len(), 2);
        let t = Table::parse("a,b\n1,2\n3").unwrap();
        assert_eq!(t.rows.len(), 1);
        let e = format!("{:#}", Table::parse("a,b\n1,x\n3,4\n").unwrap_err());
        assert!(
            e.contains("line 2") && e.contains("`x` is not a number"),
            "{e}"
        );
        let e = format!("{:#}", Table::parse("a,b\n1\n").unwrap_err());
        assert!(e.contains("1 cells where the header has 2"), "{e}");
        assert!(Table::parse("").is_err());
        assert!(Table::parse("a,b\n").is_err());
    }

    #[test]
    fn smoothing_is_a_trailing_mean_over_finite_values() {
        assert_eq!(smooth(&[1.0, 2.0, 3.0], 1), [1.0, 2.0, 3.0]);
        assert_eq!(smooth(&[1.0, 3.0, 5.0, 7.0], 2), [1.0, 2.0, 4.0, 6.0]);
        let s = smooth(&[f64::NAN, 2.0, f64::NAN, f64::NAN], 2);
        assert!(s[0].is_nan() && s[3].is_nan());
        assert_eq!(&s[1..3], [2.0, 2.0]);
    }

    #[test]
    fn run_names_are_the_last_component() {
        assert_eq!(run_name(Path::new("runs/abc/")), "abc");
        assert_eq!(run_name(Path::new("/tmp/x")), "x");
    }

    #[test]
    fn only_real_samples_are_drawn_in_env_step_order() {
        // A placeholder row at 0 steps, a resumed run's rows with loss 0, rows out of order,
        // and evaluation cells that are empty between evaluations.
        let t = Table::parse(
            "env_steps,critic_loss,vs_scripted_margin,replacements\n\
             0,0,,0\n\
             3000,0.5,0.2,1\n\
             1000,0.9,,0\n\
             2000,0,,1\n\
             4000,0.4,,1\n",
        )
        .unwrap();
        let runs = vec![("r".to_string(), t.clone())];
        let metrics: Vec<String> = ["critic_loss", "vs_scripted_margin", "replacements"]
            .map(String::from)
            .to_vec();
        let fig = figure(&runs, &metrics, 1);
        let xy = |p: usize| -> Vec<(f64, f64)> {
            fig.panels[p].series[0]
                .points
                .iter()
                .map(|b| (b.x, b.mean))
                .collect()
        };
        assert_eq!(xy(0), vec![(1000.0, 0.9), (3000.0, 0.5), (4000.0, 0.4)]);
        assert_eq!(xy(1), vec![(3000.0, 0.2)]);
        assert_eq!(
            xy(2),
            vec![(1000.0, 0.0), (2000.0, 1.0), (3000.0, 1.0), (4000.0, 1.0)]
        );
        // The default panels show learning where the columns exist, the return otherwise.
        assert_eq!(
            default_metrics(std::iter::once(&t)),
            vec!["vs_scripted_margin", "critic_loss", "replacements"]
        );
        // metrics.csv as written: each evaluation repeated on later rows until the next, the
        // final one at the same steps as the last periodic one (and the last rows), a resume
        // repeating it again: one point per evaluation, at its steps, the final one last.
        let t = Table::parse(
            "env_steps,eval_env_steps,vs_scripted_margin\n\
             1000,,\n\
             2000,2000,0.1\n\
             3000,2000,0.1\n\
             4000,4000,0.5\n\
             4000,4000,-0.3\n\
             4000,4000,-0.3\n",
        )
        .unwrap();
        let fig = figure(
            &[("r".to_string(), t)],
            &["vs_scripted_margin".to_string()],
            1,
        );
        let pts: Vec<(f64, f64)> = fig.panels[0].series[0]
            .points
            .iter()
            .map(|b| (b.x, b.mean))
            .collect();
        assert_eq!(pts, vec![(2000.0, 0.1), (4000.0, -0.3)]);
        let old = Table::parse("env_steps,mean_return_side0,critic_loss\n1,0,0.5\n").unwrap();
        assert_eq!(
            default_metrics(std::iter::once(&old)),
            vec!["mean_return_side0", "critic_loss"]
        );
    }
}
