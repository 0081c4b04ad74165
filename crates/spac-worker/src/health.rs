//! The worker's gRPC health on a port of its own (`net.health_addr`, for Kubernetes' probes):
//! the server-wide `""` is its liveness (`SERVING` while the process runs), [`WORKER_HEALTH`]
//! its readiness (`SERVING` while a transition stream to the learner is open, followed from
//! [`WorkerStats::is_connected`]).

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use spac_rpc::{HealthReporter, HealthServer, NetConfig, RpcError, ServingStatus};

use crate::WorkerStats;

/// The worker's readiness, as a health service name: `SERVING` while a transition stream to
/// the learner is open, `NOT_SERVING` otherwise. The server-wide `""` is its liveness:
/// `SERVING` while the process runs.
pub const WORKER_HEALTH: &str = "spac.worker";

/// How often the readiness follows the connection.
const FOLLOW_EVERY: Duration = Duration::from_millis(200);

/// A worker's health port while it runs: the server, and the task that keeps
/// [`WORKER_HEALTH`] in step with the connection.
#[derive(Debug)]
pub struct WorkerHealth {
    /// The statuses the server answers with.
    reporter: HealthReporter,
    /// The health server on its own port.
    server: HealthServer,
    /// The task following the connection.
    follow: tokio::task::JoinHandle<()>,
}

impl WorkerHealth {
    /// Serves health at `addr` (alive, not yet ready) and follows `stats`' connection.
    pub async fn start(
        addr: SocketAddr,
        net: &NetConfig,
        stats: Arc<WorkerStats>,
    ) -> Result<WorkerHealth, RpcError> {
        let reporter = spac_rpc::health_reporter();
        // "" (liveness): the process runs. WORKER_HEALTH (readiness): a transition stream to
        // the learner is open.
        reporter
            .set_service_status("", ServingStatus::Serving)
            .await;
        reporter
            .set_service_status(WORKER_HEALTH, ServingStatus::NotServing)
            .await;
        let server = HealthServer::start(addr, net, &reporter).await?;
        let follow = tokio::spawn(follow_connection(reporter.clone(), stats));
        Ok(WorkerHealth {
            reporter,
            server,
            follow,
        })
    }

    /// Marks the worker `NOT_SERVING` (open `Watch` streams hear it), then stops the server.
    pub async fn stop(self) {
        self.follow.abort();
        spac_rpc::stop_serving(&self.reporter, WORKER_HEALTH).await;
        self.server.stop().await;
    }
}

/// Keeps [`WORKER_HEALTH`] in step with the worker's connection (checked every 200 ms).
async fn follow_connection(reporter: HealthReporter, stats: Arc<WorkerStats>) {
    let mut last = None;
    loop {
        let now = stats.is_connected();
        if last != Some(now) {
            let status = if now {
                ServingStatus::Serving
            } else {
                ServingStatus::NotServing
            };
            reporter.set_service_status(WORKER_HEALTH, status).await;
            last = Some(now);
        }
        tokio::time::sleep(FOLLOW_EVERY).await;
    }
}
