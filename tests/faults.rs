//! Faults against the real processes on loopback: `kill -9` of a worker, of the learner and of
//! the league in the middle of a run, poison and oversized input, many connections and streams
//! at once, and a graceful SIGTERM. Each test prints what it measured (`--nocapture`).
//!
//! The machine running these may be busy with other work: every wait polls a condition with a
//! deadline of tens of seconds, and bounds on timings are generous; the printed figures are the
//! real ones.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use spac_learner::LearnerState;
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_proto::v1::learner_client::LearnerClient;
use spac_rpc::Channel;

use crate::util::{Proc, rt};

const WAIT: Duration = Duration::from_secs(60);

pub(crate) async fn learner_client(addr: &str) -> LearnerClient<Channel> {
    let net = spac_rpc::NetConfig::default();
    LearnerClient::new(
        spac_rpc::connect_with_backoff(addr, &net, Duration::from_secs(30))
            .await
            .unwrap(),
    )
    .max_encoding_message_size(64 << 20)
}

pub(crate) async fn league_client(addr: &str) -> LeagueClient<Channel> {
    let net = spac_rpc::NetConfig::default();
    LeagueClient::new(
        spac_rpc::connect_with_backoff(addr, &net, Duration::from_secs(30))
            .await
            .unwrap(),
    )
}

pub(crate) async fn status(c: &mut LearnerClient<Channel>, run: &str) -> v1::LearnerStatus {
    c.status(v1::LearnerStatusRequest { run_id: run.into() })
        .await
        .unwrap()
        .into_inner()
}

/// Polls `status` until `done` holds (panics after `limit` with the last status).
pub(crate) async fn wait_status(
    c: &mut LearnerClient<Channel>,
    run: &str,
    limit: Duration,
    what: &str,
    done: impl Fn(&v1::LearnerStatus) -> bool,
) -> v1::LearnerStatus {
    let deadline = Instant::now() + limit;
    loop {
        let st = status(c, run).await;
        if done(&st) {
            return st;
        }
        assert!(Instant::now() < deadline, "{what}: {st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Polls the log file until a line contains `needle`; returns that line.
async fn wait_log(path: &Path, needle: &str, limit: Duration) -> String {
    let deadline = Instant::now() + limit;
    loop {
        let log = std::fs::read_to_string(path).unwrap_or_default();
        if let Some(l) = log.lines().find(|l| l.contains(needle)) {
            return l.to_string();
        }
        assert!(
            Instant::now() < deadline,
            "no `{needle}` in {}:\n{log}",
            path.display()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The `[a, b]` after `key=` in a log line.
fn versions_in(line: &str, key: &str) -> Vec<u64> {
    let from = line.find(&format!("{key}=[")).unwrap() + key.len() + 2;
    let to = from + line[from..].find(']').unwrap();
    line[from..to]
        .split(',')
        .map(|v| v.trim().parse().unwrap())
        .collect()
}

pub(crate) fn league_proc(db: &Path, addr: &str) -> Proc {
    Proc::start(
        &["league", "--addr", addr, "--db", db.to_str().unwrap()],
        "warn",
    )
}

pub(crate) fn worker_args<'a>(learner: &'a str, run: &'a str, id: &'a str) -> Vec<&'a str> {
    vec![
        "worker",
        "--learner",
        learner,
        "--run-id",
        run,
        "--game",
        "push",
        "--envs",
        "4",
        "--worker-id",
        id,
        "--seed",
        id,
    ]
}

/// Checkpoint states, newest first.
fn checkpoints(root: &Path) -> Vec<LearnerState> {
    spac_learner::checkpoint::list(root)
        .iter()
        .map(|d| serde_json::from_slice(&std::fs::read(d.join("learner.json")).unwrap()).unwrap())
        .collect()
}

pub(crate) fn write_learner_config(dir: &Path, cfg: &spac_learner::LearnerConfig) -> PathBuf {
    let p = dir.join("learner.toml");
    std::fs::write(&p, toml::to_string(cfg).unwrap()).unwrap();
    p
}

/// Accepted batches per second over `window`.
async fn rate(c: &mut LearnerClient<Channel>, run: &str, window: Duration) -> f64 {
    let a = status(c, run).await.batches_accepted;
    let t0 = Instant::now();
    tokio::time::sleep(window).await;
    let b = status(c, run).await.batches_accepted;
    (b - a) as f64 / t0.elapsed().as_secs_f64()
}

#[test]
fn kill_9_of_a_worker_three_times_the_learner_keeps_training_and_the_restart_is_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let run = "kw";
    let league = league_proc(&dir.path().join("league.db"), "127.0.0.1:0");
    let learner = Proc::start_logged(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            run,
            "--game",
            "push",
            "--league",
            &league.addr,
        ],
        "info",
        &dir.path().join("learner.log"),
    );
    let start_worker = |id: &str, incarnation: usize| {
        let mut args = worker_args(&learner.addr, run, id);
        args.extend(["--league", &league.addr]);
        let log = dir.path().join(format!("{id}-{incarnation}.log"));
        (Proc::start_logged(&args, "info", &log), log)
    };
    let _steady: Vec<Proc> = ["1", "2"].iter().map(|id| start_worker(id, 0).0).collect();
    let (mut victim, _) = start_worker("3", 0);
    rt().block_on(async {
        let mut c = learner_client(&learner.addr).await;
        wait_status(&mut c, run, WAIT, "three workers training", |s| {
            s.connected_workers == 3 && s.batches_accepted >= 20
        })
        .await;
        let before = rate(&mut c, run, Duration::from_secs(3)).await;
        let mut firsts = Vec::new();
        for round in 1..=3 {
            victim.kill9();
            let st = wait_status(
                &mut c,
                run,
                WAIT,
                "the learner notices the dead stream",
                |s| s.connected_workers == 2,
            )
            .await;
            // The learner keeps training on the other two.
            let accepted = st.batches_accepted;
            wait_status(&mut c, run, WAIT, "the survivors' batches", |s| {
                s.batches_accepted >= accepted + 3
            })
            .await;
            let current = status(&mut c, run).await.policy_versions;
            let t0 = Instant::now();
            let (p, log) = start_worker("3", round);
            victim = p;
            let first = wait_log(&log, "first batch accepted by the learner", WAIT).await;
            let took = t0.elapsed();
            assert!(first.contains("duplicate=false"), "{first}");
            // It started with the learner's current policies (or newer ones).
            let connected = wait_log(&log, "connected to the learner", WAIT).await;
            let got = versions_in(&connected, "versions");
            assert!(
                got.iter().zip(&current).all(|(g, c)| g >= c),
                "restarted worker started with {got:?}, the learner had {current:?}"
            );
            eprintln!(
                "round {round}: restart to first accepted batch {:.2} s (process start, \
                 connect, policies, one batch); started with versions {got:?} (learner had \
                 {current:?})",
                took.as_secs_f64()
            );
            assert!(took < Duration::from_secs(20), "{took:?}");
            firsts.push(took.as_secs_f64());
        }
        wait_status(&mut c, run, WAIT, "three workers again", |s| {
            s.connected_workers == 3
        })
        .await;
        let after = rate(&mut c, run, Duration::from_secs(3)).await;
        let st = status(&mut c, run).await;
        eprintln!(
            "throughput {before:.1} batches/s before the kills, {after:.1} after; first batch \
             after restart {firsts:.2?} s; status {st:?}"
        );
        // No batch of a restarted worker was taken for a retry of its predecessor's.
        assert_eq!(st.batches_duplicate, 0, "{st:?}");
        assert!(after > 0.0);
        assert!(st.critic_loss.is_finite() && st.actor_loss.is_finite());
    });
}

#[test]
fn kill_9_of_the_learner_resumes_from_the_last_checkpoint_and_workers_reconnect() {
    let dir = tempfile::tempdir().unwrap();
    let run = "kl";
    let ckpt = dir.path().join("ckpt");
    let every = 40;
    let cfg = spac_learner::LearnerConfig {
        run_id: run.into(),
        game: "push".into(),
        checkpoint_dir: Some(ckpt.clone()),
        checkpoint_every: every,
        ..Default::default()
    };
    let cfg_path = write_learner_config(dir.path(), &cfg);
    let cfg_arg = cfg_path.to_str().unwrap();
    let mut learner = Proc::start_logged(
        &["learner", "--config", cfg_arg, "--addr", "127.0.0.1:0"],
        "info",
        &dir.path().join("learner-0.log"),
    );
    let addr = learner.addr.clone();
    let mut workers: Vec<Proc> = ["1", "2"]
        .iter()
        .map(|id| {
            Proc::start_logged(
                &worker_args(&addr, run, id),
                "info",
                &dir.path().join(format!("worker-{id}.log")),
            )
        })
        .collect();
    rt().block_on(async {
        let mut c = learner_client(&addr).await;
        // At least two checkpoints (their spacing is one interval), then a little more.
        let deadline = Instant::now() + WAIT;
        while checkpoints(&ckpt).len() < 2 {
            assert!(Instant::now() < deadline, "{:?}", status(&mut c, run).await);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let u = status(&mut c, run).await.updates;
        let before = wait_status(&mut c, run, WAIT, "training past a checkpoint", |s| {
            s.updates >= u + every
        })
        .await;
        learner.kill9();
        drop(c);
        let states = checkpoints(&ckpt);
        let last = &states[0];
        let interval_steps = states[0].env_steps - states[1].env_steps;
        let interval_updates = states[0].updates[0] - states[1].updates[0];

        // Same port: tokio binds listeners with SO_REUSEADDR, so the killed learner's
        // connections in TIME_WAIT do not block it.
        let t0 = Instant::now();
        learner = Proc::start_logged(
            &["learner", "--config", cfg_arg, "--addr", &addr, "--resume"],
            "info",
            &dir.path().join("learner-1.log"),
        );
        assert_eq!(learner.addr, addr);
        let mut c = learner_client(&addr).await;
        let resumed = status(&mut c, run).await;
        let back = wait_status(&mut c, run, WAIT, "the same workers reconnect", |s| {
            s.connected_workers == 2 && s.batches_accepted >= 2
        })
        .await;
        let reconnect = t0.elapsed();
        assert!(
            resumed.env_steps >= last.env_steps,
            "{resumed:?} vs {last:?}"
        );
        assert!(
            resumed.updates >= last.updates[0] + last.updates[1],
            "{resumed:?} vs {last:?}"
        );
        let lost_steps = before.env_steps.saturating_sub(last.env_steps);
        let lost_updates = before
            .updates
            .saturating_sub(last.updates[0] + last.updates[1]);
        eprintln!(
            "learner kill -9: last status before {} env steps / {} updates, last checkpoint \
             {} / {:?}, checkpoint interval {interval_steps} steps / {interval_updates} \
             updates per side; lost at least {lost_steps} env steps, {lost_updates} updates; \
             restart to both workers streaming again {:.2} s",
            before.env_steps,
            before.updates,
            last.env_steps,
            last.updates,
            reconnect.as_secs_f64()
        );
        assert!(
            lost_steps <= interval_steps,
            "lost {lost_steps} > {interval_steps}"
        );
        assert!(lost_updates <= 2 * interval_updates + 64);
        // Training goes on from there, with no stale rejections piling up.
        let s = back.env_steps;
        let st = wait_status(&mut c, run, WAIT, "training after resume", |st| {
            st.env_steps >= s + 1000
        })
        .await;
        eprintln!("after resume: {st:?}");
        // The workers were never restarted.
        for w in &mut workers {
            assert!(w.running(), "a worker exited");
        }
    });
}

async fn register_league_run(c: &mut LeagueClient<Channel>, run: &str) {
    c.register_run(v1::RegisterRunRequest {
        run_id: run.into(),
        game: "pong".into(),
        algo: "spac".into(),
        rule: Some(v1::ReplacementRule {
            window: 4,
            margin: 1.0,
            enabled: true,
            min_workers: 1,
        }),
        bounds: None,
        // These results name versions nobody published.
        accept_unannounced_versions: true,
        pool: None,
        fixed_sides: false,
    })
    .await
    .unwrap();
}

fn report(run: &str, id: u64) -> v1::ReportResultRequest {
    // Blocks of 7 episodes won by alternating sides: both sides are replaced again and again.
    let lead = if (id / 7).is_multiple_of(2) {
        2.0
    } else {
        -2.0
    };
    let noise = (id % 3) as f64 * 0.25;
    v1::ReportResultRequest {
        run_id: run.into(),
        worker_id: "w".into(),
        report_id: id,
        returns: vec![lead + noise, noise],
        versions: vec![id / 30 * 2, id / 30 * 2 + 1],
        length: 50,
        events: None,
        opponent: None,
    }
}

/// Follows `WatchReplacements` by hand: on every end or error it subscribes again after the
/// last sequence it saw. Records (sequence, connection number).
async fn follow(addr: String, run: String, seen: Arc<Mutex<Vec<(u64, u32)>>>) {
    let mut backoff = spac_rpc::Backoff::default();
    let mut connection = 0;
    loop {
        let after = seen.lock().unwrap().last().map_or(0, |e| e.0);
        if let Ok(ch) = spac_rpc::connect(&addr, &Default::default()).await {
            let mut c = LeagueClient::new(ch);
            let req = v1::WatchReplacementsRequest {
                run_id: run.clone(),
                after_sequence: after,
            };
            if let Ok(r) = c.watch_replacements(req).await {
                connection += 1;
                let mut s = r.into_inner();
                while let Ok(Some(e)) = s.message().await {
                    backoff.reset();
                    seen.lock().unwrap().push((e.sequence, connection));
                }
            }
        }
        backoff.wait().await;
    }
}

#[test]
fn kill_9_of_the_league_mid_reports_keeps_every_ack_once_and_watchers_resume_without_gaps() {
    const REPORTS: u64 = 120;
    const KILL_AT: u64 = 60;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let run = "lg";
    let mut league = league_proc(&db, "127.0.0.1:0");
    let addr = league.addr.clone();
    let reference = league_proc(&dir.path().join("ref.db"), "127.0.0.1:0");
    rt().block_on(async {
        let mut c = league_client(&addr).await;
        register_league_run(&mut c, run).await;
        let seen = Arc::new(Mutex::new(Vec::new()));
        let watcher = tokio::spawn(follow(addr.clone(), run.into(), seen.clone()));
        let mut acked = 0;
        for id in 1..KILL_AT {
            let r = c.report_result(report(run, id)).await.unwrap().into_inner();
            assert!(!r.duplicate);
            acked = id;
        }
        // The watcher has seen replacements before the crash.
        let deadline = Instant::now() + WAIT;
        while seen.lock().unwrap().len() < 3 {
            assert!(Instant::now() < deadline, "{:?}", seen.lock().unwrap());
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let before_crash = seen.lock().unwrap().len();
        // The kill lands while a few reports are in flight.
        let mut inflight = Vec::new();
        for id in KILL_AT..KILL_AT + 4 {
            let mut c = c.clone();
            inflight.push(tokio::spawn(async move {
                c.report_result(report("lg", id)).await.is_ok()
            }));
        }
        league.kill9();
        let mut acked_inflight = Vec::new();
        for (i, t) in inflight.into_iter().enumerate() {
            if t.await.unwrap() {
                acked_inflight.push(KILL_AT + i as u64);
            }
        }
        let t0 = Instant::now();
        league = league_proc(&db, &addr);
        assert_eq!(league.addr, addr);
        let mut c = league_client(&addr).await;
        // Every acknowledged report is stored; retrying it (same worker and report id) is a
        // duplicate, not a second episode.
        for id in (1..=acked).chain(acked_inflight.iter().copied()) {
            let r = c.report_result(report(run, id)).await.unwrap().into_inner();
            assert!(r.duplicate, "acknowledged report {id} was lost");
        }
        for id in KILL_AT..=REPORTS {
            c.report_result(report(run, id)).await.unwrap();
        }
        let runs = c
            .list_runs(v1::ListRunsRequest {})
            .await
            .unwrap()
            .into_inner()
            .runs;
        assert_eq!(runs[0].episodes, REPORTS, "{runs:?}");
        // A league that never crashed, with the same reports in the same order, decides the
        // same replacements.
        let mut r = league_client(&reference.addr).await;
        register_league_run(&mut r, run).await;
        for id in 1..=REPORTS {
            r.report_result(report(run, id)).await.unwrap();
        }
        let strip = |mut s: v1::StandingsResponse| {
            for e in &mut s.history {
                e.unix_ms = 0;
            }
            s
        };
        let req = || v1::StandingsRequest {
            run_id: run.into(),
            max_ratings: 10_000,
            max_history: 10_000,
            ..Default::default()
        };
        let crashed = strip(c.standings(req()).await.unwrap().into_inner());
        let want = strip(r.standings(req()).await.unwrap().into_inner());
        assert_eq!(crashed, want, "the crash changed what the league decided");
        let n = want.history.len();
        let deadline = Instant::now() + WAIT;
        while seen.lock().unwrap().len() < n {
            assert!(Instant::now() < deadline, "{:?}", seen.lock().unwrap());
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let caught_up = t0.elapsed();
        tokio::time::sleep(Duration::from_millis(200)).await;
        let got = seen.lock().unwrap().clone();
        let seqs: Vec<u64> = got.iter().map(|e| e.0).collect();
        assert_eq!(
            seqs,
            (1..=n as u64).collect::<Vec<_>>(),
            "a gap or a repeat across the restart: {got:?}"
        );
        let last_conn = got.last().unwrap().1;
        assert!(last_conn >= 2, "the watcher never resubscribed: {got:?}");
        eprintln!(
            "league kill -9: {acked} + {acked_inflight:?} acknowledged before the kill; {n} \
             replacements, {before_crash} seen before the crash, the rest after resubscribing \
             ({last_conn} subscriptions); caught up {:.2} s after the restart",
            caught_up.as_secs_f64()
        );
        watcher.abort();
    });
}

/// A small valid push batch (`steps` x 4 envs) for `run`, played by versions [1, 2].
fn batch(run: &str, worker: &str, sequence: u64, steps: usize) -> v1::TransitionBatch {
    spac_proto::v1::TransitionBatch::from(&crate::util::push_transitions(
        run, worker, sequence, steps,
    ))
}

/// (VmRSS in MB, open file descriptors) of a process.
fn rss_fds(pid: u32) -> (f64, usize) {
    let st = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: f64 = st
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .unwrap()
        .count();
    (kb / 1024.0, fds)
}

async fn health(addr: &str) -> tonic_health::pb::health_client::HealthClient<Channel> {
    tonic_health::pb::health_client::HealthClient::new(
        spac_rpc::connect(addr, &Default::default()).await.unwrap(),
    )
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[test]
fn many_streams_and_idle_connections_keep_memory_fds_flat_and_health_fast() {
    use tokio_stream::wrappers::ReceiverStream;
    const IDLE_TCP: usize = 100;
    const IDLE_H2: usize = 100;
    const STREAMS: usize = 30;
    const LOAD: Duration = Duration::from_secs(10);
    let run = "load";
    let learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            run,
            "--game",
            "push",
        ],
        "warn",
    );
    let pid = learner.pid();
    let addr = learner.addr.clone();
    rt().block_on(async {
        let mut c = learner_client(&addr).await;
        // Warm-up: the first batches allocate the replay buffer's first chunks and the nets.
        for s in 1..=20 {
            c.push_transitions(batch(run, "warm", s, 1)).await.unwrap();
        }
        let base = rss_fds(pid);
        let idle_tcp: Vec<std::net::TcpStream> = (0..IDLE_TCP)
            .map(|_| std::net::TcpStream::connect(&addr).unwrap())
            .collect();
        let mut idle_h2 = Vec::new();
        for _ in 0..IDLE_H2 {
            idle_h2.push(spac_rpc::connect(&addr, &Default::default()).await.unwrap());
        }
        let stop = Instant::now() + LOAD;
        let mut streams = Vec::new();
        for w in 0..STREAMS {
            let addr = addr.clone();
            streams.push(tokio::spawn(async move {
                let mut c = learner_client(&addr).await;
                let (tx, rx) = tokio::sync::mpsc::channel(4);
                let mut acks = c
                    .stream_transitions(ReceiverStream::new(rx))
                    .await
                    .unwrap()
                    .into_inner();
                let id = format!("load-{w}");
                let (mut sent, mut accepted) = (0u64, 0u64);
                while Instant::now() < stop {
                    sent += 1;
                    tx.send(batch("load", &id, sent, 1)).await.unwrap();
                    match acks.message().await {
                        Ok(Some(a)) if a.accepted => accepted += 1,
                        Ok(Some(_)) => {}
                        other => panic!("stream {w} ended: {other:?}"),
                    }
                }
                drop(tx);
                (sent, accepted)
            }));
        }
        // Health answers while all that runs.
        let mut h = health(&addr).await;
        let mut lat = Vec::new();
        let mut samples = vec![("start", rss_fds(pid))];
        let mut mid = false;
        while Instant::now() < stop {
            let t = Instant::now();
            let r = h
                .check(tonic_health::pb::HealthCheckRequest {
                    service: String::new(),
                })
                .await
                .unwrap()
                .into_inner();
            lat.push(t.elapsed());
            assert_eq!(r.status, 1, "not SERVING under load");
            if !mid && stop - Instant::now() < LOAD / 2 {
                mid = true;
                samples.push(("middle", rss_fds(pid)));
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        samples.push(("end", rss_fds(pid)));
        let (mut sent, mut accepted) = (0, 0);
        for s in streams {
            let (a, b) = s.await.unwrap();
            sent += a;
            accepted += b;
        }
        // Excess on one connection is refused at once (per-connection concurrency limit with
        // load shedding), not queued without bound.
        let burst = 200;
        let t = Instant::now();
        let mut calls = Vec::new();
        for i in 0..burst {
            let mut c = c.clone();
            calls.push(tokio::spawn(async move {
                let t = Instant::now();
                let r = c.push_transitions(batch("load", "burst", i + 1, 1)).await;
                (r.map(|_| ()).map_err(|e| e.code()), t.elapsed())
            }));
        }
        let mut refused = Vec::new();
        let mut ok = 0;
        for call in calls {
            match call.await.unwrap() {
                (Ok(()), _) => ok += 1,
                (Err(code), took) => refused.push((code, took)),
            }
        }
        let burst_took = t.elapsed();
        let slowest_refusal = refused.iter().map(|r| r.1).max().unwrap_or_default();
        drop(idle_tcp);
        drop(idle_h2);
        // Every connection closes: the descriptors go back to the baseline.
        let deadline = Instant::now() + WAIT;
        let after = loop {
            let now = rss_fds(pid);
            if now.1 <= base.1 + 4 {
                break now;
            }
            assert!(
                Instant::now() < deadline,
                "fds stay at {} (base {})",
                now.1,
                base.1
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        lat.sort();
        let (p50, p99, max) = (
            percentile(&lat, 0.5),
            percentile(&lat, 0.99),
            *lat.last().unwrap(),
        );
        let st = status(&mut c, run).await;
        eprintln!(
            "load: {IDLE_TCP} idle TCP + {IDLE_H2} idle HTTP/2 connections, {STREAMS} streams \
             for {LOAD:?}: {sent} batches sent, {accepted} accepted; RSS/fds baseline {base:?}, \
             {samples:?}, after close {after:?}; health p50 {p50:?} p99 {p99:?} max {max:?} \
             over {} checks; burst of {burst} unary calls on one connection: {ok} served, {} \
             refused ({:?}), slowest refusal {slowest_refusal:?}, all done in {burst_took:?}",
            lat.len(),
            refused.len(),
            refused.first().map(|r| r.0),
        );
        assert!(accepted > 0 && st.rejected_invalid == 0, "{st:?}");
        let peak = samples.iter().map(|s| s.1.0).fold(base.0, f64::max);
        assert!(peak - base.0 < 100.0, "RSS grew {:.1} MB", peak - base.0);
        assert!(
            samples
                .iter()
                .all(|s| s.1.1 <= base.1 + IDLE_TCP + IDLE_H2 + STREAMS + 16),
            "{samples:?}"
        );
        assert!(p99 < Duration::from_secs(1), "health p99 {p99:?}");
        assert!(burst_took < Duration::from_secs(30), "{burst_took:?}");
    });
    drop(learner);
}

#[test]
fn sigterm_flips_health_ends_streams_writes_a_final_checkpoint_and_exits() {
    use tokio_stream::StreamExt;
    use tokio_stream::wrappers::ReceiverStream;
    let dir = tempfile::tempdir().unwrap();
    let run = "term";
    let ckpt = dir.path().join("ckpt");
    let cfg = spac_learner::LearnerConfig {
        run_id: run.into(),
        game: "push".into(),
        checkpoint_dir: Some(ckpt.clone()),
        checkpoint_every: 0,
        ..Default::default()
    };
    let cfg_path = write_learner_config(dir.path(), &cfg);
    let mut learner = Proc::start_logged(
        &[
            "learner",
            "--config",
            cfg_path.to_str().unwrap(),
            "--addr",
            "127.0.0.1:0",
        ],
        "info",
        &dir.path().join("learner.log"),
    );
    let addr = learner.addr.clone();
    let _worker = Proc::start_logged(
        &worker_args(&addr, run, "1"),
        "info",
        &dir.path().join("worker.log"),
    );
    rt().block_on(async {
        let mut c = learner_client(&addr).await;
        // An open stream of our own, a health watcher and a policy watcher.
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut acks = c
            .stream_transitions(ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        tx.send(batch(run, "mine", 1, 2)).await.unwrap();
        assert!(acks.message().await.unwrap().unwrap().accepted);
        let mut h = health(&addr).await;
        let mut watch = h
            .watch(tonic_health::pb::HealthCheckRequest {
                service: "spac.v1.Learner".into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(watch.message().await.unwrap().unwrap().status, 1);
        let mut policies = c
            .watch_policies(v1::WatchPoliciesRequest {
                run_id: run.into(),
                after_version: 0,
            })
            .await
            .unwrap()
            .into_inner();
        let before = wait_status(&mut c, run, WAIT, "the worker streaming", |s| {
            s.batches_accepted >= 10 && s.connected_workers == 2
        })
        .await;
        let pid = learner.pid();
        let t = tokio::task::spawn_blocking(move || {
            let r = learner.signal_and_wait("TERM", Duration::from_secs(30));
            (learner, r)
        });
        // Health flips to NOT_SERVING (2) before the stream ends.
        let flipped = tokio::time::timeout(Duration::from_secs(30), async {
            while let Some(Ok(m)) = watch.next().await {
                if m.status == 2 {
                    return true;
                }
            }
            false
        })
        .await
        .unwrap();
        assert!(flipped, "health never said NOT_SERVING");
        // Our transition stream ends.
        let ended = tokio::time::timeout(Duration::from_secs(30), async {
            loop {
                match acks.message().await {
                    Ok(Some(_)) => {}
                    Ok(None) | Err(_) => return,
                }
            }
        })
        .await;
        assert!(ended.is_ok(), "the transition stream stayed open");
        let (mut learner, exited) = t.await.unwrap();
        let (code, took) = exited.unwrap_or_else(|| panic!("learner {pid} ignored SIGTERM"));
        assert!(code.success(), "{code:?}");
        drop(policies.message().await);
        let states = checkpoints(&ckpt);
        let last = states.first().expect("a final checkpoint");
        eprintln!(
            "SIGTERM: exit {code:?} after {took:?}; final checkpoint at {} env steps (status \
             before the signal {}); {}",
            last.env_steps,
            before.env_steps,
            std::fs::read_to_string(dir.path().join("learner.log"))
                .unwrap_or_default()
                .lines()
                .filter(|l| l.contains("final checkpoint"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        // Under the 5 s grace period: the open health Watch no longer holds the shutdown.
        assert!(took < Duration::from_secs(4), "{took:?}");
        assert!(last.env_steps >= before.env_steps, "{last:?} vs {before:?}");
        assert!(!learner.running());
        drop(tx);
    });
}

#[test]
fn a_batch_over_the_size_limit_is_refused_counted_and_the_learner_stays_healthy() {
    use tokio_stream::wrappers::ReceiverStream;
    let run = "big";
    let learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            run,
            "--game",
            "push",
        ],
        "warn",
    );
    rt().block_on(async {
        let mut c = learner_client(&learner.addr).await;
        // ~20 MB, over the default 16 MiB decoding limit, on a transition stream.
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut acks = c
            .stream_transitions(ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        tx.send(batch(run, "w", 1, 1)).await.unwrap();
        assert!(acks.message().await.unwrap().unwrap().accepted);
        tx.send(batch(run, "w", 2, 25_000)).await.unwrap();
        let e = acks.message().await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange, "{e:?}");
        // Unary: refused by tonic before the handler, same code, counted by the wrapper.
        let e = c
            .push_transitions(batch(run, "w", 3, 25_000))
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange, "{e:?}");
        // Healthy, and good batches still go in.
        let mut h = health(&learner.addr).await;
        let r = h
            .check(tonic_health::pb::HealthCheckRequest {
                service: "spac.v1.Learner".into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.status, 1);
        assert!(
            c.push_transitions(batch(run, "w", 4, 1))
                .await
                .unwrap()
                .into_inner()
                .accepted
        );
        let st = status(&mut c, run).await;
        assert_eq!(
            (st.batches_accepted, st.rejected_invalid, st.env_steps),
            (2, 2, 8),
            "{st:?}"
        );
        assert!(st.critic_loss.is_finite() && st.actor_loss.is_finite());
    });
}

/// Issue 16: `kill -9` of the league under batched load from four simulated workers
/// (`ReportResults`, 64 results a call, group commit): every result acknowledged before the
/// kill is in the database, none twice, and resending everything afterwards records exactly
/// the ones that were not.
#[test]
fn kill_9_of_the_league_under_batched_load_keeps_every_acknowledged_result_once() {
    const WORKERS: u64 = 4;
    const BATCH: u64 = 64;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let run = "batched";
    let mut league = league_proc(&db, "127.0.0.1:0");
    let addr = league.addr.clone();
    let msg = |w: u64, id: u64| v1::ReportResultRequest {
        worker_id: format!("w{w}"),
        ..report(run, id)
    };
    rt().block_on(async {
        let mut c = league_client(&addr).await;
        register_league_run(&mut c, run).await;
        let acked = Arc::new(Mutex::new(Vec::<(u64, u64)>::new()));
        let sent = Arc::new(Mutex::new(0u64));
        let mut load = Vec::new();
        for w in 0..WORKERS {
            let (mut c, acked, sent) = (c.clone(), acked.clone(), sent.clone());
            load.push(tokio::spawn(async move {
                let mut call = 0u64;
                loop {
                    let ids: Vec<u64> = (call * BATCH + 1..=(call + 1) * BATCH).collect();
                    {
                        let mut s = sent.lock().unwrap();
                        *s = (*s).max((call + 1) * BATCH);
                    }
                    let req = v1::ReportResultsRequest {
                        results: ids.iter().map(|&id| msg(w, id)).collect(),
                    };
                    let Ok(out) = c.report_results(req).await else {
                        return call;
                    };
                    let out = out.into_inner().outcomes;
                    assert_eq!(out.len(), ids.len());
                    let mut a = acked.lock().unwrap();
                    for (id, o) in ids.iter().zip(out) {
                        assert!(
                            matches!(o.outcome, Some(v1::report_outcome::Outcome::Recorded(_))),
                            "{o:?}"
                        );
                        a.push((w, *id));
                    }
                    drop(a);
                    call += 1;
                }
            }));
        }
        // Kill once a few thousand results are in, with calls in flight.
        let deadline = Instant::now() + WAIT;
        while acked.lock().unwrap().len() < 3000 {
            assert!(Instant::now() < deadline, "the load never got going");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        league.kill9();
        for t in load {
            t.await.unwrap();
        }
        let acked = acked.lock().unwrap().clone();
        let sent = *sent.lock().unwrap();
        league = league_proc(&db, &addr);
        let mut c = league_client(&addr).await;
        let file = spac_league::LeagueFile::open(&db).unwrap();
        let rows = file.results(run).unwrap();
        let stored: std::collections::HashSet<(String, u64)> = rows
            .iter()
            .map(|r| (r.worker_id.clone(), r.report_id))
            .collect();
        assert_eq!(stored.len(), rows.len(), "a result stored twice");
        let keys: std::collections::HashSet<(u64, u64)> = acked.iter().copied().collect();
        assert_eq!(keys.len(), acked.len(), "an id acknowledged twice");
        for (w, id) in &acked {
            assert!(
                stored.contains(&(format!("w{w}"), *id)),
                "acknowledged result w{w}/{id} is not in the database"
            );
        }
        // Every acknowledged result is a duplicate now; everything sent is recorded once.
        let mut recorded_now = 0;
        for w in 0..WORKERS {
            for chunk in (1..=sent).collect::<Vec<_>>().chunks(BATCH as usize) {
                let out = c
                    .report_results(v1::ReportResultsRequest {
                        results: chunk.iter().map(|&id| msg(w, id)).collect(),
                    })
                    .await
                    .unwrap()
                    .into_inner()
                    .outcomes;
                for (&id, o) in chunk.iter().zip(out) {
                    let Some(v1::report_outcome::Outcome::Recorded(r)) = o.outcome else {
                        panic!("{o:?}");
                    };
                    if keys.contains(&(w, id)) {
                        assert!(r.duplicate, "acknowledged result w{w}/{id} was lost");
                    }
                    recorded_now += u64::from(!r.duplicate);
                }
            }
        }
        let total = WORKERS * sent;
        assert_eq!(rows.len() as u64 + recorded_now, total);
        let runs = c
            .list_runs(v1::ListRunsRequest {})
            .await
            .unwrap()
            .into_inner()
            .runs;
        assert_eq!(runs[0].episodes, total, "{runs:?}");
        eprintln!(
            "league kill -9 under batched load: {} acknowledged, {} stored at the kill, {} \
             recorded by the resend, {total} in all",
            acked.len(),
            rows.len(),
            recorded_now
        );
    });
    drop(league);
}
