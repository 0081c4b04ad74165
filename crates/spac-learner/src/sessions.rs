//! Deduplication of transition batches per worker session.
//!
//! Each worker process picks a random session id when it starts and numbers its batches within
//! it; a resend after a reconnect carries the same (session, sequence) and is acknowledged
//! without being ingested again. Keyed by the session, not by the client-chosen `worker_id`: a
//! client that claims another worker's id cannot make that worker's batches look like
//! duplicates, because it does not know the session. The table is bounded: sessions idle for
//! [`IDLE`] are forgotten, and past [`CAPACITY`] the least recently used go first (never all at
//! once, so one client opening many sessions cannot wipe everyone's state).

use std::collections::HashMap;
use std::time::{Duration, Instant};

/// Sessions remembered at most.
pub(crate) const CAPACITY: usize = 65_536;
/// A session with no batch for this long is forgotten.
pub(crate) const IDLE: Duration = Duration::from_secs(30 * 60);
/// A session's sequence may move forward by at most this much at once. Batches are numbered
/// consecutively, and a rejected one (stale policy version) leaves a gap of one; a jump far
/// beyond any plausible run of rejections is a broken or hostile client.
pub(crate) const MAX_AHEAD: u64 = 1 << 20;
/// Allowed session id lengths in bytes.
pub(crate) const SESSION_BYTES: std::ops::RangeInclusive<usize> = 16..=64;

/// What a batch's (session, sequence) says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Seen {
    /// Not seen before: ingest it.
    New,
    /// At or below the session's last ingested sequence: a retry.
    Duplicate,
    /// Further ahead of the session's last sequence than [`MAX_AHEAD`].
    TooFarAhead {
        /// The session's last ingested sequence.
        last: u64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Session {
    last: u64,
    used: Instant,
}

/// The sessions' last ingested sequences.
#[derive(Debug)]
pub(crate) struct Sessions {
    map: HashMap<String, Session>,
    capacity: usize,
    idle: Duration,
}

impl Default for Sessions {
    fn default() -> Self {
        Sessions::with_limits(CAPACITY, IDLE)
    }
}

impl Sessions {
    pub(crate) fn with_limits(capacity: usize, idle: Duration) -> Self {
        Sessions {
            map: HashMap::new(),
            capacity: capacity.max(1),
            idle,
        }
    }

    /// Classifies `sequence` of `session` (nothing is recorded).
    pub(crate) fn check(&self, session: &str, sequence: u64) -> Seen {
        match self.map.get(session) {
            None => Seen::New,
            Some(s) if sequence <= s.last => Seen::Duplicate,
            Some(s) if sequence - s.last > MAX_AHEAD => Seen::TooFarAhead { last: s.last },
            Some(_) => Seen::New,
        }
    }

    /// Records that `sequence` of `session` was ingested.
    pub(crate) fn record(&mut self, session: &str, sequence: u64) {
        let now = Instant::now();
        match self.map.get_mut(session) {
            Some(s) => {
                s.last = s.last.max(sequence);
                s.used = now;
            }
            None => {
                if self.map.len() >= self.capacity {
                    self.evict(now);
                }
                self.map.insert(
                    session.to_string(),
                    Session {
                        last: sequence,
                        used: now,
                    },
                );
            }
        }
    }

    /// Sessions remembered.
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.map.len()
    }

    /// Forgets idle sessions; if that frees nothing, the least recently used eighth.
    fn evict(&mut self, now: Instant) {
        let idle = self.idle;
        self.map.retain(|_, s| now.duration_since(s.used) < idle);
        if self.map.len() < self.capacity {
            return;
        }
        let mut used: Vec<Instant> = self.map.values().map(|s| s.used).collect();
        let k = (self.capacity / 8).max(1).min(used.len() - 1);
        let (_, &mut cut, _) = used.select_nth_unstable(k);
        self.map.retain(|_, s| s.used > cut);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retries_are_duplicates_and_other_sessions_are_independent() {
        let mut s = Sessions::default();
        assert_eq!(s.check("victim-session-0001", 5), Seen::New);
        s.record("victim-session-0001", 5);
        assert_eq!(s.check("victim-session-0001", 5), Seen::Duplicate);
        assert_eq!(s.check("victim-session-0001", 4), Seen::Duplicate);
        assert_eq!(s.check("victim-session-0001", 7), Seen::New);
        // Another session's huge sequence says nothing about the victim's.
        s.record("attacker-session-01", u64::MAX);
        assert_eq!(s.check("victim-session-0001", 6), Seen::New);
        assert_eq!(
            s.check("victim-session-0001", 5 + MAX_AHEAD + 1),
            Seen::TooFarAhead { last: 5 }
        );
        assert_eq!(s.check("victim-session-0001", 5 + MAX_AHEAD), Seen::New);
    }

    #[test]
    fn a_flood_of_sessions_evicts_the_least_recently_used_not_everyone() {
        let mut s = Sessions::with_limits(64, IDLE);
        s.record("victim", 1);
        for i in 0..200 {
            // The victim keeps sending while the flood goes on.
            if i % 4 == 0 {
                s.record("victim", 2 + i);
            }
            s.record(&format!("flood-{i}"), 1);
            assert!(s.len() <= 64);
        }
        assert_eq!(
            s.check("victim", 2 + 196),
            Seen::Duplicate,
            "the victim survived"
        );
        assert_eq!(
            s.check("flood-0", 1),
            Seen::New,
            "old flood sessions went first"
        );
    }

    #[test]
    fn idle_sessions_are_forgotten_first() {
        let mut s = Sessions::with_limits(4, Duration::ZERO);
        for i in 0..4 {
            s.record(&format!("s{i}"), 1);
        }
        s.record("new", 1);
        // Every session was idle (limit zero): all forgotten but the new one.
        assert_eq!(s.len(), 1);
    }
}
