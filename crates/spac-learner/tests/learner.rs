//! The learner served on 127.0.0.1:0 in-process and driven through its generated gRPC client.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use spac_core::ReplacementConfig;
use spac_core::Transitions;
use spac_env::GameKind;
use spac_learner::LearnerConfig;
use spac_model::Algo;
use spac_proto::v1;
use spac_proto::v1::league_client::LeagueClient;
use spac_proto::v1::learner_client::LearnerClient;
use spac_rpc::Channel;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio_stream::StreamExt;
use tonic::Code;

mod common;
use common::{batch, ddpg_cfg, start, status};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streamed_batches_train_and_publish_new_versions() {
    let mut l = start(ddpg_cfg()).await;
    let s = status(&mut l.client).await;
    assert_eq!((s.game.as_str(), s.algo.as_str()), ("push", "spac-ddpg"));
    assert_eq!(s.policy_versions, vec![1, 2]);
    let mut watch = l
        .client
        .watch_policies(v1::WatchPoliciesRequest {
            run_id: "t".into(),
            after_version: 0,
        })
        .await
        .unwrap()
        .into_inner();
    let first: Vec<u64> = vec![
        watch.next().await.unwrap().unwrap().version,
        watch.next().await.unwrap().unwrap().version,
    ];
    assert_eq!(first, vec![1, 2]);

    // 12 batches, the 6th one poisoned with a NaN: its ack says so, the others are taken.
    let mut out = Vec::new();
    for seq in 1..=12u64 {
        let mut b = batch(GameKind::Push, 4, 8, seq, [1, 2], false);
        if seq == 6 {
            b.obs[3] = f32::NAN;
        }
        out.push(spac_proto::v1::TransitionBatch::from(&b));
    }
    let acks: Vec<v1::BatchAck> = l
        .client
        .stream_transitions(tokio_stream::iter(out))
        .await
        .unwrap()
        .into_inner()
        .map(|a| a.unwrap())
        .collect()
        .await;
    assert_eq!(
        acks.iter().map(|a| a.sequence).collect::<Vec<_>>(),
        (1..=12).collect::<Vec<_>>()
    );
    for a in &acks {
        assert_eq!(a.accepted, a.sequence != 6, "{a:?}");
    }
    assert_eq!(acks[5].code, Code::InvalidArgument as i32);
    assert!(acks[5].message.contains("obs"), "{}", acks[5].message);
    let s = status(&mut l.client).await;
    assert_eq!(s.env_steps, 11 * 32);
    assert_eq!((s.batches_accepted, s.rejected_invalid), (11, 1));
    assert!(s.updates > 0, "{s:?}");
    assert!(s.critic_loss.is_finite() && s.critic_loss > 0.0);
    // New versions are pushed to watchers.
    let next = tokio::time::timeout(Duration::from_secs(10), watch.next())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert!(next.version > 2);
    let (_, snap) = spac_proto::snapshot_from_wire(&next).unwrap();
    assert_eq!(snap.game, "push");

    // A retried batch is acknowledged as a duplicate and not ingested twice.
    let dup = l
        .client
        .push_transitions(spac_proto::v1::TransitionBatch::from(&batch(
            GameKind::Push,
            4,
            8,
            12,
            [1, 2],
            false,
        )))
        .await
        .unwrap()
        .into_inner();
    assert!(dup.accepted && dup.duplicate);
    assert_eq!(status(&mut l.client).await.env_steps, 11 * 32);
    let report = l.stop().await;
    assert_eq!(report.batches, 11);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_batches_get_the_right_status_codes_and_are_counted() {
    let mut cfg = ddpg_cfg();
    cfg.net.max_message_bytes = 256 << 10;
    let mut l = start(cfg).await;
    let push = |b: Transitions| {
        let mut c = l.client.clone();
        async move {
            c.push_transitions(spac_proto::v1::TransitionBatch::from(&b))
                .await
        }
    };
    let mut seq = 0;
    let mut next = || {
        seq += 1;
        batch(GameKind::Push, 2, 4, seq, [1, 2], false)
    };
    let mut b = next();
    b.rewards[0] = f32::INFINITY;
    assert_eq!(push(b).await.unwrap_err().code(), Code::InvalidArgument);
    let mut b = next();
    b.rewards[0] = 1e9;
    let e = push(b).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("reward"), "{}", e.message());
    // Wrong shape: a tennis batch sent to a push learner.
    let mut t = batch(GameKind::Tennis, 2, 4, 99, [1, 2], false);
    t.worker_id = "w1".into();
    assert_eq!(push(t).await.unwrap_err().code(), Code::InvalidArgument);
    // Truncated column.
    let mut m = spac_proto::v1::TransitionBatch::from(&next());
    m.actions = m.actions.slice(0..8);
    assert_eq!(
        l.client
            .clone()
            .push_transitions(m)
            .await
            .unwrap_err()
            .code(),
        Code::InvalidArgument
    );
    // A version this learner never published.
    let mut b = next();
    b.policy_versions = [1, 77];
    assert_eq!(push(b).await.unwrap_err().code(), Code::FailedPrecondition);
    // Another run.
    let mut b = next();
    b.run_id = "other".into();
    assert_eq!(push(b).await.unwrap_err().code(), Code::NotFound);
    // Over the message size limit.
    let big = batch(GameKind::Push, 256, 16, 500, [1, 2], false);
    let e = push(big).await.unwrap_err();
    assert!(
        matches!(e.code(), Code::OutOfRange | Code::ResourceExhausted),
        "{e:?}"
    );
    // Still training afterwards.
    let ok = push(next()).await.unwrap().into_inner();
    assert!(ok.accepted && !ok.duplicate);
    let s = status(&mut l.client).await;
    // Malformed and misaddressed batches, and the oversized message (refused by tonic before
    // the handler, counted by the learner's wrapper service).
    assert_eq!(s.rejected_invalid, 6, "{s:?}");
    assert_eq!(s.rejected_stale, 1);
    assert_eq!(s.batches_accepted, 1);
    assert_eq!(s.env_steps, 8);
    l.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ppo_takes_whole_rollouts_of_recent_policies_only() {
    let mut cfg = LearnerConfig {
        run_id: "t".into(),
        game: "pong-coop".into(),
        algo: Algo::SpacPpo,
        max_version_lag: 1,
        ..LearnerConfig::default()
    };
    cfg.model.ppo.rollout = 8;
    cfg.model.ppo.minibatch = 16;
    let mut l = start(cfg).await;
    let s = status(&mut l.client).await;
    assert_eq!((s.segment_steps, s.stochastic), (8, true));
    let mut c = l.client.clone();
    let pc = l.client.clone();
    let push = |b: Transitions| {
        let mut c = pc.clone();
        async move {
            c.push_transitions(spac_proto::v1::TransitionBatch::from(&b))
                .await
        }
    };
    let game = GameKind::PongCoop;
    // Not a whole rollout; no log-probabilities.
    assert_eq!(
        push(batch(game, 5, 4, 1, [1, 2], true))
            .await
            .unwrap_err()
            .code(),
        Code::InvalidArgument
    );
    assert_eq!(
        push(batch(game, 8, 4, 2, [1, 2], false))
            .await
            .unwrap_err()
            .code(),
        Code::InvalidArgument
    );
    // Each whole rollout is an update and a publication: versions 1,2 -> 3,4 -> 5,6 -> 7,8.
    for seq in 3..=5 {
        let v = status(&mut c).await.policy_versions;
        push(batch(game, 8, 4, seq, [v[0], v[1]], true))
            .await
            .unwrap();
    }
    assert_eq!(status(&mut c).await.policy_versions, vec![7, 8]);
    // One publication behind is accepted, two are stale.
    push(batch(game, 8, 4, 6, [5, 6], true)).await.unwrap();
    let e = push(batch(game, 8, 4, 7, [5, 6], true)).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(e.message().contains("on-policy"), "{}", e.message());
    let s = status(&mut c).await;
    assert_eq!(
        (s.batches_accepted, s.rejected_stale, s.rejected_invalid),
        (4, 1, 2)
    );
    assert_eq!(s.env_steps, 4 * 32);
    l.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resumed_learner_continues_from_its_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = ddpg_cfg();
    cfg.checkpoint_dir = Some(dir.path().to_path_buf());
    let mut l = start(cfg.clone()).await;
    for seq in 1..=6 {
        l.client
            .push_transitions(spac_proto::v1::TransitionBatch::from(&batch(
                GameKind::Push,
                4,
                8,
                seq,
                [1, 2],
                false,
            )))
            .await
            .unwrap();
    }
    let before = status(&mut l.client).await;
    let mut hashes = Vec::new();
    for side in 0..2 {
        let p = l
            .client
            .get_policy(v1::LearnerPolicyRequest {
                run_id: "t".into(),
                side,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        hashes.push(p.content_hash);
    }
    l.stop().await;
    let ckpts = spac_learner::checkpoint::list(dir.path());
    assert_eq!(ckpts.len(), 1, "final checkpoint written");
    spac_learner::checkpoint::verify(&ckpts[0]).unwrap();

    // A torn newer checkpoint (no manifest) is skipped, not loaded.
    std::fs::create_dir(dir.path().join("ckpt-99999999999999-0000000000")).unwrap();
    cfg.resume = true;
    let mut r = start(cfg).await;
    let after = status(&mut r.client).await;
    assert_eq!(after.env_steps, before.env_steps);
    for (s, want) in hashes.iter().enumerate() {
        let got = r
            .client
            .get_policy(v1::LearnerPolicyRequest {
                run_id: "t".into(),
                side: s as i32,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            &got.content_hash, want,
            "side {s} weights survive the restart"
        );
    }
    let rep = r.stop().await;
    assert!(rep.resumed_from.unwrap().starts_with("ckpt-"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_league_replacement_copies_the_winner_into_the_loser() {
    let db = tempfile::tempdir().unwrap();
    let ll = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let league_addr = ll.local_addr().unwrap().to_string();
    let (ltx, lrx) = oneshot::channel::<()>();
    let league = tokio::spawn(spac_league::serve(
        ll,
        spac_league::LeagueConfig {
            db: db.path().join("league.db"),
            ..Default::default()
        },
        async {
            let _ = lrx.await;
        },
    ));
    let mut cfg = ddpg_cfg();
    cfg.league = Some(league_addr.clone());
    cfg.replacement = ReplacementConfig {
        window: 4,
        margin: 1.0,
        enabled: true,
        min_workers: 1,
    };
    let mut l = start(cfg).await;
    for seq in 1..=4 {
        l.client
            .push_transitions(spac_proto::v1::TransitionBatch::from(&batch(
                GameKind::Push,
                4,
                8,
                seq,
                [1, 2],
                false,
            )))
            .await
            .unwrap();
    }
    // Every batch trained (and published) before the league decides: nothing trains after the
    // replacement, so both sides must then hold exactly the same weights.
    let deadline = Instant::now() + Duration::from_secs(20);
    while status(&mut l.client).await.batches_accepted < 4 {
        assert!(Instant::now() < deadline, "batches never trained");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let board = |c: &LearnerClient<Channel>| {
        let c = c.clone();
        async move {
            let mut out = Vec::new();
            for side in 0..2 {
                out.push(
                    c.clone()
                        .get_policy(v1::LearnerPolicyRequest {
                            run_id: "t".into(),
                            side,
                            ..Default::default()
                        })
                        .await
                        .unwrap()
                        .into_inner(),
                );
            }
            out
        }
    };
    let b = board(&l.client).await;
    assert_ne!(b[0].content_hash, b[1].content_hash);
    let mut lc = LeagueClient::new(
        spac_rpc::connect(&league_addr, &Default::default())
            .await
            .unwrap(),
    );
    // Side 1 wins four episodes by 2: side 0 is replaced by side 1.
    for id in 1..=4 {
        lc.report_result(v1::ReportResultRequest {
            run_id: "t".into(),
            worker_id: "w".into(),
            report_id: id,
            returns: vec![-1.0, 1.0],
            versions: vec![b[0].version, b[1].version],
            length: 25,
            events: None,
            opponent: None,
        })
        .await
        .unwrap();
    }
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let s = status(&mut l.client).await;
        if s.replacements == 1 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "replacement never applied: {s:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let after = board(&l.client).await;
    // The winner may have trained since its last publication: the loser holds the winner's
    // current weights, published for both sides at once.
    assert_eq!(
        after[0].content_hash, after[1].content_hash,
        "loser holds the winner's weights"
    );
    assert_ne!(after[0].content_hash, b[0].content_hash);
    assert!(after[0].version > b[1].version && after[1].version > after[0].version);
    // The league receives every published snapshot (asynchronously).
    let deadline = Instant::now() + Duration::from_secs(20);
    let stored = loop {
        let r = lc
            .get_policy(v1::GetPolicyRequest {
                run_id: "t".into(),
                which: Some(v1::get_policy_request::Which::Version(after[0].version)),
            })
            .await;
        match r {
            Ok(s) => break s.into_inner(),
            Err(e) if e.code() == Code::NotFound && Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(20)).await
            }
            Err(e) => panic!("{e:?}"),
        }
    };
    assert_eq!(stored.content_hash, after[0].content_hash);
    l.stop().await;
    let _ = ltx.send(());
    league.await.unwrap().unwrap();
}
