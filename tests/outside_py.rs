//! Trust at the service boundary (issue 14) from outside: `tests/py/attacks.py`, a Python
//! grpcio client whose stubs are generated from `proto/` at run time, repeats the attacks of
//! `trust.rs` against a real league, learner and worker that use bearer tokens (the attacker
//! holds the worker token). The interpreter is `$SPAC_TEST_PYTHON` (`.ci/run` sets it to a
//! virtualenv it installs grpcio into) or `python3`; skipped, with a `SKIPPED:` line, where it
//! cannot import grpcio and grpcio-tools (`pip install grpcio grpcio-tools`).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;

use crate::faults::worker_args;
use crate::util::{Proc, python, python_lacks, rt};

const WAIT: Duration = Duration::from_secs(60);
const WORKER_TOKEN: &str = "py-worker-token-0123456789abcdef";
const ADMIN_TOKEN: &str = "py-admin-token-fedcba9876543210";

/// Why the interpreter cannot run the script, if it cannot.
fn python_missing() -> Option<String> {
    python_lacks("grpc, grpc_tools", "pip install grpcio grpcio-tools")
}

/// Episodes the league recorded for `run` (0 before the learner registered it).
async fn episodes(c: &mut LeagueClient<spac_rpc::Channel>, run: &str) -> u64 {
    let st = c
        .standings(v1::StandingsRequest {
            run_id: run.into(),
            ..Default::default()
        })
        .await;
    match st {
        Ok(st) => st.into_inner().episodes,
        Err(e) if e.code() == tonic::Code::NotFound => 0,
        Err(e) => panic!("{e:?}"),
    }
}

/// Polls the league until `run` has at least `n` episodes (panics after [`WAIT`]).
async fn wait_episodes(c: &mut LeagueClient<spac_rpc::Channel>, run: &str, n: u64) -> u64 {
    let t0 = Instant::now();
    loop {
        let e = episodes(c, run).await;
        if e >= n {
            return e;
        }
        assert!(t0.elapsed() < WAIT, "{run}: {e} episodes, waiting for {n}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[test]
fn a_python_grpcio_client_repeats_the_attacks() {
    if let Some(why) = python_missing() {
        eprintln!("SKIPPED: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let worker_token = dir.path().join("worker.token");
    let admin_token = dir.path().join("admin.token");
    std::fs::write(&worker_token, format!("{WORKER_TOKEN}\n")).unwrap();
    std::fs::write(&admin_token, format!("{ADMIN_TOKEN}\n")).unwrap();
    let (wt, at) = (
        worker_token.to_str().unwrap(),
        admin_token.to_str().unwrap(),
    );
    let tokens = ["--worker-token-file", wt, "--admin-token-file", at];

    let run = "outside-py";
    let db = dir.path().join("league.db");
    let mut args = vec![
        "league",
        "--addr",
        "127.0.0.1:0",
        "--db",
        db.to_str().unwrap(),
    ];
    args.extend(tokens);
    let mut league = Proc::start(&args, "warn");
    // The learner registers the run, announces every version it hands out and pushes the
    // game's result bounds: the run the attacks need, set up the way production does it.
    let cfg = spac_learner::LearnerConfig {
        run_id: run.into(),
        game: "push".into(),
        league: Some(league.addr.clone()),
        ..Default::default()
    };
    let lcfg = crate::faults::write_learner_config(dir.path(), &cfg);
    let mut args = vec![
        "learner",
        "--addr",
        "127.0.0.1:0",
        "--config",
        lcfg.to_str().unwrap(),
    ];
    args.extend(tokens);
    let mut learner = Proc::start(&args, "warn");
    let worker = {
        let mut args = worker_args(&learner.addr, run, "7");
        args.extend(["--league", league.addr.as_str(), "--worker-token-file", wt]);
        Proc::start(&args, "warn")
    };

    // The test's own client holds the admin token (it only reads the standings).
    let net = spac_rpc::NetConfig {
        auth: spac_rpc::AuthConfig {
            worker_token_file: Some(worker_token.clone()),
            admin_token_file: Some(admin_token.clone()),
            ..Default::default()
        },
        ..Default::default()
    };
    let rt = rt();
    let mut c = rt.block_on(async {
        LeagueClient::new(
            spac_rpc::connect_with_backoff(&league.addr, &net, WAIT)
                .await
                .unwrap(),
        )
    });
    let before = rt.block_on(wait_episodes(&mut c, run, 10));

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/attacks.py");
    let proto = Path::new(env!("CARGO_MANIFEST_DIR")).join("proto");
    let out_dir = dir.path().join("py-stubs");
    let t0 = Instant::now();
    let out = Command::new(python())
        .arg(&script)
        .args([
            "--league",
            league.addr.as_str(),
            "--learner",
            learner.addr.as_str(),
        ])
        .args(["--run", run])
        .arg("--proto-dir")
        .arg(&proto)
        .arg("--out-dir")
        .arg(&out_dir)
        .args(["--worker-token-file", wt, "--admin-token-file", at])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!(
        "attacks.py ({:.1} s, {}):\n{stdout}{}",
        t0.elapsed().as_secs_f64(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "attacks.py failed: {}", out.status);
    // One line per attack, a to i, every one as expected; with tokens on, none is skipped.
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 9, "{stdout}");
    for l in &lines {
        assert_eq!(l["ok"].as_bool(), Some(true), "{l}");
        assert!(l.get("skipped").is_none(), "{l}");
    }

    // Both services survived, and the real worker's results are still recorded.
    assert!(league.running(), "the league exited");
    assert!(learner.running(), "the learner exited");
    let after = rt.block_on(wait_episodes(&mut c, run, before + 10));
    eprintln!("episodes: {before} before the attacks, {after} after");
    drop(worker);
}

/// Issue 16 from outside: a Python grpcio client (stubs generated from `proto/`) reports a
/// batch of results with `ReportResults` and reads the standings with their uncertainty and
/// the crosstable; what it reads is what the league's own client reads.
#[test]
fn a_python_grpcio_client_reads_ratings_with_uncertainty_and_the_crosstable() {
    if let Some(why) = python_missing() {
        eprintln!("SKIPPED: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("league.db");
    let league = Proc::start(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--db",
            db.to_str().unwrap(),
        ],
        "warn",
    );
    let run = "py-read";
    let rt = rt();
    let mut c = rt.block_on(async {
        LeagueClient::new(
            spac_rpc::connect_with_backoff(&league.addr, &Default::default(), WAIT)
                .await
                .unwrap(),
        )
    });
    rt.block_on(async {
        c.register_run(v1::RegisterRunRequest {
            run_id: run.into(),
            game: "push".into(),
            algo: "spac-ddpg".into(),
            rule: Some(v1::ReplacementRule {
                window: 1000,
                margin: 1e9,
                enabled: true,
                min_workers: 1,
            }),
            bounds: None,
            accept_unannounced_versions: true,
            pool: None,
            fixed_sides: false,
        })
        .await
        .unwrap();
        let spec = spac_env::GameKind::Push.spec();
        let trainer =
            spac_model::new_trainer(spac_model::Algo::SpacDdpg, &spec, &Default::default(), 0)
                .unwrap();
        for (v, side) in [(1u64, spac_core::Side::Zero), (2, spac_core::Side::One)] {
            let mut snap = trainer.snapshot(side, spac_core::PolicyVersion(v)).unwrap();
            if let Some(b) = snap.layers.first_mut().and_then(|l| l.1.first_mut()) {
                *b = v as f32;
            }
            let wire = spac_proto::snapshot_to_wire(run, side, &snap, 0, 0).unwrap();
            c.publish_policy(v1::PublishPolicyRequest {
                snapshot: Some(wire),
            })
            .await
            .unwrap();
        }
        // 30 rated games, 24 points to version 1.
        c.report_ratings(v1::ReportRatingsRequest {
            run_id: run.into(),
            evaluator_id: "rust".into(),
            report_id: 1,
            version_a: 1,
            version_b: 2,
            scores_a: [vec![1.0f32; 24], vec![0.0; 6]].concat(),
            seeds: Vec::new(),
        })
        .await
        .unwrap();
    });
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/league_read.py");
    let proto = Path::new(env!("CARGO_MANIFEST_DIR")).join("proto");
    let out = Command::new(python())
        .arg(&script)
        .args(["--league", league.addr.as_str(), "--run", run])
        .arg("--proto-dir")
        .arg(&proto)
        .arg("--out-dir")
        .arg(dir.path().join("py-stubs"))
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "league_read.py failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        (got["recorded"].as_u64(), got["duplicates"].as_u64()),
        (Some(10), Some(1))
    );
    // 30 rated games plus 9 self-play results (all won by side 0's version 1).
    assert_eq!(got["games"].as_f64(), Some(39.0), "{got}");
    assert_eq!(got["pairs"].as_u64(), Some(1), "{got}");
    let mine = rt.block_on(async {
        c.standings(v1::StandingsRequest {
            run_id: run.into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
    });
    // The best-rated snapshot as both read it, with its uncertainty; no champion without the
    // gate's games (and no challenger: nobody claimed any).
    let best = &mine.snapshot_ratings[0];
    let theirs = &got["ratings"][0];
    assert_eq!(theirs["version"].as_u64(), Some(best.version));
    assert_eq!(best.version, 1);
    assert!((theirs["rating"].as_f64().unwrap() - best.rating).abs() < 1e-9);
    let sd = theirs["sd"].as_f64().unwrap();
    assert!(sd > 10.0 && (sd - best.sd).abs() < 1e-9, "{got}");
    assert_eq!(got["ratings"].as_array().unwrap().len(), 2, "{got}");
    assert!(
        got["champion"].is_null() && mine.fitted_champion.is_none(),
        "{got}"
    );
    assert_eq!(got["challenger"].as_u64(), Some(0));
}
