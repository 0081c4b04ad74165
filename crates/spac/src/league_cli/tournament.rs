//! `spac league tournament`: a round-robin PK among a run's best-rated stored snapshots, every
//! game reported to the league with its seed.

use spac_proto::v1;
use spac_rpc::NetConfig;

use super::explain;

/// One entrant of a tournament, as the league knows it.
struct Entrant {
    version: u64,
    side: i32,
    /// The league's rating before the tournament, and after its report.
    league_elo: f64,
    league_now: Option<f64>,
    snap: spac_core::PolicySnapshot,
    /// Its result in the tournament.
    result: spac_lab::tournament::Standing,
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
    pairs: &[spac_lab::tournament::PairResult],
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
pub(super) fn tournament(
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
                result: spac_lab::tournament::Standing {
                    rating: f64::NAN,
                    sd: f64::NAN,
                    record: [0; 3],
                },
            });
        }
        anyhow::Ok((c, out))
    })?;
    anyhow::ensure!(
        entrants.len() >= 2,
        "run {run} has {} rated snapshots with stored weights; a tournament needs 2",
        entrants.len()
    );
    let game = entrants[0].snap.game.clone();
    let played: Vec<spac_lab::tournament::Entrant> = entrants
        .iter()
        .map(|e| spac_lab::tournament::Entrant {
            version: e.version,
            snapshot: e.snap.clone(),
        })
        .collect();
    let t = spac_lab::tournament::play(&played, episodes, seed)?;
    for (e, r) in entrants.iter_mut().zip(&t.standings) {
        e.result = *r;
    }
    let pairs = t.pairs;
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
    entrants.sort_by(|a, b| b.result.rating.total_cmp(&a.result.rating));
    println!(
        "tournament of run {run} ({game}): {} snapshots, {episodes} episodes per pair; rating \
         ± sd: the league's fit over these games alone",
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
        "{head} {:>8} {:>5} {:>5} {:>5} {:>6}  hash",
        "rating", "sd", "wins", "draws", "losses"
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
        let r = &e.result;
        println!(
            "{row} {:>8.1} {:>5.1} {:>5} {:>5} {:>6}  {}",
            r.rating,
            r.sd,
            r.record[0],
            r.record[1],
            r.record[2],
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
