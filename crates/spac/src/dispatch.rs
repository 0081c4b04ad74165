//! Runs a parsed command: each subcommand handed to the module (or library) that does it.
//! Nothing imports this module but the crate root, so it may use every other one.

use std::time::Duration;

use anyhow::Context;

use spac_env::{GameDef, GameKind};
use spac_lab::eval::PolicyRef;

use crate::cli::{BenchWhat, Cli, Command, PkOpts};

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
        Command::Exploit(a) => exploit_command(&a)?,
        Command::Probe { what } => crate::probe_cli::probe(what)?,
        Command::Export(a) => crate::export::export(&a)?,
        Command::Render(a) => {
            if let Some(f) = &a.league_token_file {
                let _ = spac_lab::eval::LEAGUE_TOKEN_FILE.set(f.clone());
            }
            let (blue, red): (PolicyRef, PolicyRef) = match &a.policy {
                Some(p) => (p.parse()?, a.vs.as_deref().unwrap_or("random").parse()?),
                None => (a.blue.parse()?, a.red.parse()?),
            };
            // A policy (file, run, league) names its game; built-in players alone film pong.
            let named = match &a.game {
                Some(g) if g.contains("://") => anyhow::bail!(
                    "spac render draws the games it knows; {g} is an outside environment, which \
                     renders itself: export the policy (`spac export POLICY --onnx p.onnx \
                     --action-bounds ...`) and film it in its own environment with `python -m \
                     spac_env_server play ENTRY --policy p.onnx --gif out.gif`"
                ),
                Some(g) => Some(GameDef::resolve(g)?),
                None => None,
            };
            let game =
                spac_lab::eval::resolve_game_or(named, &[&blue, &red], Some(GameKind::Pong))?;
            let game = game.kind().with_context(|| {
                format!(
                    "spac render draws the games it knows; {game} is an outside environment, \
                     which renders itself: export the policy (`spac export POLICY --onnx p.onnx \
                     --action-bounds ...`) and film it in its own environment with `python -m \
                     spac_env_server play ENTRY --policy p.onnx --gif out.gif`"
                )
            })?;
            let filming = spac_env::render::Filming {
                size: (a.width, a.height),
                episodes: a.episodes as usize,
                fps: a.fps,
            };
            anyhow::ensure!(
                a.out
                    .extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("gif")),
                "--out {}: spac render writes an animated GIF; name the file *.gif",
                a.out.display()
            );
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
            // Push has no ball: its events would read as zeros.
            let ball = if game == GameKind::Push {
                String::new()
            } else {
                format!(
                    "; score {}-{}, ball touches {}/{}, misses {}/{} (blue/red)",
                    e.scores[0], e.scores[1], e.hits[0], e.hits[1], e.misses[0], e.misses[1]
                )
            };
            println!(
                "rendered {what} to {}: {} frames at {:.0} fps, {:.1} s; returns blue {:.3}, red {:.3}{ball}",
                a.out.display(),
                r.frames,
                r.fps,
                r.seconds,
                total.returns[0],
                total.returns[1],
            );
        }
        Command::Plot(a) => {
            let (png, svg) = spac_lab::curves::plot(&a.request())?;
            println!("wrote {}", png.display());
            println!("wrote {}", svg.display());
        }
        Command::Experiment(a) => {
            let o = spac_lab::experiment::run(&a.to_options())?;
            print!("{}", o.summary);
            if a.redraw {
                println!(
                    "{}: redrawn from experiment.toml and results.csv; wrote figure.csv, \
                     summary.md, figure.png and figure.svg",
                    o.dir.display()
                );
                return Ok(());
            }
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
            for k in spac_env::def::all() {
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
            BenchWhat::Env(b) => {
                for line in spac_bench::env::bench_env(&b)? {
                    println!("{line}");
                }
            }
            BenchWhat::Games {
                games,
                envs,
                seconds,
                seed,
            } => {
                anyhow::ensure!(envs > 0, "--envs must be at least 1");
                let (games, time) = bench_games(games, seconds)?;
                for g in games {
                    println!("{}", spac_bench::games(g, envs, time, seed)?.line());
                }
            }
            BenchWhat::Train {
                games,
                seconds,
                seed,
            } => {
                let (games, time) = bench_games(games, seconds)?;
                for g in games {
                    println!("{}", spac_bench::train(g, time, seed)?.line());
                }
            }
            BenchWhat::Model { batches, updates } => {
                anyhow::ensure!(updates >= 2, "--updates must be at least 2");
                for b in batches {
                    anyhow::ensure!(b > 0, "--batch must be at least 1");
                    let t = spac_bench::model_updates(b, updates, (updates / 10).max(1))?;
                    println!(
                        "bench model algo=spac-ddpg batch={} us_per_update={:.1} us_p10={:.1} us_p90={:.1} two_sides_us={:.1} pair_us={:.1} pair_frozen_us={:.1}",
                        t.batch,
                        t.one_side_us,
                        t.p10_p90.0,
                        t.p10_p90.1,
                        t.two_sides_us,
                        t.pair_us,
                        t.pair_frozen_us
                    );
                }
                for b in [32usize, 256, 1024] {
                    let us = spac_bench::ppo_update(b, 128, 3)?;
                    println!(
                        "bench model algo=spac-ppo minibatch={b} us_per_minibatch_step={us:.1}"
                    );
                }
                let (candle, fast) = spac_bench::actor_b1(20_000)?;
                println!("bench model actor_b1_us={fast:.2} candle_actor_b1_us={candle:.2}");
            }
            BenchWhat::E2e {
                env_steps,
                workers,
                envs,
                seed,
                scrape_ms,
            } => spac_bench::e2e::e2e_command(&spac_bench::e2e::E2eParams {
                env_steps,
                workers,
                envs,
                seed,
                scrape_ms,
            })?,
            BenchWhat::League {
                episodes,
                clients,
                batch,
                versions_every,
                snapshot_every,
                report_every,
                dir,
            } => {
                spac_bench::league::league_command(&spac_bench::league::LeagueBenchParams {
                    episodes,
                    clients,
                    batch,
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
                spac_bench::e2e::transport::transport_command(&batch_transitions, seconds, window)?
            }
        },
    }
    Ok(())
}

fn pk_command(a: &str, b: &str, o: &PkOpts) -> anyhow::Result<()> {
    if let Some(f) = &o.league_token_file {
        let _ = spac_lab::eval::LEAGUE_TOKEN_FILE.set(f.clone());
    }
    let (a, b): (PolicyRef, PolicyRef) = (a.parse()?, b.parse()?);
    let named = o.game.as_deref().map(GameDef::resolve).transpose()?;
    let game = &spac_lab::eval::resolve_game(named, &[&a, &b])?;
    anyhow::ensure!(o.draw_margin >= 0.0, "--draw-margin must be at least 0");
    if game.kind() == Some(GameKind::PongCoop) {
        // Partners, not opponents: compare the pairs each policy makes.
        let r = spac_lab::eval::pairs(game, &a, &b, o.episodes, o.seed)?;
        if o.json {
            println!(
                "{}",
                serde_json::json!({ "game": game.name(), "cooperative": true, "pairs": r })
            );
        } else {
            print!("{}", spac_lab::eval::format_pairs(game, &r));
        }
        return Ok(());
    }
    let r = spac_lab::eval::pk(
        game,
        &a,
        &b,
        o.episodes,
        o.seed,
        o.draw_margin,
        o.a_side.map(|s| s as usize),
    )?;
    if o.json {
        let mut j = spac_lab::eval::json(game, &a, &b, &r);
        // Which side A played in every episode (absent: each side half the time).
        if let Some(s) = o.a_side {
            j["a_side"] = serde_json::json!(s);
        }
        println!("{j}");
    } else {
        let seat = o.a_side.map(|s| s as usize);
        print!("{}", spac_lab::eval::format(game, &a, &b, &r, seat));
    }
    Ok(())
}

fn exploit_command(a: &crate::cli::ExploitArgs) -> anyhow::Result<()> {
    let target: PolicyRef = a.policy.parse()?;
    let named = a.game.as_deref().map(GameDef::resolve).transpose()?;
    let game = spac_lab::eval::resolve_game(named, &[&target])?;
    anyhow::ensure!(
        game.kind() != Some(GameKind::PongCoop),
        "pong-coop is cooperative: there is nothing to exploit"
    );
    anyhow::ensure!(a.checkpoints >= 1, "--checkpoints must be at least 1");
    anyhow::ensure!(
        a.episodes >= 2 && a.curve_episodes >= 2,
        "--episodes and --curve-episodes must be at least 2"
    );
    let train = match &a.config {
        Some(c) => spac_lab::TrainConfig::load(c)?,
        // An outside environment has no preset of its own: the push preset (MPE's push).
        None if game.kind().is_none() => spac_lab::TrainConfig::load("push")?,
        None => spac_lab::TrainConfig::for_game(game.name())?,
    };
    anyhow::ensure!(
        game.kind().is_none() || train.game == game.name(),
        "config `{}` is for {}, the policy plays {game}",
        a.config.as_deref().unwrap_or(game.name()),
        train.game
    );
    let job = spac_lab::exploit::ExploitJob {
        target,
        game: game.clone(),
        cfg: spac_model::exploit::ExploitConfig {
            env_steps: a.env_steps,
            envs: train.worker.envs,
            seed: a.seed,
            shaping: train.worker.shaping,
            checkpoints: a.checkpoints,
            curve_episodes: a.curve_episodes,
            final_episodes: a.episodes,
            draw_margin: train.league.draw_margin,
        },
        train,
    };
    let label = job.target.label();
    let started = std::time::Instant::now();
    let r = spac_lab::exploit::run(&job, |p| {
        eprintln!(
            "{} env steps: best response vs {label} {:+.3} ± {:.3} ({} won, {} drawn, {} lost)",
            p.env_steps, p.pk.margin, p.pk.margin_ci95, p.pk.a.wins, p.pk.a.draws, p.pk.a.losses
        );
    })?;
    let last = r.last().context("no measurement")?;
    let json = serde_json::json!({
        "game": game.name(),
        "target": label,
        "algo": job.train.algo.name(),
        "env_steps": a.env_steps,
        "seed": a.seed,
        "exploitability": last.margin,
        "ci95": last.margin_ci95,
        "report": r,
        "wall_s": started.elapsed().as_secs_f64(),
    });
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(dir.join("curve.csv"), spac_lab::exploit::curve_csv(&r))?;
        std::fs::write(
            dir.join("exploit.json"),
            serde_json::to_string_pretty(&json)?,
        )?;
    }
    if a.json {
        println!("{json}");
    } else {
        println!(
            "exploitability of {label} ({game}): a best response trained for {} env steps ({}) \
             beats it by {:+.3} ± {:.3} per episode over {} episodes ({} won, {} drawn, {} lost){}",
            a.env_steps,
            job.train.algo.name(),
            last.margin,
            last.margin_ci95,
            last.a.episodes,
            last.a.wins,
            last.a.draws,
            last.a.losses,
            if last.a_significantly_better() {
                ""
            } else {
                "; not significantly above 0"
            }
        );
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
