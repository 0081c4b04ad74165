//! Run directories under `spac train`: an existing run id is never overwritten, `--force` moves
//! the old run aside, and `--resume` keeps the saved config, accepts a path and refuses to
//! "continue" a finished run.

use std::path::Path;

use crate::util::run_env;

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn train(args: &[&str]) -> (bool, String, String) {
    train_at("warn", args)
}

fn train_at(level: &str, args: &[&str]) -> (bool, String, String) {
    let mut all = vec!["train", "--no-progress", "--workers", "1"];
    all.extend_from_slice(args);
    let o = run_env(&all, level);
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn a_reused_run_id_is_refused_forced_aside_or_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().to_str().unwrap();
    let run_dir = dir.path().join("r1");
    let (ok, out, err) = train_at(
        "info",
        &["--env-steps", "2000", "--run-id", "r1", "--runs-dir", runs],
    );
    assert!(ok, "{out}\n{err}");
    // At the default level the logs say that the config was resolved, not all of it, and
    // per-version events stay at debug level.
    for role in ["learner", "league", "worker-0"] {
        let log = String::from_utf8(read(&run_dir.join(format!("logs/{role}.log")))).unwrap();
        assert!(log.contains("config resolved"), "{role}: {log}");
        assert!(
            !log.contains("resolved config:"),
            "{role} dumps its config at info"
        );
        assert!(
            !log.contains("acting with a new policy"),
            "{role} logs every version"
        );
    }
    // A finished run's league, read from its database without a server, quietly.
    for what in ["standings", "history"] {
        let o = crate::util::spac()
            .env_remove("SPAC_LOG")
            .args(["league", what, "--db"])
            .arg(run_dir.join("league.db"))
            .output()
            .unwrap();
        let (so, se) = (
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr),
        );
        assert!(o.status.success(), "{what}: {so}\n{se}");
        assert!(se.is_empty(), "{what} logs by default: {se}");
        if what == "standings" {
            assert!(so.contains("run r1 (push / spac-ddpg)"), "{so}");
        }
    }
    // The payoff matrix of the stored snapshots, as text and as a heatmap, from the file.
    let (png, svg) = (dir.path().join("ct.png"), dir.path().join("ct.svg"));
    let o = run_env(
        &[
            "league",
            "crosstable",
            "--db",
            run_dir.join("league.db").to_str().unwrap(),
            "--png",
            png.to_str().unwrap(),
            "--svg",
            svg.to_str().unwrap(),
        ],
        "warn",
    );
    let so = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{so}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        so.contains("run r1: score rate of the row against the column") && so.contains("% ("),
        "{so}"
    );
    assert!(
        std::fs::read_to_string(&svg)
            .unwrap()
            .contains("payoff matrix")
    );
    assert!(read(&png).starts_with(b"\x89PNG"));
    let o = run_env(
        &[
            "league",
            "standings",
            "--db",
            "no/such/league.db",
            "--run",
            "x",
        ],
        "warn",
    );
    let se = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && se.contains("no/such/league.db not found"),
        "{se}"
    );
    // An unknown run: one line, no internal RPC names.
    let db = run_dir.join("league.db");
    let o = run_env(
        &[
            "league",
            "standings",
            "--db",
            db.to_str().unwrap(),
            "--run",
            "nosuch",
        ],
        "warn",
    );
    let se = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{se}");
    assert_eq!(
        se.trim(),
        format!(
            "error: the league database {0} has no run `nosuch` (`spac league runs --db {0}` \
             lists its runs)",
            db.display()
        )
    );
    // A version without a stored snapshot: which versions there are.
    let missing = format!("{}:v999999", run_dir.display());
    let o = run_env(&["pk", &missing, "random", "--episodes", "2"], "warn");
    let se = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{se}");
    assert!(
        se.contains("no snapshot for version 999999")
            && se.contains("the nearest: v")
            && !se.contains("code:"),
        "{se}"
    );
    // The summary names the newest checkpoint, the one the learner wrote as it stopped.
    let newest = spac_learner::checkpoint::list(&run_dir.join("checkpoints"));
    let newest = newest[0].file_name().unwrap().to_str().unwrap();
    assert!(
        out.contains(&format!("(last: {newest})")),
        "{newest}: {out}"
    );
    let policy = read(&run_dir.join("policies/side0.safetensors"));
    let metrics = read(&run_dir.join("metrics.csv"));
    let config = read(&run_dir.join("config.toml"));

    // The same id again: refused, naming both ways out, and nothing in the run changed.
    let (ok, out, err) = train(&["--env-steps", "1000", "--run-id", "r1", "--runs-dir", runs]);
    assert!(!ok, "{out}");
    assert!(
        err.contains("already exists") && err.contains("--resume r1") && err.contains("--force"),
        "{err}"
    );
    assert!(
        read(&run_dir.join("policies/side0.safetensors")) == policy,
        "policy changed"
    );
    assert!(
        read(&run_dir.join("metrics.csv")) == metrics,
        "metrics changed"
    );
    assert!(
        read(&run_dir.join("config.toml")) == config,
        "config changed"
    );

    // Resuming with flags that contradict the saved config: refused, each one named.
    let (ok, _, err) = train(&[
        "--resume",
        "r1",
        "--runs-dir",
        runs,
        "--game",
        "tennis",
        "--algo",
        "ppo",
    ]);
    assert!(!ok);
    assert!(
        err.contains("--game tennis")
            && err.contains("--algo ppo")
            && err.contains("keeps the config"),
        "{err}"
    );
    assert!(
        read(&run_dir.join("policies/side0.safetensors")) == policy,
        "policy changed"
    );

    // A finished run, named by its path: "already finished", and how to continue it.
    let path = run_dir.to_str().unwrap();
    let (ok, _, err) = train(&["--resume", path]);
    assert!(!ok);
    assert!(
        err.contains("already finished") && err.contains("--env-steps"),
        "{err}"
    );
    // ... which continues it to the new budget.
    let (ok, out, err) = train(&["--resume", path, "--env-steps", "4000"]);
    assert!(ok, "{out}\n{err}");
    let line = out
        .lines()
        .find(|l| l.starts_with("finished run r1"))
        .unwrap_or_else(|| panic!("{out}"));
    let steps: u64 = line.split_whitespace().nth(5).unwrap().parse().unwrap();
    assert!((4000..6000).contains(&steps), "{line}");
    // metrics.csv's clock continues across the resume instead of restarting at 0.
    let csv = String::from_utf8(read(&run_dir.join("metrics.csv"))).unwrap();
    let walls: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(
        walls.windows(2).all(|w| w[1] >= w[0]),
        "wall_s went back: {walls:?}"
    );

    // --force: the old run is moved aside intact and a new one starts.
    let resumed_policy = read(&run_dir.join("policies/side0.safetensors"));
    let resumed_config = read(&run_dir.join("config.toml"));
    let (ok, out, err) = train(&[
        "--env-steps",
        "1000",
        "--run-id",
        "r1",
        "--runs-dir",
        runs,
        "--force",
    ]);
    assert!(ok, "{out}\n{err}");
    assert!(err.contains("moved the existing run `r1` aside"), "{err}");
    let aside: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_str()
                .unwrap()
                .starts_with("r1.old-")
        })
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");
    assert!(
        read(&aside[0].join("policies/side0.safetensors")) == resumed_policy,
        "the run moved aside is not the old run"
    );
    assert!(read(&aside[0].join("config.toml")) == resumed_config);
    let fresh = String::from_utf8(read(&run_dir.join("metrics.csv"))).unwrap();
    let last_steps: u64 = fresh
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        last_steps < 3000,
        "the new run's metrics continue the old one's: {last_steps}"
    );
}

#[test]
fn a_cooperative_run_reports_its_pairs_rally() {
    let dir = tempfile::tempdir().unwrap();
    let (ok, out, err) = train(&[
        "--game",
        "pong-coop",
        "--env-steps",
        "10k",
        "--run-id",
        "coop",
        "--runs-dir",
        dir.path().to_str().unwrap(),
    ]);
    assert!(ok, "{out}\n{err}");
    let line = out
        .lines()
        .find(|l| l.starts_with("pair (side 0 with side 1)"))
        .unwrap_or_else(|| panic!("no pair line in:\n{out}"));
    assert!(line.contains("bounces per rally"), "{line}");
}

/// A config value that parses but cannot run, in any section, is refused before anything
/// starts: the message names the section and the field, no run directory is left behind
/// (a retry needs no `--force`: it was refused before the run directory, let alone a child).
#[test]
fn an_invalid_value_of_every_section_is_named_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let cases = [
        (
            "[learner.model.ddpg]\nbatch_size = 0\n",
            "[learner.model.ddpg] batch_size must be at least 1",
        ),
        (
            "[learner.model.ddpg]\ngamma = 1.5\n",
            "[learner.model.ddpg] gamma",
        ),
        (
            "[learner.model.ddpg.actor_adam]\nlr = -1.0\n",
            "actor_adam.lr",
        ),
        (
            "algo = \"ppo\"\n[learner.model.ppo]\nminibatch = 0\n",
            "[learner.model.ppo] minibatch must be at least 1",
        ),
        (
            "[learner.replacement]\nwindow = 0\n",
            "[learner.replacement]",
        ),
        (
            "[learner.pool]\nanchor_ratio = 0.5\n",
            "[learner.pool] anchor_ratio > 0 needs",
        ),
        ("[worker]\nenvs = 0\n", "[worker] `envs` must be at least 1"),
        (
            "[league]\nelo_k = -5.0\n",
            "[league] elo_k must be a finite number > 0",
        ),
        (
            "[league.gate]\nround_games = 0\n",
            "[league] gate.round_games",
        ),
        ("[eval]\nepisodes = 1\n", "[eval] eval.episodes"),
        ("metrics_every_s = 0.0\n", "metrics_every_s must be"),
    ];
    for (i, (toml, says)) in cases.iter().enumerate() {
        let f = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&f, toml).unwrap();
        let (ok, out, err) = train(&[
            "--config",
            f.to_str().unwrap(),
            "--runs-dir",
            runs.to_str().unwrap(),
            "--run-id",
            "bad",
        ]);
        assert!(!ok, "{toml}: accepted\n{out}");
        assert!(
            err.contains("invalid config") && err.contains(says),
            "{toml}: {err}"
        );
        assert!(!err.contains("transport error"), "{err}");
        assert!(!runs.join("bad").exists(), "{toml}: left a run directory");
    }
}

/// `--log-format json`: every line `spac train` writes to stderr is a JSON object (progress
/// lines, notes and the league's address included), and its summary still goes to stdout.
#[test]
fn json_logs_are_all_json() {
    let dir = tempfile::tempdir().unwrap();
    let o = run_env(
        &[
            "--log-format",
            "json",
            "train",
            "--no-progress",
            "--workers",
            "1",
            "--env-steps",
            "3000",
            "--runs-dir",
            dir.path().to_str().unwrap(),
            "--run-id",
            "j",
        ],
        "info",
    );
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{out}\n{err}");
    assert!(out.contains("finished run j"), "{out}");
    let lines: Vec<&str> = err.lines().collect();
    assert!(lines.len() >= 3, "{err}");
    for l in lines {
        let v: serde_json::Value =
            serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"));
        assert!(v.is_object(), "{l}");
    }
    assert!(err.contains("league of run j at"), "{err}");
}
