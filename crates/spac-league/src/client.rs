//! Client helpers for the CLI: fetch and print standings, and follow a run's replacements
//! across league restarts without gaps or duplicates.

use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::{Backoff, NetConfig};
use tonic::Code;

use crate::LeagueError;

mod crosstable;
mod text;

pub use crosstable::{CrosstableMatrix, crosstable_matrix, format_crosstable};
pub use text::{
    TOP_POOL_RATES, describe_pool, format_standings, format_standings_with, stored_snapshot,
};

/// The standings of `run_id` from the league at `addr` (`host:port` or a URL): the league's
/// default page (the best 50 ratings, the last 20 replacements, the totals).
pub async fn standings(
    addr: &str,
    run_id: &str,
    net: &NetConfig,
) -> Result<v1::StandingsResponse, LeagueError> {
    let req = v1::StandingsRequest {
        run_id: run_id.to_string(),
        ..Default::default()
    };
    standings_page(addr, req, net).await
}

/// The standings page `req` asks for.
pub async fn standings_page(
    addr: &str,
    req: v1::StandingsRequest,
    net: &NetConfig,
) -> Result<v1::StandingsResponse, LeagueError> {
    let mut client = LeagueClient::new(spac_rpc::connect(addr, net).await?)
        .max_decoding_message_size(net.max_message_bytes);
    let mut req = tonic::Request::new(req);
    req.set_timeout(net.call_timeout());
    Ok(client.standings(req).await?.into_inner())
}

/// Whether retrying a failed watch can help (the league may come back).
fn retryable(code: Code) -> bool {
    !matches!(
        code,
        Code::NotFound | Code::InvalidArgument | Code::PermissionDenied | Code::Unauthenticated
    )
}

/// Follows the replacements of `run_id` with a sequence above `after`, calling `on_event` for
/// each in order. On a lost connection or a league restart it reconnects with [`Backoff`] and
/// resumes after the last sequence it delivered, so no event is missed or delivered twice.
///
/// Runs until the league answers with an error retrying cannot fix (an unknown run, a bad
/// request), which it returns; drop the future to stop watching.
pub async fn watch(
    addr: &str,
    run_id: &str,
    after: u64,
    net: &NetConfig,
    mut on_event: impl FnMut(&v1::ReplacementEvent),
) -> Result<(), LeagueError> {
    let mut last = after;
    let mut backoff = Backoff::default();
    loop {
        let channel = match spac_rpc::connect(addr, net).await {
            Ok(c) => c,
            Err(e) => {
                tracing::debug!(%addr, error = %e, "league unreachable; retrying");
                backoff.wait().await;
                continue;
            }
        };
        let mut client =
            LeagueClient::new(channel).max_decoding_message_size(net.max_message_bytes);
        let req = v1::WatchReplacementsRequest {
            run_id: run_id.to_string(),
            after_sequence: last,
        };
        let mut stream = match client.watch_replacements(req).await {
            Ok(r) => r.into_inner(),
            Err(s) if !retryable(s.code()) => return Err(s.into()),
            Err(s) => {
                tracing::debug!(status = %s, "watch refused; retrying");
                backoff.wait().await;
                continue;
            }
        };
        loop {
            match stream.message().await {
                Ok(Some(ev)) => {
                    backoff.reset();
                    if ev.sequence > last {
                        on_event(&ev);
                        last = ev.sequence;
                    }
                }
                Ok(None) => break,
                Err(s) if !retryable(s.code()) => return Err(s.into()),
                Err(s) => {
                    tracing::debug!(status = %s, "watch stream broke; reconnecting");
                    break;
                }
            }
        }
        backoff.wait().await;
    }
}
