//! The averaged actor over gRPC: `GetPolicy { averaged }` serves the moving average of a side's
//! actor at the publication's version where the learner keeps one, and is refused with the
//! setting to change where it does not.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use spac_env::GameKind;
use spac_proto::v1;
use tonic::Code;

mod common;
use common::{batch, ddpg_cfg, start, status};

fn request(side: i32, averaged: bool) -> v1::LearnerPolicyRequest {
    v1::LearnerPolicyRequest {
        run_id: "t".into(),
        side,
        averaged,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_averaged_policy_is_served_where_the_learner_keeps_one() {
    // Without averaging: refused, naming the setting; the training actor is still served.
    let mut plain = start(ddpg_cfg()).await;
    let err = plain.client.get_policy(request(0, true)).await.unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition);
    assert!(err.message().contains("average_actor_env_steps"), "{err:?}");
    plain.client.get_policy(request(0, false)).await.unwrap();
    plain.stop().await;

    let mut cfg = ddpg_cfg();
    cfg.model.ddpg.average_actor_env_steps = 400;
    let mut l = start(cfg).await;
    for seq in 1..=8 {
        l.client
            .push_transitions(v1::TransitionBatch::from(&batch(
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
    // (8 x 32 - 64 warm-up) env steps at 0.25: 48 updates a side, a publication every 5.
    let deadline = Instant::now() + Duration::from_secs(30);
    while status(&mut l.client).await.updates < 40 {
        assert!(Instant::now() < deadline, "the learner did not train");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    for side in 0..2 {
        let trained = l
            .client
            .get_policy(request(side, false))
            .await
            .unwrap()
            .into_inner();
        let avg = l
            .client
            .get_policy(request(side, true))
            .await
            .unwrap()
            .into_inner();
        // Taken at the same publication, with its version; other weights (the mean of the
        // iterates so far, not the last one).
        assert_eq!(avg.version, trained.version, "side {side}");
        assert_eq!(avg.side, trained.side);
        assert!(trained.version > 2, "no publication since the first");
        assert_ne!(avg.content_hash, trained.content_hash, "side {side}");
    }
    l.stop().await;
}
