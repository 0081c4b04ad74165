//! A run's in-memory state: the replacement rule's window, counters, the opponent pool's
//! win-rate tables and refused reports.

use std::collections::{HashMap, VecDeque};
use std::hash::{Hash, Hasher};

use spac_core::{MatchResult, ReplacementConfig, Side};

use crate::LeagueError;
use crate::domain::{ReplacementRule, ResultBounds, WorkerRefusals};
use crate::pool::{PoolConfig, WinRates};

/// A run's in-memory state: what the stored rows imply, kept so a report does not re-read them.
#[derive(Debug, Clone)]
pub(crate) struct RunState {
    /// Game name.
    pub(crate) game: String,
    /// Algorithm name.
    pub(crate) algo: String,
    /// The rule as registered (compared on re-registration).
    pub(crate) registered_rule: ReplacementRule,
    /// The rule's configuration (window, margin, on/off).
    rule: ReplacementConfig,
    /// The episodes in the rule's window: returns and a hash of the reporting worker's id
    /// (cleared on a replacement).
    window: VecDeque<([f32; 2], u64)>,
    /// Episodes in `window` per worker hash.
    window_workers: HashMap<u64, u32>,
    /// Workers (by hash) that reported in the last [`ACTIVE_MS`], with their last report's time.
    active: HashMap<u64, i64>,
    /// A replacement needs results of this many distinct workers in its window (when as many
    /// are active).
    pub(crate) min_workers: u32,
    /// Plausible results of the run's game (None: only finiteness is checked).
    pub(crate) bounds: Option<ResultBounds>,
    /// Results must name versions announced for their side.
    pub(crate) check_versions: bool,
    /// Episodes recorded.
    pub(crate) episodes: u64,
    /// Episodes won by side 0, by side 1, and drawn.
    pub(crate) outcomes: [u64; 3],
    /// Sequence number of the last replacement (0: none).
    pub(crate) last_sequence: u64,
    /// The opponent pool (the paper's self-play unless the run registered one).
    pub(crate) pool: PoolConfig,
    /// The sides are not mirror images: the gate keeps one champion per side.
    pub(crate) fixed_sides: bool,
    /// The pool's win-rate table of each learning side (by side index): its record against
    /// every frozen opponent it played.
    pub(crate) rates: [WinRates; 2],
}

/// A run's refused reports by worker id, over this league process's life (at most
/// [`MAX_REFUSED_WORKERS`] ids; the totals count every one).
#[derive(Debug, Clone, Default)]
pub(crate) struct RefusedBook {
    pub(crate) by_worker: HashMap<String, Refused>,
    pub(crate) total: u64,
}

impl RefusedBook {
    /// Counts a refused report of `worker`.
    pub(crate) fn refuse(&mut self, worker: &str, kind: RefusalKind, why: &str) {
        self.total += 1;
        if !self.by_worker.contains_key(worker)
            && self.by_worker.len() >= MAX_REFUSED_WORKERS
            && let Some(k) = self
                .by_worker
                .iter()
                .min_by_key(|(_, r)| r.count)
                .map(|(k, _)| k.clone())
        {
            self.by_worker.remove(&k);
        }
        let r = self.by_worker.entry(worker.to_string()).or_default();
        r.count += 1;
        r.last_reason = format!(
            "{}: {}",
            kind.label(),
            why.chars().take(200).collect::<String>()
        );
    }

    /// The workers with the most refused reports, most first (at most `n`).
    pub(crate) fn top_refused(&self, n: usize) -> Vec<WorkerRefusals> {
        let mut v: Vec<_> = self
            .by_worker
            .iter()
            .map(|(k, r)| WorkerRefusals {
                worker_id: k.clone(),
                count: r.count,
                last_reason: r.last_reason.clone(),
            })
            .collect();
        v.sort_by(|a, b| {
            b.count
                .cmp(&a.count)
                .then_with(|| a.worker_id.cmp(&b.worker_id))
        });
        v.truncate(n);
        v
    }
}

/// A worker counts as active for [`RunState::min_workers`] this long after its last report.
pub(crate) const ACTIVE_MS: i64 = 60_000;
/// Worker ids whose refusals are kept per run; beyond, the one with the fewest is forgotten.
pub(crate) const MAX_REFUSED_WORKERS: usize = 1024;

/// Refused reports of one worker id.
#[derive(Debug, Clone, Default)]
pub(crate) struct Refused {
    pub(crate) count: u64,
    pub(crate) last_reason: String,
}

/// Why a report was refused (the `reason` label of `spac_league_reports_refused_total`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RefusalKind {
    /// A version nobody announced for that side.
    UnknownVersion,
    /// A return or length outside the game's bounds.
    OutOfBounds,
    /// Failed the message checks (counts, finiteness, events).
    Malformed,
}

impl RefusalKind {
    pub(crate) fn label(self) -> &'static str {
        match self {
            RefusalKind::UnknownVersion => "unknown_version",
            RefusalKind::OutOfBounds => "out_of_bounds",
            RefusalKind::Malformed => "malformed",
        }
    }
}

/// A stable 64-bit hash of a worker id.
pub(crate) fn worker_hash(id: &str) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    id.hash(&mut h);
    h.finish()
}

impl RunState {
    pub(crate) fn new(
        game: String,
        algo: String,
        registered_rule: ReplacementRule,
    ) -> Result<Self, LeagueError> {
        let rule = rule_config(&registered_rule);
        rule.validate()
            .map_err(|e| LeagueError::InvalidArgument(format!("replacement rule: {e}")))?;
        let min_workers = registered_rule.min_workers;
        Ok(RunState {
            game,
            algo,
            registered_rule: ReplacementRule {
                min_workers: 0,
                ..registered_rule
            },
            rule,
            window: VecDeque::new(),
            window_workers: HashMap::new(),
            active: HashMap::new(),
            min_workers,
            bounds: None,
            check_versions: false,
            episodes: 0,
            outcomes: [0; 3],
            last_sequence: 0,
            pool: PoolConfig::default(),
            fixed_sides: false,
            rates: Default::default(),
        })
    }

    /// Feeds one result, reported by `worker` at `unix_ms`, to the rule's window; returns the
    /// replacement it calls for. The paper's rule decides; with `n = min(min_workers, workers
    /// active in the last minute)`, a replacement then also needs results from `n` distinct
    /// workers in the window, and the window without the results of any `n - 1` of them must
    /// call for it too. Otherwise the window goes on: `n - 1` lying workers
    /// cannot force a replacement that the others' results do not show.
    pub(crate) fn observe(
        &mut self,
        result: &MatchResult,
        worker: &str,
        unix_ms: i64,
    ) -> Option<spac_core::Replacement> {
        if !result.margin().is_finite() {
            return None;
        }
        let w = worker_hash(worker);
        self.active.insert(w, unix_ms);
        if self.active.len() > 64 {
            self.active.retain(|_, &mut t| unix_ms - t <= ACTIVE_MS);
        }
        if self.window.len() == self.rule.window
            && let Some((_, old)) = self.window.pop_front()
            && let Some(n) = self.window_workers.get_mut(&old)
        {
            *n -= 1;
            if *n == 0 {
                self.window_workers.remove(&old);
            }
        }
        self.window.push_back((result.returns, w));
        *self.window_workers.entry(w).or_insert(0) += 1;
        let margins: Vec<f32> = self.window.iter().map(|(r, _)| r[0] - r[1]).collect();
        let d = spac_core::replacement::decide(&margins, &self.rule)?;
        let active = self
            .active
            .values()
            .filter(|&&t| unix_ms - t <= ACTIVE_MS)
            .count();
        let needed = (self.min_workers.max(1) as usize).min(active.max(1));
        if self.window_workers.len() < needed || !self.holds_without_any(needed - 1, &d) {
            return None;
        }
        self.window.clear();
        self.window_workers.clear();
        Some(d)
    }

    /// Whether the window still calls for `d` without the results of any `k` of its workers
    /// (exact for `k = 1`; for more, the workers are taken out greedily, each time the one whose
    /// results carry the lead most): so `k` workers cannot force a replacement that the
    /// others' results do not show too.
    fn holds_without_any(&self, k: usize, d: &spac_core::Replacement) -> bool {
        let sign = if d.winner == Side::Zero { 1.0 } else { -1.0 };
        // Per worker: (summed lead of side `d.winner`, episodes).
        let mut per: HashMap<u64, (f64, u32)> = HashMap::new();
        for (r, w) in &self.window {
            let e = per.entry(*w).or_insert((0.0, 0));
            e.0 += sign * f64::from(r[0] - r[1]);
            e.1 += 1;
        }
        let (mut sum, mut n) = per
            .values()
            .fold((0.0, 0u32), |a, v| (a.0 + v.0, a.1 + v.1));
        for _ in 0..k {
            // Taking out the worker that leaves the lowest mean lead.
            let worst = per
                .iter()
                .filter(|(_, v)| v.1 < n)
                .map(|(w, v)| (*w, (sum - v.0) / f64::from(n - v.1)))
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            let Some((w, _)) = worst else {
                return false;
            };
            if let Some(v) = per.remove(&w) {
                sum -= v.0;
                n -= v.1;
            }
        }
        n > 0 && sum / f64::from(n) >= f64::from(self.rule.margin)
    }

    /// Checks a result against the run's bounds; the reason when outside.
    pub(crate) fn out_of_bounds(&self, returns: [f64; 2], length: u32) -> Option<String> {
        let b = self.bounds.as_ref()?;
        // A float sum of a few hundred rewards may land a hair outside an exact bound.
        let slack = 1e-3 * (b.max_return - b.min_return).abs().max(1.0);
        if let Some((i, r)) = returns
            .iter()
            .enumerate()
            .find(|(_, r)| **r < b.min_return - slack || **r > b.max_return + slack)
        {
            return Some(format!(
                "returns[{i}] = {r} is outside the game's bounds [{}, {}] (a `{}` episode \
                 cannot score that)",
                b.min_return, b.max_return, self.game
            ));
        }
        if b.max_length > 0 && length > b.max_length {
            return Some(format!(
                "length {length} exceeds the game's {} steps",
                b.max_length
            ));
        }
        None
    }

    /// Mean return of each side over the current window ([0, 0] when it is empty).
    pub(crate) fn window_means(&self) -> [f64; 2] {
        if self.window.is_empty() {
            return [0.0; 2];
        }
        let n = self.window.len() as f64;
        let sum = self.window.iter().fold([0.0f64; 2], |acc, (r, _)| {
            [acc[0] + f64::from(r[0]), acc[1] + f64::from(r[1])]
        });
        [sum[0] / n, sum[1] / n]
    }
}

/// The rule's configuration of a registered rule.
pub(crate) fn rule_config(r: &ReplacementRule) -> ReplacementConfig {
    ReplacementConfig {
        window: r.window as usize,
        margin: r.margin as f32,
        enabled: r.enabled,
        min_workers: r.min_workers as usize,
    }
}
