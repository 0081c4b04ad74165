//! Outside environments trained by `spac train --env grpc://…` (issue 28): a tiny PettingZoo
//! environment written for the tests (`crates/spac-env-server/tests/tiny.py`: runners on a line,
//! sides of different observation sizes, 1 v 1 or 1 v 2) served by the Python package as a real
//! process on `127.0.0.1:0`; the whole run (league, learner, worker) steps it over gRPC. Skipped
//! with a `SKIPPED:` line where the interpreter cannot import the package (see `env_server.rs`).

use std::process::Output;
use std::time::{Duration, Instant};

use crate::env_server::{Server, missing};
use crate::util::spac;

/// `spac train --env grpc://ADDR` with a tiny budget in a fresh directory.
fn train(addr: &str, steps: &str, dir: &std::path::Path) -> std::process::Command {
    let mut c = spac();
    c.args([
        "train",
        "--env",
        &format!("grpc://{addr}"),
        "--env-steps",
        steps,
    ])
    .args(["--run-id", "r", "--no-progress", "--seed", "3"])
    .arg("--runs-dir")
    .arg(dir)
    .env("SPAC_LOG", "info");
    c
}

fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The final evaluation's `vs random: margin +M ± C` of the summary.
pub(crate) fn vs_random(summary: &str) -> (f64, f64) {
    let line = summary
        .lines()
        .find(|l| l.trim_start().starts_with("vs random: margin"))
        .unwrap_or_else(|| panic!("no final evaluation in:\n{summary}"));
    let nums: Vec<f64> = line
        .split_whitespace()
        .filter_map(|w| w.trim_start_matches('+').parse().ok())
        .collect();
    (nums[0], nums[1])
}

#[test]
fn an_outside_pettingzoo_env_trains_through_spac_train_and_its_policy_beats_random() {
    if let Some(why) = missing() {
        println!("SKIPPED: {why}");
        return;
    }
    // Side a sees 3 values, side b 4 (it also sees the time): not mirror images.
    let server = Server::tiny(&["--kwargs", "max_cycles=10"]);
    let dir = tempfile::tempdir().unwrap();
    let out = train(&server.addr, "6000", dir.path()).output().unwrap();
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(all.contains("0 replacements"), "{all}");
    // Per step the leading side earns its lead; random actions drift nowhere, so a policy that
    // runs right wins by several points an episode.
    let (m, ci) = vs_random(&all);
    assert!(m - ci > 5.0, "champion vs random {m:+.2} ± {ci:.2}:\n{all}");
    assert!(all.contains("vs scripted: n/a"), "{all}");
    let learner = std::fs::read_to_string(dir.path().join("r/logs/learner.log")).unwrap();
    assert!(learner.contains("not mirror images"), "{learner}");

    // PK through the same server: a policy plays only its own side here, so the side is named.
    let run = dir.path().join("r");
    let env = format!("grpc://{}", server.addr);
    let pk = |extra: &[&str]| {
        spac()
            .arg("pk")
            .arg(&run)
            .args(["random", "--env", &env, "--episodes", "40", "--json"])
            .args(extra)
            .output()
            .unwrap()
    };
    let refused = pk(&[]);
    assert!(!refused.status.success());
    assert!(text(&refused).contains("--a-side"), "{}", text(&refused));
    let o = pk(&["--a-side", "0"]);
    assert!(o.status.success(), "{}", text(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (m, ci) = (
        j["margin"].as_f64().unwrap(),
        j["margin_ci95"].as_f64().unwrap(),
    );
    assert!(m - ci > 5.0, "final side 0 vs random on its own side: {j}");
    assert_eq!(j["game"], "tiny:parallel_env", "{j}");
    assert_eq!(j["a_side"], 0, "{j}");

    // Exploitability through the same server: a best response (side 0) trained against the
    // random player (side 1) beats it.
    let o = spac()
        .args(["exploit", "random", "--env", &env, "--env-steps", "4000"])
        .args(["--checkpoints", "1", "--episodes", "40", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (m, ci) = (
        j["exploitability"].as_f64().unwrap(),
        j["ci95"].as_f64().unwrap(),
    );
    assert!(m - ci > 5.0, "best response vs random: {j}");
}

#[test]
fn one_against_two_trains_with_a_phantom_seat_and_beats_random() {
    if let Some(why) = missing() {
        println!("SKIPPED: {why}");
        return;
    }
    let server = Server::tiny(&[
        "--kwargs",
        "max_cycles=10",
        "a=1",
        "b=2",
        "--sides",
        "a_0:b_0,b_1",
    ]);
    // A smaller gate than the default (rounds of 20, two at most) so the tiny budget sees
    // whole challenges of both sides.
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("gate.toml");
    std::fs::write(
        &cfg,
        "[league.gate]\nround_games = 20\nmax_rounds = 2\ngauntlet_games = 10\n",
    )
    .unwrap();
    let out = train(&server.addr, "20000", dir.path())
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    // The sides differ in shape: one champion each, judged on its own side by paired games,
    // and each beats the random player on its side in the final evaluation.
    for side in 0..2 {
        let head = format!("champion of side {side} (side {side}, v");
        let block = all
            .split_once(&head)
            .unwrap_or_else(|| panic!("no champion of side {side}:\n{all}"))
            .1;
        let (m, ci) = vs_random(block);
        assert!(
            m - ci > 5.0,
            "champion of side {side} vs random {m:+.2} ± {ci:.2}:\n{all}"
        );
    }
    // `RUN:champion1` names side 1's (the pair's) champion; `RUN:champion` is refused with
    // the names to use.
    let env = format!("grpc://{}", server.addr);
    let run = dir.path().join("r");
    let pk = |which: &str, side: &str| {
        spac()
            .arg("pk")
            .arg(format!("{}:{which}", run.display()))
            .args(["random", "--env", &env, "--episodes", "40", "--json"])
            .args(["--a-side", side])
            .output()
            .unwrap()
    };
    let o = pk("champion1", "1");
    assert!(o.status.success(), "{}", text(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        j["margin"].as_f64().unwrap() - j["margin_ci95"].as_f64().unwrap() > 5.0,
        "{j}"
    );
    let refused = pk("champion", "0");
    assert!(!refused.status.success());
    assert!(text(&refused).contains("champion0"), "{}", text(&refused));
}

#[test]
fn a_server_killed_mid_run_is_reconnected_and_the_run_finishes() {
    if let Some(why) = missing() {
        println!("SKIPPED: {why}");
        return;
    }
    let args = ["--return-bounds=-100,100", "--kwargs", "max_cycles=10"];
    let mut server = Server::tiny(&args);
    let addr = server.addr.clone();
    let dir = tempfile::tempdir().unwrap();
    // A budget the worker cannot finish before the kill (measured: about 1 600 steps/s per
    // worker here, so 15 000 each take several seconds); the kill follows its first accepted
    // batch, not a fixed sleep (a sleep lost the race once on a slow CI machine: the run had
    // ended before the kill).
    let run = train(&addr, "30000", dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let log = dir.path().join("r/logs/worker-0.log");
    let t0 = Instant::now();
    while !std::fs::read_to_string(&log)
        .unwrap_or_default()
        .contains("first batch accepted")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the worker never sent a batch"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    server.kill();
    let stepping = std::fs::read_to_string(&log).unwrap();
    assert!(
        !stepping.contains("rollout worker stopped"),
        "the worker finished before the kill: the test proves nothing\n{stepping}"
    );
    std::thread::sleep(Duration::from_millis(500));
    let _back = Server::start("tiny:parallel_env", &args, &addr);
    let out = run.wait_with_output().unwrap();
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    let worker = std::fs::read_to_string(&log).unwrap();
    assert!(
        worker.contains("environment server lost mid-episode") && worker.contains(&addr),
        "{worker}"
    );
    assert!(all.contains("finished run r"), "{all}");
}

#[test]
fn spac_train_serves_a_python_environment_itself_and_stops_it_with_the_run() {
    if let Some(why) = missing() {
        println!("SKIPPED: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = spac()
        .args(["train", "--env"])
        .arg("python:tiny:parallel_env --return-bounds=-100,100 --kwargs max_cycles=10")
        .args([
            "--env-steps",
            "4000",
            "--run-id",
            "p",
            "--no-progress",
            "--seed",
            "4",
        ])
        .arg("--runs-dir")
        .arg(dir.path())
        .env("SPAC_PYTHON", crate::util::python())
        .env("PYTHONPATH", crate::env_server::package_dir().join("tests"))
        .output()
        .unwrap();
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(
        all.contains("environment server `tiny:parallel_env"),
        "{all}"
    );
    let (m, ci) = vs_random(&all);
    assert!(m - ci > 5.0, "vs random {m:+.2} ± {ci:.2}:\n{all}");
    // The saved config names the server's command, not its (ephemeral) address.
    let cfg = std::fs::read_to_string(dir.path().join("p/config.toml")).unwrap();
    assert!(cfg.contains("env_server = \"tiny:parallel_env"), "{cfg}");
    // The server stopped with the run: its port no longer answers.
    let log = std::fs::read_to_string(dir.path().join("p/logs/env-server.log")).unwrap();
    assert!(log.contains("session opened"), "{log}");
    let addr = all
        .lines()
        .find_map(|l| l.split("listening on ").nth(1))
        .unwrap()
        .trim()
        .to_string();
    assert!(
        std::net::TcpStream::connect(&addr).is_err(),
        "{addr} still answers"
    );
}

#[test]
fn an_unreachable_environment_is_said_before_a_run_directory_exists() {
    let dir = tempfile::tempdir().unwrap();
    // A port nothing listens on (bound, then released).
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let out = train(&format!("127.0.0.1:{port}"), "1000", dir.path())
        .output()
        .unwrap();
    let all = text(&out);
    assert!(!out.status.success(), "{all}");
    assert!(
        all.contains("cannot train grpc://127.0.0.1:") && all.contains("unreachable"),
        "{all}"
    );
    assert!(!dir.path().join("r").exists(), "a run directory was left");
}

/// A figure of `spac experiment` on an outside environment: two arms (SPAC-DDPG and DDPG) on
/// the tiny environment (sides of different shapes), PK against each other and random.
const TINY_EXPERIMENT: &str = r#"
name = "tiny-pk"
title = "tiny: PK through an outside environment"
claim = "a trained arm beats random"
game = "push"
seeds = 1
env_steps = 3_000
envs = 8
checkpoints = 2
episodes = 40
[evaluation]
first_seed = 100
seeds = 1
[model.ddpg]
batch_size = 32
warmup_steps = 300
updates_per_step = 0.5
[[arms]]
name = "SPAC-DDPG"
algo = "spac-ddpg"
[[arms]]
name = "DDPG"
algo = "ddpg"
[[panels]]
title = "tiny: PK"
[[panels.series]]
kind = "pk"
arm = "SPAC-DDPG"
vs = "arm:DDPG"
[[panels.series]]
kind = "pk"
arm = "DDPG"
vs = "random"
"#;

#[test]
fn spac_experiment_runs_a_figure_on_an_outside_environment() {
    if let Some(why) = missing() {
        println!("SKIPPED: {why}");
        return;
    }
    let server = Server::tiny(&["--kwargs", "max_cycles=10"]);
    let env = format!("grpc://{}", server.addr);
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_EXPERIMENT).unwrap();
    let out = dir.path().join("out");
    let o = spac()
        .arg("experiment")
        .arg(&cfg)
        .args(["--env", &env, "--no-progress", "--jobs", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    // Sides that are not mirror images: each checkpoint keeps both sides' policies, and a PK
    // plays each arm on both sides with its own policy for each.
    for arm in ["SPAC-DDPG", "DDPG"] {
        let run = out.join("runs").join(arm).join("seed-0");
        for f in ["ckpt-2.safetensors", "ckpt-2-side1.safetensors"] {
            assert!(run.join(f).is_file(), "{} lacks {f}", run.display());
        }
    }
    let results = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let vs_random = results
        .lines()
        .find(|l| l.contains(",DDPG,random,0,2,"))
        .unwrap_or_else(|| panic!("no final DDPG vs random row:\n{results}"));
    let f: Vec<&str> = vs_random.split(',').collect();
    let (margin, ci): (f64, f64) = (f[13].parse().unwrap(), f[14].parse().unwrap());
    assert!(
        margin - ci > 5.0,
        "DDPG vs random {margin:+.2} ± {ci:.2}:\n{results}"
    );
    assert!(text(&o).contains("SPAC-DDPG vs arm:DDPG"), "{}", text(&o));

    // The tiny environment has no scripted player: a series against it is refused up front.
    let scripted = TINY_EXPERIMENT.replace("vs = \"random\"", "vs = \"scripted\"");
    std::fs::write(&cfg, scripted).unwrap();
    let o = spac()
        .arg("experiment")
        .arg(&cfg)
        .args(["--env", &env, "--no-progress", "--out"])
        .arg(dir.path().join("out2"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(text(&o).contains("no scripted player"), "{}", text(&o));
}
