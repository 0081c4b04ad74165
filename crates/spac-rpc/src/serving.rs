//! The server side: spac's server builders ([`server`], [`secure_server`] with TLS and the
//! auth layer), the standard health and reflection services ([`standard_router`]), and serving
//! with a bounded shutdown grace and the optional plaintext health port ([`serve`]).

use std::future::Future;
use std::time::Duration;

use tokio::net::TcpListener;
use tonic::transport::Server;
use tonic::transport::server::Router;
use tonic_health::server::HealthReporter;
use tower_layer::{Identity, Stack};

use crate::auth::{Access, AuthLayer};
use crate::config::NetConfig;
use crate::error::RpcError;
use crate::health::HealthServer;
use crate::listen::incoming;

/// A server builder with the auth layer ([`secure_server`]).
pub type SecureServer = Server<Stack<AuthLayer, Identity>>;
/// A router of a [`SecureServer`].
pub type SecureRouter = Router<Stack<AuthLayer, Identity>>;

/// A server builder with spac's windows, keepalive and per-connection concurrency limit.
pub fn server(cfg: &NetConfig) -> Server {
    Server::builder()
        .initial_stream_window_size(cfg.stream_window)
        .initial_connection_window_size(cfg.connection_window)
        .http2_keepalive_interval(Some(Duration::from_millis(cfg.keepalive_ms)))
        .http2_keepalive_timeout(Some(Duration::from_millis(cfg.keepalive_timeout_ms)))
        .concurrency_limit_per_connection(cfg.concurrency_per_connection)
        .load_shed(true)
}

/// [`server`] with TLS when `cfg.tls` has a certificate and the [`AuthLayer`] checking the
/// tokens of `cfg.auth` (read now) against `access`.
pub fn secure_server(cfg: &NetConfig, access: Access) -> Result<SecureServer, RpcError> {
    let tokens = cfg.auth.tokens()?;
    let mut builder = server(cfg);
    let tls = cfg.tls.server()?;
    if let Some(tls) = tls.clone() {
        builder = builder
            .tls_config(tls)
            .map_err(|e| RpcError::Tls(format!("bad server certificate or key: {e}")))?;
    }
    // Said once per server when something is on; a plain loopback server (every `spac train`
    // child, every in-process service of an experiment) says it at debug only.
    if tls.is_some() || tokens.enabled() {
        tracing::info!(
            tls = tls.is_some(),
            worker_token = tokens.worker.is_some(),
            admin_token = tokens.admin.is_some(),
            "server security"
        );
    } else {
        tracing::debug!(
            tls = false,
            worker_token = false,
            admin_token = false,
            "server security"
        );
    }
    if tokens.enabled() && tokens.admin.is_none() && !access.admin_methods.is_empty() {
        tracing::warn!("only a worker token is configured: nobody can make admin calls");
    }
    Ok(builder.layer(AuthLayer::new(tokens, access)))
}

/// Runs `serve(signal)` (a server with graceful shutdown on `signal`, which resolves when
/// `stop` does), but waits at most `grace` after that for the open connections to finish, then
/// drops them: a client's health `Watch` never ends by itself, nor does a stream whose peer
/// stopped reading, and either would otherwise keep the process alive.
pub async fn serve_with_grace<S, F, Fut>(
    serve: F,
    stop: S,
    grace: Duration,
) -> Result<(), tonic::transport::Error>
where
    S: std::future::Future<Output = ()> + Send + 'static,
    F: FnOnce(std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>) -> Fut,
    Fut: std::future::Future<Output = Result<(), tonic::transport::Error>>,
{
    let (stopped_tx, stopped_rx) = tokio::sync::oneshot::channel::<()>();
    let signal = Box::pin(async move {
        stop.await;
        let _ = stopped_tx.send(());
    });
    let serving = serve(signal);
    tokio::pin!(serving);
    let overdue = async move {
        if stopped_rx.await.is_err() {
            std::future::pending::<()>().await;
        }
        tokio::time::sleep(grace).await;
    };
    tokio::select! {
        r = &mut serving => r,
        () = overdue => {
            tracing::warn!(?grace, "connections still open after the grace period; closing them");
            Ok(())
        }
    }
}

/// A router with the standard services every spac server answers: `grpc.health.v1.Health` and
/// server reflection v1 and v1alpha (grpcurl 1.8 speaks only v1alpha) over spac's descriptor
/// set, listing `service` (e.g. `spac.v1.League`). Add the server's own service to it; the reporter sets what health checks answer.
pub fn standard_router(
    builder: &mut SecureServer,
    service: &str,
) -> Result<(HealthReporter, SecureRouter), RpcError> {
    let (reporter, health) = tonic_health::server::health_reporter();
    // Every spac service is in one descriptor set: list only what this server serves.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(spac_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .with_service_name(service)
            .with_service_name("grpc.health.v1.Health")
            .with_service_name("grpc.reflection.v1.ServerReflection")
            .with_service_name("grpc.reflection.v1alpha.ServerReflection")
    };
    let reflection_v1 = reflection().build_v1()?;
    let reflection_v1alpha = reflection().build_v1alpha()?;
    let router = builder
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha);
    Ok((reporter, router))
}

/// Serves `router` on `listener` until `signal` resolves and in-flight calls are done, and
/// meanwhile, if `cfg.health_addr` is set, the health statuses of `reporter` on that address
/// (plaintext, no token; it stops after the main server, so probes see `NOT_SERVING` while
/// draining).
pub async fn serve<F>(
    router: SecureRouter,
    listener: TcpListener,
    cfg: &NetConfig,
    reporter: &HealthReporter,
    signal: F,
) -> Result<(), RpcError>
where
    F: Future<Output = ()> + Send + 'static,
{
    let health = match cfg.health_addr {
        Some(addr) => Some(HealthServer::start(addr, cfg, reporter).await?),
        None => None,
    };
    let main = incoming(listener, cfg);
    let served = serve_with_grace(
        |stop| router.serve_with_incoming_shutdown(main, stop),
        signal,
        cfg.shutdown_grace(),
    )
    .await;
    if let Some(h) = health {
        h.stop().await;
    }
    Ok(served?)
}
