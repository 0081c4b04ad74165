//! Stop requests to `spac train`: Ctrl-C, or SIGTERM (`kill`, `timeout`, Kubernetes). The first
//! stops the run in order; a second one stops it at once.

use std::time::{Duration, Instant};

/// Resolves when the user or the system asks the run to stop: Ctrl-C (SIGINT) or, on Unix,
/// SIGTERM (`kill`, `timeout`, Kubernetes stopping a pod); says which.
pub(super) async fn requested() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            return tokio::select! {
                _ = tokio::signal::ctrl_c() => "Ctrl-C",
                _ = term.recv() => "SIGTERM",
            };
        }
    }
    let _ = tokio::signal::ctrl_c().await;
    "Ctrl-C"
}

/// After the first request: exits at once (status 130) on the next one. `timeout(1)` signals its
/// child and then its whole process group, so one request arrives twice at once: a repeat within
/// 100 ms is that same request (a person's second Ctrl-C comes later).
pub(super) fn exit_on_a_second_request() {
    let first = Instant::now();
    tokio::spawn(async move {
        let mut again = requested().await;
        while first.elapsed() < Duration::from_millis(100) {
            again = requested().await;
        }
        tell!(
            "second {again}: stopped at once; the children stop as their input closes, the \
             checkpoints written so far are kept"
        );
        std::process::exit(130);
    });
}
