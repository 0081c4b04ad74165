//! `spac train` as a library: a league, a learner and N workers as child processes (this
//! program, [`std::env::current_exe`], with role arguments) on loopback, a progress bar, and a
//! run directory:
//!
//! ```text
//! runs/<run-id>/
//!   config.toml              resolved run config (what `--resume` reads back)
//!   league.toml learner.toml worker-<i>.toml   each child's resolved config
//!   league.db                the league's database (results, ratings, replacements, snapshots)
//!   checkpoints/ckpt-*/      learner checkpoints (atomic, with manifests)
//!   policies/side{0,1}.safetensors   final policy snapshots
//!   metrics.csv  tb/events.out.tfevents.*   learning curves
//!   logs/<role>.log          each child's log
//! ```
//!
//! Children are stopped by closing their standard input (`--exit-on-stdin-eof`), so they stop
//! gracefully when training ends and never outlive this process; Ctrl-C reaches them through
//! the terminal's process group and they stop the same way, keeping the checkpoints.
//!
//! The binary turns its flags into a [`TrainConfig`] (a preset, a file, or a resumed run's
//! saved config) and calls [`run`].
//!
//! # Layout
//! - `role`: a child process, started with its config file and stopped by closing its input;
//! - `supervise`: the run itself: children, progress, periodic and final evaluations;
//! - `stop`: Ctrl-C and SIGTERM (in order first, at once the second time);
//! - `evaluate`: which side represents the run, the best policy of the evaluations;
//! - `metrics`: the progress bar, `metrics.csv` and the TensorBoard events.

/// `println!` that ignores write errors: a closed stdout (`spac train | head -1`) loses the
/// output but must not crash the run or orphan its children; the run directory keeps the results.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// [`tell`] with `format!` arguments.
macro_rules! tell {
    ($($t:tt)*) => {{
        $crate::train::tell(format_args!($($t)*))
    }};
}

mod averaged;
mod env_server;
mod evaluate;
mod metrics;
mod role;
mod stop;
mod supervise;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};

use anyhow::Context;

pub use evaluate::BestRecord;

use crate::TrainConfig;
use role::write_toml;

/// Environment variables the role subcommands read in place of flags (besides
/// `SPAC_WORKER_TOKEN`/`SPAC_ADMIN_TOKEN` for tokens and `SPAC_LOG`/`SPAC_LOG_FORMAT` for logs):
/// removed from the children's environment, which get their settings from their arguments and
/// config files only.
pub const ROLE_ENV: [&str; 12] = [
    "SPAC_CONFIG",
    "SPAC_ADDR",
    "SPAC_HEALTH_ADDR",
    "SPAC_METRICS_ADDR",
    "SPAC_DB",
    "SPAC_RUN_ID",
    "SPAC_LEARNER",
    "SPAC_LEAGUE",
    "SPAC_CHECKPOINT_DIR",
    "SPAC_SEED",
    "SPAC_WORKER_ID",
    "SPAC_SEED_PER_WORKER",
];

/// Log lines are JSON (`--log-format json`): messages become log events and the children log
/// JSON too.
static JSON_LOGS: AtomicBool = AtomicBool::new(false);

/// How the host program runs a training run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TrainOptions {
    /// Move an existing run directory aside instead of refusing it.
    pub force: bool,
    /// No progress bar.
    pub no_progress: bool,
    /// The host logs JSON lines (messages become log events; children log JSON too).
    pub json_logs: bool,
}

/// A message for the person running `spac train`, on stderr, ignoring write errors (a closed
/// stderr, `spac train 2>&1 | head -3`, must not kill the run before its summary and final
/// policies). With JSON logs it is a log event instead, so stderr stays all JSON.
pub fn tell(msg: std::fmt::Arguments<'_>) {
    if JSON_LOGS.load(Relaxed) {
        tracing::info!("{msg}");
    } else {
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "{msg}");
    }
}

/// The children's `SPAC_LOG_FORMAT`.
fn log_format() -> &'static str {
    if JSON_LOGS.load(Relaxed) {
        "json"
    } else {
        "text"
    }
}

/// Logs a role's resolved config: a line at INFO, the whole config at DEBUG.
pub fn log_config<T: serde::Serialize>(role: &str, cfg: &T) {
    tracing::info!(role, "config resolved (SPAC_LOG=debug prints it in full)");
    match toml::to_string(cfg) {
        Ok(t) => tracing::debug!(role, "resolved config:\n{t}"),
        Err(e) => tracing::warn!(role, error = %e, "cannot print the config"),
    }
}

/// A new run may not reuse the directory of an existing one: that would overwrite its policies,
/// config and checkpoints and mix its metrics and league. With `force` the old directory is
/// moved aside (never deleted).
pub fn claim_run_dir(dir: &Path, id: &str, force: bool) -> anyhow::Result<()> {
    let occupied = std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some());
    if !occupied {
        return Ok(());
    }
    anyhow::ensure!(
        force,
        "run `{id}` already exists in {}: continue it with `--resume {id}`, or pass `--force` to \
         move it aside and start again",
        dir.display()
    );
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let mut aside = dir.with_file_name(format!("{id}.old-{t}"));
    let mut n = 1;
    while aside.exists() {
        aside = dir.with_file_name(format!("{id}.old-{t}-{n}"));
        n += 1;
    }
    std::fs::rename(dir, &aside).with_context(|| {
        format!(
            "cannot move the existing run {} aside to {}",
            dir.display(),
            aside.display()
        )
    })?;
    tell!(
        "moved the existing run `{id}` aside to {} (--force)",
        aside.display()
    );
    Ok(())
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// The run directory.
    pub dir: PathBuf,
    /// Environment steps the learner ingested.
    pub env_steps: u64,
    /// Gradient steps.
    pub updates: u64,
    /// Episodes the league recorded.
    pub episodes: u64,
    /// Replacements.
    pub replacements: u64,
    /// The final evaluation of the champion (or, with no champion yet, of the leading side's
    /// final policy) against random and scripted opponents, and whether it is the champion's;
    /// with fixed sides, one per side (each side's champion, or its final policy).
    pub evaluations: Vec<(bool, spac_model::Evaluation)>,
    /// The sides are not mirror images: `evaluations` has one per side.
    pub fixed_sides: bool,
    /// The best policy of the periodic evaluations against the scripted player
    /// (`policies/best.safetensors`) and its re-check on fresh episodes.
    pub best: Option<(BestRecord, Option<spac_model::Evaluation>)>,
    /// Cooperative games: how the two final policies play together (bounces, misses, rally).
    pub pair: Option<String>,
    /// The summary as printed, also saved as `summary.txt` in the run directory (a closed
    /// stdout loses the printed copy, not this one).
    pub text: String,
}

/// Runs a training run of `cfg` (`resume`: continue the run in its directory) and prints its
/// summary.
pub fn run(mut cfg: TrainConfig, resume: bool, opts: TrainOptions) -> anyhow::Result<TrainSummary> {
    JSON_LOGS.store(opts.json_logs, Relaxed);
    // Every section checked before a run directory or a process exists.
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("invalid config: {e}"))?;
    // The game, resolved once here (outside the runtime: an outside environment's server is
    // asked with blocking I/O). One that does not answer, or answers with a spec spac cannot
    // train, is said now, before a run directory or a child exists; a server the run starts
    // itself is asked once it runs.
    let resolve = |name: &str| {
        spac_env::GameDef::resolve(name).map_err(|e| anyhow::anyhow!("cannot train {name}: {e}"))
    };
    let resolved = match &cfg.env_server {
        None => Some(resolve(&cfg.game)?),
        Some(_) => None,
    };
    let dir = cfg.runs_dir.join(&cfg.run_id);
    if !resume {
        claim_run_dir(&dir, &cfg.run_id, opts.force)?;
    }
    std::fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("cannot create {}", dir.display()))?;
    let dir = dir.canonicalize()?;
    // A server the run serves itself: its address is the game (also after a resume).
    let _env_server = match &cfg.env_server {
        Some(command) => {
            let s = env_server::EnvServer::start(command, &dir.join("logs"))?;
            cfg.game = format!("grpc://{}", s.addr);
            tell!("environment server `{command}` listening on {}", s.addr);
            Some(s)
        }
        None => None,
    };
    let game = match resolved {
        Some(g) => g,
        None => resolve(&cfg.game)?,
    };
    // The roles' run-wide fields come from the run.
    cfg.learner.run_id = cfg.run_id.clone();
    cfg.learner.game = cfg.game.clone();
    cfg.learner.algo = cfg.algo;
    cfg.learner.seed = cfg.seed;
    cfg.learner.checkpoint_dir = Some(dir.join("checkpoints"));
    cfg.learner.resume = resume;
    let lag = 2 * cfg.workers as u64;
    if cfg.algo.is_ppo() && cfg.learner.max_version_lag < lag {
        // Every worker's rollout is one update, so with N workers a segment arrives up to ~2N
        // publications old (measured); a smaller limit would reject many of them.
        // Intended, every PPO run with more than one worker: said, not warned about.
        tracing::info!(
            from = cfg.learner.max_version_lag,
            to = lag,
            "learner.max_version_lag raised to twice the number of workers"
        );
        cfg.learner.max_version_lag = lag;
    }
    cfg.league.db = dir.join("league.db");
    cfg.worker.run_id = cfg.run_id.clone();
    cfg.worker.game = cfg.game.clone();
    cfg.worker.noise = cfg.learner.model.ddpg.noise.clone();
    // spac train evaluates the leading side itself (it knows the league's standings).
    cfg.learner.eval.enabled = false;
    write_toml(&dir.join("config.toml"), &cfg)?;
    log_config("train", &cfg);
    let rt = spac_rpc::runtime(2).context("cannot start the async runtime")?;
    let mut summary = rt.block_on(supervise::run(cfg, game, dir, opts.no_progress))?;
    let mut text = std::mem::take(&mut summary.text);
    let mut emit = |line: String| {
        say!("{line}");
        text.push_str(&line);
        text.push('\n');
    };
    if summary.evaluations.is_empty() {
        tracing::warn!("the final policy could not be evaluated");
    }
    for (is_champion, e) in &summary.evaluations {
        let line =
            |name: &str, r: &spac_env::PkReport| format!("  vs {name}: margin {}", pk_result(r));
        let what = match (*is_champion, summary.fixed_sides) {
            (true, false) => "champion".to_string(),
            (false, false) => "no champion yet: the leading side's final policy".to_string(),
            (true, true) => format!("champion of side {}", e.side),
            (false, true) => format!("no champion of side {} yet: its final policy", e.side),
        };
        emit(format!(
            "{what} (side {}, v{}), {} episodes per opponent, {}:\n{}\n{}",
            e.side,
            e.version,
            e.vs_random.a.episodes,
            if e.own_side {
                "on its own side (the sides are not mirror images)"
            } else {
                "sides alternating"
            },
            line("random", &e.vs_random),
            match &e.vs_scripted {
                Some(r) => line("scripted", r),
                None => "vs scripted: n/a (the game has no scripted player)".into(),
            }
        ));
    }
    if let Some((rec, recheck)) = &summary.best {
        emit(format!(
            "best policy of the evaluations: side {}, v{} at {} env steps, vs {} {:+.3} ± {:.3} \
             on the {} episodes that selected it\n  saved as {}",
            rec.side,
            rec.version,
            rec.env_steps,
            rec.yardstick,
            rec.vs_scripted_margin,
            rec.vs_scripted_ci95,
            rec.episodes,
            summary.dir.join("policies/best.safetensors").display()
        ));
        if let Some(e) = recheck {
            emit(format!(
                "  re-checked on {} fresh episodes: vs scripted {}, vs random {:+.3} ± {:.3}",
                e.yardstick().1.a.episodes,
                match &e.vs_scripted {
                    Some(r) => pk_result(r),
                    None => "n/a".into(),
                },
                e.vs_random.margin,
                e.vs_random.margin_ci95
            ));
        }
    }
    let summary_file = summary.dir.join("summary.txt");
    if let Err(e) = std::fs::write(&summary_file, &text) {
        tracing::warn!(file = %summary_file.display(), error = %e, "cannot save the summary");
    }
    summary.text = text;
    Ok(summary)
}

/// `+1.234 ± 0.567 (9 won, 0 drawn, 1 lost), significantly better`.
fn pk_result(r: &spac_env::PkReport) -> String {
    format!(
        "{:+.3} ± {:.3} ({} won, {} drawn, {} lost){}",
        r.margin,
        r.margin_ci95,
        r.a.wins,
        r.a.draws,
        r.a.losses,
        if r.a_significantly_better() {
            ", significantly better"
        } else {
            ""
        }
    )
}
