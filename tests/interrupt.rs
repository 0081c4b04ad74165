//! `spac train` under a terminal's Ctrl-C (SIGINT to the whole foreground process group), a
//! second Ctrl-C, SIGTERM to it alone (`kill`, `timeout`, Kubernetes), closed output pipes
//! (`spac train 2>&1 | head -3`), and a child killed mid-run.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use crate::util::spac;

/// `spac train` (push, a budget far beyond the test) as the leader of its own process group,
/// the way a shell starts a foreground job.
fn start_train(runs: &Path, id: &str) -> Child {
    spac()
        .env("SPAC_LOG", "info")
        .args([
            "train",
            "--env-steps",
            "50M",
            "--workers",
            "1",
            "--no-progress",
            "--runs-dir",
            runs.to_str().unwrap(),
            "--run-id",
            id,
        ])
        .process_group(0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until the run has trained for a while (metrics rows with env steps > 0).
fn wait_for_progress(child: &mut Child, run: &Path) {
    let t0 = Instant::now();
    loop {
        assert!(
            child.try_wait().unwrap().is_none(),
            "spac train exited early"
        );
        let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
        let steps = csv
            .lines()
            .last()
            .and_then(|l| l.split(',').nth(1)?.parse::<u64>().ok())
            .unwrap_or(0);
        if steps > 2000 {
            return;
        }
        assert!(t0.elapsed() < Duration::from_secs(90), "no progress: {csv}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn kill(signal: &str, target: &str) {
    let ok = Command::new("kill")
        .args([signal, "--", target])
        .status()
        .unwrap();
    assert!(ok.success(), "kill {signal} {target}");
}

fn wait_exit(child: Child, limit: Duration) -> (ExitStatus, String, String, Duration) {
    let t0 = Instant::now();
    let mut child = child;
    loop {
        if child.try_wait().unwrap().is_some() {
            let o = child.wait_with_output().unwrap();
            return (
                o.status,
                String::from_utf8_lossy(&o.stdout).into_owned(),
                String::from_utf8_lossy(&o.stderr).into_owned(),
                t0.elapsed(),
            );
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!(
                "still running after {limit:?}\n{}\n{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Pids of the processes whose command line mentions `needle`.
fn pids_with(needle: &str) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains(needle))
                .unwrap_or(false)
        })
        .collect()
}

#[test]
fn ctrl_c_to_the_process_group_stops_in_order_with_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("ctrlc");
    let mut child = start_train(dir.path(), "ctrlc");
    wait_for_progress(&mut child, &run);
    // What a terminal does on Ctrl-C: SIGINT to every process of the foreground group.
    kill("-INT", &format!("-{}", child.id()));
    let (status, out, err, took) = wait_exit(child, Duration::from_secs(120));
    assert!(status.success(), "{status:?}\n{out}\n{err}");
    assert!(out.contains("stopped run ctrlc"), "{out}\n{err}");
    // The final PK: the champion's, or the leading side's when Ctrl-C came before the gate
    // crowned one.
    assert!(
        out.contains("champion (side") || out.contains("leading side's final policy (side"),
        "{out}"
    );
    assert!(err.contains("Ctrl-C: stopping in order"), "{err}");
    assert!(run.join("policies/side0.safetensors").exists());
    assert!(
        pids_with(run.to_str().unwrap()).is_empty(),
        "children left running"
    );
    eprintln!("stopped in {took:?}");
}

/// SIGTERM to `spac train` alone stops the run in order, as Ctrl-C does: final policies, the
/// summary (printed and in `summary.txt`), a league.db complete on its own, no child left.
#[test]
fn sigterm_stops_in_order_with_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("term");
    let mut child = start_train(dir.path(), "term");
    wait_for_progress(&mut child, &run);
    kill("-TERM", &child.id().to_string());
    let (status, out, err, _) = wait_exit(child, Duration::from_secs(120));
    assert!(status.success(), "{status:?}\n{out}\n{err}");
    assert!(err.contains("SIGTERM: stopping in order"), "{err}");
    assert!(out.contains("stopped run term"), "{out}\n{err}");
    let saved = std::fs::read_to_string(run.join("summary.txt")).unwrap();
    assert!(
        saved.contains("stopped run term") && saved.contains("vs scripted"),
        "{saved}"
    );
    // The league stopped cleanly too: a copy of league.db alone (no -wal file beside it) holds
    // every episode the summary counts.
    let episodes: usize = saved
        .split(" episodes,")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no episode count: {saved}"));
    let copy = dir.path().join("copy.db");
    std::fs::copy(run.join("league.db"), &copy).unwrap();
    let file = spac_league::LeagueFile::open(&copy).unwrap();
    assert_eq!(file.results("term").unwrap().len(), episodes);
    assert!(run.join("policies/side0.safetensors").exists());
    assert!(run.join("policies/side1.safetensors").exists());
    assert!(
        pids_with(run.to_str().unwrap()).is_empty(),
        "children left running"
    );
}

/// `timeout 10 spac train ...` signals spac train and then its whole process group, so the
/// one request arrives twice at once: it still stops in order, with its final policies and
/// summary (it once stopped at once, with neither).
#[test]
fn a_sigterm_sent_twice_at_once_stops_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("dup");
    let mut child = start_train(dir.path(), "dup");
    wait_for_progress(&mut child, &run);
    let pid = child.id().to_string();
    let status = Command::new("sh")
        .args(["-c", &format!("kill -TERM {pid}; kill -TERM {pid}")])
        .status()
        .unwrap();
    assert!(status.success());
    let (status, out, err, _) = wait_exit(child, Duration::from_secs(120));
    assert!(status.success(), "{status:?}\n{out}\n{err}");
    assert!(!err.contains("stopped at once"), "{err}");
    assert!(run.join("summary.txt").exists(), "{out}\n{err}");
    assert!(run.join("policies/side0.safetensors").exists());
}

/// With its stdout and stderr closed (the reader of `spac train 2>&1 | head -3` gone), a run
/// keeps training and, stopped, still leaves its final policies and `summary.txt`.
#[test]
fn closed_output_pipes_lose_the_output_not_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("pipe");
    let mut child = start_train(dir.path(), "pipe");
    // Read a little, as `head` would, then go away.
    let mut stderr = child.stderr.take().unwrap();
    let mut first = [0u8; 64];
    let _ = std::io::Read::read(&mut stderr, &mut first).unwrap();
    drop(stderr);
    drop(child.stdout.take());
    wait_for_progress(&mut child, &run);
    kill("-TERM", &child.id().to_string());
    let (status, _, _, _) = wait_exit(child, Duration::from_secs(120));
    assert!(status.success(), "{status:?}");
    let saved = std::fs::read_to_string(run.join("summary.txt")).unwrap();
    assert!(saved.contains("stopped run pipe"), "{saved}");
    assert!(run.join("policies/side0.safetensors").exists());
    assert!(
        pids_with(run.to_str().unwrap()).is_empty(),
        "children left running"
    );
}

#[test]
fn a_second_ctrl_c_stops_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("twice");
    let mut child = start_train(dir.path(), "twice");
    wait_for_progress(&mut child, &run);
    let group = format!("-{}", child.id());
    kill("-INT", &group);
    std::thread::sleep(Duration::from_millis(300));
    kill("-INT", &group);
    let (status, _, err, _) = wait_exit(child, Duration::from_secs(30));
    assert_eq!(status.code(), Some(130), "{status:?}\n{err}");
    assert!(err.contains("second Ctrl-C: stopped at once"), "{err}");
    // The children follow as their standard input closes.
    let t0 = Instant::now();
    while !pids_with(run.to_str().unwrap()).is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "children left running"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn a_killed_learner_is_reported_at_once_with_its_log() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("crash");
    let mut child = start_train(dir.path(), "crash");
    wait_for_progress(&mut child, &run);
    let learner = pids_with(run.join("learner.toml").to_str().unwrap());
    assert_eq!(learner.len(), 1, "{learner:?}");
    kill("-9", &learner[0].to_string());
    let (status, out, err, took) = wait_exit(child, Duration::from_secs(60));
    assert!(!status.success() && status.signal().is_none(), "{status:?}");
    assert!(
        err.contains("the learner exited unexpectedly") && err.contains("signal: 9"),
        "{err}"
    );
    assert!(
        err.contains("Last lines of") && err.contains("learner.log"),
        "{err}"
    );
    assert!(!err.contains("Connection refused"), "{err}");
    assert!(
        took < Duration::from_secs(30),
        "noticed after {took:?}\n{out}"
    );
    assert!(
        pids_with(run.to_str().unwrap()).is_empty(),
        "children left running"
    );
}
