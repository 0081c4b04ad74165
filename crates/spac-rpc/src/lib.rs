//! # spac-rpc: what every spac server and client shares
//!
//! Measured on this kind of machine: serving from a plain listener stream skips `TCP_NODELAY`
//! (Nagle cost ~8x throughput), and HTTP/2's default 64 KB windows are smaller than one
//! transition batch (+40-70% with larger ones). Every spac server therefore takes its listener
//! through [`incoming`] and its builder from [`server`]; every client connects with
//! [`connect`] (same windows, nodelay, keepalive, a connect deadline) and retries with
//! [`Backoff`] (exponential, jittered, capped).
//!
//! Each server also answers the standard gRPC health protocol and server reflection (v1 and
//! v1alpha, for grpcurl 1.8): [`standard_router`] registers those services.
//!
//! Security, all optional and off by default: bearer tokens ([`auth`]: a worker token and an
//! admin token, checked by a tower layer that knows which methods need the admin token), TLS
//! with rustls ([`tls`]), and the health service on a separate plaintext port without a token
//! ([`NetConfig::health_addr`], for Kubernetes' gRPC probes). [`connect`] sends the configured
//! token on every call and speaks TLS when a CA is configured.
//!
//! # Layout
//! - [`NetConfig`]: message-size, window, keepalive and timeout settings, auth and TLS (serde,
//!   `Default`);
//! - [`incoming`], [`server`], [`secure_server`]: the listener and server builders;
//! - [`standard_router`], [`serve`]: health and reflection services, serving with the health port;
//! - [`HealthServer`]: health alone on a port (the worker's probes);
//! - [`metrics`]: the Prometheus recorder, scrape hooks and the `/metrics` endpoint;
//! - [`auth`]: tokens, the server layer, the client interceptor; [`tls`]: certificates;
//! - [`connect`], [`Backoff`]: clients ([`Channel`]: a channel that sends the token);
//! - [`process`]: a process's tokio [`runtime`] and the command-line clients' [`client_net`].

pub mod auth;
pub mod metrics;
pub mod process;
pub mod tls;

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use rand::Rng;
use tokio::net::TcpListener;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::{Router, TcpIncoming};
use tonic::transport::{Endpoint, Server};
use tower_layer::{Identity, Stack};

pub use auth::{
    ADMIN_TOKEN_ENV, Access, AuthConfig, AuthLayer, BearerToken, Refusals, Tokens, WORKER_TOKEN_ENV,
};
pub use process::{client_net, runtime};
pub use tls::TlsConfig;
pub use tonic_health::ServingStatus;
pub use tonic_health::server::HealthReporter;

/// The channel spac's clients use: a tonic channel whose calls carry the configured bearer token.
pub type Channel = InterceptedService<tonic::transport::Channel, BearerToken>;
/// A server builder with the auth layer ([`secure_server`]).
pub type SecureServer = Server<Stack<AuthLayer, Identity>>;
/// A router of a [`SecureServer`].
pub type SecureRouter = Router<Stack<AuthLayer, Identity>>;

/// Network settings shared by servers and clients.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Largest message a server decodes or a client accepts, in bytes.
    pub max_message_bytes: usize,
    /// HTTP/2 stream window, bytes (the default 64 KB is smaller than one batch).
    pub stream_window: u32,
    /// HTTP/2 connection window, bytes.
    pub connection_window: u32,
    /// HTTP/2 keepalive ping interval, milliseconds (detects dead peers).
    pub keepalive_ms: u64,
    /// How long a keepalive ping may go unanswered, milliseconds.
    pub keepalive_timeout_ms: u64,
    /// Deadline for establishing a connection, milliseconds.
    pub connect_timeout_ms: u64,
    /// Deadline of each unary call, milliseconds.
    pub call_timeout_ms: u64,
    /// Concurrent requests served per connection (load is shed above it).
    pub concurrency_per_connection: usize,
    /// Servers: also answer `grpc.health.v1.Health` here, in plaintext and without a token
    /// (for Kubernetes' gRPC probes, which speak neither TLS nor tokens). `None`: only on the
    /// main port (where health needs no token either, but does need TLS if TLS is on).
    pub health_addr: Option<SocketAddr>,
    /// Write the bound health address here (`--health-addr-file`; command line only).
    #[serde(skip)]
    pub health_addr_file: Option<std::path::PathBuf>,
    /// Every role: serve Prometheus metrics over HTTP here (`GET /metrics`, plaintext, no token);
    /// `None`: no metrics endpoint. Set by `--metrics-addr` / `SPAC_METRICS_ADDR` too.
    pub metrics_addr: Option<SocketAddr>,
    /// Bearer tokens (off when none is configured).
    pub auth: AuthConfig,
    /// TLS (off when no file is configured).
    pub tls: TlsConfig,
    /// After shutdown begins, how long a server waits for open streams (a client's health
    /// `Watch`, a peer that stopped reading) before closing their connections, milliseconds.
    pub shutdown_grace_ms: u64,
}

impl Default for NetConfig {
    fn default() -> Self {
        NetConfig {
            max_message_bytes: 16 << 20,
            stream_window: 4 << 20,
            connection_window: 8 << 20,
            keepalive_ms: 10_000,
            keepalive_timeout_ms: 20_000,
            connect_timeout_ms: 2_000,
            call_timeout_ms: 10_000,
            concurrency_per_connection: 64,
            health_addr: None,
            health_addr_file: None,
            metrics_addr: None,
            auth: AuthConfig::default(),
            tls: TlsConfig::default(),
            shutdown_grace_ms: 5_000,
        }
    }
}

impl NetConfig {
    /// The unary call deadline.
    pub fn call_timeout(&self) -> Duration {
        Duration::from_millis(self.call_timeout_ms)
    }

    /// The shutdown grace period.
    pub fn shutdown_grace(&self) -> Duration {
        Duration::from_millis(self.shutdown_grace_ms)
    }
}

/// Accepted connections of `listener` with `TCP_NODELAY` and TCP keepalive set.
pub fn incoming(listener: TcpListener, cfg: &NetConfig) -> TcpIncoming {
    TcpIncoming::from(listener)
        .with_nodelay(Some(true))
        .with_keepalive(Some(Duration::from_millis(cfg.keepalive_ms)))
}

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
    tracing::info!(
        tls = tls.is_some(),
        worker_token = tokens.worker.is_some(),
        admin_token = tokens.admin.is_some(),
        "server security"
    );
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

/// Errors of the plumbing.
#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    /// The reflection descriptor set could not be loaded (a build problem).
    #[error("reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// A bad address.
    #[error("bad address `{addr}`: {why}")]
    Address {
        /// The address given.
        addr: String,
        /// What was wrong.
        why: String,
    },
    /// A token could not be read or is malformed.
    #[error("auth: {0}")]
    Auth(String),
    /// A TLS file could not be read or is malformed.
    #[error("tls: {0}")]
    Tls(String),
    /// A health or metrics port could not be bound.
    #[error("cannot listen on {addr} ({what}): {source}")]
    Bind {
        /// Which port ("health", "metrics").
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// A bound address could not be written to its file.
    #[error("cannot write {}: {source}", path.display())]
    AddrFile {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The metrics recorder could not be installed.
    #[error("metrics: {0}")]
    Metrics(String),
    /// Serving failed.
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// The connection failed.
    #[error("cannot connect to {addr}: {source}")]
    Connect {
        /// The address.
        addr: String,
        /// Why.
        source: tonic::transport::Error,
    },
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

/// `grpc.health.v1.Health` alone on its own port, plaintext and without a token: what
/// [`serve`] runs on `cfg.health_addr`, and what a role without a gRPC server of its own (the
/// rollout worker) runs for Kubernetes' probes.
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

/// Binds the `what` port (health, metrics) at `addr`: the listener and its bound address.
pub async fn bind_port(
    what: &'static str,
    addr: SocketAddr,
) -> Result<(TcpListener, SocketAddr), RpcError> {
    let bind_err = |source| RpcError::Bind { what, addr, source };
    let l = TcpListener::bind(addr).await.map_err(bind_err)?;
    let bound = l.local_addr().map_err(bind_err)?;
    Ok((l, bound))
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

/// Writes `addr` to `path` atomically (a temporary file renamed over it), so a reader polling
/// for the file never sees it half written.
pub fn write_addr_file(path: &std::path::Path, addr: SocketAddr) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, addr.to_string())?;
    std::fs::rename(&tmp, path)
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

/// `http://host:port` for a socket address.
pub fn url(addr: SocketAddr) -> String {
    format!("http://{addr}")
}

/// A channel to `addr` (`host:port` or `http://host:port`) with spac's windows, nodelay,
/// keepalive and connect deadline. Fails at once if the server is not reachable. Every call
/// carries the token of `cfg.auth` ([`Tokens::client_token`]: admin if configured, else worker);
/// with `cfg.tls.ca` set the connection is TLS (`https://`), verified against that CA.
pub async fn connect(addr: &str, cfg: &NetConfig) -> Result<Channel, RpcError> {
    let token = BearerToken::new(cfg.auth.tokens()?.client_token())?;
    let tls = cfg.tls.client()?;
    let rest = addr
        .strip_prefix("http://")
        .or_else(|| addr.strip_prefix("https://"))
        .unwrap_or(addr);
    let uri = match (&tls, addr.starts_with("https://")) {
        (Some(_), _) => format!("https://{rest}"),
        (None, true) => {
            return Err(RpcError::Address {
                addr: addr.to_string(),
                why: "https:// needs a CA (tls.ca)".into(),
            });
        }
        (None, false) => format!("http://{rest}"),
    };
    let mut ep = Endpoint::from_shared(uri.clone())
        .map_err(|e| RpcError::Address {
            addr: addr.to_string(),
            why: e.to_string(),
        })?
        .tcp_nodelay(true)
        .connect_timeout(Duration::from_millis(cfg.connect_timeout_ms))
        .initial_stream_window_size(cfg.stream_window)
        .initial_connection_window_size(cfg.connection_window)
        .http2_keep_alive_interval(Duration::from_millis(cfg.keepalive_ms))
        .keep_alive_timeout(Duration::from_millis(cfg.keepalive_timeout_ms))
        .keep_alive_while_idle(true);
    if let Some(tls) = tls {
        ep = ep
            .tls_config(tls)
            .map_err(|e| RpcError::Tls(format!("bad client TLS settings: {e}")))?;
    }
    let channel = ep
        .connect()
        .await
        .map_err(|source| RpcError::Connect { addr: uri, source })?;
    Ok(InterceptedService::new(channel, token))
}

/// Exponential backoff with full jitter: attempt `n` waits a random time in
/// `[base * 2^n / 2, base * 2^n]`, capped at `max`.
#[derive(Debug, Clone)]
pub struct Backoff {
    base: Duration,
    max: Duration,
    attempt: u32,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff::new(Duration::from_millis(50), Duration::from_secs(2))
    }
}

impl Backoff {
    /// Starting at `base`, never above `max`.
    pub fn new(base: Duration, max: Duration) -> Backoff {
        Backoff {
            base,
            max,
            attempt: 0,
        }
    }

    /// The next wait.
    pub fn next_delay(&mut self) -> Duration {
        let exp = self
            .base
            .saturating_mul(1u32 << self.attempt.min(16))
            .min(self.max);
        self.attempt = self.attempt.saturating_add(1);
        let lo = exp / 2;
        let jitter = rand::rng().random_range(0..=(exp - lo).as_micros() as u64);
        lo + Duration::from_micros(jitter)
    }

    /// Forgets past failures (after a success).
    pub fn reset(&mut self) {
        self.attempt = 0;
    }

    /// Sleeps for [`Backoff::next_delay`].
    pub async fn wait(&mut self) {
        tokio::time::sleep(self.next_delay()).await;
    }
}

/// Retries `connect` with backoff until it succeeds or `give_up_after` has passed.
pub async fn connect_with_backoff(
    addr: &str,
    cfg: &NetConfig,
    give_up_after: Duration,
) -> Result<Channel, RpcError> {
    let deadline = tokio::time::Instant::now() + give_up_after;
    let mut backoff = Backoff::default();
    loop {
        match connect(addr, cfg).await {
            Ok(c) => return Ok(c),
            // Bad token or TLS files do not get better by waiting.
            Err(e @ (RpcError::Auth(_) | RpcError::Tls(_) | RpcError::Address { .. })) => {
                return Err(e);
            }
            Err(e) if tokio::time::Instant::now() >= deadline => return Err(e),
            Err(e) => {
                tracing::debug!(%addr, error = %e, "connect failed; retrying");
                backoff.wait().await;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_grows_with_jitter_and_is_capped() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_secs(1));
        let d: Vec<_> = (0..8).map(|_| b.next_delay()).collect();
        assert!(d[0] >= Duration::from_millis(50) && d[0] <= Duration::from_millis(100));
        assert!(d[2] >= Duration::from_millis(200) && d[2] <= Duration::from_millis(400));
        assert!(d.iter().all(|x| *x <= Duration::from_secs(1)));
        assert!(d[7] >= Duration::from_millis(500));
        b.reset();
        assert!(b.next_delay() <= Duration::from_millis(100));
    }
}
