//! The config of a `spac train` run, from its flags and a preset or file, or read back from
//! its run directory (`--resume`), and the claim on a new run's directory.

use std::path::{Path, PathBuf};

use anyhow::Context;
use spac_lab::TrainConfig;

use crate::cli::TrainArgs;

/// Where `--resume RUN` points: `RUN` under the runs directory, or `RUN` itself when it is a
/// run directory (`runs/narrow80`).
fn resume_target(run: &str, runs_dir: Option<&Path>) -> (PathBuf, String) {
    let runs = runs_dir.map_or_else(|| PathBuf::from("runs"), Path::to_path_buf);
    let as_path = Path::new(run);
    if runs_dir.is_none()
        && as_path.join("config.toml").is_file()
        && let Some(id) = as_path.file_name().and_then(|n| n.to_str())
    {
        let parent = as_path.parent().unwrap_or(Path::new("."));
        let parent = if parent.as_os_str().is_empty() {
            Path::new(".")
        } else {
            parent
        };
        return (parent.to_path_buf(), id.to_string());
    }
    (runs, run.to_string())
}

/// Env steps of a run's newest checkpoint (`ckpt-<env steps>-<updates>`), 0 without one.
fn checkpointed_env_steps(run_dir: &Path) -> u64 {
    spac_learner::checkpoint::list(&run_dir.join("checkpoints"))
        .first()
        .and_then(|p| p.file_name()?.to_str()?.split('-').nth(1)?.parse().ok())
        .unwrap_or(0)
}

/// The run's config, and whether it resumes a run.
pub(super) fn resolve(a: &TrainArgs) -> anyhow::Result<(TrainConfig, bool)> {
    if let Some(run) = &a.resume {
        let (runs, id) = resume_target(run, a.runs_dir.as_deref());
        let path = runs.join(&id).join("config.toml");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot resume `{run}`: no {}", path.display()))?;
        let mut cfg: TrainConfig =
            toml::from_str(&text).with_context(|| format!("bad run config {}", path.display()))?;
        // A resumed run keeps its saved config: a flag that would change it is refused, not
        // silently ignored.
        let mut clashes = Vec::new();
        if let Some(c) = &a.config {
            clashes.push(format!("--config {c}"));
        }
        if let Some(g) = a.game.as_ref().filter(|g| **g != cfg.game) {
            clashes.push(format!("--game {g} (the run plays {})", cfg.game));
        }
        if let Some(g) = a.env.as_ref() {
            let same = match (g.strip_prefix("python:"), &cfg.env_server) {
                (Some(c), Some(s)) => c.trim() == s,
                (None, None) => *g == cfg.game,
                _ => false,
            };
            if !same {
                clashes.push(format!("--env {g} (the run plays {})", cfg.game));
            }
        }
        if let Some(v) = a.algo.filter(|v| *v != cfg.algo) {
            clashes.push(format!("--algo {v} (the run trains {})", cfg.algo));
        }
        if let Some(v) = a.seed.filter(|v| *v != cfg.seed) {
            clashes.push(format!("--seed {v} (the run's seed is {})", cfg.seed));
        }
        if a.pool.as_ref().is_some_and(|p| *p != cfg.learner.pool) {
            clashes.push("--pool (the run has its own opponent pool)".to_string());
        }
        if let Some(v) = a.run_id.as_ref().filter(|v| **v != cfg.run_id) {
            clashes.push(format!("--run-id {v} (the run's id is {})", cfg.run_id));
        }
        anyhow::ensure!(
            clashes.is_empty(),
            "cannot resume `{run}` with {}: a resumed run keeps the config saved in {} \
             (only --env-steps and --workers may change); start a new run with another --run-id instead",
            clashes.join(", "),
            path.display()
        );
        if let Some(n) = a.env_steps {
            cfg.env_steps = n;
        }
        if let Some(n) = a.workers {
            cfg.workers = n;
        }
        let done = checkpointed_env_steps(&runs.join(&id));
        anyhow::ensure!(
            done < cfg.env_steps,
            "run `{id}` already finished: its last checkpoint is at {done} env steps of a budget of \
             {}; pass a larger --env-steps to continue it",
            cfg.env_steps
        );
        cfg.runs_dir = runs;
        return Ok((cfg, true));
    }
    let mut cfg = match (&a.config, &a.game) {
        (Some(c), _) => TrainConfig::load(c)?,
        (None, Some(g)) => TrainConfig::for_game(g)?,
        (None, None) => TrainConfig::load("push")?,
    };
    if let Some(g) = &a.game {
        cfg.game = g.clone();
    }
    match a.env.as_deref().map(|e| (e, e.strip_prefix("python:"))) {
        // The server's address is the game, filled in when the run starts it.
        Some((_, Some(command))) => {
            cfg.env_server = Some(command.trim().to_string());
            cfg.game = "python".into();
        }
        Some((url, None)) => {
            cfg.env_server = None;
            cfg.game = url.to_string();
        }
        None => {}
    }
    if let Some(v) = a.algo {
        cfg.algo = v;
    }
    if let Some(v) = a.workers {
        cfg.workers = v;
    }
    if let Some(v) = a.env_steps {
        cfg.env_steps = v;
    }
    if let Some(v) = a.seed {
        cfg.seed = v;
    }
    if let Some(p) = &a.pool {
        cfg.learner.pool = p.clone();
    }
    if let Some(v) = &a.run_id {
        cfg.run_id = v.clone();
    }
    if let Some(v) = &a.runs_dir {
        cfg.runs_dir = v.clone();
    }
    if cfg.env_server.is_none() {
        spac_env::GameDef::check_name(&cfg.game)?;
    }
    anyhow::ensure!(cfg.workers >= 1, "workers must be at least 1");
    anyhow::ensure!(cfg.env_steps >= 1, "env_steps must be at least 1");
    if cfg.run_id.is_empty() {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        // An outside environment's address is no part of a directory name.
        let stem = if cfg.game.contains("://") || cfg.env_server.is_some() {
            "env"
        } else {
            cfg.game.as_str()
        };
        cfg.run_id = format!("{stem}-{}-{t}", cfg.algo);
    }
    anyhow::ensure!(
        cfg.run_id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
        "run id `{}` may only hold letters, digits, '-', '_' and '.'",
        cfg.run_id
    );
    // `.` and `..` name a directory that is not a run's own (the runs directory, its parent).
    anyhow::ensure!(
        !cfg.run_id.chars().all(|c| c == '.'),
        "run id `{}` is not a name (it must hold a letter, a digit, '-' or '_')",
        cfg.run_id
    );
    Ok((cfg, false))
}
