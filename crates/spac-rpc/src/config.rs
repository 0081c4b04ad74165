//! [`NetConfig`]: the network settings every spac server and client reads (message sizes,
//! HTTP/2 windows, keepalive, deadlines, the health and metrics ports, auth and TLS).

use std::net::SocketAddr;
use std::time::Duration;

use crate::auth::AuthConfig;
use crate::tls::TlsConfig;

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
