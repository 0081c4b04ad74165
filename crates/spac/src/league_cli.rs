//! `spac league standings|watch|history|runs|tournament`: a client of a running league.

use spac_proto::v1;

use crate::cli::LeagueQuery;

mod tournament;

use tournament::tournament;

fn describe(e: &v1::ReplacementEvent) -> String {
    format!(
        "#{:<4} episode {:>7}: side {} (v{}; newest stored snapshot {}) replaced side {} (margin {:+.3} over {} episodes)",
        e.sequence,
        e.at_episode,
        e.winner,
        e.winner_version,
        spac_league::client::stored_snapshot(e),
        e.loser,
        e.margin,
        e.episodes
    )
}

/// Runs a league client subcommand.
/// The standings of a run from a running league (`--addr`), or straight from a database file
/// (`--db`): a league served in this process on a loopback port for the one query.
async fn standings_of(
    a: &crate::cli::QueryArgs,
    net: &spac_rpc::NetConfig,
    max_history: u32,
) -> anyhow::Result<v1::StandingsResponse> {
    let run = a.run_id()?;
    let req = v1::StandingsRequest {
        run_id: run.clone(),
        max_history,
        ..Default::default()
    };
    let Some(db) = &a.db else {
        return spac_league::client::standings_page(&a.addr, req, net)
            .await
            .map_err(|e| explain(e, &a.addr, &run));
    };
    league_file(db)?
        .standings(&req)
        .map_err(|e| explain(e, &db.display().to_string(), &run))
}

/// A league database opened read-only.
fn league_file(db: &std::path::Path) -> anyhow::Result<spac_league::LeagueFile> {
    spac_league::LeagueFile::open(db).map_err(|e| match e {
        spac_league::LeagueError::NotFound(_) => {
            anyhow::anyhow!("league database {} not found", db.display())
        }
        e => anyhow::anyhow!("cannot read the league database {}: {e}", db.display()),
    })
}

/// The crosstable of a run, from a running league or a database file.
async fn crosstable_of(
    a: &crate::cli::QueryArgs,
    net: &spac_rpc::NetConfig,
) -> anyhow::Result<v1::CrosstableResponse> {
    let run = a.run_id()?;
    if let Some(db) = &a.db {
        return league_file(db)?
            .crosstable(&run)
            .map_err(|e| explain(e, &db.display().to_string(), &run));
    }
    let channel = spac_rpc::connect(&a.addr, net)
        .await
        .map_err(|e| explain(e.into(), &a.addr, &run))?;
    let mut c = v1::league_client::LeagueClient::new(channel);
    c.crosstable(v1::CrosstableRequest {
        run_id: run.clone(),
    })
    .await
    .map(|r| r.into_inner())
    .map_err(|e| explain(e.into(), &a.addr, &run))
}

/// One line a person can act on for a failed league query: which league or file, which run,
/// what to do.
fn explain(e: spac_league::LeagueError, place: &str, run: &str) -> anyhow::Error {
    match &e {
        spac_league::LeagueError::UnknownRun(_) => anyhow::anyhow!(
            "the league database {place} has no run `{run}` (`spac league runs --db {place}` \
             lists its runs)"
        ),
        spac_league::LeagueError::Status(s) if s.code() == tonic::Code::NotFound => {
            anyhow::anyhow!(
                "the league at {place} has no run `{run}` (`spac league runs` lists the runs a \
                 league knows)"
            )
        }
        spac_league::LeagueError::Transport(_)
        | spac_league::LeagueError::Rpc(spac_rpc::RpcError::Connect { .. }) => anyhow::anyhow!(
            "{e} (is a league running there? `spac train` prints its league's address; \
             `--addr HOST:PORT`, or `--db runs/<id>/league.db` for a finished run)"
        ),
        _ => anyhow::anyhow!("reading run `{run}` from the league at {place}: {e}"),
    }
}

/// `spac league <query>`: standings, history, watch, runs or a tournament.
pub fn query(q: LeagueQuery) -> anyhow::Result<()> {
    if let LeagueQuery::Tournament {
        q,
        top,
        episodes,
        seed,
        dry_run,
    } = &q
    {
        anyhow::ensure!(
            q.db.is_none() || *dry_run,
            "a tournament reports its games to a running league: use --addr (`spac train` prints \
             its league's address), or add --dry-run to play them from the file without \
             reporting"
        );
        return tournament(
            &q.addr,
            q.db.as_deref(),
            &q.run_id()?,
            *top,
            *episodes,
            *seed,
            *dry_run,
        );
    }
    let net = spac_rpc::client_net();
    crate::roles::runtime(1)?.block_on(async move {
        match q {
            LeagueQuery::Standings { q: a, all } => {
                let s = standings_of(&a, &net, 0).await?;
                let rows = if all {
                    usize::MAX
                } else {
                    spac_league::client::TOP_POOL_RATES
                };
                print!("{}", spac_league::client::format_standings_with(&s, rows));
            }
            LeagueQuery::History(a) => {
                // Every replacement (the league pages at 10,000).
                let s = standings_of(&a, &net, u32::MAX).await?;
                if s.history.is_empty() {
                    println!(
                        "run {}: no replacements yet ({} episodes)",
                        a.run_id()?,
                        s.episodes
                    );
                }
                for e in &s.history {
                    println!("{}", describe(e));
                }
            }
            LeagueQuery::Watch {
                q,
                after,
                follow,
                give_up,
            } => {
                anyhow::ensure!(
                    q.db.is_none(),
                    "watch follows a running league: use --addr, not --db"
                );
                let run = q.run_id()?;
                // An unreachable league is said at once; without --follow the command gives up
                // after --give-up seconds instead of retrying silently for ever.
                let limit = std::time::Duration::from_secs(give_up);
                let t0 = std::time::Instant::now();
                let mut wait = std::time::Duration::from_millis(250);
                let mut said = false;
                while let Err(e) = spac_rpc::connect(&q.addr, &net).await {
                    if !said {
                        said = true;
                        let how = if follow {
                            " for ever (--follow)".to_string()
                        } else {
                            format!(", giving up after {give_up} s (--follow retries for ever)")
                        };
                        eprintln!(
                            "the league at {} does not answer ({e}); retrying with backoff{how}",
                            q.addr
                        );
                    }
                    anyhow::ensure!(
                        follow || t0.elapsed() < limit,
                        "gave up: the league at {} did not answer for {give_up} s",
                        q.addr
                    );
                    tokio::time::sleep(wait).await;
                    wait = (wait * 2).min(std::time::Duration::from_secs(4));
                }
                println!("watching replacements of run {run} after #{after} (Ctrl-C to stop)");
                let watch = spac_league::client::watch(&q.addr, &run, after, &net, |e| {
                    println!("{}", describe(e))
                });
                tokio::select! {
                    r = watch => r?,
                    _ = tokio::signal::ctrl_c() => {}
                }
            }
            LeagueQuery::Crosstable { q, top, png, svg } => {
                let c = crosstable_of(&q, &net).await?;
                print!("{}", spac_league::client::format_crosstable(&c, top.max(1)));
                if png.is_some() || svg.is_some() {
                    let m = spac_league::client::crosstable_matrix(&c, top.max(1));
                    let h = spac_lab::plot::Heatmap {
                        title: format!("{}: payoff matrix of the stored snapshots", c.run_id),
                        labels: m.labels,
                        rate: m.rate,
                        games: m.games,
                    };
                    let tmp = std::env::temp_dir();
                    let stem = format!("spac-crosstable-{}", std::process::id());
                    let png_path = png
                        .clone()
                        .unwrap_or_else(|| tmp.join(format!("{stem}.png")));
                    let svg_path = svg
                        .clone()
                        .unwrap_or_else(|| tmp.join(format!("{stem}.svg")));
                    spac_lab::plot::draw_heatmap(&h, &png_path, &svg_path)?;
                    for (asked, path) in [(png.is_some(), &png_path), (svg.is_some(), &svg_path)] {
                        if asked {
                            println!("wrote {}", path.display());
                        } else {
                            let _ = std::fs::remove_file(path);
                        }
                    }
                }
            }
            LeagueQuery::Tournament { .. } => {}
            LeagueQuery::Runs { addr, db } => {
                let runs = match db {
                    Some(db) => v1::ListRunsResponse {
                        runs: league_file(&db)?.runs(),
                    },
                    None => {
                        let mut c = v1::league_client::LeagueClient::new(
                            spac_rpc::connect(&addr, &net).await?,
                        );
                        c.list_runs(v1::ListRunsRequest {}).await?.into_inner()
                    }
                };
                println!(
                    "{:<40} {:<10} {:<14} {:>9} {:>12}",
                    "run", "game", "algo", "episodes", "replacements"
                );
                for r in runs.runs {
                    println!(
                        "{:<40} {:<10} {:<14} {:>9} {:>12}",
                        r.run_id, r.game, r.algo, r.episodes, r.replacements
                    );
                }
            }
        }
        Ok(())
    })
}
