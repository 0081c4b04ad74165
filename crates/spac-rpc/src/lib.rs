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
//! - `config`: [`NetConfig`], message-size, window, keepalive and timeout settings, auth and TLS
//!   (serde, `Default`);
//! - `listen`: [`incoming`] (accepted connections with nodelay and keepalive), [`bind_port`],
//!   [`write_addr_file`];
//! - `serving`: the server builders [`server`] and [`secure_server`], [`standard_router`]
//!   (health and reflection services), [`serve`] (with the health port) and
//!   [`serve_with_grace`];
//! - `health`: [`HealthServer`] (health alone on a port, the worker's probes), [`set_status`],
//!   [`stop_serving`];
//! - `client`: [`connect`], [`Backoff`], [`connect_with_backoff`] ([`Channel`]: a channel that
//!   sends the token);
//! - `error`: [`RpcError`];
//! - [`metrics`]: the Prometheus recorder, scrape hooks and the `/metrics` endpoint;
//! - [`auth`]: tokens, the server layer, the client interceptor; [`tls`]: certificates;
//! - [`process`]: a process's tokio [`runtime`] and the command-line clients' [`client_net`].
//!
//! Dependencies run one way, from the server side down: `serving` → `health` → `listen` →
//! `config` → [`auth`], [`tls`] → `error`; `client` uses `config` and [`auth`], [`metrics`] uses
//! `listen`. The private modules' items are re-exported here: every path is `spac_rpc::<item>`.

pub mod auth;
mod client;
mod config;
mod error;
mod health;
mod listen;
pub mod metrics;
pub mod process;
mod serving;
pub mod tls;

pub use auth::{
    ADMIN_TOKEN_ENV, Access, AuthConfig, AuthLayer, BearerToken, Refusals, Tokens, WORKER_TOKEN_ENV,
};
pub use client::{Backoff, Channel, connect, connect_with_backoff, url};
pub use config::NetConfig;
pub use error::RpcError;
pub use health::{HEALTH_NOTICE, HealthServer, health_reporter, set_status, stop_serving};
pub use listen::{bind_port, incoming, write_addr_file};
pub use process::{client_net, runtime};
pub use serving::{
    SecureRouter, SecureServer, secure_server, serve, serve_with_grace, server, standard_router,
};
pub use tls::TlsConfig;
pub use tonic_health::ServingStatus;
pub use tonic_health::server::HealthReporter;
