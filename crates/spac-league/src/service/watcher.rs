//! The task behind each `WatchReplacements` stream: stored replacements first, then live ones.

use spac_proto::v1;
use tokio::sync::{broadcast, mpsc, watch};
use tonic::Status;

use super::LeagueService;
use crate::domain::ReplacementEvent;

/// The task behind one `WatchReplacements` stream.
pub(super) struct Watcher {
    pub(super) svc: LeagueService,
    pub(super) run_id: String,
    /// Highest sequence sent (or the subscriber's `after_sequence`).
    pub(super) last: u64,
    pub(super) tx: mpsc::Sender<Result<v1::ReplacementEvent, Status>>,
    pub(super) closing: watch::Receiver<bool>,
    /// `spac_league_watchers` counts this stream while it is open.
    pub(super) _open: crate::metrics::WatcherGauge,
}

impl Watcher {
    pub(super) async fn run(
        mut self,
        mut stored: Vec<ReplacementEvent>,
        mut live: broadcast::Receiver<ReplacementEvent>,
    ) {
        loop {
            for ev in stored.drain(..) {
                if ev.sequence > self.last {
                    let seq = ev.sequence;
                    if !self.send(ev).await {
                        return;
                    }
                    self.last = seq;
                }
            }
            // Live events until a gap or a lag, then catch up from the database again.
            loop {
                let got = tokio::select! {
                    biased;
                    _ = self.closing.wait_for(|c| *c) => return,
                    _ = self.tx.closed() => return,
                    got = live.recv() => got,
                };
                match got {
                    Ok(ev) if ev.run_id != self.run_id || ev.sequence <= self.last => {}
                    Ok(ev) if ev.sequence == self.last + 1 => {
                        let seq = ev.sequence;
                        if !self.send(ev).await {
                            return;
                        }
                        self.last = seq;
                    }
                    Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => break,
                    Err(broadcast::error::RecvError::Closed) => return,
                }
            }
            let (run_id, after) = (self.run_id.clone(), self.last);
            match self
                .svc
                .with_store(move |s| s.events_after(&run_id, after))
                .await
            {
                Ok(evs) => stored = evs,
                Err(e) => {
                    let _ = self.tx.send(Err(e.into())).await;
                    return;
                }
            }
        }
    }

    /// Sends one event; false when the subscriber left or the league is closing.
    async fn send(&mut self, ev: ReplacementEvent) -> bool {
        tokio::select! {
            biased;
            _ = self.closing.wait_for(|c| *c) => false,
            sent = self.tx.send(Ok(ev.into())) => sent.is_ok(),
        }
    }
}
