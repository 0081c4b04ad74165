//! Trust at the service boundary (issue 14): what a client holding a valid token still must
//! not be able to do to other clients. Real processes on loopback; each test prints what it
//! measured (`--nocapture`).

use std::time::{Duration, Instant};

use spac_proto::v1;
use spac_proto::v1::learner_client::LearnerClient;
use spac_rpc::Channel;

use crate::faults::{learner_client, status, wait_status, worker_args};
use crate::util::{Proc, rt};

const WAIT: Duration = Duration::from_secs(60);

/// A valid push batch claiming `worker`'s id, in `session`, acting with the learner's current
/// versions (so that it is ingested, not refused as stale).
fn forged(
    run: &str,
    worker: &str,
    session: &str,
    sequence: u64,
    versions: &[u64],
) -> v1::TransitionBatch {
    let mut t = crate::util::push_transitions(run, worker, sequence, 4);
    t.session = session.into();
    t.policy_versions = [versions[0], versions[1]];
    spac_proto::v1::TransitionBatch::from(&t)
}

/// Why a batch was refused: the call's error, or the message of a rejecting ack.
fn refused(r: Result<tonic::Response<v1::BatchAck>, tonic::Status>) -> String {
    match r {
        Err(e) => e.message().to_string(),
        Ok(a) => {
            let a = a.into_inner();
            assert!(!a.accepted, "accepted: {a:?}");
            a.message
        }
    }
}

#[test]
fn a_batch_claiming_another_workers_id_cannot_silence_it() {
    let run = "silence";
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
    let _victim = Proc::start(&worker_args(&learner.addr, run, "7"), "warn");
    rt().block_on(async {
        let mut c = learner_client(&learner.addr).await;
        let st = wait_status(&mut c, run, WAIT, "the victim trains", |s| {
            s.batches_accepted >= 10
        })
        .await;
        // The attack of issue 14: the victim's worker id with the largest sequence.
        let ack = c
            .push_transitions(forged(
                run,
                "7",
                "attacker-session-0001",
                u64::MAX,
                &st.policy_versions,
            ))
            .await
            .unwrap()
            .into_inner();
        eprintln!("attacker's batch: {ack:?}");
        let at = status(&mut c, run).await;
        tokio::time::sleep(Duration::from_secs(2)).await;
        let after = status(&mut c, run).await;
        let steps_per_s = (after.env_steps - at.env_steps) as f64 / 2.0;
        eprintln!(
            "victim after the attack: {steps_per_s:.0} env steps/s, duplicates {} -> {}",
            at.batches_duplicate, after.batches_duplicate
        );
        assert!(
            after.batches_accepted >= at.batches_accepted + 5,
            "the victim's batches are still taken: {at:?} -> {after:?}"
        );
        assert_eq!(
            after.batches_duplicate, at.batches_duplicate,
            "none of the victim's batches became a 'duplicate'"
        );

        // Within its own session a client may not jump far ahead, and a retry is recognised.
        let versions = after.policy_versions.clone();
        let s = "attacker-session-0002";
        let first = c
            .push_transitions(forged(run, "x", s, 10, &versions))
            .await
            .unwrap()
            .into_inner();
        assert!(first.accepted && !first.duplicate, "{first:?}");
        let again = c
            .push_transitions(forged(run, "x", s, 10, &versions))
            .await
            .unwrap()
            .into_inner();
        assert!(again.accepted && again.duplicate, "a retry: {again:?}");
        let jump = c
            .push_transitions(forged(run, "x", s, 10 + (1 << 21), &versions))
            .await;
        let msg = refused(jump);
        assert!(msg.contains("jumps") && msg.contains("ahead"), "{msg}");
        // No session: a clear error, not silent acceptance.
        let none = c
            .push_transitions(forged(run, "x", "", 11, &versions))
            .await;
        let msg = refused(none);
        assert!(msg.contains("session must be 16 to 64 bytes"), "{msg}");
    });
}

#[test]
fn implausible_magnitudes_are_refused_before_they_reach_the_optimizer() {
    let run = "magnitudes";
    let learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--run-id",
            run,
            "--game",
            "push",
            "--algo",
            "spac-ppo",
        ],
        "warn",
    );
    rt().block_on(async {
        let mut c = learner_client(&learner.addr).await;
        let st = status(&mut c, run).await;
        let steps = st.segment_steps as usize;
        assert!(steps > 0, "{st:?}");
        let segment = |seq: u64| {
            let mut t = crate::util::push_transitions(run, "w", seq, steps);
            t.session = "magnitude-session-01".into();
            t.policy_versions = [st.policy_versions[0], st.policy_versions[1]];
            t.log_probs = vec![-1.5; t.shape.player_len()];
            t.means = vec![0.3; t.shape.action_len()];
            t
        };
        // Finite, but the PPO ratio exp(new - old) of an old log-probability of -1e30 is not.
        let mut t = segment(1);
        t.log_probs[3] = -1e30;
        let msg = refused(
            c.push_transitions(spac_proto::v1::TransitionBatch::from(&t))
                .await,
        );
        assert!(
            msg.contains("log_probs[3]") && msg.contains("outside"),
            "{msg}"
        );
        let mut t = segment(2);
        t.means[0] = 5.0;
        let msg = refused(
            c.push_transitions(spac_proto::v1::TransitionBatch::from(&t))
                .await,
        );
        assert!(msg.contains("means[0]"), "{msg}");
        let mut t = segment(3);
        t.obs[7] = 1e20;
        let msg = refused(
            c.push_transitions(spac_proto::v1::TransitionBatch::from(&t))
                .await,
        );
        assert!(msg.contains("obs[7]"), "{msg}");
        let after = status(&mut c, run).await;
        assert_eq!(after.rejected_invalid, st.rejected_invalid + 3, "{after:?}");
        // A plausible segment still trains, and the weights stay finite.
        let ack = c
            .push_transitions(spac_proto::v1::TransitionBatch::from(&segment(4)))
            .await
            .unwrap()
            .into_inner();
        assert!(ack.accepted, "{ack:?}");
        let st = wait_status(&mut c, run, WAIT, "an update", |s| s.updates > 0).await;
        assert!(
            st.critic_loss.is_finite() && st.actor_loss.is_finite(),
            "{st:?}"
        );
        assert_eq!(st.updates_skipped_nonfinite, 0);
    });
}

#[test]
fn a_league_reference_gets_the_admin_token_only_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let token = dir.path().join("admin");
    std::fs::write(&token, "home-only-token\n").unwrap();
    let league = Proc::start(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--db",
            dir.path().join("league.db").to_str().unwrap(),
            "--admin-token-file",
            token.to_str().unwrap(),
        ],
        "warn",
    );
    let reference = format!("league://{}/nosuchrun/champion", league.addr);
    // The admin token in the environment is not sent to a host named on the command line.
    let o = crate::util::spac()
        .env("SPAC_ADMIN_TOKEN", "home-only-token")
        .args([
            "pk",
            &reference,
            "random",
            "--game",
            "push",
            "--episodes",
            "2",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("--league-token-file"), "{err}");
    // Asked for explicitly, it is sent: the league now answers about the run, not the token.
    let o = crate::util::spac()
        .args([
            "pk",
            &reference,
            "random",
            "--game",
            "push",
            "--episodes",
            "2",
            "--league-token-file",
            token.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("nosuchrun") && !err.contains("token"), "{err}");
}

#[test]
fn idle_streams_are_not_workers_are_closed_and_are_capped() {
    let dir = tempfile::tempdir().unwrap();
    let run = "idle";
    let cfg = spac_learner::LearnerConfig {
        run_id: run.into(),
        game: "push".into(),
        algo: spac_model::Algo::SpacPpo,
        max_streams: 202,
        stream_idle_ms: 10_000,
        ..Default::default()
    };
    let path = dir.path().join("learner.toml");
    std::fs::write(&path, toml::to_string(&cfg).unwrap()).unwrap();
    let learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--config",
            path.to_str().unwrap(),
        ],
        "warn",
    );
    let _worker = Proc::start(&worker_args(&learner.addr, run, "1"), "warn");
    rt().block_on(async {
        let mut c = learner_client(&learner.addr).await;
        wait_status(&mut c, run, WAIT, "the worker trains", |s| s.updates > 0).await;
        let rate = |c: &mut LearnerClient<Channel>| {
            let mut c = c.clone();
            async move {
                // 3 s: updates arrive a rollout at a time, so 1 s windows are +-20% noise.
                let a = status(&mut c, run).await.updates;
                let t0 = Instant::now();
                tokio::time::sleep(Duration::from_millis(3000)).await;
                (status(&mut c, run).await.updates - a) as f64 / t0.elapsed().as_secs_f64()
            }
        };
        let before = rate(&mut c).await;
        // 200 streams that never send a batch.
        let mut idle = Vec::new();
        for _ in 0..200 {
            let s = c
                .stream_transitions(tokio_stream::pending::<v1::TransitionBatch>())
                .await
                .unwrap()
                .into_inner();
            idle.push(s);
        }
        let mut during = rate(&mut c).await;
        if during < 0.5 * before {
            // Other tests share these two cores: a transient slowdown passes, a cost of the
            // idle streams would not.
            during = during.max(rate(&mut c).await);
        }
        let st = status(&mut c, run).await;
        eprintln!("PPO updates/s: {before:.0} alone, {during:.0} with 200 idle streams; {st:?}");
        assert_eq!(
            st.connected_workers, 1,
            "idle streams are not workers: {st:?}"
        );
        assert!(during >= 0.5 * before, "{before} -> {during}");
        // 201 streams are open (the worker's and 200 idle ones): one more fits, then the
        // limit refuses.
        let last_that_fits = c
            .stream_transitions(tokio_stream::pending::<v1::TransitionBatch>())
            .await
            .unwrap();
        let over_the_cap = c
            .stream_transitions(tokio_stream::pending::<v1::TransitionBatch>())
            .await;
        let code = match over_the_cap {
            Err(e) => e.code(),
            Ok(r) => match r.into_inner().message().await {
                Err(e) => e.code(),
                Ok(m) => panic!("a stream beyond the cap was served: {m:?}"),
            },
        };
        assert_eq!(code, tonic::Code::ResourceExhausted);
        drop(last_that_fits);
        // After the idle limit each idle stream is closed with a reason.
        let t0 = Instant::now();
        for s in &mut idle {
            let e = s.message().await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
            assert!(e.message().contains("no batch for 10000 ms"), "{e:?}");
        }
        eprintln!(
            "idle streams closed after {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        // The worker's stream, which sends, is still there.
        let st = status(&mut c, run).await;
        assert_eq!(st.connected_workers, 1, "{st:?}");
    });
}

/// A size-limited tmpfs mounted for a test, unmounted when dropped.
struct SmallDisk {
    path: std::path::PathBuf,
}

impl SmallDisk {
    /// `None` (with the reason printed) where the test cannot mount one (not root, no tmpfs).
    fn mount(dir: &std::path::Path, size: &str) -> Option<SmallDisk> {
        let path = dir.join("disk");
        std::fs::create_dir_all(&path).unwrap();
        let o = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&path)
            .output();
        match o {
            Ok(o) if o.status.success() => Some(SmallDisk { path }),
            Ok(o) => {
                eprintln!(
                    "SKIPPED: cannot mount a {size} tmpfs (needs root): {}",
                    String::from_utf8_lossy(&o.stderr).trim()
                );
                None
            }
            Err(e) => {
                eprintln!("SKIPPED: no mount command: {e}");
                None
            }
        }
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg(&self.path)
            .status();
    }
}

#[test]
fn a_full_disk_makes_the_league_unavailable_not_broken_and_it_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let Some(disk) = SmallDisk::mount(dir.path(), "2m") else {
        return;
    };
    // Ballast that the test deletes to free the disk again.
    let ballast = disk.path.join("ballast");
    std::fs::write(&ballast, vec![7u8; 700 << 10]).unwrap();
    // Keep every snapshot, so that publishing them fills the disk.
    let lcfg = dir.path().join("league.toml");
    std::fs::write(&lcfg, "[retention]\nsnapshots_last = 100000\n").unwrap();
    let mut league = Proc::start(
        &[
            "league",
            "--addr",
            "127.0.0.1:0",
            "--config",
            lcfg.to_str().unwrap(),
            "--db",
            disk.path.join("league.db").to_str().unwrap(),
        ],
        "warn",
    );
    let run = "full";
    rt().block_on(async {
        let net = spac_rpc::NetConfig::default();
        let mut c = spac_proto::v1::league_client::LeagueClient::new(
            spac_rpc::connect_with_backoff(&league.addr, &net, WAIT)
                .await
                .unwrap(),
        );
        c.register_run(v1::RegisterRunRequest {
            run_id: run.into(),
            game: "push".into(),
            algo: "spac-ddpg".into(),
            rule: Some(v1::ReplacementRule {
                window: 10,
                margin: 1.0,
                enabled: true,
                min_workers: 1,
            }),
            ..Default::default()
        })
        .await
        .unwrap();
        let spec = spac_env::GameKind::Push.spec();
        let trainer = spac_model::new_trainer(
            spac_model::Algo::SpacDdpg,
            &spec,
            &spac_model::AlgoConfig::default(),
            0,
        )
        .unwrap();
        let publish = |v: u64| {
            let snap = trainer
                .snapshot(spac_core::Side::Zero, spac_core::PolicyVersion(v))
                .unwrap();
            v1::PublishPolicyRequest {
                snapshot: Some(
                    spac_proto::snapshot_to_wire(run, spac_core::Side::Zero, &snap, v, v).unwrap(),
                ),
            }
        };
        // Fill the disk.
        let mut v = 0;
        let failure = loop {
            v += 1;
            assert!(v < 5_000, "the disk never filled");
            match c.publish_policy(publish(v)).await {
                Ok(_) => {}
                Err(e) => break e,
            }
        };
        eprintln!(
            "disk full after {v} snapshots: {:?} {}",
            failure.code(),
            failure.message()
        );
        assert_eq!(failure.code(), tonic::Code::Unavailable, "{failure:?}");
        assert!(failure.message().contains("disk full"), "{failure:?}");
        assert_eq!(
            crate::util::health(&league.addr, "spac.v1.League").await,
            2,
            "NOT_SERVING while it cannot write"
        );
        // Reads still work.
        c.standings(v1::StandingsRequest {
            run_id: run.into(),
            ..Default::default()
        })
        .await
        .unwrap();
        // Space again: the next write succeeds and health comes back.
        std::fs::remove_file(&ballast).unwrap();
        let t0 = Instant::now();
        let mut retried = 0;
        loop {
            match c.publish_policy(publish(v)).await {
                Ok(_) => break,
                Err(e) => {
                    assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
                    assert!(t0.elapsed() < WAIT, "no recovery: {e:?}");
                    retried += 1;
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }
        assert_eq!(crate::util::health(&league.addr, "spac.v1.League").await, 1);
        eprintln!(
            "recovered {:.2} s after the disk freed ({retried} retries)",
            t0.elapsed().as_secs_f64()
        );
        // Nothing acknowledged was lost.
        let p = c
            .get_policy(v1::GetPolicyRequest {
                run_id: run.into(),
                which: Some(v1::get_policy_request::Which::Version(1)),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(p.version, 1);
    });
    league.kill9();
}

#[test]
fn a_learner_whose_checkpoints_fail_keeps_training_says_so_and_backs_off() {
    let dir = tempfile::tempdir().unwrap();
    let Some(disk) = SmallDisk::mount(dir.path(), "64k") else {
        return;
    };
    let run = "ckfull";
    let cfg = spac_learner::LearnerConfig {
        run_id: run.into(),
        game: "push".into(),
        checkpoint_dir: Some(disk.path.join("ckpt")),
        checkpoint_every: 20,
        ..Default::default()
    };
    let path = dir.path().join("learner.toml");
    std::fs::write(&path, toml::to_string(&cfg).unwrap()).unwrap();
    let mut learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--config",
            path.to_str().unwrap(),
        ],
        "error",
    );
    let mut worker = Proc::start(&worker_args(&learner.addr, run, "1"), "warn");
    rt().block_on(async {
        let mut c = learner_client(&learner.addr).await;
        let st = wait_status(&mut c, run, WAIT, "a failed checkpoint", |s| {
            s.checkpoint_failures > 0
        })
        .await;
        eprintln!("checkpoint error: {}", st.checkpoint_error);
        assert!(!st.checkpoint_error.is_empty(), "{st:?}");
        // Training goes on, and a failure is retried every checkpoint_every updates (per side),
        // not on every update.
        let later = wait_status(&mut c, run, WAIT, "more updates", |s| {
            s.updates >= st.updates + 400
        })
        .await;
        let per_side = (later.updates - st.updates) / 2;
        let attempts = later.checkpoint_failures - st.checkpoint_failures;
        eprintln!("{attempts} failed attempts over {per_side} updates per side");
        assert!(
            attempts <= per_side / 20 + 1,
            "{attempts} attempts in {per_side} updates"
        );
        assert!(later.critic_loss.is_finite());
    });
    worker.kill9();
    learner.kill9();
}

/// Issue 14 item 2 against real processes: a client holding the worker token cannot get
/// results recorded for versions the learner never handed out, outside the game's bounds, or
/// force a replacement with lies within them while other workers are active; the real workers'
/// results keep being recorded and the refusals are counted per worker.
#[test]
fn reports_must_be_plausible_and_one_liar_cannot_force_a_replacement() {
    let dir = tempfile::tempdir().unwrap();
    let run = "liar";
    let league = crate::faults::league_proc(&dir.path().join("league.db"), "127.0.0.1:0");
    // A margin honest push play does not reach over a window (a side's return is
    // 25 x (d_other - 2 d_own): even an agent that flies off at full speed makes margins of
    // a few hundred): any replacement would be the liar's doing.
    let mut cfg = spac_learner::LearnerConfig {
        run_id: run.into(),
        game: "push".into(),
        league: Some(league.addr.clone()),
        ..Default::default()
    };
    cfg.replacement.margin = 600.0;
    let lcfg = crate::faults::write_learner_config(dir.path(), &cfg);
    let learner = Proc::start(
        &[
            "learner",
            "--addr",
            "127.0.0.1:0",
            "--config",
            lcfg.to_str().unwrap(),
        ],
        "warn",
    );
    let mut workers = Vec::new();
    for id in ["7", "8"] {
        let mut args = worker_args(&learner.addr, run, id);
        args.extend(["--league", league.addr.as_str()]);
        workers.push(Proc::start(&args, "warn"));
    }
    rt().block_on(async {
        let mut c = crate::faults::league_client(&league.addr).await;
        let standings = |c: &mut spac_proto::v1::league_client::LeagueClient<Channel>| {
            let mut c = c.clone();
            async move {
                c.standings(v1::StandingsRequest {
                    run_id: run.into(),
                    ..Default::default()
                })
                .await
                .unwrap()
                .into_inner()
            }
        };
        let t0 = Instant::now();
        let before = loop {
            let st = c
                .standings(v1::StandingsRequest {
                    run_id: run.into(),
                    ..Default::default()
                })
                .await;
            match st {
                Ok(st) if st.get_ref().episodes >= 40 => break st.into_inner(),
                // Not registered yet, or too few results.
                Ok(_) => {}
                Err(e) => assert_eq!(e.code(), tonic::Code::NotFound, "{e:?}"),
            }
            assert!(t0.elapsed() < WAIT, "the workers' results are recorded");
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let mut lc = crate::faults::learner_client(&learner.addr).await;
        let real = status(&mut lc, run).await.policy_versions;
        let lie = |id: u64, returns: [f64; 2], versions: [u64; 2]| v1::ReportResultRequest {
            run_id: run.into(),
            worker_id: "liar".into(),
            report_id: id,
            returns: returns.to_vec(),
            versions: versions.to_vec(),
            length: 25,
            events: None,
            opponent: None,
        };
        let mut refused = 0;
        // Versions nobody published: a far one, the largest, and the real ones' sides swapped.
        for (id, v) in [
            (1, [1_000_000, 1_000_001]),
            (2, [i64::MAX as u64, real[1]]),
            (3, [real[1], real[0]]),
        ] {
            let e = c.report_result(lie(id, [1.0, 0.0], v)).await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{v:?}: {e:?}");
            refused += 1;
        }
        // Outside push's bounds.
        let e = c
            .report_result(lie(4, [1e9, -1e9], [real[0], real[1]]))
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        refused += 1;
        // Lies within the bounds, 300 of them: side 0 wins by over 1,100 every time. Without
        // the guard one of them would replace (the window's mean margin would be far above
        // 600).
        let [lo, hi] = spac_env::GameKind::Push.spec().return_bounds;
        let (r0, r1) = (f64::from(hi) * 0.9, f64::from(lo) * 0.9);
        assert!(r0 - r1 > 1_100.0);
        let mut forced = 0;
        for id in 100..400 {
            let r = c.report_result(lie(id, [r0, r1], [real[0], real[1]])).await;
            match r {
                Ok(r) => forced += usize::from(r.into_inner().replacement.is_some()),
                // The learner published newer versions meanwhile: fine, still not recorded.
                Err(e) => {
                    assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
                    refused += 1;
                }
            }
        }
        let after = standings(&mut c).await;
        eprintln!(
            "episodes {} -> {}, replacements {} -> {}, refused {} (liar: {:?})",
            before.episodes,
            after.episodes,
            before.total_replacements,
            after.total_replacements,
            after.refused_reports,
            after
                .refused_by_worker
                .iter()
                .find(|r| r.worker_id == "liar")
        );
        assert_eq!(forced, 0, "a lying worker forced a replacement");
        let liar = after
            .refused_by_worker
            .iter()
            .find(|r| r.worker_id == "liar")
            .expect("the liar's refusals are listed");
        assert_eq!(liar.count, refused);
        // The real workers' results are still recorded.
        let t1 = Instant::now();
        loop {
            let st = standings(&mut c).await;
            if st.episodes >= after.episodes + 20 {
                break;
            }
            assert!(t1.elapsed() < WAIT, "real results after the attack: {st:?}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    drop(workers);
}
