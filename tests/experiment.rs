//! `spac experiment`: one figure end to end on a tiny budget, resumed, reproduced, and refused
//! where its directory holds another experiment.

use std::path::Path;

use crate::util::run;

fn experiment(out: &Path, extra: &[&str]) -> std::process::Output {
    let out = out.to_str().unwrap();
    let mut args = vec![
        "experiment",
        "fig3-push",
        "--quick",
        "--env-steps",
        "4000",
        "--no-progress",
        "--jobs",
        "2",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    run(&args)
}

fn ok(o: &std::process::Output) -> String {
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "spac experiment failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn a_quick_figure_runs_end_to_end_resumes_and_reproduces() {
    let tmp = tempfile::tempdir().unwrap();
    // Separate parents: a sibling experiment's identical runs would be reused, not retrained.
    let a = tmp.path().join("a/fig3-push");
    let stdout = ok(&experiment(&a, &[]));
    assert!(
        stdout.contains("4 training runs and 6 evaluations done now"),
        "{stdout}"
    );
    assert!(
        stdout.contains("| push: PK | SPAC-DDPG vs arm:DDPG |"),
        "{stdout}"
    );

    // Raw results: 2 seeds x 3 checkpoints, both sides' means and a 50/50 side split.
    let results = std::fs::read_to_string(a.join("results.csv")).unwrap();
    let rows: Vec<Vec<&str>> = results
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 6, "{results}");
    for r in &rows {
        assert_eq!((r[2], r[3], r[4]), ("pk", "SPAC-DDPG", "arm:DDPG"));
        assert_eq!(r[8], "20", "20 PK episodes per evaluation");
        let (wins, draws, losses): (usize, usize, usize) = (
            r[15].parse().unwrap(),
            r[16].parse().unwrap(),
            r[17].parse().unwrap(),
        );
        assert_eq!(wins + draws + losses, 20);
        let (arm, vs, margin): (f64, f64, f64) = (
            r[9].parse().unwrap(),
            r[11].parse().unwrap(),
            r[13].parse().unwrap(),
        );
        assert!(
            (arm - vs - margin).abs() < 1e-6,
            "margin is arm - opponent: {r:?}"
        );
    }
    let steps: Vec<&str> = rows.iter().take(3).map(|r| r[7]).collect();
    assert_eq!(
        steps,
        ["1336", "2672", "4000"],
        "evenly spaced, whole vector steps"
    );

    // Aggregates: every line at every checkpoint over both seeds, band around the mean.
    let fig = std::fs::read_to_string(a.join("figure.csv")).unwrap();
    let lines: Vec<&str> = fig.lines().skip(1).collect();
    assert_eq!(lines.len(), 2 * 3, "{fig}");
    for l in &lines {
        let f: Vec<&str> = l.split(',').collect();
        let (mean, lo, hi): (f64, f64, f64) = (
            f[3].parse().unwrap(),
            f[4].parse().unwrap(),
            f[5].parse().unwrap(),
        );
        assert!(lo <= mean && mean <= hi, "{l}");
        assert_eq!(f[6], "2", "two seeds: {l}");
    }
    let png = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(a.join("figure.png")).unwrap(),
    ))
    .read_info()
    .unwrap()
    .info()
    .clone();
    assert!(png.width >= 400 && png.height >= 300);
    let svg = std::fs::read_to_string(a.join("figure.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("SPAC-DDPG (vs DDPG)"));
    assert!(
        std::fs::read_to_string(a.join("summary.md"))
            .unwrap()
            .contains("push: PK")
    );

    // Resumed with everything on disk: nothing is redone, nothing changes.
    let again = ok(&experiment(&a, &[]));
    assert!(
        again.contains("0 training runs and 0 evaluations done now"),
        "{again}"
    );
    assert_eq!(
        std::fs::read_to_string(a.join("results.csv")).unwrap(),
        results
    );

    // An interrupted experiment: one run unfinished and its last evaluations lost. The resume
    // retrains exactly that run and gets bit-identical results (same seed, same run).
    std::fs::remove_file(a.join("runs/DDPG/seed-1/done.json")).unwrap();
    let kept: Vec<&str> = results
        .lines()
        .filter(|l| !l.contains(",1,3,4000,"))
        .collect();
    std::fs::write(a.join("results.csv"), kept.join("\n") + "\n,torn").unwrap();
    let resumed = ok(&experiment(&a, &[]));
    assert!(
        resumed.contains("1 training runs and 1 evaluations done now"),
        "{resumed}"
    );
    assert_eq!(
        std::fs::read_to_string(a.join("results.csv")).unwrap(),
        results
    );

    // Another directory, another process: the same numbers.
    let b = tmp.path().join("b/fig3-push");
    ok(&experiment(&b, &[]));
    assert_eq!(
        std::fs::read_to_string(b.join("results.csv")).unwrap(),
        results
    );

    // A sibling experiment training the same runs copies them instead.
    let c = tmp.path().join("b/fig3-push-copy");
    let copied = ok(&experiment(&c, &[]));
    assert!(
        copied.contains("0 training runs and 6 evaluations done now"),
        "{copied}"
    );
    assert_eq!(
        std::fs::read_to_string(c.join("results.csv")).unwrap(),
        results
    );

    // The directory holds this experiment: other settings are refused, not mixed in.
    let o = experiment(&a, &["--seeds", "3"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("different experiment"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"));
}

#[test]
fn unknown_and_broken_experiments_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let o = run(&[
        "experiment",
        "fig9-nothing",
        "--out",
        tmp.path().to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("fig3-push") && stderr.contains("fig6-soccer"),
        "{stderr}"
    );
    // `--redraw` names a directory that holds an experiment.
    let o = run(&["experiment", tmp.path().to_str().unwrap(), "--redraw"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("--redraw takes an experiment's output directory"),
        "{stderr}"
    );
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"x\"\n[[arms]]\nname = \"a\"\nalgo = \"ddpg\"\n[[panels]]\ntitle = \"p\"\n\
         [[panels.series]]\narm = \"b\"\nvs = \"random\"\n",
    )
    .unwrap();
    let o = run(&[
        "experiment",
        bad.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("no arm named `b`"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"));
}

#[test]
fn first_seed_moves_every_run_to_other_seeds_and_the_summary_tests_the_pairs() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("fig3-push-1000");
    let stdout = ok(&experiment(&a, &["--first-seed", "1000"]));
    assert!(
        stdout.contains(
            "Seeds 1000..1002 (not the preset's evaluation seeds: a tuning or exploratory result)"
        ),
        "{stdout}"
    );
    assert!(stdout.contains("Wilcoxon p | sign p"), "{stdout}");
    let results = std::fs::read_to_string(a.join("results.csv")).unwrap();
    let seeds: std::collections::BTreeSet<&str> = results
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(5).unwrap())
        .collect();
    assert_eq!(seeds.into_iter().collect::<Vec<_>>(), ["1000", "1001"]);
    for s in ["seed-1000", "seed-1001"] {
        assert!(a.join("runs/SPAC-DDPG").join(s).join("done.json").is_file());
    }
    // Two seeds, one per sign pattern at best: the exact paired p-values are at least 0.5.
    let row = stdout
        .lines()
        .find(|l| l.starts_with("| push: PK | SPAC-DDPG vs arm:DDPG |"))
        .unwrap();
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    let (w, s): (f64, f64) = (cells[7].parse().unwrap(), cells[8].parse().unwrap());
    assert!(
        (0.5..=1.0).contains(&w) && (0.5..=1.0).contains(&s),
        "{row}"
    );

    // `--redraw` writes the report again from the directory alone (its runs gone, as under
    // docs/results/): the same summary, nothing trained or evaluated.
    let before = std::fs::read_to_string(a.join("summary.md")).unwrap();
    std::fs::remove_dir_all(a.join("runs")).unwrap();
    std::fs::remove_file(a.join("figure.png")).unwrap();
    let stdout = ok(&run(&["experiment", a.to_str().unwrap(), "--redraw"]));
    assert!(stdout.contains("redrawn from experiment.toml"), "{stdout}");
    assert_eq!(
        std::fs::read_to_string(a.join("summary.md")).unwrap(),
        before
    );
    assert!(a.join("figure.png").is_file() && !a.join("runs").exists());

    // The declared evaluation seeds are disjoint from the tuning seeds; `--evaluation` runs on
    // them (two of them here, to keep the test short).
    let e = tmp.path().join("fig3-push-eval");
    let stdout = ok(&experiment(&e, &["--evaluation", "--seeds", "2"]));
    assert!(
        stdout.contains("Seeds 100..102 (evaluation seeds)"),
        "{stdout}"
    );
    let o = experiment(&e, &["--evaluation", "--first-seed", "5"]);
    assert!(
        !o.status.success(),
        "--evaluation and --first-seed conflict"
    );
}

/// The `--quick` presets give exactly the results committed in `docs/results/baseline-quick/`
/// before the experience-path redesign (issue 15): a refactor must not change a single bit.
/// The figures depend on the CPU's floating-point paths (the AVX2 build of the update, the
/// matrix kernels chosen at run time), so the test runs only where those are the baseline's.
#[test]
fn the_quick_presets_reproduce_the_committed_baseline_bit_for_bit() {
    #[cfg(target_arch = "x86_64")]
    let same_cpu_paths = std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
        && std::env::var_os("SPAC_PORTABLE").is_none();
    #[cfg(not(target_arch = "x86_64"))]
    let same_cpu_paths = false;
    if !same_cpu_paths {
        eprintln!("SKIPPED: the baseline was taken with AVX2 and FMA code paths");
        return;
    }
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results/baseline-quick");
    let dir = tempfile::tempdir().unwrap();
    for preset in [
        "fig3-push",
        "fig3-pong",
        "fig3-tennis",
        "fig3-soccer",
        "fig4-tennis",
        "fig4-soccer",
        "fig5-pong",
        "fig6-soccer",
    ] {
        let out = dir.path().join(preset);
        // One job (the same bytes as two): the other tests, some of them timed, keep a core.
        ok(&run(&[
            "experiment",
            preset,
            "--quick",
            "--no-progress",
            "--jobs",
            "1",
            "--out",
            out.to_str().unwrap(),
        ]));
        let got = std::fs::read_to_string(out.join("results.csv")).unwrap();
        let want = std::fs::read_to_string(base.join(preset).join("results.csv")).unwrap();
        if got != want {
            let first = got
                .lines()
                .zip(want.lines())
                .position(|(a, b)| a != b)
                .unwrap_or(0);
            panic!(
                "{preset}: results.csv differs from the baseline from line {}:\n got: {}\nwant: {}",
                first + 1,
                got.lines().nth(first).unwrap_or(""),
                want.lines().nth(first).unwrap_or("")
            );
        }
    }
}

/// A push figure trained through the service (`--service`: league, learner and two workers
/// in the process over loopback gRPC): the policies it saves beat random by far more than an
/// untrained actor does (-13..+16 over four seeds at this setting, measured), the training
/// episodes are the league's records, and the directory is not mixed up with a local one.
#[test]
fn a_figure_trained_through_the_service_learns_and_records_the_leagues_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("push-vs-random.toml");
    std::fs::write(
        &cfg,
        r#"
name = "push-vs-random"
game = "push"
seeds = 2
env_steps = 20_000
envs = 8
checkpoints = 2
episodes = 40
[replacement]
window = 100
margin = 5.0
[model.ddpg]
actor_adam = { lr = 1e-3 }
critic_adam = { lr = 1e-3 }
batch_size = 32
warmup_steps = 1_000
updates_per_step = 0.25
[[arms]]
name = "SPAC-DDPG"
algo = "spac-ddpg"
[[panels]]
title = "push vs random"
[[panels.series]]
kind = "pk"
arm = "SPAC-DDPG"
vs = "random"
"#,
    )
    .unwrap();
    let out = tmp.path().join("out");
    let (cfg, out_s) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let args = [
        "experiment",
        cfg,
        "--service",
        "--service-workers",
        "2",
        "--jobs",
        "2",
        "--no-progress",
        "--out",
        out_s,
    ];
    let stdout = ok(&run(&args));
    assert!(
        stdout.contains("2 training runs and 4 evaluations done now"),
        "{stdout}"
    );
    let results = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let finals: Vec<f64> = results
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[6] == "2")
        .map(|f| f[13].parse().unwrap())
        .collect();
    assert_eq!(finals.len(), 2, "{results}");
    assert!(
        finals.iter().all(|m| *m >= 30.0),
        "final margins over random {finals:?}"
    );
    for seed in [0, 1] {
        let run_dir = out.join(format!("runs/SPAC-DDPG/seed-{seed}"));
        let done: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run_dir.join("done.json")).unwrap()).unwrap();
        assert!(done["env_steps"].as_u64().unwrap() >= 20_000, "{done}");
        assert!(done["updates"].as_u64().unwrap() > 0, "{done}");
        let key = std::fs::read_to_string(run_dir.join("run.json")).unwrap();
        assert!(
            key.contains("\"service\"") && key.contains("\"workers\": 2"),
            "{key}"
        );
        // The training episodes are exactly the league's records, stamped in order.
        let league = spac_league::LeagueFile::open(&run_dir.join("league.db")).unwrap();
        let recorded = league.results(&format!("SPAC-DDPG-seed-{seed}")).unwrap();
        let episodes = std::fs::read_to_string(run_dir.join("episodes.csv")).unwrap();
        let rows: Vec<Vec<&str>> = episodes
            .lines()
            .skip(1)
            .map(|l| l.split(',').collect())
            .collect();
        assert_eq!(rows.len(), recorded.len());
        assert_eq!(rows.len() as u64, done["episodes"].as_u64().unwrap());
        assert!(
            rows.len() >= 600,
            "push episodes last 25 steps: {}",
            rows.len()
        );
        let workers: std::collections::BTreeSet<&str> =
            recorded.iter().map(|r| r.worker_id.as_str()).collect();
        assert_eq!(workers.len(), 2, "{workers:?}");
        let stamps: Vec<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
        assert!(stamps.windows(2).all(|w| w[0] <= w[1]));
        assert!(*stamps.last().unwrap() <= done["env_steps"].as_u64().unwrap() + 1_000);
        for (row, rec) in rows.iter().zip(&recorded) {
            let r0: f64 = row[2].parse().unwrap();
            assert!((r0 - rec.returns[0]).abs() < 1e-3, "{row:?} vs {rec:?}");
        }
    }
    // The same directory without `--service` holds another experiment.
    let o = run(&[
        "experiment",
        cfg,
        "--jobs",
        "2",
        "--no-progress",
        "--out",
        out_s,
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("holds a different experiment"),
        "{stderr}"
    );
}
