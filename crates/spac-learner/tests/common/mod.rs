//! Helpers shared by the learner's test binaries: a learner served on 127.0.0.1:0 with its
//! client, a small DDPG config and well-formed push batches.
#![allow(dead_code, clippy::unwrap_used)]

use std::time::{Duration, Instant};

use spac_core::{BatchShape, Transitions};
use spac_env::GameKind;
use spac_learner::{LearnerConfig, serve};
use spac_model::Algo;
use spac_proto::v1;
use spac_proto::v1::learner_client::LearnerClient;
use spac_rpc::Channel;
use tokio::net::TcpListener;
use tokio::sync::oneshot;

pub(crate) struct Running {
    pub(crate) client: LearnerClient<Channel>,
    pub(crate) stop: Option<oneshot::Sender<()>>,
    pub(crate) task:
        tokio::task::JoinHandle<Result<spac_learner::LearnerReport, spac_learner::LearnerError>>,
}

impl Running {
    pub(crate) async fn stop(mut self) -> spac_learner::LearnerReport {
        let _ = self.stop.take().unwrap().send(());
        self.task.await.unwrap().unwrap()
    }
}

pub(crate) async fn start(cfg: LearnerConfig) -> Running {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = oneshot::channel();
    let task = tokio::spawn(serve(listener, cfg, async {
        let _ = rx.await;
    }));
    let deadline = Instant::now() + Duration::from_secs(30);
    let client = loop {
        if let Ok(c) = spac_rpc::connect(&addr.to_string(), &spac_rpc::NetConfig::default()).await {
            break LearnerClient::new(c).max_decoding_message_size(64 << 20);
        }
        assert!(Instant::now() < deadline, "learner did not come up");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    Running {
        client,
        stop: Some(tx),
        task,
    }
}

pub(crate) fn ddpg_cfg() -> LearnerConfig {
    let mut cfg = LearnerConfig {
        run_id: "t".into(),
        game: "push".into(),
        algo: Algo::SpacDdpg,
        publish_every: 5,
        ..LearnerConfig::default()
    };
    cfg.model.ddpg.warmup_steps = 64;
    cfg.model.ddpg.batch_size = 16;
    cfg
}

/// A well-formed batch of `steps` x `envs` push transitions with plausible values.
pub(crate) fn batch(
    game: GameKind,
    steps: usize,
    envs: usize,
    seq: u64,
    versions: [u64; 2],
    stochastic: bool,
) -> Transitions {
    let spec = game.spec();
    let shape = BatchShape {
        steps,
        envs,
        players: spec.players,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        extra_dim: spec.extra_state_dim,
    };
    let col = |n: usize, k: u64| -> Vec<f32> {
        (0..n)
            .map(|i| (((i as u64 * 2654435761 + k * 97 + seq) % 2000) as f32 / 1000.0) - 1.0)
            .collect()
    };
    let mut truncated = vec![false; shape.rows()];
    truncated[shape.rows() - 1] = true;
    Transitions {
        run_id: "t".into(),
        worker_id: "w1".into(),
        sequence: seq,
        session: "session-of-w1-0001".into(),
        policy_versions: versions,
        shape,
        obs: col(shape.obs_len(), 1),
        extra: col(shape.extra_len(), 2),
        actions: col(shape.action_len(), 3),
        rewards: col(shape.player_len(), 4),
        next_obs: col(shape.obs_len(), 5),
        next_extra: col(shape.extra_len(), 6),
        terminated: vec![false; shape.rows()],
        truncated,
        log_probs: if stochastic {
            vec![-1.0; shape.player_len()]
        } else {
            vec![]
        },
        means: if stochastic {
            col(shape.action_len(), 7)
        } else {
            vec![]
        },
        ..Transitions::default()
    }
}

pub(crate) async fn status(c: &mut LearnerClient<Channel>) -> v1::LearnerStatus {
    c.status(v1::LearnerStatusRequest { run_id: "t".into() })
        .await
        .unwrap()
        .into_inner()
}
