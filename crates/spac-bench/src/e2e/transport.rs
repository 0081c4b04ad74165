//! `spac bench transport`: transitions per second through one `StreamTransitions` stream over
//! loopback TCP, with spac-rpc's windows and nodelay on both ends.
//!
//! The server is a stand-in learner that only decodes each batch with
//! [`Transitions::decode`] (the full validation the learner applies: shape, every column's
//! length, every value finite, done flags) and acknowledges it, discarding the data, so no
//! training time is counted. The client streams pre-encoded push batches (random but plausible
//! values) and keeps a window of unacknowledged batches in flight, as a worker does with
//! `max_unacked`.

use std::pin::Pin;
use std::time::{Duration, Instant};

use anyhow::Context;
use prost::Message;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use spac_core::Transitions;
use spac_env::GameKind;
use spac_proto::v1::learner_client::LearnerClient;
use spac_proto::v1::learner_server::{Learner, LearnerServer};
use spac_proto::v1::{self, BatchAck, TransitionBatch};
use spac_rpc::NetConfig;
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tonic::codegen::tokio_stream::Stream;
use tonic::codegen::tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

/// Environments per step in the generated batches (a worker's default).
const ENVS: usize = 8;

/// Batches acknowledged before the clock starts.
const WARMUP_BATCHES: u64 = 32;

/// One `bench transport` line.
#[derive(Debug, Clone, PartialEq)]
pub struct TransportFigures {
    /// Transitions (steps x envs) per batch.
    pub rows_per_batch: usize,
    /// Encoded size of one batch, bytes.
    pub batch_bytes: usize,
    /// Batches acknowledged in the timed window.
    pub batches: u64,
    /// Length of the timed window, seconds.
    pub secs: f64,
    /// Unacknowledged batches allowed in flight.
    pub window: usize,
}

impl TransportFigures {
    /// Transitions per second.
    pub fn transitions_per_s(&self) -> f64 {
        (self.batches * self.rows_per_batch as u64) as f64 / self.secs.max(1e-9)
    }

    /// Megabytes (10^6) of encoded batches per second.
    pub fn mb_per_s(&self) -> f64 {
        (self.batches * self.batch_bytes as u64) as f64 / self.secs.max(1e-9) / 1e6
    }

    /// The machine-readable line
    /// `bench transport rows_per_batch=<R> transitions_per_s=<N> mb_per_s=<M> ...`.
    pub fn line(&self) -> String {
        format!(
            "bench transport rows_per_batch={} transitions_per_s={:.0} mb_per_s={:.1} batch_bytes={} batches={} window={} secs={:.3}",
            self.rows_per_batch,
            self.transitions_per_s(),
            self.mb_per_s(),
            self.batch_bytes,
            self.batches,
            self.window,
            self.secs
        )
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

/// A learner that decodes, validates and acknowledges batches and does nothing else.
#[derive(Debug, Clone, Copy, Default)]
struct Sink;

#[tonic::async_trait]
impl Learner for Sink {
    type StreamTransitionsStream = BoxStream<BatchAck>;
    type WatchPoliciesStream = BoxStream<v1::PolicySnapshot>;

    async fn stream_transitions(
        &self,
        req: Request<Streaming<TransitionBatch>>,
    ) -> Result<Response<Self::StreamTransitionsStream>, Status> {
        let mut inbound = req.into_inner();
        let (tx, rx) = mpsc::channel(64);
        tokio::spawn(async move {
            while let Ok(Some(m)) = inbound.message().await {
                let ack = match Transitions::try_from(&m) {
                    Ok(t) => BatchAck {
                        sequence: t.sequence,
                        accepted: true,
                        ..BatchAck::default()
                    },
                    Err(e) => BatchAck {
                        sequence: m.sequence,
                        accepted: false,
                        code: tonic::Code::InvalidArgument as i32,
                        message: e.to_string(),
                        ..BatchAck::default()
                    },
                };
                if tx.send(Ok(ack)).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn push_transitions(
        &self,
        _req: Request<TransitionBatch>,
    ) -> Result<Response<BatchAck>, Status> {
        Err(Status::unimplemented("transport bench: streams only"))
    }

    async fn watch_policies(
        &self,
        _req: Request<v1::WatchPoliciesRequest>,
    ) -> Result<Response<Self::WatchPoliciesStream>, Status> {
        Err(Status::unimplemented("transport bench: streams only"))
    }

    async fn get_policy(
        &self,
        _req: Request<v1::LearnerPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        Err(Status::unimplemented("transport bench: streams only"))
    }

    async fn status(
        &self,
        _req: Request<v1::LearnerStatusRequest>,
    ) -> Result<Response<v1::LearnerStatus>, Status> {
        Err(Status::unimplemented("transport bench: streams only"))
    }
}

/// A push batch of `rows` transitions (`ENVS` environments per step when `rows` allows it)
/// with plausible values: observations and actions in [-1, 1], small rewards, some truncations.
pub fn push_batch(rows: usize, seed: u64) -> anyhow::Result<TransitionBatch> {
    anyhow::ensure!(rows > 0, "a batch needs at least one transition");
    let spec = GameKind::Push.spec();
    let (steps, envs) = if rows.is_multiple_of(ENVS) {
        (rows / ENVS, ENVS)
    } else {
        (1, rows)
    };
    let shape = spac_model::batch_shape(&spec, steps, envs);
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut col =
        |n: usize, r: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-r..=r)).collect() };
    let t = Transitions {
        run_id: "bench-transport".into(),
        worker_id: "bench-transport-0".into(),
        sequence: 1,
        session: "bench-transport-session-0".into(),
        policy_versions: [1, 2],
        shape,
        obs: col(shape.obs_len(), 1.0),
        extra: col(shape.extra_len(), 1.0),
        actions: col(shape.action_len(), 1.0),
        rewards: col(shape.player_len(), 0.1),
        next_obs: col(shape.obs_len(), 1.0),
        next_extra: col(shape.extra_len(), 1.0),
        terminated: vec![false; rows],
        truncated: (0..rows).map(|i| i % 25 == 24).collect(),
        log_probs: vec![],
        means: vec![],
        ..Transitions::default()
    };
    let m = spac_proto::v1::TransitionBatch::from(&t);
    Transitions::try_from(&m).context("the generated batch does not validate")?;
    Ok(m)
}

/// Streams `rows`-transition batches for about `time` (after a warm-up) with `window` in
/// flight, on a fresh server and connection.
pub async fn measure(
    rows: usize,
    time: Duration,
    window: usize,
) -> anyhow::Result<TransportFigures> {
    anyhow::ensure!(window >= 1, "the window must be at least 1");
    let net = NetConfig::default();
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = spac_rpc::server(&net)
        .add_service(
            LearnerServer::new(Sink)
                .max_decoding_message_size(net.max_message_bytes)
                .max_encoding_message_size(net.max_message_bytes),
        )
        .serve_with_incoming_shutdown(spac_rpc::incoming(listener, &net), async move {
            let _ = stop_rx.await;
        });
    let server = tokio::spawn(server);
    let result = client(&spac_rpc::url(addr), &net, rows, time, window).await;
    let _ = stop_tx.send(());
    server.await??;
    result
}

async fn client(
    addr: &str,
    net: &NetConfig,
    rows: usize,
    time: Duration,
    window: usize,
) -> anyhow::Result<TransportFigures> {
    let template = push_batch(rows, 7)?;
    let batch_bytes = template.encoded_len();
    let mut seq = 0u64;
    let mut next = || {
        seq += 1;
        let mut m = template.clone(); // columns are `Bytes`: a reference count, not a copy
        m.sequence = seq;
        m
    };
    let mut client = LearnerClient::new(spac_rpc::connect(addr, net).await?)
        .max_decoding_message_size(net.max_message_bytes)
        .max_encoding_message_size(net.max_message_bytes);
    let (tx, rx) = mpsc::channel(window);
    for _ in 0..window {
        tx.send(next()).await?;
    }
    let mut sent = window as u64;
    let mut acks = client
        .stream_transitions(ReceiverStream::new(rx))
        .await?
        .into_inner();
    let (mut acked, mut start) = (0u64, None::<(Instant, u64)>);
    let mut sending = true;
    while let Some(ack) = acks.message().await? {
        anyhow::ensure!(
            ack.accepted,
            "batch {} refused: {}",
            ack.sequence,
            ack.message
        );
        acked += 1;
        let now = Instant::now();
        if acked == WARMUP_BATCHES {
            start = Some((now, acked));
        }
        if sending && start.is_some_and(|(t0, _)| now.duration_since(t0) >= time) {
            sending = false;
        }
        if sending {
            tx.send(next()).await?;
            sent += 1;
        } else if acked == sent {
            break;
        }
    }
    drop(tx);
    let (t0, at) = start.context("the stream ended during the warm-up")?;
    anyhow::ensure!(
        acked == sent,
        "the stream ended with {} batches unacknowledged",
        sent - acked
    );
    Ok(TransportFigures {
        rows_per_batch: rows,
        batch_bytes,
        batches: acked - at,
        secs: t0.elapsed().as_secs_f64(),
        window,
    })
}

/// Runs [`measure`] for each batch size on a two-thread runtime and prints the lines.
pub fn transport_command(rows: &[usize], seconds: f64, window: usize) -> anyhow::Result<()> {
    anyhow::ensure!(
        seconds.is_finite() && seconds > 0.0,
        "--seconds must be a positive number"
    );
    anyhow::ensure!(!rows.is_empty(), "give at least one --batch-transitions");
    let rt = spac_rpc::runtime(2).context("cannot start the async runtime")?;
    for &r in rows {
        anyhow::ensure!(r > 0, "--batch-transitions must be at least 1");
        let f = rt.block_on(measure(r, Duration::from_secs_f64(seconds), window))?;
        println!("{}", f.line());
    }
    Ok(())
}
