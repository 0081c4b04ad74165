//! Per-thread CPU accounting from the kernel's scheduler statistics
//! (`/proc/self/task/<tid>/schedstat`: nanoseconds on a CPU, nanoseconds runnable but waiting
//! for one, timeslices).

use std::collections::HashMap;

/// On-CPU nanoseconds by thread id.
pub(super) type CpuMap = HashMap<String, u64>;

/// A thread's scheduler statistics: nanoseconds on a CPU and runnable-but-waiting.
#[derive(Debug, Clone, Copy)]
pub(super) struct SchedStat {
    on_cpu_ns: u64,
    runqueue_ns: u64,
}

impl SchedStat {
    pub(super) fn parse(s: &str) -> Option<SchedStat> {
        let mut it = s.split_whitespace().map(str::parse::<u64>);
        Some(SchedStat {
            on_cpu_ns: it.next()?.ok()?,
            runqueue_ns: it.next()?.ok()?,
        })
    }

    /// The calling thread's.
    pub(super) fn of_this_thread() -> Option<SchedStat> {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        SchedStat::parse(&s)
    }

    pub(super) fn of_task(tid: &str) -> Option<SchedStat> {
        let s = std::fs::read_to_string(format!("/proc/self/task/{tid}/schedstat")).ok()?;
        SchedStat::parse(&s)
    }
}

/// (blocked %, runnable-without-CPU %) of a `secs` window between two readings.
pub(super) fn split(
    a: Option<SchedStat>,
    b: Option<SchedStat>,
    secs: f64,
) -> (Option<f64>, Option<f64>) {
    let (Some(a), Some(b)) = (a, b) else {
        return (None, None);
    };
    let wall = secs * 1e9;
    let cpu = b.on_cpu_ns.saturating_sub(a.on_cpu_ns) as f64;
    let runq = b.runqueue_ns.saturating_sub(a.runqueue_ns) as f64;
    let idle = (1.0 - (cpu + runq) / wall).max(0.0) * 100.0;
    (Some(idle), Some(runq / wall * 100.0))
}

/// CPU microseconds between two readings per unit of `n`.
pub(super) fn cpu_us_per(a: Option<SchedStat>, b: Option<SchedStat>, n: u64) -> Option<f64> {
    let (a, b) = (a?, b?);
    (n > 0).then(|| b.on_cpu_ns.saturating_sub(a.on_cpu_ns) as f64 / 1e3 / n as f64)
}

/// The ids of this process's threads named `name` (as the kernel truncates it: 15 bytes).
pub(super) fn find_threads(name: &str) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|tid| {
            std::fs::read_to_string(format!("/proc/self/task/{tid}/comm"))
                .is_ok_and(|c| c.trim() == name)
        })
        .collect()
}

/// On-CPU nanoseconds of each thread named `name`.
pub(super) fn cpu_of(name: &str) -> HashMap<String, u64> {
    find_threads(name)
        .into_iter()
        .filter_map(|tid| SchedStat::of_task(&tid).map(|s| (tid, s.on_cpu_ns)))
        .collect()
}

/// Overwrites `latest` with the current readings of `name`'s threads; threads that have exited
/// keep their last reading.
pub(super) fn refresh(latest: &mut HashMap<String, u64>, name: &str) {
    latest.extend(cpu_of(name));
}

/// CPU seconds the threads of `after` used since `before` (threads new since then count whole).
pub(super) fn cpu_since(before: &HashMap<String, u64>, after: &HashMap<String, u64>) -> f64 {
    after
        .iter()
        .map(|(tid, ns)| ns.saturating_sub(before.get(tid).copied().unwrap_or(0)))
        .sum::<u64>() as f64
        / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readings_split_into_blocked_and_runnable_shares() {
        let a = SchedStat::parse("1000000000 100000000 50\n");
        let b = SchedStat::parse("1500000000 200000000 90\n");
        let (idle, runq) = split(a, b, 1.0);
        // 0.5 s on a CPU, 0.1 s runnable: 0.4 s of the second blocked.
        assert!((idle.unwrap() - 40.0).abs() < 1e-9);
        assert!((runq.unwrap() - 10.0).abs() < 1e-9);
        assert_eq!(split(a, None, 1.0), (None, None));
        assert!(SchedStat::parse("garbage").is_none());
    }

    #[test]
    fn exited_threads_keep_their_last_reading() {
        let before = HashMap::from([("1".to_string(), 1_000_000_000), ("2".to_string(), 0)]);
        let after = HashMap::from([
            ("1".to_string(), 1_500_000_000),
            ("3".to_string(), 250_000_000),
        ]);
        assert!((cpu_since(&before, &after) - 0.75).abs() < 1e-12);
    }
}
