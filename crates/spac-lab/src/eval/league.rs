//! Snapshots stored in a league: fetched from a league server (`league://HOST:PORT/RUN/WHICH`)
//! or from a run directory's own `league.db`, served for the lookup on a loopback port.

use std::path::{Path, PathBuf};

use anyhow::Context;
use spac_core::PolicySnapshot;

/// A snapshot from a finished (or running) run's own league database: a league is served on
/// it for the lookup, on a loopback port of this process.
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
    let rt = runtime()?;
    let (addr, stop, server) = rt.block_on(local_league(db))?;
    // The server runs on `rt`'s worker; the lookup brings its own client runtime.
    let got = fetch_from_league(&format!("{addr}/{run_id}/{which}"));
    let _ = stop.send(());
    rt.block_on(async {
        match server.await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(anyhow::anyhow!("the run's league failed: {e}")),
            Err(e) => Err(anyhow::anyhow!("the run's league panicked: {e}")),
        }
    })
    .and(got)
}

/// A league serving the database file `db` on a loopback port, for a query or two: its address,
/// the sender that stops it, and its task (spawned on the current runtime).
pub async fn local_league(
    db: PathBuf,
) -> anyhow::Result<(
    std::net::SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<(), spac_league::LeagueError>>,
)> {
    let cfg = spac_league::LeagueConfig {
        db,
        ..Default::default()
    };
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = l.local_addr()?;
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(spac_league::serve(l, cfg, async {
        let _ = rx.await;
    }));
    Ok((addr, tx, server))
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
    use spac_proto::v1::get_policy_request::Which;
    let mut parts = rest.splitn(3, '/');
    let (addr, run, which) = match (parts.next(), parts.next(), parts.next()) {
        (Some(a), Some(r), Some(w)) if !a.is_empty() && !r.is_empty() => (a, r, w),
        _ => anyhow::bail!("expected league://HOST:PORT/RUN/champion|side0|side1|v<N>"),
    };
    let which = match which {
        "champion" => Which::Champion(true),
        "side0" => Which::LatestOf(spac_proto::v1::Side::Zero as i32),
        "side1" => Which::LatestOf(spac_proto::v1::Side::One as i32),
        v => Which::Version(
            v.strip_prefix('v')
                .and_then(|n| n.parse().ok())
                .with_context(|| format!("`{v}` is not champion, side0, side1 or v<N>"))?,
        ),
    };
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
