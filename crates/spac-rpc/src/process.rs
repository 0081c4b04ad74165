//! What a spac process sets up around its servers and clients: its tokio runtime, and the
//! network settings of the command-line clients, read from the environment.

use std::path::PathBuf;

use crate::config::NetConfig;

/// A multi-threaded runtime with `threads` workers (CPU-heavy work has its own threads).
pub fn runtime(threads: usize) -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads.max(1))
        .enable_all()
        .build()
}

/// The network settings of the client commands (`spac league standings|watch|history|runs|
/// tournament`, `league://` policies): defaults, tokens from `SPAC_WORKER_TOKEN` /
/// `SPAC_ADMIN_TOKEN`, and TLS when `SPAC_TLS_CA` names a CA file (`SPAC_TLS_DOMAIN`: the name
/// the server certificate must carry, default the address's host).
pub fn client_net() -> NetConfig {
    let mut net = NetConfig::default();
    net.tls.ca = std::env::var_os("SPAC_TLS_CA")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from);
    net.tls.domain = std::env::var("SPAC_TLS_DOMAIN")
        .ok()
        .filter(|v| !v.is_empty());
    net
}
