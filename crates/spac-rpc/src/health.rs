//! `grpc.health.v1.Health` beyond the main port: [`HealthServer`] (health alone on its own
//! plaintext port), and setting and withdrawing the statuses it answers ([`set_status`],
//! [`stop_serving`]).

use std::net::SocketAddr;
use std::time::Duration;

use tonic::transport::Server;
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use crate::config::NetConfig;
use crate::error::RpcError;
use crate::listen::{bind_port, incoming, write_addr_file};

/// `grpc.health.v1.Health` alone on its own port, plaintext and without a token: what
/// [`serve`] runs on `cfg.health_addr`, and what a role without a gRPC server of its own (the
/// rollout worker) runs for Kubernetes' probes.
///
/// [`serve`]: crate::serve
#[derive(Debug)]
pub struct HealthServer {
    addr: SocketAddr,
    grace: Duration,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
}

impl HealthServer {
    /// Binds `addr` and answers with the statuses `reporter` sets.
    pub async fn start(
        addr: SocketAddr,
        cfg: &NetConfig,
        reporter: &HealthReporter,
    ) -> Result<HealthServer, RpcError> {
        let (l, bound) = bind_port("health", addr).await?;
        tracing::info!(addr = %bound, "health on its own port");
        if let Some(f) = &cfg.health_addr_file {
            write_addr_file(f, bound).map_err(|source| RpcError::AddrFile {
                path: f.clone(),
                source,
            })?;
        }
        let svc = tonic_health::pb::health_server::HealthServer::new(
            tonic_health::server::HealthService::from_health_reporter(reporter.clone()),
        );
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(
            Server::builder()
                .add_service(svc)
                .serve_with_incoming_shutdown(incoming(l, cfg), async {
                    let _ = stopped.await;
                }),
        );
        Ok(HealthServer {
            addr: bound,
            grace: cfg.shutdown_grace(),
            stop,
            task,
        })
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops serving and waits until it has.
    /// Stops serving and waits until it has, or at most the shutdown grace period: a client's
    /// health `Watch` never ends by itself, and is then cut.
    pub async fn stop(self) {
        let _ = self.stop.send(());
        let mut task = self.task;
        match tokio::time::timeout(self.grace, &mut task).await {
            Ok(Ok(Err(e))) => tracing::warn!(error = %e, "the health server failed"),
            Ok(Err(e)) => tracing::warn!(error = %e, "the health server panicked"),
            Ok(Ok(Ok(()))) => {}
            Err(_) => {
                tracing::warn!(grace = ?self.grace, "health streams still open; closing them");
                task.abort();
            }
        }
    }
}

/// A health reporter (and the statuses it sets) for [`HealthServer`], without a router.
pub fn health_reporter() -> HealthReporter {
    tonic_health::server::health_reporter().0
}

/// Marks `service` (a fully qualified name such as `spac.v1.League`) and the server as a whole
/// (`""`) with `status`.
pub async fn set_status(reporter: &HealthReporter, service: &str, status: ServingStatus) {
    reporter.set_service_status(service, status).await;
    reporter.set_service_status("", status).await;
}

/// How long [`stop_serving`] leaves `NOT_SERVING` up before ending the health streams.
pub const HEALTH_NOTICE: Duration = Duration::from_millis(250);

/// Marks `service` and the server `NOT_SERVING`, waits [`HEALTH_NOTICE`] for open health
/// `Watch` streams to pass that on, then removes both statuses, which ends those streams: they
/// never end by themselves, and graceful shutdown would otherwise wait the whole grace period
/// for them. From then on a `Check` answers `NOT_FOUND` (a failed probe, like `NOT_SERVING`).
pub async fn stop_serving(reporter: &HealthReporter, service: &str) {
    set_status(reporter, service, ServingStatus::NotServing).await;
    tokio::time::sleep(HEALTH_NOTICE).await;
    let mut r = reporter.clone();
    r.clear_service_status(service).await;
    r.clear_service_status("").await;
}
