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

/// Runs a league client subcommand.
pub fn query(q: LeagueQuery) -> anyhow::Result<()> {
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
