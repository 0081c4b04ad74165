//! Argument definitions and dispatch for the `spac` binary.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, Subcommand};
use spac_env::GameKind;

use crate::eval::PolicyRef;

/// Self-Play Actor-Critic: train game-playing agents by self-play with a comprehensive critic.
#[derive(Debug, Parser)]
#[command(name = "spac", version, about, long_about = None)]
pub struct Cli {
    /// Log lines as text or as one JSON object per line (level filter: SPAC_LOG, default info).
    #[arg(
        long,
        global = true,
        value_enum,
        env = "SPAC_LOG_FORMAT",
        default_value_t
    )]
    pub log_format: crate::logging::LogFormat,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

impl Command {
    /// Whether the command serves or supervises processes for longer than one answer: a server
    /// role, `train` (league, learner and workers as children), `experiment`, or `bench` (which
    /// serves a league, a learner and workers in-process and scrapes their metrics over HTTP:
    /// with SIGPIPE's default action a write to a socket its peer had closed killed it, about
    /// one `bench e2e` in two). Such commands must not die of a closed pipe or socket.
    pub fn manages_processes(&self) -> bool {
        match self {
            Command::Train(_)
            | Command::Learner(_)
            | Command::Worker(_)
            | Command::Experiment(_)
            | Command::Bench { .. } => true,
            Command::League(l) => l.query.is_none(),
            _ => false,
        }
    }

    /// The role name log lines carry.
    pub fn role(&self) -> &'static str {
        match self {
            Command::Train(_) => "train",
            Command::League(l) if l.query.is_none() => "league",
            Command::League(_) => "league-client",
            Command::Learner(_) => "learner",
            Command::Worker(_) => "worker",
            Command::Pk(_) => "pk",
            Command::Eval(_) => "eval",
            Command::Render(_) => "render",
            Command::Plot(_) => "plot",
            Command::Experiment(_) => "experiment",
            Command::Games => "games",
            Command::Bench { .. } => "bench",
        }
    }
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train by self-play: league, learner and workers on this machine, with a progress bar and
    /// a run directory (`runs/<run-id>/`).
    Train(crate::train::TrainArgs),
    /// Serve the league (no subcommand), or query one.
    League(LeagueCmd),
    /// Serve the learner.
    Learner(crate::roles::LearnerArgs),
    /// Run a rollout worker.
    Worker(crate::roles::WorkerArgs),
    /// Head-to-head ("PK") between two policies, each on each side half the time.
    Pk(PkArgs),
    /// Evaluate one policy against random, scripted or another policy.
    Eval(EvalArgs),
    /// Play one episode (built-in players or trained policies) and write it as an animated GIF.
    Render(RenderArgs),
    /// Draw learning curves of run directories (their metrics.csv) as PNG and SVG.
    Plot(crate::plot_cli::PlotArgs),
    /// Reproduce one of the paper's figures: train every arm for every seed, evaluate at
    /// checkpoints, write CSV, a summary and the figure (resumable).
    Experiment(crate::experiment::ExperimentArgs),
    /// List the games with their observation, state and action sizes.
    Games,
    /// Print machine-readable throughput figures.
    Bench {
        /// What to measure.
        #[command(subcommand)]
        what: BenchWhat,
    },
}

/// `spac league`: serve, or a client subcommand.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct LeagueCmd {
    /// Client subcommands (none: serve the league).
    #[command(subcommand)]
    pub query: Option<LeagueQuery>,
    /// Serving arguments.
    #[command(flatten)]
    pub serve: crate::roles::LeagueArgs,
}

/// Client subcommands of `spac league`.
#[derive(Debug, Subcommand)]
pub enum LeagueQuery {
    /// Ratings, champion and replacement history of a run.
    Standings(QueryArgs),
    /// Follow a run's replacements live (catching up first).
    Watch {
        /// Which league and run.
        #[command(flatten)]
        q: QueryArgs,
        /// Start after this replacement sequence number.
        #[arg(long, default_value_t = 0)]
        after: u64,
        /// Keep retrying an unreachable league for ever.
        #[arg(long)]
        follow: bool,
        /// Without `--follow`: seconds to keep retrying an unreachable league before giving up.
        #[arg(long, default_value_t = 30)]
        give_up: u64,
    },
    /// Every replacement of a run, in order.
    History(QueryArgs),
    /// The runs the league knows.
    Runs {
        /// League address.
        #[arg(long, default_value = "127.0.0.1:50050")]
        addr: String,
    },
    /// Round-robin PK among a run's best-rated stored snapshots: every pair's games are
    /// reported to the league (ReportRatings), which updates those snapshots' ratings (never the
    /// episodes or replacements); prints the league's updated ratings next to a tournament-only
    /// Elo.
    Tournament {
        /// Which league and run.
        #[command(flatten)]
        q: QueryArgs,
        /// Snapshots taking part (the best-rated ones that have stored weights).
        #[arg(long, default_value_t = 6)]
        top: usize,
        /// Episodes per pair (each policy on each side half the time).
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Play and print only: report nothing to the league.
        #[arg(long)]
        dry_run: bool,
    },
}

/// Which league and run a query is about.
#[derive(Debug, clap::Args)]
pub struct QueryArgs {
    /// League address.
    #[arg(long, default_value = "127.0.0.1:50050")]
    pub addr: String,
    /// Run id (default with `--db`: the name of the directory holding the database).
    #[arg(long, required_unless_present = "db")]
    pub run: Option<String>,
    /// Read a league database file directly (`runs/<id>/league.db`), without a league server
    /// (standings and history).
    #[arg(long, conflicts_with = "addr")]
    pub db: Option<std::path::PathBuf>,
}

impl QueryArgs {
    /// The run id: `--run`, or the directory name of `--db`.
    pub fn run_id(&self) -> anyhow::Result<String> {
        if let Some(r) = &self.run {
            return Ok(r.clone());
        }
        self.db
            .as_ref()
            .and_then(|db| db.canonicalize().ok())
            .and_then(|db| Some(db.parent()?.file_name()?.to_str()?.to_string()))
            .ok_or_else(|| anyhow::anyhow!("name the run with --run"))
    }
}

/// Options of a PK series.
#[derive(Debug, clap::Args)]
pub struct PkOpts {
    /// The game (default: the policies' game).
    #[arg(long, value_parser = parse_game)]
    pub game: Option<GameKind>,
    /// Episodes to play.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Seed of the episodes and of random players.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Return difference at or below which an episode is a draw.
    #[arg(long, default_value_t = 0.0)]
    pub draw_margin: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Token file for `league://` policies (sent only there; without it, and without TLS, a
    /// league:// reference sends no token).
    #[arg(long, value_name = "FILE")]
    pub league_token_file: Option<PathBuf>,
}

/// Arguments of `spac pk`.
#[derive(Debug, clap::Args)]
pub struct PkArgs {
    /// Policy A: `random`, `scripted`, a policy file, or a run directory (`runs/<id>[:side]`).
    pub a: String,
    /// Policy B, the same forms.
    pub b: String,
    /// Series options.
    #[command(flatten)]
    pub opts: PkOpts,
}

/// Arguments of `spac eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The policy to evaluate (policy file or run directory).
    pub policy: String,
    /// Opponent: `random`, `scripted`, or a (well-trained) policy.
    #[arg(long, default_value = "random")]
    pub vs: String,
    /// Series options.
    #[command(flatten)]
    pub opts: PkOpts,
}

fn pk_command(a: &str, b: &str, o: &PkOpts) -> anyhow::Result<()> {
    if let Some(f) = &o.league_token_file {
        let _ = crate::eval::LEAGUE_TOKEN_FILE.set(f.clone());
    }
    let (a, b): (PolicyRef, PolicyRef) = (a.parse()?, b.parse()?);
    let game = crate::eval::resolve_game(o.game, &[&a, &b])?;
    anyhow::ensure!(o.draw_margin >= 0.0, "--draw-margin must be at least 0");
    if game == GameKind::PongCoop {
        // Partners, not opponents: compare the pairs each policy makes.
        let r = crate::eval::pairs(game, &a, &b, o.episodes, o.seed)?;
        if o.json {
            println!(
                "{}",
                serde_json::json!({ "game": game.name(), "cooperative": true, "pairs": r })
            );
        } else {
            print!("{}", crate::eval::format_pairs(game, &r));
        }
        return Ok(());
    }
    let r = crate::eval::pk(game, &a, &b, o.episodes, o.seed, o.draw_margin)?;
    if o.json {
        println!("{}", crate::eval::json(game, &a, &b, &r));
    } else {
        print!("{}", crate::eval::format(game, &a, &b, &r));
    }
    Ok(())
}

/// Arguments of `spac render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The game to play (default: the policies' game, or pong with built-in players).
    #[arg(long, value_parser = parse_game)]
    pub game: Option<GameKind>,
    /// Output GIF file.
    #[arg(long, default_value = "episode.gif")]
    pub out: PathBuf,
    /// Policy on side 0 (blue): `random`, `scripted`, a policy file or a run directory.
    #[arg(value_name = "POLICY")]
    pub policy: Option<String>,
    /// Policy on side 1 (red) when POLICY is given (default: random).
    #[arg(long)]
    pub vs: Option<String>,
    /// Player on side 0 (blue) when no POLICY is given (with a POLICY: use `--vs` for red).
    #[arg(long, default_value = "scripted", conflicts_with = "policy")]
    pub blue: String,
    /// Player on side 1 (red) when no POLICY is given.
    #[arg(long, default_value = "random", conflicts_with = "policy")]
    pub red: String,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image width in pixels.
    #[arg(long, default_value_t = 480)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 320)]
    pub height: u32,
    /// Episodes played one after the other into the GIF (seeds SEED, SEED+1, ...); the score
    /// drawn on the frames adds up their points. A tennis episode is one point.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub episodes: u32,
    /// Frames per second (default: real time, at most 50). Fewer frames make a smaller file;
    /// the GIF still plays at game speed.
    #[arg(long, value_parser = parse_fps)]
    pub fps: Option<f32>,
    /// Token file for `league://` policies (sent only there; without it, and without TLS, a
    /// league:// reference sends no token).
    #[arg(long, value_name = "FILE")]
    pub league_token_file: Option<PathBuf>,
}

fn parse_fps(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(f) if f.is_finite() && (1.0..=50.0).contains(&f) => Ok(f),
        Ok(_) => Err(format!(
            "{s} frames per second: give 1 to 50 (GIF viewers cannot show more than 50)"
        )),
        Err(_) => Err(format!("{s:?} is not a number of frames per second")),
    }
}

/// `spac bench` targets.
#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// Env-steps per second of a VecGame on one core, for each game.
    Games {
        /// Games to measure (default: all).
        #[arg(long = "game", value_parser = parse_game)]
        games: Vec<GameKind>,
        /// Instances in the VecGame.
        #[arg(long, default_value_t = 64)]
        envs: usize,
        /// Seconds to measure each game.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// One side's (SPAC-)DDPG update and actor inference on the PyTorch peer's shapes.
    Model {
        /// Batch sizes to time.
        #[arg(long = "batch", default_values_t = [32usize, 256, 1024])]
        batches: Vec<usize>,
        /// Timed updates per batch size (after a tenth as many warm-up updates).
        #[arg(long, default_value_t = 500)]
        updates: usize,
    },
    /// The local training loop on one core at each game's committed `spac train` preset:
    /// env-steps/s and updates/s, one line per game.
    Train {
        /// Games to measure (default: all).
        #[arg(long = "game", value_parser = parse_game)]
        games: Vec<GameKind>,
        /// Seconds of timed training per game (after the warm-up).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// The push preset trained by the local loop and by league + learner + workers over
    /// loopback gRPC: env-steps/s, updates/s, and how long the learner waited for data.
    E2e {
        /// Environment steps over all workers.
        #[arg(long, default_value_t = 60_000)]
        env_steps: u64,
        /// Rollout workers of the gRPC run.
        #[arg(long, default_value_t = 2)]
        workers: usize,
        /// Environments per worker (the local loop steps workers x envs).
        #[arg(long, default_value_t = 8)]
        envs: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// gRPC run: serve Prometheus metrics and scrape them every this many ms (0: no
        /// metrics), to measure what observability costs.
        #[arg(long, default_value_t = 0)]
        scrape_ms: u64,
    },
    /// The league's database bytes and Standings latency as a strict run's results, versions
    /// and snapshots accumulate (a league served in-process, reporters over loopback gRPC).
    League {
        /// Results reported in all.
        #[arg(long, default_value_t = 1_000_000)]
        episodes: u64,
        /// Concurrent reporters (distinct worker ids).
        #[arg(long, default_value_t = 4)]
        clients: usize,
        /// Episodes per announced version pair (10: 1M episodes rate 200k versions).
        #[arg(long, default_value_t = 10)]
        versions_every: u64,
        /// Episodes per published snapshot (a real push actor).
        #[arg(long, default_value_t = 1_000)]
        snapshot_every: u64,
        /// Episodes between printed lines.
        #[arg(long, default_value_t = 100_000)]
        report_every: u64,
        /// Directory of the database (default: a fresh temporary directory; the database's
        /// size does not depend on the file system, its speed does).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Transitions per second through one StreamTransitions stream to a decode-and-ack server.
    Transport {
        /// Transitions per batch (one line each).
        #[arg(long = "batch-transitions", default_values_t = [128usize, 1024])]
        batch_transitions: Vec<usize>,
        /// Seconds to measure each batch size.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Unacknowledged batches in flight (a worker's max_unacked).
        #[arg(long, default_value_t = 8)]
        window: usize,
    },
}

pub(crate) fn parse_game(s: &str) -> Result<GameKind, String> {
    s.parse::<GameKind>().map_err(|e| e.to_string())
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Train(a) => {
            crate::train::train(a)?;
        }
        Command::League(l) => match l.query {
            None => crate::roles::league(l.serve)?,
            Some(q) => crate::league_cli::query(q)?,
        },
        Command::Learner(a) => crate::roles::learner(a)?,
        Command::Worker(a) => crate::roles::worker(a)?,
        Command::Pk(a) => pk_command(&a.a, &a.b, &a.opts)?,
        Command::Eval(a) => pk_command(&a.policy, &a.vs, &a.opts)?,
        Command::Render(a) => {
            if let Some(f) = &a.league_token_file {
                let _ = crate::eval::LEAGUE_TOKEN_FILE.set(f.clone());
            }
            let (blue, red): (PolicyRef, PolicyRef) = match &a.policy {
                Some(p) => (p.parse()?, a.vs.as_deref().unwrap_or("random").parse()?),
                None => (a.blue.parse()?, a.red.parse()?),
            };
            let any_file = [&blue, &red]
                .iter()
                .any(|p| matches!(p, PolicyRef::File(_)));
            let game = match a.game {
                None if !any_file => GameKind::Pong,
                g => crate::eval::resolve_game(g, &[&blue, &red])?,
            };
            let filming = spac_env::render::Filming {
                size: (a.width, a.height),
                episodes: a.episodes as usize,
                fps: a.fps,
            };
            let r = crate::render::render(game, [&blue, &red], a.seed, &a.out, filming)?;
            let mut total = spac_env::EpisodeSummary::default();
            for s in &r.episodes {
                total.length += s.length;
                total.returns[0] += s.returns[0];
                total.returns[1] += s.returns[1];
                total.events += s.events;
            }
            let e = &total.events;
            let n = r.episodes.len();
            let what = if n == 1 {
                format!("{game} ({} steps)", total.length)
            } else {
                format!("{n} episodes of {game} ({} steps)", total.length)
            };
            println!(
                "rendered {what} to {}: {} frames at {:.0} fps, {:.1} s; returns blue {:.3}, red {:.3}; \
                 score {}-{}, ball touches {}/{}, misses {}/{} (blue/red)",
                a.out.display(),
                r.frames,
                r.fps,
                r.seconds,
                total.returns[0],
                total.returns[1],
                e.scores[0],
                e.scores[1],
                e.hits[0],
                e.hits[1],
                e.misses[0],
                e.misses[1]
            );
        }
        Command::Plot(a) => {
            let (png, svg) = crate::plot_cli::plot(&a)?;
            println!("wrote {}", png.display());
            println!("wrote {}", svg.display());
        }
        Command::Experiment(a) => {
            let o = crate::experiment::run(&a)?;
            print!("{}", o.summary);
            println!(
                "{}: {} training runs and {} evaluations done now; wrote results.csv, figure.csv, \
                 summary.md, figure.png and figure.svg",
                o.dir.display(),
                o.runs_trained,
                o.evaluations_done
            );
        }
        Command::Games => {
            println!("game       players obs state action max_steps dt");
            for k in GameKind::ALL {
                let s = k.spec();
                println!(
                    "{:<10} {:>7} {:>3} {:>5} {:>6} {:>9} {}",
                    k.name(),
                    s.players,
                    s.obs_dim,
                    s.state_dim(),
                    s.action_dim,
                    s.max_steps,
                    s.dt
                );
            }
        }
        Command::Bench { what } => match what {
            BenchWhat::Games {
                games,
                envs,
                seconds,
                seed,
            } => {
                anyhow::ensure!(envs > 0, "--envs must be at least 1");
                let (games, time) = bench_games(games, seconds)?;
                for g in games {
                    println!("{}", crate::bench::games(g, envs, time, seed)?.line());
                }
            }
            BenchWhat::Train {
                games,
                seconds,
                seed,
            } => {
                let (games, time) = bench_games(games, seconds)?;
                for g in games {
                    println!("{}", crate::bench::train(g, time, seed)?.line());
                }
            }
            BenchWhat::Model { batches, updates } => {
                anyhow::ensure!(updates >= 2, "--updates must be at least 2");
                for b in batches {
                    anyhow::ensure!(b > 0, "--batch must be at least 1");
                    let t = crate::bench::model_updates(b, updates, (updates / 10).max(1))?;
                    println!(
                        "bench model algo=spac-ddpg batch={} us_per_update={:.1} us_p10={:.1} us_p90={:.1} two_sides_us={:.1} pair_us={:.1}",
                        t.batch, t.one_side_us, t.p10_p90.0, t.p10_p90.1, t.two_sides_us, t.pair_us
                    );
                }
                for b in [32usize, 256, 1024] {
                    let us = crate::bench::ppo_update(b, 128, 3)?;
                    println!(
                        "bench model algo=spac-ppo minibatch={b} us_per_minibatch_step={us:.1}"
                    );
                }
                let (candle, fast) = crate::bench::actor_b1(20_000)?;
                println!("bench model actor_b1_us={fast:.2} candle_actor_b1_us={candle:.2}");
            }
            BenchWhat::E2e {
                env_steps,
                workers,
                envs,
                seed,
                scrape_ms,
            } => crate::bench_e2e::e2e_command(&crate::bench_e2e::E2eParams {
                env_steps,
                workers,
                envs,
                seed,
                scrape_ms,
            })?,
            BenchWhat::League {
                episodes,
                clients,
                versions_every,
                snapshot_every,
                report_every,
                dir,
            } => {
                crate::bench_league::league_command(&crate::bench_league::LeagueBenchParams {
                    episodes,
                    clients,
                    versions_every,
                    snapshot_every,
                    report_every,
                    dir,
                })?;
            }
            BenchWhat::Transport {
                batch_transitions,
                seconds,
                window,
            } => {
                crate::bench_e2e::transport::transport_command(&batch_transitions, seconds, window)?
            }
        },
    }
    Ok(())
}

/// The games a `spac bench` command measures (all when none is named) and its checked time.
fn bench_games(games: Vec<GameKind>, seconds: f64) -> anyhow::Result<(Vec<GameKind>, Duration)> {
    anyhow::ensure!(
        seconds.is_finite() && seconds > 0.0,
        "--seconds must be a positive number"
    );
    let games = if games.is_empty() {
        GameKind::ALL.to_vec()
    } else {
        games
    };
    Ok((games, Duration::from_secs_f64(seconds)))
}

/// Parses a count of steps or episodes as people and presets write it: `60000`, `60_000`,
/// `60k`, `2M`, `1G` (decimal). A negative or zero count, or anything else, gets a message
/// saying what is accepted.
pub fn parse_count(s: &str) -> Result<u64, String> {
    let t = s.trim().replace('_', "");
    let what = || format!("`{s}` is not a count of steps: write e.g. 60000, 60_000, 60k or 2M");
    if t.starts_with('-') {
        return Err(format!(
            "`{s}` is negative: a count of steps must be at least 1"
        ));
    }
    let (digits, scale) = match t.char_indices().last() {
        Some((i, 'k' | 'K')) => (&t[..i], 1_000),
        Some((i, 'm' | 'M')) => (&t[..i], 1_000_000),
        Some((i, 'g' | 'G')) => (&t[..i], 1_000_000_000),
        _ => (t.as_str(), 1),
    };
    let n = if let Ok(n) = digits.parse::<u64>() {
        n.checked_mul(scale).ok_or_else(what)?
    } else {
        // `1.5M`
        let x: f64 = digits.parse().map_err(|_| what())?;
        let v = x * scale as f64;
        if !(v.is_finite() && v >= 0.0 && v <= u64::MAX as f64 && v.fract() == 0.0) {
            return Err(what());
        }
        v as u64
    };
    if n == 0 {
        return Err(format!(
            "`{s}` is zero: a count of steps must be at least 1"
        ));
    }
    Ok(n)
}

#[cfg(test)]
mod count_tests {
    use super::parse_count;

    #[test]
    fn counts_are_read_as_presets_write_them() {
        for (s, n) in [
            ("60000", 60_000),
            ("60_000", 60_000),
            ("60k", 60_000),
            ("2M", 2_000_000),
            ("1.5M", 1_500_000),
            ("1G", 1_000_000_000),
        ] {
            assert_eq!(parse_count(s), Ok(n), "{s}");
        }
        assert!(parse_count("-5").unwrap_err().contains("negative"));
        assert!(parse_count("0").unwrap_err().contains("zero"));
        for bad in ["ten", "1.5", "5x", "", "99999999999999999999k"] {
            assert!(parse_count(bad).unwrap_err().contains("60_000"), "{bad}");
        }
    }
}
