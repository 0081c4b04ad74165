//! The client side: [`connect`] (spac's windows, nodelay, keepalive, a connect deadline, the
//! bearer token, TLS when a CA is configured) and retrying it with [`Backoff`].

use std::net::SocketAddr;
use std::time::Duration;

use rand::Rng;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Endpoint;

use crate::auth::BearerToken;
use crate::config::NetConfig;
use crate::error::RpcError;

/// The channel spac's clients use: a tonic channel whose calls carry the configured bearer token.
pub type Channel = InterceptedService<tonic::transport::Channel, BearerToken>;

/// `http://host:port` for a socket address.
pub fn url(addr: SocketAddr) -> String {
    format!("http://{addr}")
}

/// A channel to `addr` (`host:port` or `http://host:port`) with spac's windows, nodelay,
/// keepalive and connect deadline. Fails at once if the server is not reachable. Every call
/// carries the token of `cfg.auth` ([`Tokens::client_token`]: admin if configured, else worker);
/// with `cfg.tls.ca` set the connection is TLS (`https://`), verified against that CA.
///
/// [`Tokens::client_token`]: crate::auth::Tokens::client_token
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
    let channel = ep.connect().await.map_err(|e| RpcError::Connect {
        addr: uri,
        reason: root_cause(&e),
    })?;
    Ok(InterceptedService::new(channel, token))
}

/// The innermost cause of `e` (its own text when it has none).
fn root_cause(e: &(dyn std::error::Error + 'static)) -> String {
    let mut cause = e;
    while let Some(next) = cause.source() {
        cause = next;
    }
    cause.to_string()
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
    let start = tokio::time::Instant::now();
    let deadline = start + give_up_after;
    let mut backoff = Backoff::default();
    // Said at once and then every few seconds: a process waiting for its server is not silent.
    let mut next_say = start;
    loop {
        match connect(addr, cfg).await {
            Ok(c) => {
                if next_say > start {
                    tracing::info!(%addr, "connected");
                }
                return Ok(c);
            }
            // Bad token or TLS files do not get better by waiting.
            Err(e @ (RpcError::Auth(_) | RpcError::Tls(_) | RpcError::Address { .. })) => {
                return Err(e);
            }
            Err(e) if tokio::time::Instant::now() >= deadline => return Err(e),
            Err(e) => {
                let now = tokio::time::Instant::now();
                if now >= next_say {
                    tracing::info!(%addr, error = %e,
                        "waiting for the server; retrying (gives up after {} s)",
                        give_up_after.as_secs());
                    next_say = now + Duration::from_secs(5);
                } else {
                    tracing::debug!(%addr, error = %e, "connect failed; retrying");
                }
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
