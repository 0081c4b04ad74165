//! `spac train`: the run's configuration from the flags, a preset or file, or a resumed run's
//! saved one (`resolve`), then the run itself, [`spac_lab::train::run`].

mod resolve;

pub use spac_lab::train::{BestRecord, TrainSummary};

use crate::cli::TrainArgs;

/// Runs `spac train`.
pub fn train(a: TrainArgs) -> anyhow::Result<TrainSummary> {
    let (cfg, resume) = resolve::resolve(&a)?;
    crate::logging::set_context("", &cfg.run_id, "");
    spac_lab::train::run(
        cfg,
        resume,
        spac_lab::train::TrainOptions {
            force: a.force,
            no_progress: a.no_progress,
            json_logs: crate::logging::format() == crate::logging::LogFormat::Json,
        },
    )
}
