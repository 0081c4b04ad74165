//! `spac league standings|watch|history|runs`: a client of a running league.

use spac_proto::v1;
use spac_rpc::NetConfig;

use crate::cli::LeagueQuery;

fn describe(e: &v1::ReplacementEvent) -> String {
    format!(
        "#{:<4} episode {:>7}: side {} (v{}, hash {}) replaced side {} (margin {:+.3} over {} episodes)",
        e.sequence,
        e.at_episode,
        e.winner,
        e.winner_version,
        e.winner_hash.get(..12).unwrap_or("-"),
        e.loser,
        e.margin,
        e.episodes
    )
}

/// One entrant of a tournament.
struct Entrant {
    version: u64,
    side: i32,
    league_elo: f64,
    snap: spac_core::PolicySnapshot,
    elo: f64,
    record: [u32; 3],
}

/// Fetches the entrants, then plays every pair (on this thread, outside the runtime).
fn tournament(addr: &str, run: &str, top: usize, episodes: usize, seed: u64) -> anyhow::Result<()> {
    use spac_proto::v1::get_policy_request::Which;
    anyhow::ensure!(top >= 2, "--top must be at least 2");
    anyhow::ensure!(episodes >= 2, "--episodes must be at least 2");
    let net = NetConfig::default();
    let mut entrants = crate::roles::runtime(1)?.block_on(async {
        let s = spac_league::client::standings(addr, run, &net).await?;
        let mut c = v1::league_client::LeagueClient::new(spac_rpc::connect(addr, &net).await?)
            .max_decoding_message_size(net.max_message_bytes);
        let mut out = Vec::new();
        for r in s
            .ratings
            .iter()
            .filter(|r| !r.content_hash.is_empty())
            .take(top)
        {
            let m = c
                .get_policy(v1::GetPolicyRequest {
                    run_id: run.to_string(),
                    which: Some(Which::Version(r.version)),
                })
                .await?
                .into_inner();
            let (_, snap) = spac_proto::snapshot_from_wire(&m)?;
            out.push(Entrant {
                version: r.version,
                side: r.side,
                league_elo: r.elo,
                snap,
                elo: spac_league::rating::INITIAL_ELO,
                record: [0; 3],
            });
        }
        anyhow::Ok(out)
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
    for i in 0..entrants.len() {
        for j in i + 1..entrants.len() {
            let mut a = spac_model::inference::FastActor::from_snapshot(&entrants[i].snap)?;
            let mut b = spac_model::inference::FastActor::from_snapshot(&entrants[j].snap)?;
            let pair_seed = spac_env::derive_seed(seed, i as u64, j as u64);
            let m = spac_env::head_to_head(&mut *g, &mut a, &mut b, episodes, pair_seed)?;
            for (ra, rb) in m.a_returns.iter().zip(&m.b_returns) {
                let score = if ra > rb {
                    1.0
                } else if ra < rb {
                    0.0
                } else {
                    0.5
                };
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
        }
    }
    entrants.sort_by(|a, b| b.elo.total_cmp(&a.elo));
    println!(
        "tournament of run {run} ({game}): {} snapshots, {episodes} episodes per pair",
        entrants.len()
    );
    println!(
        "{:>4} {:>7} {:>5} {:>11} {:>15} {:>5} {:>5} {:>6}  hash",
        "rank", "version", "side", "league elo", "tournament elo", "wins", "draws", "losses"
    );
    for (k, e) in entrants.iter().enumerate() {
        println!(
            "{:>4} {:>7} {:>5} {:>11.1} {:>15.1} {:>5} {:>5} {:>6}  {}",
            k + 1,
            e.version,
            e.side,
            e.league_elo,
            e.elo,
            e.record[0],
            e.record[1],
            e.record[2],
            e.snap.content_hash().get(..12).unwrap_or("")
        );
    }
    Ok(())
}

/// Runs a league client subcommand.
pub fn query(q: LeagueQuery) -> anyhow::Result<()> {
    if let LeagueQuery::Tournament {
        q,
        top,
        episodes,
        seed,
    } = &q
    {
        return tournament(&q.addr, &q.run, *top, *episodes, *seed);
    }
    let net = NetConfig::default();
    crate::roles::runtime(1)?.block_on(async move {
        match q {
            LeagueQuery::Standings(a) => {
                let s = spac_league::client::standings(&a.addr, &a.run, &net).await?;
                print!("{}", spac_league::client::format_standings(&s));
            }
            LeagueQuery::History(a) => {
                let s = spac_league::client::standings(&a.addr, &a.run, &net).await?;
                if s.history.is_empty() {
                    println!(
                        "run {}: no replacements yet ({} episodes)",
                        a.run, s.episodes
                    );
                }
                for e in &s.history {
                    println!("{}", describe(e));
                }
            }
            LeagueQuery::Watch { q, after } => {
                println!(
                    "watching replacements of run {} after #{after} (Ctrl-C to stop)",
                    q.run
                );
                let watch = spac_league::client::watch(&q.addr, &q.run, after, &net, |e| {
                    println!("{}", describe(e))
                });
                tokio::select! {
                    r = watch => r?,
                    _ = tokio::signal::ctrl_c() => {}
                }
            }
            LeagueQuery::Tournament { .. } => {}
            LeagueQuery::Runs { addr } => {
                let mut c =
                    v1::league_client::LeagueClient::new(spac_rpc::connect(&addr, &net).await?);
                let runs = c.list_runs(v1::ListRunsRequest {}).await?.into_inner();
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
