//! Listening sockets: accepted connections with spac's TCP options ([`incoming`]), the extra
//! ports (health, metrics: [`bind_port`]) and writing a bound address for others to read
//! ([`write_addr_file`]).

use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::TcpListener;
use tonic::transport::server::TcpIncoming;

use crate::config::NetConfig;
use crate::error::RpcError;

/// Accepted connections of `listener` with `TCP_NODELAY` and TCP keepalive set.
pub fn incoming(listener: TcpListener, cfg: &NetConfig) -> TcpIncoming {
    TcpIncoming::from(listener)
        .with_nodelay(Some(true))
        .with_keepalive(Some(Duration::from_millis(cfg.keepalive_ms)))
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

/// Writes `addr` to `path` atomically (a temporary file renamed over it), so a reader polling
/// for the file never sees it half written.
pub fn write_addr_file(path: &std::path::Path, addr: SocketAddr) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, addr.to_string())?;
    std::fs::rename(&tmp, path)
}
