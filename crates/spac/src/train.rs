//! `spac train`: a league, a learner and N workers as child processes on loopback, a progress
//! bar, and a run directory:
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

pub mod config;
mod evaluate;
mod metrics;

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::Context;
use spac_proto::v1;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

pub use config::TrainConfig;
pub use evaluate::BestRecord;
use evaluate::{Best, champion_side, fetch_policy, leader, wait_for};
use metrics::Metrics;

/// Arguments of `spac train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// A preset name (push, pong, pong-coop, tennis, soccer) or a TOML file; default: the
    /// preset of `--game` (push).
    #[arg(long)]
    pub config: Option<String>,
    /// Game (picks its preset when no --config is given).
    #[arg(long)]
    pub game: Option<String>,
    /// Algorithm: ddpg, spac-ddpg, spac-ddpg-obs, ppo, spac-ppo, spac-ppo-obs.
    #[arg(long)]
    pub algo: Option<spac_model::Algo>,
    /// Worker processes.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Environment steps over all workers (`60000`, `60_000`, `60k`, `2M`).
    #[arg(long, value_parser = crate::cli::parse_count, allow_negative_numbers = true)]
    pub env_steps: Option<u64>,
    /// Run seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run id (default: generated).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Directory of run directories.
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// Continue the run with this id or directory (its config, checkpoints and league
    /// database); `--env-steps` raises its budget.
    #[arg(long)]
    pub resume: Option<String>,
    /// Start over even if the run id exists: the old run directory is moved aside to
    /// `<id>.old-<unix seconds>`, never deleted.
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// No progress bar (periodic log lines instead).
    #[arg(long)]
    pub no_progress: bool,
}

/// `println!` that ignores write errors: a closed stdout (`spac train | head -1`) loses the
/// output but must not crash the run or orphan its children; the run directory keeps the results.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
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
    /// The final evaluation of the champion against random and scripted opponents.
    pub evaluation: Option<spac_model::Evaluation>,
    /// The best policy of the periodic evaluations against the scripted player
    /// (`policies/best.safetensors`) and its re-check on fresh episodes.
    pub best: Option<(BestRecord, Option<spac_model::Evaluation>)>,
    /// Cooperative games: how the two final policies play together (bounces, misses, rally).
    pub pair: Option<String>,
}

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

/// A new run may not reuse the directory of an existing one: that would overwrite its policies,
/// config and checkpoints and mix its metrics and league. With `force` the old directory is
/// moved aside (never deleted).
fn claim_run_dir(dir: &Path, id: &str, force: bool) -> anyhow::Result<()> {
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
    eprintln!(
        "moved the existing run `{id}` aside to {} (--force)",
        aside.display()
    );
    Ok(())
}

fn resolve(a: &TrainArgs) -> anyhow::Result<(TrainConfig, bool)> {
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
        if let Some(v) = a.algo.filter(|v| *v != cfg.algo) {
            clashes.push(format!("--algo {v} (the run trains {})", cfg.algo));
        }
        if let Some(v) = a.seed.filter(|v| *v != cfg.seed) {
            clashes.push(format!("--seed {v} (the run's seed is {})", cfg.seed));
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
    if let Some(v) = &a.run_id {
        cfg.run_id = v.clone();
    }
    if let Some(v) = &a.runs_dir {
        cfg.runs_dir = v.clone();
    }
    let _: spac_env::GameKind = cfg
        .game
        .parse()
        .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
    anyhow::ensure!(cfg.workers >= 1, "workers must be at least 1");
    anyhow::ensure!(cfg.env_steps >= 1, "env_steps must be at least 1");
    if cfg.run_id.is_empty() {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        cfg.run_id = format!("{}-{}-{t}", cfg.game, cfg.algo);
    }
    anyhow::ensure!(
        cfg.run_id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
        "run id `{}` may only hold letters, digits, '-', '_' and '.'",
        cfg.run_id
    );
    Ok((cfg, false))
}

fn write_toml<T: serde::Serialize>(path: &Path, v: &T) -> anyhow::Result<()> {
    let text = toml::to_string(v).context("cannot serialise a config")?;
    spac_core::tensor_file::write_atomic(path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// A child process of the run.
struct Role {
    name: String,
    child: Child,
}

impl Role {
    async fn spawn(
        name: &str,
        args: &[String],
        logs: &Path,
    ) -> anyhow::Result<(Role, Option<String>)> {
        let exe = std::env::current_exe().context("cannot find the spac executable")?;
        // Appended to, so a resumed run keeps the earlier logs.
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(logs.join(format!("{name}.log")))
            .with_context(|| format!("cannot create the {name} log"))?;
        let mut cmd = Command::new(exe);
        // Its own process group: a terminal's Ctrl-C (SIGINT to the foreground group) reaches
        // only this process, which stops the children in order after collecting their state.
        #[cfg(unix)]
        cmd.process_group(0);
        // Children get their settings from their arguments and config files only: role
        // variables meant for this process (SPAC_ADDR, SPAC_CONFIG, ...) must not reach them.
        for var in crate::roles::ROLE_ENV {
            cmd.env_remove(var);
        }
        let mut child = cmd
            .env("SPAC_LOG_FORMAT", crate::logging::format().as_str())
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log))
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("cannot start the {name}"))?;
        let mut addr = None;
        if let Some(out) = child.stdout.take() {
            let mut lines = BufReader::new(out).lines();
            if args.iter().any(|a| a == "--addr") {
                let line = tokio::time::timeout(Duration::from_secs(60), lines.next_line())
                    .await
                    .with_context(|| format!("the {name} did not start within 60 s"))??;
                let line = line.with_context(|| {
                    format!(
                        "the {name} exited at start; see {}",
                        logs.join(format!("{name}.log")).display()
                    )
                })?;
                addr = line.strip_prefix("listening on ").map(str::to_string);
                anyhow::ensure!(
                    addr.is_some(),
                    "unexpected first line from the {name}: {line}"
                );
            }
            tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
        }
        Ok((
            Role {
                name: name.to_string(),
                child,
            },
            addr,
        ))
    }

    /// The child's exit status if it has exited.
    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Closes stdin (the child shuts down gracefully) and waits up to `grace`.
    async fn stop(mut self, grace: Duration) {
        drop(self.child.stdin.take());
        match tokio::time::timeout(grace, self.child.wait()).await {
            Ok(Ok(s)) if s.success() => {}
            Ok(Ok(s)) => tracing::warn!(role = %self.name, status = %s, "exited with an error"),
            Ok(Err(e)) => tracing::warn!(role = %self.name, error = %e, "cannot wait"),
            Err(_) => {
                tracing::warn!(role = %self.name, "did not stop in time; killing");
                let _ = self.child.kill().await;
            }
        }
    }
}

/// Runs `spac train`.
pub fn train(a: TrainArgs) -> anyhow::Result<TrainSummary> {
    let (mut cfg, resume) = resolve(&a)?;
    cfg.eval.validate()?;
    crate::logging::set_context("", &cfg.run_id, "");
    let dir = cfg.runs_dir.join(&cfg.run_id);
    if !resume {
        claim_run_dir(&dir, &cfg.run_id, a.force)?;
    }
    std::fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("cannot create {}", dir.display()))?;
    let dir = dir.canonicalize()?;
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
        tracing::warn!(
            from = cfg.learner.max_version_lag,
            to = lag,
            "raising learner.max_version_lag to twice the number of workers"
        );
        cfg.learner.max_version_lag = lag;
    }
    cfg.league.db = dir.join("league.db");
    cfg.worker.run_id = cfg.run_id.clone();
    cfg.worker.game = cfg
        .game
        .parse()
        .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
    cfg.worker.noise = cfg.learner.model.ddpg.noise.clone();
    // spac train evaluates the leading side itself (it knows the league's standings).
    cfg.learner.eval.enabled = false;
    write_toml(&dir.join("config.toml"), &cfg)?;
    crate::roles::log_config("train", &cfg);
    let summary = crate::roles::runtime(2)?.block_on(run(cfg, dir, a.no_progress))?;
    match &summary.evaluation {
        Some(e) => {
            let line = |name: &str, r: &spac_env::PkReport| {
                format!("  vs {name}: margin {}", pk_result(r))
            };
            say!(
                "champion (side {}, v{}), {} episodes per opponent, sides alternating:\n{}\n{}",
                e.side,
                e.version,
                e.vs_random.a.episodes,
                line("random", &e.vs_random),
                line("scripted", &e.vs_scripted)
            );
        }
        None => tracing::warn!("the final policy could not be evaluated"),
    }
    if let Some((rec, recheck)) = &summary.best {
        say!(
            "best policy of the evaluations: side {}, v{} at {} env steps, vs scripted {:+.3} ± {:.3} \
             on the {} episodes that selected it\n  saved as {}",
            rec.side,
            rec.version,
            rec.env_steps,
            rec.vs_scripted_margin,
            rec.vs_scripted_ci95,
            rec.episodes,
            summary.dir.join("policies/best.safetensors").display()
        );
        if let Some(e) = recheck {
            say!(
                "  re-checked on {} fresh episodes: vs scripted {}, vs random {:+.3} ± {:.3}",
                e.vs_scripted.a.episodes,
                pk_result(&e.vs_scripted),
                e.vs_random.margin,
                e.vs_random.margin_ci95
            );
        }
    }
    if let Some(p) = &summary.pair {
        say!("{p}");
    }
    Ok(summary)
}

/// Why a run stopped early because one of its processes died: which role, how it exited, and
/// the last lines of its log.
fn crash_report(logs: &Path, role: &str, status: std::process::ExitStatus) -> anyhow::Error {
    let log = logs.join(format!("{role}.log"));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let tail = lines[lines.len().saturating_sub(10)..].join("\n    ");
    anyhow::anyhow!(
        "the {role} exited unexpectedly ({status}); the other processes were stopped, the \
         checkpoints written so far are kept (`--resume` continues). Last lines of {}:\n    {tail}",
        log.display()
    )
}

/// The two final policies of a cooperative run playing together: bounces and misses per
/// episode, and bounces per rally (a rally runs from a serve to a miss or the episode's end).
fn pair_rally(
    a: &spac_core::PolicySnapshot,
    b: &spac_core::PolicySnapshot,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<String> {
    let mut pa = spac_model::inference::FastActor::from_snapshot(a)?;
    let mut pb = spac_model::inference::FastActor::from_snapshot(b)?;
    let mut g = spac_env::GameKind::PongCoop.make();
    let m = spac_env::head_to_head(&mut *g, &mut pa, &mut pb, episodes, seed)?;
    let n = m.events.len().max(1) as f64;
    let bounces = m
        .events
        .iter()
        .map(|e| f64::from(e.paddle_bounces()))
        .sum::<f64>()
        / n;
    let misses = m
        .events
        .iter()
        .map(|e| f64::from(e.misses[0] + e.misses[1]))
        .sum::<f64>()
        / n;
    Ok(format!(
        "pair (side 0 with side 1), {episodes} episodes: {bounces:.2} bounces and {misses:.2} \
         misses per episode, {:.2} bounces per rally (the scripted pair: about 6.4 and no \
         misses; a random pair: about 0.4 per rally)",
        bounces / (misses + 1.0)
    ))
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

async fn run(cfg: TrainConfig, dir: PathBuf, no_progress: bool) -> anyhow::Result<TrainSummary> {
    let logs = dir.join("logs");
    let s = |p: PathBuf| p.display().to_string();
    write_toml(&dir.join("league.toml"), &cfg.league)?;
    let (mut league, league_addr) = Role::spawn(
        "league",
        &[
            "league".into(),
            "--config".into(),
            s(dir.join("league.toml")),
            "--addr".into(),
            "127.0.0.1:0".into(),
            "--exit-on-stdin-eof".into(),
        ],
        &logs,
    )
    .await?;
    let league_addr = league_addr.context("league address")?;
    let mut lcfg = cfg.learner.clone();
    lcfg.league = Some(league_addr.clone());
    write_toml(&dir.join("learner.toml"), &lcfg)?;
    let (mut learner, learner_addr) = Role::spawn(
        "learner",
        &[
            "learner".into(),
            "--config".into(),
            s(dir.join("learner.toml")),
            "--addr".into(),
            "127.0.0.1:0".into(),
            "--exit-on-stdin-eof".into(),
        ],
        &logs,
    )
    .await?;
    let learner_addr = learner_addr.context("learner address")?;
    let net = cfg.learner.net.clone();
    let mut lc =
        v1::learner_client::LearnerClient::new(spac_rpc::connect(&learner_addr, &net).await?)
            .max_decoding_message_size(net.max_message_bytes);
    let status = lc
        .status(v1::LearnerStatusRequest {
            run_id: cfg.run_id.clone(),
        })
        .await?
        .into_inner();
    let start_steps = status.env_steps;
    let remaining = cfg.env_steps.saturating_sub(start_steps);
    let mut workers = Vec::new();
    for i in 0..cfg.workers {
        let mut w = cfg.worker.clone();
        w.learner = learner_addr.clone();
        w.league = Some(league_addr.clone());
        w.seed = cfg
            .seed
            .wrapping_add(1 + i as u64)
            .wrapping_add(start_steps);
        let share =
            remaining / cfg.workers as u64 + u64::from((i as u64) < remaining % cfg.workers as u64);
        w.env_steps = share.max(1);
        // One fixed health or metrics port in the run file would clash between workers: worker
        // i gets port + i (port 0 stays 0: any free port).
        for addr in [&mut w.net.health_addr, &mut w.net.metrics_addr]
            .into_iter()
            .flatten()
        {
            if addr.port() != 0 {
                addr.set_port(addr.port().saturating_add(i as u16));
            }
        }
        let name = format!("worker-{i}");
        write_toml(&dir.join(format!("{name}.toml")), &w)?;
        let (role, _) = Role::spawn(
            &name,
            &[
                "worker".into(),
                "--config".into(),
                s(dir.join(format!("{name}.toml"))),
                "--exit-on-stdin-eof".into(),
            ],
            &logs,
        )
        .await?;
        workers.push(role);
    }
    let mut league_client =
        v1::league_client::LeagueClient::new(spac_rpc::connect(&league_addr, &net).await?);
    let mut metrics = Metrics::create(&dir, cfg.env_steps, start_steps, no_progress)?;
    let game: spac_env::GameKind = cfg
        .game
        .parse()
        .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
    let mut evaluator =
        spac_model::Evaluator::spawn(game, spac_env::derive_seed(cfg.seed, 0xe7a1, 0))?;
    let mut best = Best::open(&dir.join("policies"))?;
    let every = cfg.eval.interval(cfg.env_steps);
    let mut next_eval = (start_steps / every + 1) * every;
    let started = Instant::now();
    let mut interrupted = false;
    let mut last_row = Instant::now() - Duration::from_secs(3600);
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    let rpc_wait = Duration::from_secs(5);
    loop {
        // A process that died is noticed at once: the others are stopped in order and the
        // user is told which one, how, and what its log said last.
        let mut crashed = None;
        for role in [&mut league, &mut learner] {
            if let Some(status) = role.exited() {
                crashed = Some((role.name.clone(), status));
            }
        }
        let mut running = 0;
        for w in &mut workers {
            match w.exited() {
                None => running += 1,
                Some(status) if !status.success() => crashed = Some((w.name.clone(), status)),
                Some(_) => {}
            }
        }
        if let Some((role, status)) = crashed {
            metrics.finish();
            for w in workers {
                w.stop(Duration::from_secs(5)).await;
            }
            learner.stop(Duration::from_secs(30)).await;
            league.stop(Duration::from_secs(10)).await;
            return Err(crash_report(&logs, &role, status));
        }
        let st = tokio::time::timeout(
            rpc_wait,
            lc.status(v1::LearnerStatusRequest {
                run_id: cfg.run_id.clone(),
            }),
        )
        .await
        .ok()
        .and_then(|r| r.ok())
        .map(|r| r.into_inner());
        let standings = tokio::time::timeout(
            rpc_wait,
            league_client.standings(v1::StandingsRequest {
                run_id: cfg.run_id.clone(),
                ..Default::default()
            }),
        )
        .await
        .ok()
        .and_then(|r| r.ok())
        .map(|r| r.into_inner());
        if let Some(r) = evaluator.poll() {
            match r {
                Ok(e) => {
                    if best.observe(&e)? {
                        tracing::info!(
                            env_steps = e.env_steps,
                            side = e.side,
                            version = e.version,
                            vs_scripted = e.vs_scripted.margin,
                            "new best policy against scripted"
                        );
                    }
                    metrics.evaluation(e)?
                }
                Err(e) => tracing::warn!(error = %e, "evaluation failed"),
            }
        }
        if let Some(st) = &st
            && cfg.eval.enabled
            && st.env_steps >= next_eval
            && !evaluator.is_busy()
        {
            next_eval = (st.env_steps / every + 1) * every;
            let side = leader(standings.as_ref());
            match fetch_policy(&mut lc, &cfg.run_id, side).await {
                Ok(snapshot) => {
                    best.submit(
                        &mut evaluator,
                        spac_model::EvalRequest {
                            env_steps: st.env_steps,
                            side,
                            snapshot,
                            episodes: cfg.eval.episodes,
                        },
                    );
                }
                Err(e) => tracing::warn!(error = %e, "cannot fetch the policy to evaluate"),
            }
        }
        let row_due = last_row.elapsed().as_secs_f64() >= cfg.metrics_every_s;
        metrics.update(st.as_ref(), standings.as_ref(), started.elapsed(), row_due)?;
        if row_due {
            last_row = Instant::now();
        }
        if running == 0 || interrupted {
            break;
        }
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(250)) => {}
            _ = &mut ctrl_c => {
                interrupted = true;
                metrics.note(
                    "Ctrl-C: stopping in order (final policies, evaluation, summary); \
                     Ctrl-C again stops at once",
                );
                tokio::spawn(async {
                    if tokio::signal::ctrl_c().await.is_ok() {
                        eprintln!(
                            "second Ctrl-C: stopped at once; the children stop as their input \
                             closes, the checkpoints written so far are kept"
                        );
                        std::process::exit(130);
                    }
                });
            }
        }
    }
    for w in workers {
        w.stop(Duration::from_secs(10)).await;
    }
    // Final policies, before the learner goes.
    let pol = dir.join("policies");
    std::fs::create_dir_all(&pol)?;
    let mut finals = [None, None];
    for (side, slot) in finals.iter_mut().enumerate() {
        match fetch_policy(&mut lc, &cfg.run_id, side).await {
            Ok(snap) => {
                snap.save(&pol.join(format!("side{side}.safetensors")))?;
                *slot = Some(snap);
            }
            Err(e) => tracing::warn!(side, error = %e, "cannot fetch the final policy"),
        }
    }
    let st = lc
        .status(v1::LearnerStatusRequest {
            run_id: cfg.run_id.clone(),
        })
        .await?
        .into_inner();
    learner.stop(Duration::from_secs(120)).await;
    let standings = league_client
        .standings(v1::StandingsRequest {
            run_id: cfg.run_id.clone(),
            ..Default::default()
        })
        .await?
        .into_inner();
    league.stop(Duration::from_secs(30)).await;
    // The final evaluation of the leading side, from the snapshot fetched above, on the
    // evaluation thread (CPU work stays off the runtime); first the periodic one still running.
    if let Some(e) = wait_for(&mut evaluator).await {
        best.observe(&e)?;
        metrics.evaluation(e)?;
        // Its row, before the final evaluation replaces it.
        metrics.update(Some(&st), Some(&standings), started.elapsed(), false)?;
    }
    // Cooperative pong: the pair's rally is what the game is about (a margin between the two
    // partners, or against random, says nothing there).
    let pair = match (&finals[0], &finals[1]) {
        (Some(a), Some(b)) if game == spac_env::GameKind::PongCoop => {
            let (a, b) = (a.clone(), b.clone());
            let (episodes, seed) = (
                cfg.eval.final_episodes,
                spac_env::derive_seed(cfg.seed, 0xc00b, 0),
            );
            tokio::task::spawn_blocking(move || pair_rally(&a, &b, episodes, seed))
                .await
                .ok()
                .and_then(|r| r.ok())
        }
        _ => None,
    };
    let side = champion_side(Some(&standings));
    let mut evaluation = None;
    if let Some(snapshot) = finals[side].take()
        && best.submit(
            &mut evaluator,
            spac_model::EvalRequest {
                env_steps: st.env_steps,
                side,
                snapshot,
                episodes: cfg.eval.final_episodes,
            },
        )
    {
        evaluation = wait_for(&mut evaluator).await;
        if let Some(e) = &evaluation {
            best.observe(e)?;
            metrics.evaluation(e.clone())?;
        }
    }
    // The best policy's margin on the episodes that selected it is biased upwards: re-check it
    // on episodes no selection has seen (another evaluation seed).
    let mut best_summary = None;
    if let (Some(rec), Some(snapshot)) = (best.record.clone(), best.snapshot.clone()) {
        let mut fresh =
            spac_model::Evaluator::spawn(game, spac_env::derive_seed(cfg.seed, 0xbe57, 1))?;
        let recheck = if fresh.submit(spac_model::EvalRequest {
            env_steps: rec.env_steps,
            side: rec.side,
            snapshot,
            episodes: cfg.eval.final_episodes,
        }) {
            wait_for(&mut fresh).await
        } else {
            None
        };
        best_summary = Some((rec, recheck));
    }
    metrics.update(Some(&st), Some(&standings), started.elapsed(), true)?;
    metrics.finish();
    let elapsed = started.elapsed().as_secs_f64();
    say!(
        "{} run {} ({} {}): {} env steps, {} updates, {} episodes, {} replacements in {:.1} s ({:.0} env steps/s)",
        if interrupted { "stopped" } else { "finished" },
        cfg.run_id,
        cfg.algo,
        cfg.game,
        st.env_steps,
        st.updates,
        standings.episodes,
        standings.history.len(),
        elapsed,
        (st.env_steps - start_steps) as f64 / elapsed.max(1e-9)
    );
    say!("{}", spac_league::client::format_standings(&standings));
    say!(
        "run directory: {}\n  policies: {}\n  checkpoints: {} (last: {})\n  metrics: {}",
        dir.display(),
        pol.display(),
        dir.join("checkpoints").display(),
        // Read after the learner stopped: its final checkpoint is written at shutdown, after
        // the last status.
        spac_learner::checkpoint::list(&dir.join("checkpoints"))
            .first()
            .and_then(|p| p.file_name())
            .map_or_else(|| "-".to_string(), |n| n.to_string_lossy().into_owned()),
        dir.join("metrics.csv").display()
    );
    Ok(TrainSummary {
        dir,
        env_steps: st.env_steps,
        updates: st.updates,
        episodes: standings.episodes,
        replacements: standings.history.len() as u64,
        evaluation,
        best: best_summary,
        pair,
    })
}
