//! The distributed system as separate processes on loopback: `spac train` (league, learner, two
//! workers), roles started one by one, replacements reaching everyone, bad input over the wire.

use std::path::Path;
use std::time::{Duration, Instant};

use spac_core::PolicySnapshot;
use spac_env::{GameKind, RandomPolicy, head_to_head};
use spac_model::inference::FastActor;
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_proto::v1::learner_client::LearnerClient;

use crate::util::{Proc, rt, run_env};

/// Side 0's final policy of a run against a random policy over 50 push episodes (sides
/// alternate): mean return margin.
fn margin_vs_random(run_dir: &Path) -> f32 {
    let snap = PolicySnapshot::load(&run_dir.join("policies/side0.safetensors")).unwrap();
    let mut actor = FastActor::from_snapshot(&snap).unwrap();
    let mut game = GameKind::Push.make();
    let m = head_to_head(&mut *game, &mut actor, &mut RandomPolicy::new(5), 50, 77).unwrap();
    m.mean_a() - m.mean_b()
}

fn summary_number(stdout: &str, after_word: &str) -> u64 {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("finished run"))
        .unwrap_or_else(|| panic!("no summary line in:\n{stdout}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    let i = words
        .iter()
        .position(|w| w.trim_end_matches(',') == after_word)
        .unwrap_or_else(|| panic!("no `{after_word}` in {line}"));
    words[i - 1].parse().unwrap()
}

#[test]
fn train_runs_league_learner_and_two_workers_and_the_policy_beats_random() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().to_str().unwrap();
    // A deliberately broken learner (learning rate 0) next to the real one.
    let broken = dir.path().join("broken.toml");
    let preset = spac_lab::TrainConfig::load("push").unwrap();
    let mut b = preset.clone();
    b.learner.model.ddpg.actor_adam.lr = 0.0;
    b.learner.model.ddpg.critic_adam.lr = 0.0;
    std::fs::write(&broken, toml::to_string(&b).unwrap()).unwrap();
    let mut margins = Vec::new();
    let mut final_evals = Vec::new();
    for (id, config) in [("trained", "push"), ("broken", broken.to_str().unwrap())] {
        let t0 = Instant::now();
        let out = run_env(
            &[
                "train",
                "--config",
                config,
                "--workers",
                "2",
                "--env-steps",
                "24000",
                "--seed",
                "1",
                "--runs-dir",
                runs,
                "--run-id",
                id,
                "--no-progress",
            ],
            // New policies are logged per version at debug level.
            "info,spac_worker=debug",
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{id}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let run_dir = dir.path().join(id);
        // The learner's step count rose to the budget and it trained.
        assert!(summary_number(&stdout, "env") >= 24_000, "{stdout}");
        assert!(summary_number(&stdout, "updates") > 1_000, "{stdout}");
        // The league recorded the episodes (25 steps each).
        assert!(summary_number(&stdout, "episodes") >= 900, "{stdout}");
        // Both workers received new versions from the learner.
        for w in 0..2 {
            let log =
                std::fs::read_to_string(run_dir.join(format!("logs/worker-{w}.log"))).unwrap();
            let swaps = log.matches("acting with a new policy").count();
            assert!(swaps >= 10, "worker {w} took only {swaps} new policies");
        }
        // The run directory holds what the README promises.
        for f in [
            "config.toml",
            "league.db",
            "learner.toml",
            "metrics.csv",
            "policies/side1.safetensors",
        ] {
            assert!(run_dir.join(f).exists(), "{id}: {f} missing");
        }
        let ckpts = spac_learner::checkpoint::list(&run_dir.join("checkpoints"));
        assert!(!ckpts.is_empty(), "{id}: no checkpoint");
        spac_learner::checkpoint::verify(&ckpts[0]).unwrap();
        let csv = std::fs::read_to_string(run_dir.join("metrics.csv")).unwrap();
        assert!(csv.lines().count() >= 3, "{csv}");
        let tb: Vec<_> = std::fs::read_dir(run_dir.join("tb")).unwrap().collect();
        assert_eq!(tb.len(), 1);
        // Evaluation during training: several evaluations of the champion against random and
        // scripted players in metrics.csv, in TensorBoard, and the final one in the summary.
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let (at, vs_random) = (col("eval_env_steps"), col("vs_random_margin"));
        let evals: std::collections::BTreeMap<u64, f64> = csv
            .lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some((f[at].parse().ok()?, f[vs_random].parse().ok()?))
            })
            .collect();
        assert!(evals.len() >= 3, "{id}: evaluations at {:?}", evals.keys());
        // The final PK is the gate's champion's. The broken learner (lr 0) publishes its two
        // initial sets of weights over and over, each judged once against random (the gate does not re-test the
        // same weights): usually no champion, so its leading side is evaluated; an
        // initialisation that happens to beat random may be crowned, which is no error.
        let crowned = stdout.contains("champion (side");
        let uncrowned = stdout.contains("no champion yet: the leading side's final policy (side");
        assert!(
            (if id == "trained" {
                crowned
            } else {
                crowned || uncrowned
            }) && stdout.contains("vs scripted: margin"),
            "{id}: {stdout}"
        );
        if id == "broken" {
            let judged = stdout
                .lines()
                .filter(|l| {
                    l.trim_start().starts_with('#')
                        && (l.ends_with(": rejected") || l.ends_with(": promoted"))
                })
                .count();
            // Two sets of weights exist: each side's initialisation (copies add none).
            assert!(
                judged <= 2,
                "{id}: identical weights judged {judged} times: {stdout}"
            );
        }
        let tags: Vec<String> = spac_lab::tensorboard::read_events(&tb[0].as_ref().unwrap().path())
            .unwrap()
            .into_iter()
            .filter_map(|e| e.summary)
            .flat_map(|s| s.value.into_iter().map(|v| v.tag))
            .collect();
        assert!(
            tags.iter().any(|t| t == "eval/vs_scripted_margin"),
            "{tags:?}"
        );
        // The best evaluated policy is kept, recorded, and re-checked on fresh episodes.
        let best: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run_dir.join("policies/best.json")).unwrap(),
        )
        .unwrap();
        let best_margin = best["vs_scripted_margin"].as_f64().unwrap();
        let vs_scripted = col("vs_scripted_margin");
        let evaluated: Vec<f64> = csv
            .lines()
            .skip(1)
            .filter_map(|l| l.split(',').nth(vs_scripted)?.parse().ok())
            .collect();
        assert!(
            evaluated.iter().all(|m| *m <= best_margin + 1e-3)
                && evaluated.iter().any(|m| (m - best_margin).abs() < 1e-3),
            "{id}: best {best_margin} is not the maximum of {evaluated:?}"
        );
        spac_core::PolicySnapshot::load(&run_dir.join("policies/best.safetensors")).unwrap();
        assert!(
            stdout.contains("best policy of the evaluations")
                && stdout.contains("re-checked on 50 fresh episodes"),
            "{stdout}"
        );
        final_evals.push(*evals.values().last().unwrap());
        let m = margin_vs_random(&run_dir);
        eprintln!(
            "{id}: margin over random {m:.2} in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        margins.push(m);
    }
    // An untrained actor can beat random by luck of its initialisation; training must clearly
    // beat both.
    assert!(
        margins[0] >= 15.0,
        "trained policy margin {:.2} over random",
        margins[0]
    );
    assert!(
        margins[0] >= margins[1] + 10.0,
        "trained {:.2} vs broken (lr 0) {:.2}",
        margins[0],
        margins[1]
    );
    // The evaluation during training sees the same difference.
    assert!(
        final_evals[0] >= final_evals[1] + 10.0,
        "evaluated vs random: trained {:.2}, broken {:.2}",
        final_evals[0],
        final_evals[1]
    );
}

fn league_proc(dir: &Path) -> Proc {
    Proc::start(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--db",
            dir.join("league.db").to_str().unwrap(),
        ],
        "warn",
    )
}

#[test]
fn a_replacement_reaches_the_learner_both_workers_and_a_late_subscriber() {
    let dir = tempfile::tempdir().unwrap();
    let league = league_proc(dir.path());
    // Learning rate 0: weights change only by replacement, so hashes can be compared exactly.
    let mut cfg = spac_learner::LearnerConfig {
        run_id: "repl".into(),
        game: "push".into(),
        publish_every: 1_000_000,
        ..Default::default()
    };
    cfg.model.ddpg.actor_adam.lr = 0.0;
    cfg.model.ddpg.critic_adam.lr = 0.0;
    cfg.replacement = spac_core::ReplacementConfig {
        window: 8,
        margin: 0.3,
        enabled: true,
        min_workers: 2,
    };
    let lpath = dir.path().join("learner.toml");
    std::fs::write(&lpath, toml::to_string(&cfg).unwrap()).unwrap();
    let learner = Proc::start_logged(
        &[
            "learner",
            "--config",
            lpath.to_str().unwrap(),
            "--addr",
            "127.0.0.1:0",
            "--league",
            &league.addr,
        ],
        "info",
        &dir.path().join("learner.log"),
    );
    let workers: Vec<Proc> = (0..2)
        .map(|i| {
            Proc::start_logged(
                &[
                    "worker",
                    "--learner",
                    &learner.addr,
                    "--league",
                    &league.addr,
                    "--run-id",
                    "repl",
                    "--game",
                    "push",
                    "--envs",
                    "4",
                    "--seed",
                    &i.to_string(),
                ],
                "info,spac_worker=debug",
                &dir.path().join(format!("worker-{i}.log")),
            )
        })
        .collect();
    rt().block_on(async {
        let net = spac_rpc::NetConfig::default();
        let mut lc = LeagueClient::new(spac_rpc::connect(&league.addr, &net).await.unwrap());
        let mut learner_c =
            LearnerClient::new(spac_rpc::connect(&learner.addr, &net).await.unwrap());
        let deadline = Instant::now() + Duration::from_secs(60);
        let first = loop {
            // NOT_FOUND until the learner has registered the run.
            let s = lc
                .standings(v1::StandingsRequest {
                    run_id: "repl".into(),
                    ..Default::default()
                })
                .await
                .map(|r| r.into_inner());
            if let Some(e) = s.as_ref().ok().and_then(|s| s.history.first()) {
                break e.clone();
            }
            assert!(Instant::now() < deadline, "no replacement in 60 s: {s:?}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        // The learner applied it: the loser's side now holds the winner's weights.
        let deadline = Instant::now() + Duration::from_secs(20);
        let (hash, versions) = loop {
            let st = learner_c
                .status(v1::LearnerStatusRequest {
                    run_id: "repl".into(),
                })
                .await
                .unwrap()
                .into_inner();
            let mut pol = Vec::new();
            for side in 0..2 {
                pol.push(
                    learner_c
                        .get_policy(v1::LearnerPolicyRequest {
                            run_id: "repl".into(),
                            side,
                            ..Default::default()
                        })
                        .await
                        .unwrap()
                        .into_inner(),
                );
            }
            if st.replacements >= 1 && pol[0].content_hash == pol[1].content_hash {
                break (pol[0].content_hash.clone(), st.policy_versions.clone());
            }
            assert!(
                Instant::now() < deadline,
                "learner did not apply the replacement: {st:?}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        assert_eq!(
            first.winner_hash.len(),
            64,
            "{first:?}\n{}",
            std::fs::read_to_string(dir.path().join("learner.log")).unwrap_or_default()
        );
        // Both workers switched to those versions or later ones (a later replacement copies the
        // same weights again, and a worker may skip a version that was replaced at once); the
        // league stores what they took with the winner's hash.
        let low = versions.iter().copied().min().unwrap();
        for w in 0..2 {
            let path = dir.path().join(format!("worker-{w}.log"));
            let deadline = Instant::now() + Duration::from_secs(20);
            let took = loop {
                let log = std::fs::read_to_string(&path).unwrap_or_default();
                let took: Vec<u64> = log
                    .lines()
                    .filter(|l| l.contains("acting with a new policy"))
                    .filter_map(|l| {
                        l.rsplit("version=")
                            .next()
                            .and_then(|v| v.trim().parse().ok())
                    })
                    .filter(|&v| v >= low)
                    .collect();
                if took.len() >= 2 {
                    break took;
                }
                assert!(
                    Instant::now() < deadline,
                    "worker {w} never took a version from {low} on: {took:?}"
                );
                tokio::time::sleep(Duration::from_millis(50)).await;
            };
            for &v in &took[..2] {
                let deadline = Instant::now() + Duration::from_secs(20);
                let stored = loop {
                    let r = lc
                        .get_policy(v1::GetPolicyRequest {
                            run_id: "repl".into(),
                            which: Some(v1::get_policy_request::Which::Version(v)),
                        })
                        .await;
                    match r {
                        Ok(s) => break s.into_inner(),
                        Err(_) if Instant::now() < deadline => {
                            tokio::time::sleep(Duration::from_millis(20)).await
                        }
                        Err(e) => panic!("{e}"),
                    }
                };
                assert_eq!(stored.content_hash, hash, "worker {w} version {v}");
            }
        }
    });
    // A subscriber that connects late catches up on everything, in order, with no gap.
    let history = crate::util::run(&["league", "history", "--addr", &league.addr, "--run", "repl"]);
    let text = String::from_utf8_lossy(&history.stdout).to_string();
    let seqs: Vec<u64> = text
        .lines()
        .filter_map(|l| l.strip_prefix('#'))
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect();
    assert!(!seqs.is_empty(), "{text}");
    assert_eq!(seqs, (1..=seqs.len() as u64).collect::<Vec<_>>(), "{text}");
    drop(workers);
    drop(learner);
    drop(league);
}

#[test]
fn bad_input_over_the_wire_is_rejected_with_codes_and_counted() {
    let learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            "bad",
            "--game",
            "push",
        ],
        "warn",
    );
    rt().block_on(async {
        let net = spac_rpc::NetConfig::default();
        let mut c = LearnerClient::new(spac_rpc::connect(&learner.addr, &net).await.unwrap())
            .max_encoding_message_size(64 << 20);
        let mk = |seq: u64, steps: usize| crate::util::push_transitions("bad", "w", seq, steps);
        let mut nan = mk(1, 2);
        nan.actions[0] = f32::NAN;
        let e = c
            .push_transitions(spac_proto::v1::TransitionBatch::from(&nan))
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        let mut m = spac_proto::v1::TransitionBatch::from(&mk(2, 2));
        m.obs_dim = 3;
        assert_eq!(
            c.push_transitions(m).await.unwrap_err().code(),
            tonic::Code::InvalidArgument
        );
        let mut stale = mk(3, 2);
        stale.policy_versions = [1, 999];
        assert_eq!(
            c.push_transitions(spac_proto::v1::TransitionBatch::from(&stale))
                .await
                .unwrap_err()
                .code(),
            tonic::Code::FailedPrecondition
        );
        // ~20 MB: over the default 16 MiB limit.
        let mut big = mk(4, 2);
        big.shape.steps = 40_000;
        big.shape.envs = 16;
        let n = big.shape.obs_len();
        big.obs = vec![0.0; n];
        let e = c
            .push_transitions(spac_proto::v1::TransitionBatch::from(&big))
            .await
            .unwrap_err();
        assert!(
            matches!(
                e.code(),
                tonic::Code::OutOfRange | tonic::Code::ResourceExhausted
            ),
            "{e:?}"
        );
        let ok = c
            .push_transitions(spac_proto::v1::TransitionBatch::from(&mk(5, 2)))
            .await
            .unwrap()
            .into_inner();
        assert!(ok.accepted);
        let st = c
            .status(v1::LearnerStatusRequest {
                run_id: "bad".into(),
            })
            .await
            .unwrap()
            .into_inner();
        // Invalid: the bad batch and the oversized one (refused by tonic, counted by the
        // learner's wrapper service).
        assert_eq!(
            (st.rejected_invalid, st.rejected_stale, st.batches_accepted),
            (3, 1, 1)
        );
        assert_eq!(st.env_steps, 8);
    });
    drop(learner);
}

#[test]
fn distributed_ppo_trains_on_every_workers_fresh_segments() {
    let dir = tempfile::tempdir().unwrap();
    let out = crate::util::run_env(
        &[
            "train",
            "--config",
            "pong-coop",
            "--workers",
            "2",
            "--env-steps",
            "20480",
            "--runs-dir",
            dir.path().to_str().unwrap(),
            "--run-id",
            "ppo",
            "--no-progress",
        ],
        "warn",
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(summary_number(&stdout, "env") >= 20_480, "{stdout}");
    // The last metrics row: batches accepted and rejected (stale segments would show here).
    let csv = std::fs::read_to_string(dir.path().join("ppo/metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let last: Vec<&str> = csv.lines().last().unwrap().split(',').collect();
    let col = |name: &str| -> f64 {
        last[header.iter().position(|h| *h == name).unwrap()]
            .parse()
            .unwrap()
    };
    let (accepted, rejected) = (col("batches_accepted"), col("batches_rejected"));
    // 2 workers x 8 envs x 64-step segments of 512 steps: 20,480 steps are 40 batches.
    assert!(accepted >= 36.0, "accepted {accepted}, rejected {rejected}");
    assert!(rejected <= 2.0, "accepted {accepted}, rejected {rejected}");
    assert!(col("updates") > 0.0);
}
