//! Prometheus metrics of a spac process: one recorder per process, an HTTP `/metrics` endpoint,
//! and scrape hooks.
//!
//! The service crates record through the [`metrics`] facade (`counter!`, `gauge!`,
//! `histogram!`): without a recorder those calls do nothing, so libraries and in-process tests
//! pay nothing. A role that is asked for metrics (`--metrics-addr`, `net.metrics_addr`) calls
//! [`install`] once and serves [`render`] with [`serve`].
//!
//! Most of a service's numbers already live in its own atomic counters (they also answer its
//! `Status` RPC). Rather than count everything twice, a service registers an [`on_scrape`] hook
//! that copies those counters into the recorder right before each scrape: the exported value is
//! then exactly the service's own, as of the scrape. Event distributions (episode returns,
//! version lag) are recorded where they happen, as summaries (quantiles 0.5, 0.9 and 0.99 over
//! a sliding 60 s window, plus `_sum` and `_count` over the process's life).

use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use tokio::net::TcpListener;

use crate::error::RpcError;

type Hook = Arc<dyn Fn() + Send + Sync>;

static HANDLE: Mutex<Option<PrometheusHandle>> = Mutex::new(None);
static HOOKS: Mutex<Vec<(u64, Hook)>> = Mutex::new(Vec::new());
static NEXT_HOOK: AtomicU64 = AtomicU64::new(0);

/// The Prometheus text exposition format's content type.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// Installs the process's Prometheus recorder (once; later calls return the same handle) and
/// records `spac_build_info{role, version} 1`.
pub fn install(role: &str) -> Result<PrometheusHandle, RpcError> {
    let mut slot = HANDLE
        .lock()
        .map_err(|_| RpcError::Metrics("metrics state poisoned by a panic".into()))?;
    let handle = match slot.as_ref() {
        Some(h) => h.clone(),
        None => {
            let h = PrometheusBuilder::new()
                .set_quantiles(&[0.5, 0.9, 0.99])
                .map_err(|e| RpcError::Metrics(e.to_string()))?
                .install_recorder()
                .map_err(|e| RpcError::Metrics(format!("cannot install the recorder: {e}")))?;
            metrics::describe_gauge!(
                "spac_build_info",
                "Always 1; labels carry the role and the spac version"
            );
            *slot = Some(h.clone());
            h
        }
    };
    metrics::gauge!(
        "spac_build_info",
        "role" => role.to_string(),
        "version" => env!("CARGO_PKG_VERSION"),
    )
    .set(1.0);
    Ok(handle)
}

/// Whether [`install`] has run in this process.
pub fn installed() -> bool {
    HANDLE.lock().map(|h| h.is_some()).unwrap_or(false)
}

/// Keeps a hook registered by [`on_scrape`]; dropping it removes the hook.
#[must_use = "the hook is removed when this is dropped"]
#[derive(Debug)]
pub struct ScrapeHook(u64);

impl Drop for ScrapeHook {
    fn drop(&mut self) {
        if let Ok(mut hooks) = HOOKS.lock() {
            hooks.retain(|(id, _)| *id != self.0);
        }
    }
}

/// Runs `f` before every [`render`] (to copy a service's counters into the recorder) until the
/// returned guard is dropped. `f` runs on the scraping task: it must be quick and not block.
pub fn on_scrape(f: impl Fn() + Send + Sync + 'static) -> ScrapeHook {
    let id = NEXT_HOOK.fetch_add(1, Ordering::Relaxed);
    if let Ok(mut hooks) = HOOKS.lock() {
        hooks.push((id, Arc::new(f)));
    }
    ScrapeHook(id)
}

/// Runs the scrape hooks and renders every metric in the Prometheus text format (empty when no
/// recorder is installed).
pub fn render() -> String {
    let hooks: Vec<Hook> = HOOKS
        .lock()
        .map(|h| h.iter().map(|(_, f)| f.clone()).collect())
        .unwrap_or_default();
    for h in hooks {
        h();
    }
    let handle = HANDLE.lock().ok().and_then(|h| h.clone());
    match handle {
        Some(h) => {
            h.run_upkeep();
            h.render()
        }
        None => String::new(),
    }
}

/// Serves `GET /metrics` ([`render`]) on `listener` until `shutdown` resolves. Any other path is
/// a 404.
pub async fn serve(
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let app = axum::Router::new().route(
        "/metrics",
        axum::routing::get(|| async {
            // Rendering walks every series: keep it off the runtime's other tasks' way.
            let body = tokio::task::spawn_blocking(render)
                .await
                .unwrap_or_default();
            ([(axum::http::header::CONTENT_TYPE, CONTENT_TYPE)], body)
        }),
    );
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await
}

/// Installs the recorder for `role`, binds `addr` and serves `/metrics` there on a task of the
/// current runtime for as long as that runtime lives. Returns the bound address.
pub async fn start(addr: SocketAddr, role: &str) -> Result<SocketAddr, RpcError> {
    install(role)?;
    let (l, bound) = crate::listen::bind_port("metrics", addr).await?;
    tokio::spawn(async move {
        if let Err(e) = serve(l, std::future::pending()).await {
            tracing::warn!(error = %e, "the metrics endpoint failed");
        }
    });
    tracing::info!(addr = %bound, "metrics on http://{bound}/metrics");
    Ok(bound)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hooks_run_before_each_render_until_dropped() {
        static CALLS: AtomicU64 = AtomicU64::new(0);
        let hook = on_scrape(|| {
            CALLS.fetch_add(1, Ordering::Relaxed);
        });
        let _ = render();
        let _ = render();
        // Other tests may render meanwhile: at least our two calls ran it.
        let before = CALLS.load(Ordering::Relaxed);
        assert!(before >= 2, "{before}");
        drop(hook);
        let _ = render();
        assert_eq!(CALLS.load(Ordering::Relaxed), before);
    }

    #[tokio::test]
    async fn the_endpoint_serves_what_the_recorder_holds() {
        install("test").unwrap();
        let _hook = on_scrape(|| metrics::counter!("spac_test_scraped_total").increment(1));
        let addr = start("127.0.0.1:0".parse().unwrap(), "test").await.unwrap();
        let get = |path: &'static str| async move {
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
            let req = format!("GET {path} HTTP/1.1\r\nhost: x\r\nconnection: close\r\n\r\n");
            s.write_all(req.as_bytes()).await.unwrap();
            let mut out = String::new();
            s.read_to_string(&mut out).await.unwrap();
            out
        };
        let first = get("/metrics").await;
        assert!(first.starts_with("HTTP/1.1 200"), "{first}");
        assert!(first.contains("text/plain; version=0.0.4"), "{first}");
        assert!(
            first.contains("spac_build_info{role=\"test\",version=\""),
            "{first}"
        );
        assert!(first.contains("spac_test_scraped_total 1"), "{first}");
        let second = get("/metrics").await;
        assert!(second.contains("spac_test_scraped_total 2"), "{second}");
        assert!(get("/nope").await.starts_with("HTTP/1.1 404"));
    }
}
