//! The run itself: league, learner and workers started in order, then followed until the
//! budget is played (or Ctrl-C): progress and metrics, the periodic evaluations, and at the end
//! the final policies, their evaluation and the summary.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::TrainConfig;
use anyhow::Context;
use spac_proto::v1;

use super::TrainSummary;
use super::evaluate::{Best, fetch_policy, leader, pair_rally, wait_for};
use super::metrics::Metrics;
use super::role::{Role, crash_report, write_toml};

/// Runs the whole tree of processes for `cfg` in `dir`.
pub(super) async fn run(
    cfg: TrainConfig,
    game: spac_env::GameDef,
    dir: PathBuf,
    no_progress: bool,
) -> anyhow::Result<TrainSummary> {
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
    tell!(
        "league of run {} at {league_addr} (`spac league standings --addr {league_addr} --run {}` \
         while it runs; `--db {}` after)",
        cfg.run_id,
        cfg.run_id,
        dir.join("league.db").display()
    );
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
    let first = async {
        let mut lc =
            v1::learner_client::LearnerClient::new(spac_rpc::connect(&learner_addr, &net).await?)
                .max_decoding_message_size(net.max_message_bytes);
        let status = lc
            .status(v1::LearnerStatusRequest {
                run_id: cfg.run_id.clone(),
            })
            .await?
            .into_inner();
        anyhow::Ok((lc, status))
    };
    let (mut lc, status) = match first.await {
        Ok(r) => r,
        // A learner (or league) that died at start: name it and its log, not the transport.
        Err(e) => return Err(died_at_start(&logs, [&mut league, &mut learner], e).await),
    };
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
    let mut evaluator =
        spac_model::Evaluator::spawn(&game, spac_env::derive_seed(cfg.seed, 0xe7a1, 0))?;
    let mut best = Best::open(&dir.join("policies"))?;
    let mut averaged = super::averaged::Averaged::open(&cfg, &game, &dir)?;
    let every = cfg.eval.interval(cfg.env_steps);
    let mut next_eval = (start_steps / every + 1) * every;
    let started = Instant::now();
    let mut interrupted = false;
    let mut last_row = Instant::now() - Duration::from_secs(3600);
    let stop = super::stop::requested();
    tokio::pin!(stop);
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
                    let new_best = best.observe(&e)?;
                    if new_best {
                        tracing::debug!(
                            env_steps = e.env_steps,
                            side = e.side,
                            version = e.version,
                            yardstick = e.yardstick().0,
                            margin = e.yardstick().1.margin,
                            "new best policy against the yardstick"
                        );
                    }
                    metrics.evaluation(e, new_best)?
                }
                Err(e) => tracing::warn!(error = %e, "evaluation failed"),
            }
        }
        if let Some(a) = averaged.as_mut() {
            a.poll()?;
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
                    if let Some(a) = averaged.as_mut() {
                        a.submit(&mut lc, &cfg.run_id, side, st.env_steps).await;
                    }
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
            how = &mut stop => {
                interrupted = true;
                metrics.note(&format!(
                    "{how}: stopping in order (final policies, evaluation, summary); \
                     {how} again stops at once"
                ));
                super::stop::exit_on_a_second_request();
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
    let averaged_files = match averaged.as_mut() {
        Some(a) => a.finish(&mut lc, &cfg.run_id, &pol).await?,
        None => Vec::new(),
    };
    let st = lc
        .status(v1::LearnerStatusRequest {
            run_id: cfg.run_id.clone(),
        })
        .await?
        .into_inner();
    let averaged_finals = match averaged.as_mut() {
        Some(a) => {
            a.evaluate_finals(st.env_steps, cfg.eval.final_episodes)
                .await
        }
        None => Vec::new(),
    };
    learner.stop(Duration::from_secs(120)).await;
    let standings = league_client
        .standings(v1::StandingsRequest {
            run_id: cfg.run_id.clone(),
            ..Default::default()
        })
        .await?
        .into_inner();
    // The run's one champion (the gate's last promotion): what the summary, the final PK and
    // `RUN:champion` all name. Sides that are not mirror images have one each
    // (`RUN:champion0`, `RUN:champion1`).
    use v1::get_policy_request::Which;
    let wanted = if game.mirrored() {
        vec![Which::Champion(true)]
    } else {
        vec![
            Which::ChampionOf(v1::Side::Zero as i32),
            Which::ChampionOf(v1::Side::One as i32),
        ]
    };
    let mut champions = Vec::with_capacity(wanted.len());
    for which in wanted {
        champions.push(
            match league_client
                .get_policy(v1::GetPolicyRequest {
                    run_id: cfg.run_id.clone(),
                    which: Some(which),
                })
                .await
            {
                Ok(p) => spac_proto::snapshot_from_wire(&p.into_inner()).ok(),
                Err(s) => {
                    tracing::info!(why = s.message(), "no champion to evaluate");
                    None
                }
            },
        );
    }
    league.stop(Duration::from_secs(30)).await;
    // The final evaluation of the leading side, from the snapshot fetched above, on the
    // evaluation thread (CPU work stays off the runtime); first the periodic one still running.
    if let Some(e) = wait_for(&mut evaluator).await {
        let new_best = best.observe(&e)?;
        metrics.evaluation(e, new_best)?;
        // Its row, before the final evaluation replaces it.
        metrics.update(Some(&st), Some(&standings), started.elapsed(), false)?;
    }
    // Cooperative pong: the pair's rally is what the game is about (a margin between the two
    // partners, or against random, says nothing there).
    let pair = match (&finals[0], &finals[1]) {
        (Some(a), Some(b)) if game.kind() == Some(spac_env::GameKind::PongCoop) => {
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
    // The champion's snapshot; without one (no snapshot has passed the gate), the final
    // policy of the side ahead, and the summary says which. With fixed sides, each side's
    // champion (or its final policy), on its own side.
    let fixed = champions.len() == 2;
    let mut evaluations = Vec::with_capacity(champions.len());
    for (i, champion) in champions.into_iter().enumerate() {
        let is_champion = champion.is_some();
        let (side, candidate) = match champion {
            Some((s, snap)) => (s.index(), Some(snap)),
            None if fixed => (i, finals[i].take()),
            None => {
                let side = leader(Some(&standings));
                (side, finals[side].take())
            }
        };
        if let Some(snapshot) = candidate
            && best.submit(
                &mut evaluator,
                spac_model::EvalRequest {
                    env_steps: st.env_steps,
                    side,
                    snapshot,
                    episodes: cfg.eval.final_episodes,
                },
            )
            && let Some(e) = wait_for(&mut evaluator).await
        {
            let new_best = best.observe(&e)?;
            metrics.evaluation(e.clone(), new_best)?;
            evaluations.push((is_champion, e));
        }
    }
    // The best policy's margin on the episodes that selected it is biased upwards: re-check it
    // on episodes no selection has seen (another evaluation seed).
    let mut best_summary = None;
    if let (Some(rec), Some(snapshot)) = (best.record.clone(), best.snapshot.clone()) {
        let mut fresh =
            spac_model::Evaluator::spawn(&game, spac_env::derive_seed(cfg.seed, 0xbe57, 1))?;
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
    let mut text = String::new();
    let _ = writeln!(
        text,
        "{} run {} ({} {}): {} env steps, {} updates, {} episodes, {} replacement{} in {:.1} s ({:.0} env steps/s)",
        if interrupted { "stopped" } else { "finished" },
        cfg.run_id,
        cfg.algo,
        cfg.game,
        st.env_steps,
        st.updates,
        standings.episodes,
        standings.history.len(),
        if standings.history.len() == 1 {
            ""
        } else {
            "s"
        },
        elapsed,
        (st.env_steps - start_steps) as f64 / elapsed.max(1e-9)
    );
    // Cooperative pong: the pair's rally is the result, first; the league's contest lines
    // after it are bookkeeping.
    if let Some(p) = &pair {
        let _ = writeln!(text, "{p}");
    }
    let _ = writeln!(
        text,
        "{}",
        spac_league::client::format_standings(&standings)
    );
    let _ = writeln!(
        text,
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
    super::averaged::summary(&mut text, &averaged_files, &averaged_finals, &dir);
    say!("{}", text.trim_end());
    Ok(TrainSummary {
        dir,
        env_steps: st.env_steps,
        updates: st.updates,
        episodes: standings.episodes,
        replacements: standings.history.len() as u64,
        evaluations,
        fixed_sides: fixed,
        best: best_summary,
        pair,
        text,
    })
}

/// The error of a start that failed with `e`: the first of `roles` that has exited (given a
/// moment to), with its log's last lines; else `e`.
async fn died_at_start(
    logs: &std::path::Path,
    roles: [&mut Role; 2],
    e: anyhow::Error,
) -> anyhow::Error {
    let t0 = Instant::now();
    let mut roles = roles;
    while t0.elapsed() < Duration::from_secs(3) {
        for r in roles.iter_mut() {
            if let Some(status) = r.exited() {
                return crash_report(logs, &r.name, status);
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    e
}
