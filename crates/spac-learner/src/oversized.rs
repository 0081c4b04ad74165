//! Counting unary pushes that tonic refuses before the handler runs.
//!
//! A `PushTransitions` message over the decoding limit never reaches the service: tonic answers
//! `OUT_OF_RANGE` itself. [`CountOversized`] wraps the generated server and counts those answers
//! as rejected input, so every refused batch shows up in `LearnerStatus.rejected_invalid`.
//! (On a transition stream the handler sees the error and counts it.)

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use tonic::codegen::{BoxFuture, Context, Poll, Service, http};
use tonic::server::NamedService;

use crate::shared::Shared;

const PUSH: &str = "/spac.v1.Learner/PushTransitions";
/// `grpc-status` of OUT_OF_RANGE.
const OUT_OF_RANGE: &str = "11";

/// The learner's gRPC service, counting refused oversized unary pushes.
#[derive(Clone)]
pub(crate) struct CountOversized<S> {
    pub(crate) inner: S,
    pub(crate) shared: Arc<Shared>,
}

impl<S: NamedService> NamedService for CountOversized<S> {
    const NAME: &'static str = S::NAME;
}

impl<S, B, R> Service<http::Request<B>> for CountOversized<S>
where
    S: Service<http::Request<B>, Response = http::Response<R>>,
    S::Future: Send + 'static,
    S::Error: 'static,
    R: 'static,
{
    type Response = http::Response<R>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        let push = req.uri().path() == PUSH;
        let fut = self.inner.call(req);
        let shared = self.shared.clone();
        Box::pin(async move {
            let resp = fut.await?;
            // The handler itself never answers OUT_OF_RANGE to a unary push: this is tonic's
            // refusal of a message over the limit.
            if push
                && resp
                    .headers()
                    .get("grpc-status")
                    .is_some_and(|v| v == OUT_OF_RANGE)
            {
                shared.counters.rejected_invalid.fetch_add(1, Relaxed);
                tracing::warn!("unary batch over the message size limit refused");
            }
            Ok(resp)
        })
    }
}
