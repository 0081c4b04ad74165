//! The gRPC run's sampler: a thread polling the learner's counters every millisecond, with
//! the training thread's scheduler statistics and the CPU of the other thread groups.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::threads::{CpuMap, SchedStat, cpu_of, find_threads, refresh};

/// What the 1 ms sampler saw.
#[derive(Debug, Default)]
pub(super) struct Sampled {
    /// (instant, env steps, updates) when the first batch had been ingested.
    pub(super) first: Option<(Instant, u64, u64)>,
    /// The same once every expected env step was in.
    pub(super) last: Option<(Instant, u64, u64)>,
    pub(super) samples: u64,
    pub(super) empty: u64,
    pub(super) sched: (Option<SchedStat>, Option<SchedStat>),
    /// CPU of each of [`GROUPS`]' threads at `first`, and their latest readings (refreshed
    /// every 20 ms, as the stepping threads exit before the last batch is ingested).
    pub(super) others: Vec<(CpuMap, CpuMap)>,
}

/// Thread groups whose CPU the gRPC line reports: (name on the line, thread name as the kernel
/// keeps it, 15 bytes).
pub(super) const GROUPS: [(&str, &str); 3] = [
    ("steppers", "spac-worker-ste"),
    ("runtime", "tokio-rt-worker"),
    ("league", LEAGUE),
];

/// Thread name of the league's runtime.
pub(super) const LEAGUE: &str = "bench-league";

fn refresh_all(others: &mut [(CpuMap, CpuMap)]) {
    for ((_, thread), (_, latest)) in GROUPS.iter().zip(others) {
        refresh(latest, thread);
    }
}

/// Polls the learner's counters every millisecond until `expected` env steps are in or `stop`.
pub(super) fn sample(shared: &spac_learner::Shared, expected: u64, stop: &AtomicBool) -> Sampled {
    use Ordering::Relaxed;
    // Looked up once the first batch is in: a new thread names itself when it first runs.
    let mut tid = None;
    let c = &shared.counters;
    let mut out = Sampled::default();
    loop {
        let (steps, updates) = (c.env_steps.load(Relaxed), c.updates.load(Relaxed));
        let now = Instant::now();
        if out.first.is_none() && steps > 0 {
            out.first = Some((now, steps, updates));
            tid = find_threads("spac-train").into_iter().next();
            out.sched.0 = tid.as_deref().and_then(SchedStat::of_task);
            out.others = GROUPS
                .iter()
                .map(|(_, thread)| {
                    let now = cpu_of(thread);
                    (now.clone(), now)
                })
                .collect();
        }
        if steps >= expected {
            out.last = Some((now, steps, updates));
            out.sched.1 = tid.as_deref().and_then(SchedStat::of_task);
            refresh_all(&mut out.others);
            return out;
        }
        if stop.load(Relaxed) {
            return out;
        }
        if out.first.is_some() {
            out.samples += 1;
            out.empty += u64::from(c.queue_depth.load(Relaxed) == 0);
            if out.samples % 20 == 0 {
                refresh_all(&mut out.others);
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
