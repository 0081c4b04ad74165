//! Snapshots stored in a league: fetched from a league server (`league://HOST:PORT/RUN/WHICH`)
//! or read from a run directory's own `league.db` (read-only, no server).

use std::path::{Path, PathBuf};

use anyhow::Context;
use spac_core::PolicySnapshot;

/// A snapshot from a finished (or running) run's own league database, read directly
/// (read-only, no server).
pub(super) fn fetch_from_run_league(dir: &Path, which: &str) -> anyhow::Result<PolicySnapshot> {
    let db = dir.join("league.db");
    anyhow::ensure!(
        db.is_file(),
        "{} has no league.db (is it a spac train run directory?)",
        dir.display()
    );
    let run_id = dir
        .file_name()
        .and_then(|n| n.to_str())
        .context("the run directory has no name")?
        .to_string();
    let m = spac_league::LeagueFile::open(&db)
        .and_then(|f| {
            f.policy(&spac_proto::v1::GetPolicyRequest {
                run_id,
                which: Some(parse_which(which)?),
            })
        })
        .map_err(|e| anyhow::anyhow!("{}", e.to_string().trim_start_matches("not found: ")))?;
    let (_, snap) = spac_proto::snapshot_from_wire(&m)?;
    Ok(snap)
}

/// `champion`, `champion0`, `champion1` (a side's: with fixed sides each has its own),
/// `side0`, `side1` or `v<N>` as a `GetPolicy` choice.
fn parse_which(
    which: &str,
) -> Result<spac_proto::v1::get_policy_request::Which, spac_league::LeagueError> {
    use spac_proto::v1::get_policy_request::Which;
    Ok(match which {
        "champion" => Which::Champion(true),
        "champion0" => Which::ChampionOf(spac_proto::v1::Side::Zero as i32),
        "champion1" => Which::ChampionOf(spac_proto::v1::Side::One as i32),
        "side0" => Which::LatestOf(spac_proto::v1::Side::Zero as i32),
        "side1" => Which::LatestOf(spac_proto::v1::Side::One as i32),
        v => Which::Version(
            v.strip_prefix('v')
                .and_then(|n| n.parse().ok())
                .ok_or_else(|| {
                    spac_league::LeagueError::InvalidArgument(format!(
                        "`{v}` is not champion, champion0, champion1, side0, side1 or v<N>"
                    ))
                })?,
        ),
    })
}

/// The token file for `league://` references (`--league-token-file`), set once by the CLI.
pub static LEAGUE_TOKEN_FILE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();

/// How a `league://` reference authenticates. A token goes only where it was asked to go: with
/// `--league-token-file`, that file's token; over TLS (`SPAC_TLS_CA`, the server's certificate
/// verified), the usual tokens; otherwise none, so a reference to some host never hands it the
/// admin token from the environment in plaintext.
fn league_ref_net() -> spac_rpc::NetConfig {
    let mut net = spac_rpc::client_net();
    match LEAGUE_TOKEN_FILE.get() {
        Some(f) => {
            net.auth = spac_rpc::AuthConfig {
                admin_token_file: Some(f.clone()),
                ..Default::default()
            }
        }
        None if net.tls.ca.is_some() => {}
        None => net.auth.send_none = true,
    }
    net
}

/// `HOST:PORT/RUN/WHICH` → the league's stored snapshot (hash and shapes checked).
pub(super) fn fetch_from_league(rest: &str) -> anyhow::Result<PolicySnapshot> {
    let mut parts = rest.splitn(3, '/');
    let (addr, run, which) = match (parts.next(), parts.next(), parts.next()) {
        (Some(a), Some(r), Some(w)) if !a.is_empty() && !r.is_empty() => (a, r, w),
        _ => anyhow::bail!("expected league://HOST:PORT/RUN/champion|side0|side1|v<N>"),
    };
    let which = parse_which(which).map_err(|e| anyhow::anyhow!("{e}"))?;
    let net = league_ref_net();
    runtime()?.block_on(async {
        let ch = spac_rpc::connect(addr, &net).await?;
        let mut c = spac_proto::v1::league_client::LeagueClient::new(ch)
            .max_decoding_message_size(net.max_message_bytes);
        let mut req = tonic::Request::new(spac_proto::v1::GetPolicyRequest {
            run_id: run.to_string(),
            which: Some(which),
        });
        req.set_timeout(net.call_timeout());
        // The league's message says what is wrong; the status code adds nothing for a person.
        let m = c
            .get_policy(req)
            .await
            .map_err(|s| {
                if s.code() == tonic::Code::Unauthenticated && LEAGUE_TOKEN_FILE.get().is_none() {
                    anyhow::anyhow!(
                        "the league at {addr} wants a token, and a league:// reference sends \
                         none unless asked (tokens never go to a host named on the command \
                         line in plaintext): give --league-token-file FILE, or reach it over TLS \
                         (SPAC_TLS_CA)"
                    )
                } else {
                    anyhow::anyhow!("{}", s.message().trim_start_matches("not found: "))
                }
            })?
            .into_inner();
        let (_, snap) = spac_proto::snapshot_from_wire(&m)?;
        Ok(snap)
    })
}

/// A runtime for one lookup.
fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    spac_rpc::runtime(1).context("cannot start the async runtime")
}
