//! The learner's link to the league: register the run, publish snapshots, and turn the
//! league's replacement announcements into work for the training thread (resuming after the
//! last applied sequence number, so a reconnect neither misses nor repeats one).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_rpc::Channel;
use spac_rpc::{Backoff, NetConfig};
use tokio::sync::{Notify, mpsc, watch};

use crate::LearnerConfig;
use crate::shared::{Board, Shared};
use crate::work::Work;

/// A request with the configured deadline.
fn call<T>(msg: T, net: &NetConfig) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    r.set_timeout(net.call_timeout());
    r
}

/// Connects (with backoff, up to `give_up`) and registers the run; returns the client and the
/// highest policy version the league stores for the run (0 if none).
pub(crate) async fn register(
    cfg: &LearnerConfig,
    game: &spac_env::GameDef,
    addr: &str,
    give_up: Duration,
) -> Result<(LeagueClient<Channel>, u64), crate::LearnerError> {
    // Said at once: a learner that waits silently for a league looks hung.
    let ch = match spac_rpc::connect(addr, &cfg.net).await {
        Ok(ch) => ch,
        Err(e) => {
            tracing::warn!(
                league = addr,
                error = %e,
                "the league does not answer; retrying for up to {} s",
                give_up.as_secs()
            );
            spac_rpc::connect_with_backoff(addr, &cfg.net, give_up)
                .await
                .map_err(|e| {
                    crate::LearnerError::Config(format!(
                        "cannot reach the league at {addr} within {} s: {e} (start the league \
                         first, or fix `league` / --league)",
                        give_up.as_secs()
                    ))
                })?
        }
    };
    let mut client = LeagueClient::new(ch).max_decoding_message_size(cfg.net.max_message_bytes);
    cfg.pool
        .check()
        .map_err(|e| crate::LearnerError::Config(format!("learner.pool: {e}")))?;
    let rule = v1::ReplacementRule {
        window: cfg.replacement.window as u32,
        margin: f64::from(cfg.replacement.margin),
        // Copying the winner into the loser needs sides that are mirror images.
        enabled: cfg.replacement.enabled && game.mirrored(),
        min_workers: u32::try_from(cfg.replacement.min_workers).unwrap_or(u32::MAX),
    };
    let spec = game.spec();
    client
        .register_run(call(
            v1::RegisterRunRequest {
                run_id: cfg.run_id.clone(),
                // The game's own name (an outside environment's, not its server's address).
                game: game.name().to_string(),
                algo: cfg.algo.name().to_string(),
                rule: Some(rule),
                bounds: Some(v1::ResultBounds {
                    min_return: f64::from(spec.return_bounds[0]),
                    max_return: f64::from(spec.return_bounds[1]),
                    max_length: spec.max_steps,
                }),
                accept_unannounced_versions: false,
                pool: Some(spac_proto::pool::pool_to_wire(&cfg.pool)),
                // A snapshot plays only its own side: the gate keeps a champion per side.
                fixed_sides: !game.mirrored(),
            },
            &cfg.net,
        ))
        .await
        .map_err(|s| crate::LearnerError::Config(format!("league refused the run: {s}")))?;
    let mut latest = 0;
    for side in [v1::Side::Zero, v1::Side::One] {
        let r = client
            .get_policy(call(
                v1::GetPolicyRequest {
                    run_id: cfg.run_id.clone(),
                    which: Some(v1::get_policy_request::Which::LatestOf(side as i32)),
                },
                &cfg.net,
            ))
            .await;
        match r {
            Ok(s) => latest = latest.max(s.into_inner().version),
            Err(s) if s.code() == tonic::Code::NotFound => {}
            Err(s) => return Err(crate::LearnerError::Config(format!("league: {s}"))),
        }
    }
    Ok((client, latest))
}

/// What the training thread hands the league tasks: snapshots to store, and every published
/// version to announce.
#[derive(Debug, Clone)]
pub(crate) struct ToLeague {
    /// Snapshots to store (every `league_publish_every`-th publication).
    pub(crate) snapshots: mpsc::Sender<v1::PolicySnapshot>,
    /// Versions to announce (all of them).
    pub(crate) announce: Arc<Announcer>,
}

/// Versions waiting to be announced. The training thread never blocks on it; the announce
/// loop sends everything pending in one call and keeps it on failure, so no version is lost
/// while the league is away (beyond [`MAX_PENDING`], the oldest are dropped: their results will
/// be refused).
#[derive(Debug, Default)]
pub(crate) struct Announcer {
    pending: Mutex<VecDeque<v1::AnnouncedVersion>>,
    /// The newest publication, handed to workers once the league knows its versions (or
    /// after [`BOARD_WAIT`], whichever comes first).
    board: Mutex<Option<Board>>,
    wake: Notify,
}

/// Longest a publication waits for the league to register its versions before workers get it
/// anyway (their results naming it are then retried until the announcement lands).
const BOARD_WAIT: Duration = Duration::from_millis(200);

/// Versions kept while the league cannot be told.
const MAX_PENDING: usize = 65_536;

impl Announcer {
    /// Queues the versions of one publication, and the publication itself, which the announce
    /// loop shows to workers once the league has registered its versions.
    pub(crate) fn push_board(&self, board: Board) {
        let versions = board.versions;
        if let Ok(mut b) = self.board.lock() {
            *b = Some(board);
        }
        self.push(versions);
    }

    /// Queues the versions of one publication.
    pub(crate) fn push(&self, versions: [u64; 2]) {
        if let Ok(mut p) = self.pending.lock() {
            for (side, version) in [v1::Side::Zero, v1::Side::One].into_iter().zip(versions) {
                p.push_back(v1::AnnouncedVersion {
                    version,
                    side: side as i32,
                });
            }
            while p.len() > MAX_PENDING {
                p.pop_front();
            }
        }
        self.wake.notify_one();
    }

    fn take(&self) -> Vec<v1::AnnouncedVersion> {
        self.pending.lock().map_or_else(
            |_| Vec::new(),
            |mut p| {
                let n = p.len().min(4096);
                p.drain(..n).collect()
            },
        )
    }

    fn put_back(&self, mut versions: Vec<v1::AnnouncedVersion>) {
        if let Ok(mut p) = self.pending.lock() {
            while let Some(v) = versions.pop() {
                p.push_front(v);
            }
            while p.len() > MAX_PENDING {
                p.pop_front();
            }
        }
    }
}

/// Announces every published version to the league as soon as it is published, so workers'
/// results naming it are accepted (workers retry a refusal for an unknown version for a while,
/// which covers the moments between the publication and this call).
pub(crate) async fn announce_loop(
    mut client: LeagueClient<Channel>,
    net: NetConfig,
    run_id: String,
    announcer: Arc<Announcer>,
    shared: Arc<Shared>,
) {
    let mut backoff = Backoff::default();
    loop {
        let batch = announcer.take();
        let mut board = announcer.board.lock().ok().and_then(|mut b| b.take());
        if batch.is_empty() {
            if let Some(b) = board {
                shared.set_board(b);
            }
            announcer.wake.notified().await;
            continue;
        }
        let req = call(
            v1::AnnounceVersionsRequest {
                run_id: run_id.clone(),
                versions: batch.clone(),
            },
            &net,
        );
        let sent = client.announce_versions(req);
        tokio::pin!(sent);
        let answer = tokio::select! {
            a = &mut sent => a,
            _ = tokio::time::sleep(BOARD_WAIT) => {
                tracing::debug!("the league is slow to register versions; publishing anyway");
                if let Some(b) = board.take() {
                    shared.set_board(b);
                }
                sent.await
            }
        };
        if let Some(b) = board {
            shared.set_board(b);
        }
        match answer {
            Ok(_) => backoff.reset(),
            Err(s)
                if matches!(
                    s.code(),
                    tonic::Code::Unavailable | tonic::Code::DeadlineExceeded
                ) =>
            {
                tracing::debug!(status = %s, "league unreachable; versions kept to announce");
                announcer.put_back(batch);
                backoff.wait().await;
            }
            Err(s) => {
                tracing::warn!(status = %s, versions = batch.len(), "league refused to register versions; results naming them will be refused");
                backoff.wait().await;
            }
        }
    }
}

/// Publishes every snapshot the training thread hands over (retrying a few times).
pub(crate) async fn publish_loop(
    mut client: LeagueClient<Channel>,
    net: NetConfig,
    mut rx: mpsc::Receiver<v1::PolicySnapshot>,
) {
    while let Some(snap) = rx.recv().await {
        let mut backoff = Backoff::default();
        for attempt in 0..5 {
            let req = call(
                v1::PublishPolicyRequest {
                    snapshot: Some(snap.clone()),
                },
                &net,
            );
            match client.publish_policy(req).await {
                Ok(_) => break,
                Err(s) if s.code() == tonic::Code::Unavailable && attempt < 4 => {
                    backoff.wait().await
                }
                Err(s) => {
                    tracing::warn!(version = snap.version, status = %s, "league did not take a snapshot");
                    break;
                }
            }
        }
    }
}

/// Publishes `snaps` and waits for the league's answers (a failure is logged, not fatal).
pub(crate) async fn publish_now(
    mut client: LeagueClient<Channel>,
    net: &NetConfig,
    snaps: &[v1::PolicySnapshot],
) {
    for s in snaps {
        let req = call(
            v1::PublishPolicyRequest {
                snapshot: Some(s.clone()),
            },
            net,
        );
        if let Err(e) = client.publish_policy(req).await {
            tracing::warn!(version = s.version, status = %e, "league did not take a snapshot");
        }
    }
}

/// Follows the run's replacements from `after` on, forever (reconnecting), until `closing`.
pub(crate) async fn watch_loop(
    mut client: LeagueClient<Channel>,
    cfg: LearnerConfig,
    mut after: u64,
    work: mpsc::Sender<Work>,
    mut closing: watch::Receiver<bool>,
) {
    let mut backoff = Backoff::default();
    loop {
        let req = v1::WatchReplacementsRequest {
            run_id: cfg.run_id.clone(),
            after_sequence: after,
        };
        let stream = tokio::select! {
            s = client.watch_replacements(req) => s,
            _ = closing.wait_for(|c| *c) => return,
        };
        match stream {
            Ok(s) => {
                let mut s = s.into_inner();
                loop {
                    let msg = tokio::select! {
                        m = s.message() => m,
                        _ = closing.wait_for(|c| *c) => return,
                    };
                    match msg {
                        Ok(Some(ev)) => {
                            backoff.reset();
                            if ev.sequence <= after {
                                continue;
                            }
                            after = ev.sequence;
                            if work.send(Work::Replace(ev)).await.is_err() {
                                return;
                            }
                        }
                        Ok(None) => break,
                        Err(s) => {
                            tracing::debug!(status = %s, "replacement stream broke");
                            break;
                        }
                    }
                }
            }
            Err(s) => tracing::debug!(status = %s, "cannot watch replacements"),
        }
        tokio::select! {
            _ = backoff.wait() => {}
            _ = closing.wait_for(|c| *c) => return,
        }
    }
}
