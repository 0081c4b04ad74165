//! `spac league standings|watch|history|runs|tournament`: a client of a running league.

use spac_proto::v1;
use spac_rpc::NetConfig;

use crate::cli::LeagueQuery;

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

/// One entrant of a tournament.
struct Entrant {
    version: u64,
    side: i32,
    /// The league's rating before the tournament, and after its report.
    league_elo: f64,
    league_now: Option<f64>,
    snap: spac_core::PolicySnapshot,
    elo: f64,
    record: [u32; 3],
}

/// The games of one pair: entrants `a` and `b`, A's score per game in the order played.
struct PairGames {
    a: usize,
    b: usize,
    scores_a: Vec<f32>,
    /// Each game's reset seed: the league counts a (pair, seed) game once, whoever reports it.
    seeds: Vec<u64>,
}

/// `tournament-<host>-<pid>`: who reports a tournament's games to the league.
fn evaluator_id() -> String {
    let host = std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into());
    format!("tournament-{host}-{}", std::process::id())
}

/// Reports every pair's games with ReportRatings (in chunks of at most
/// [`spac_league::service::MAX_RATED_GAMES`]); report ids are this invocation's unix ms times
/// 10^6 plus a counter, so a retry is recognised and another invocation does not collide.
/// Returns (evaluator id, games, reports, games the league had rated before by their seeds).
async fn report_pairs(
    c: &mut v1::league_client::LeagueClient<spac_rpc::Channel>,
    run: &str,
    entrants: &[Entrant],
    pairs: &[PairGames],
    net: &NetConfig,
) -> anyhow::Result<(String, usize, u64, u64)> {
    let evaluator = evaluator_id();
    let ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0);
    let base = ms.saturating_mul(1_000_000);
    let (mut games, mut reports, mut seen) = (0, 0u64, 0u64);
    for p in pairs {
        let max = spac_league::service::MAX_RATED_GAMES;
        for (chunk, seeds) in p.scores_a.chunks(max).zip(p.seeds.chunks(max)) {
            anyhow::ensure!(reports < 1_000_000, "too many reports for one tournament");
            let msg = v1::ReportRatingsRequest {
                run_id: run.to_string(),
                evaluator_id: evaluator.clone(),
                report_id: base.wrapping_add(reports),
                version_a: entrants[p.a].version,
                version_b: entrants[p.b].version,
                scores_a: chunk.to_vec(),
                seeds: seeds.to_vec(),
            };
            let mut backoff = spac_rpc::Backoff::default();
            let mut attempt = 0;
            loop {
                let mut req = tonic::Request::new(msg.clone());
                req.set_timeout(net.call_timeout());
                match c.report_ratings(req).await {
                    Ok(r) => {
                        seen += u64::from(r.into_inner().games_seen_before);
                        break;
                    }
                    // The report is idempotent: retrying a lost call or answer is safe.
                    Err(s)
                        if attempt < 3
                            && matches!(
                                s.code(),
                                tonic::Code::Unavailable | tonic::Code::DeadlineExceeded
                            ) =>
                    {
                        attempt += 1;
                        backoff.wait().await;
                    }
                    Err(s) => {
                        return Err(anyhow::anyhow!(
                            "the league refused the ratings of v{} against v{}: {}: {}",
                            msg.version_a,
                            msg.version_b,
                            s.code(),
                            s.message()
                        ));
                    }
                }
            }
            games += chunk.len();
            reports += 1;
        }
    }
    Ok((evaluator, games, reports, seen))
}

/// Fetches the entrants (from the league at `addr`, or the database file `db` for a dry run),
/// plays every pair (on this thread, outside the runtime), reports the games to the league
/// unless `dry_run`, and prints the result.
fn tournament(
    addr: &str,
    db: Option<&std::path::Path>,
    run: &str,
    top: usize,
    episodes: usize,
    seed: u64,
    dry_run: bool,
) -> anyhow::Result<()> {
    use spac_proto::v1::get_policy_request::Which;
    anyhow::ensure!(top >= 2, "--top must be at least 2");
    anyhow::ensure!(episodes >= 2, "--episodes must be at least 2");
    let net = spac_rpc::client_net();
    let rt = crate::roles::runtime(1)?;
    let place = db.map_or_else(|| addr.to_string(), |p| p.display().to_string());
    let file = db
        .map(spac_league::LeagueFile::open)
        .transpose()
        .map_err(|e| explain(e, &place, run))?;
    let (mut c, mut entrants) = rt.block_on(async {
        // The versions whose weights are stored (the ones a tournament can load): the best by
        // the lower bound of their fitted rating, or, before any has games, by Elo.
        let stored = v1::StandingsRequest {
            run_id: run.to_string(),
            stored_only: true,
            max_ratings: 10_000,
            ..Default::default()
        };
        let (s, mut c) = match &file {
            Some(f) => (
                f.standings(&stored).map_err(|e| explain(e, &place, run))?,
                None,
            ),
            None => {
                let s = spac_league::client::standings_page(addr, stored, &net)
                    .await
                    .map_err(|e| explain(e, &place, run))?;
                let c = v1::league_client::LeagueClient::new(spac_rpc::connect(addr, &net).await?)
                    .max_decoding_message_size(net.max_message_bytes);
                (s, Some(c))
            }
        };
        let elo_of = |version: u64| {
            s.ratings
                .iter()
                .find(|r| r.version == version)
                .map_or(f64::NAN, |r| r.elo)
        };
        let chosen: Vec<(u64, i32, f64)> = if s.snapshot_ratings.is_empty() {
            s.ratings
                .iter()
                .filter(|r| !r.content_hash.is_empty())
                .take(top)
                .map(|r| (r.version, r.side, r.elo))
                .collect()
        } else {
            s.snapshot_ratings
                .iter()
                .take(top)
                .map(|r| (r.version, r.side, elo_of(r.version)))
                .collect()
        };
        let mut out = Vec::new();
        for (version, side, league_elo) in chosen {
            let req = v1::GetPolicyRequest {
                run_id: run.to_string(),
                which: Some(Which::Version(version)),
            };
            let m = match (&file, c.as_mut()) {
                (Some(f), _) => f.policy(&req)?,
                (None, Some(c)) => c.get_policy(req).await?.into_inner(),
                (None, None) => anyhow::bail!("no league to read from"),
            };
            let (_, snap) = spac_proto::snapshot_from_wire(&m)?;
            out.push(Entrant {
                version,
                side,
                league_elo,
                league_now: None,
                snap,
                elo: spac_league::rating::INITIAL_ELO,
                record: [0; 3],
            });
        }
        anyhow::Ok((c, out))
    })?;
    anyhow::ensure!(
        entrants.len() >= 2,
        "run {run} has {} rated snapshots with stored weights; a tournament needs 2",
        entrants.len()
    );
    let game: spac_env::GameKind = entrants[0]
        .snap
        .game
        .parse()
        .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
    let mut g = game.make();
    let mut pairs = Vec::new();
    for i in 0..entrants.len() {
        for j in i + 1..entrants.len() {
            let mut a = spac_model::inference::FastActor::from_snapshot(&entrants[i].snap)?;
            let mut b = spac_model::inference::FastActor::from_snapshot(&entrants[j].snap)?;
            // By versions, not places: the same --seed replays the same games of a pair, which
            // the league then recognises and does not count again.
            let pair_seed = spac_env::derive_seed(seed, entrants[i].version, entrants[j].version);
            let m = spac_env::head_to_head(&mut *g, &mut a, &mut b, episodes, pair_seed)?;
            let seeds = (0..episodes as u64)
                .map(|e| spac_env::derive_seed(pair_seed, 0x5eed, e))
                .collect();
            let mut scores_a = Vec::with_capacity(episodes);
            for (ra, rb) in m.a_returns.iter().zip(&m.b_returns) {
                let score = if ra > rb {
                    1.0
                } else if ra < rb {
                    0.0
                } else {
                    0.5
                };
                scores_a.push(score as f32);
                let (x, y) =
                    spac_league::rating::update(entrants[i].elo, entrants[j].elo, score, 16.0);
                entrants[i].elo = x;
                entrants[j].elo = y;
                let (wi, wj) = match score {
                    s if s > 0.75 => (0, 2),
                    s if s < 0.25 => (2, 0),
                    _ => (1, 1),
                };
                entrants[i].record[wi] += 1;
                entrants[j].record[wj] += 1;
            }
            pairs.push(PairGames {
                a: i,
                b: j,
                scores_a,
                seeds,
            });
        }
    }
    let mut fitted_after = None;
    let reported = if dry_run {
        None
    } else {
        let c = c
            .as_mut()
            .ok_or_else(|| anyhow::anyhow!("a tournament reports to a running league (--addr)"))?;
        let (report, now) = rt.block_on(async {
            let (evaluator, games, reports, seen) =
                report_pairs(c, run, &entrants, &pairs, &net).await?;
            let all_stored = v1::StandingsRequest {
                run_id: run.to_string(),
                stored_only: true,
                max_ratings: u32::MAX,
                ..Default::default()
            };
            let now = spac_league::client::standings_page(addr, all_stored, &net).await?;
            anyhow::Ok(((evaluator, games, reports, seen), now))
        })?;
        for e in &mut entrants {
            e.league_now = now
                .ratings
                .iter()
                .find(|r| r.version == e.version && r.side == e.side)
                .map(|r| r.elo);
        }
        fitted_after = Some(now);
        Some(report)
    };
    entrants.sort_by(|a, b| b.elo.total_cmp(&a.elo));
    println!(
        "tournament of run {run} ({game}): {} snapshots, {episodes} episodes per pair",
        entrants.len()
    );
    let hash = |e: &Entrant| e.snap.content_hash().get(..12).unwrap_or("").to_string();
    // With a report, the league's rating before it and after it; a dry run has only the first.
    let after = reported.is_some();
    match reported {
        None => println!("dry run: nothing reported to the league"),
        Some((evaluator, games, reports, seen)) => {
            println!(
                "reported {games} games in {reports} reports to the league as {evaluator}; \
                 league elo: before and after the report"
            );
            if seen > 0 {
                println!(
                    "{seen} of them had been rated before (same versions and seed) and were not \
                     counted again: a rerun needs another --seed to add evidence"
                );
            }
        }
    }
    let mut head = format!(
        "{:>4} {:>7} {:>5} {:>11}",
        "rank",
        "version",
        "side",
        if after { "elo before" } else { "league elo" }
    );
    if after {
        head.push_str(&format!(" {:>11}", "league elo"));
    }
    println!(
        "{head} {:>15} {:>5} {:>5} {:>6}  hash",
        "tournament elo", "wins", "draws", "losses"
    );
    for (k, e) in entrants.iter().enumerate() {
        let before = if e.league_elo.is_finite() {
            format!("{:.1}", e.league_elo)
        } else {
            "-".to_string()
        };
        let mut row = format!("{:>4} {:>7} {:>5} {before:>11}", k + 1, e.version, e.side);
        if after {
            let now = e
                .league_now
                .map_or_else(|| "-".to_string(), |x| format!("{x:.1}"));
            row.push_str(&format!(" {now:>11}"));
        }
        println!(
            "{row} {:>15.1} {:>5} {:>5} {:>6}  {}",
            e.elo,
            e.record[0],
            e.record[1],
            e.record[2],
            hash(e)
        );
    }
    if let Some(now) = fitted_after {
        println!("the league's fitted ratings of the entrants now (± 1 sd):");
        for e in &entrants {
            if let Some(r) = now.snapshot_ratings.iter().find(|r| r.version == e.version) {
                println!(
                    "  v{:<6} {:>6.0} ± {:<4.0} lower {:>6.0}, {} games",
                    r.version, r.rating, r.sd, r.lower, r.games
                );
            }
        }
        if let Some(c) = &now.fitted_champion {
            println!(
                "champion (the gate's, unchanged by a tournament): side {} v{} rating {:.0} ± \
                 {:.0} ({} games)",
                c.side, c.version, c.rating, c.sd, c.games
            );
        }
    }
    Ok(())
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
