//! `spac plot RUN...`: the arguments of [`spac_lab::curves::plot`].

use std::path::PathBuf;

/// Arguments of `spac plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// Run directories, or run ids under `--runs-dir`.
    #[arg(value_name = "RUN", required = true)]
    pub runs: Vec<String>,
    /// Output PNG file; the SVG is written next to it (same name, `.svg`).
    #[arg(long, default_value = "plot.png")]
    pub out: PathBuf,
    /// A `metrics.csv` column to draw, one panel each (repeatable; default: vs_scripted_margin,
    /// vs_random_margin, critic_loss, replacements).
    #[arg(long = "metric", value_name = "COL")]
    pub metrics: Vec<String>,
    /// Trailing moving average over this many rows.
    #[arg(long, default_value_t = 1)]
    pub smooth: usize,
    /// Directory of run directories, where run ids are looked up.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
}

impl PlotArgs {
    /// What the library draws.
    pub fn request(&self) -> spac_lab::curves::PlotRequest {
        spac_lab::curves::PlotRequest {
            runs: self.runs.clone(),
            out: self.out.clone(),
            metrics: self.metrics.clone(),
            smooth: self.smooth,
            runs_dir: self.runs_dir.clone(),
        }
    }
}
