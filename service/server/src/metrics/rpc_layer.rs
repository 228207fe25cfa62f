//! The tower layer that counts every RPC by method and final status code.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use http_body::{Body, Frame, SizeHint};
use tonic::Code;

use super::Metrics;

/// Every RPC path the server serves, as its metric label.
const METHODS: &[&str] = &[
    "uav_env.v1.UavEnv/GetServerInfo",
    "uav_env.v1.UavEnv/CreateSession",
    "uav_env.v1.UavEnv/GetSpec",
    "uav_env.v1.UavEnv/Reset",
    "uav_env.v1.UavEnv/Step",
    "uav_env.v1.UavEnv/StepStream",
    "uav_env.v1.UavEnv/GetArenaState",
    "uav_env.v1.UavEnv/CloseSession",
    "uav_env.v1.UavEnv/ListSessions",
    "uav_env.v1.UavEnv/AttachAgent",
    "uav_env.v1.UavEnv/AgentReset",
    "uav_env.v1.UavEnv/AgentStep",
    "uav_env.v1.UavEnv/DetachAgent",
    "uav_env.v1.UavEnv/MapSharedMemory",
    "grpc.health.v1.Health/Check",
    "grpc.health.v1.Health/Watch",
    "grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
];

/// The label of request path `path` (`/package.Service/Method`): the method if the server
/// serves it, `other` for anything else, so label values stay a fixed, small set.
#[must_use]
pub fn method_label(path: &str) -> &'static str {
    let path = path.strip_prefix('/').unwrap_or(path);
    METHODS
        .iter()
        .copied()
        .find(|m| *m == path)
        .unwrap_or("other")
}

/// A tower layer counting every RPC by method and final status code into [`Metrics`].
#[derive(Debug, Clone)]
pub struct RpcMetricsLayer {
    metrics: Arc<Metrics>,
}

impl RpcMetricsLayer {
    /// A layer recording into `metrics`.
    #[must_use]
    pub fn new(metrics: Arc<Metrics>) -> Self {
        Self { metrics }
    }
}

impl<S> tower_layer::Layer<S> for RpcMetricsLayer {
    type Service = RpcMetrics<S>;

    fn layer(&self, inner: S) -> Self::Service {
        RpcMetrics {
            inner,
            metrics: Arc::clone(&self.metrics),
        }
    }
}

/// The service of [`RpcMetricsLayer`].
#[derive(Debug, Clone)]
pub struct RpcMetrics<S> {
    inner: S,
    metrics: Arc<Metrics>,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, ReqBody, ResBody> tower_service::Service<http::Request<ReqBody>> for RpcMetrics<S>
where
    S: tower_service::Service<http::Request<ReqBody>, Response = http::Response<ResBody>>,
    S::Future: Send + 'static,
    ResBody: Body + Unpin,
{
    type Response = http::Response<ObservedBody<ResBody>>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<ReqBody>) -> Self::Future {
        let recorder = Recorder {
            metrics: Arc::clone(&self.metrics),
            method: method_label(request.uri().path()),
        };
        let response = self.inner.call(request);
        Box::pin(async move {
            let response = response.await?;
            // An error answered before any message ("trailers-only") has its status in the
            // headers; every other response has it in the trailers.
            let pending = match status_of(response.headers()) {
                Some(code) => {
                    recorder.record(code);
                    None
                }
                None => Some(recorder),
            };
            Ok(response.map(|inner| ObservedBody { inner, pending }))
        })
    }
}

fn status_of(headers: &http::HeaderMap) -> Option<Code> {
    headers
        .get("grpc-status")
        .map(|v| Code::from_bytes(v.as_bytes()))
}

/// Records the status of one RPC, once.
struct Recorder {
    metrics: Arc<Metrics>,
    method: &'static str,
}

impl Recorder {
    fn record(self, code: Code) {
        self.metrics.rpc_done(self.method, code);
    }
}

/// A response body that records the `grpc-status` of its trailers; a body dropped before its
/// trailers (the client went away) counts as CANCELLED.
pub struct ObservedBody<B> {
    inner: B,
    pending: Option<Recorder>,
}

impl<B> std::fmt::Debug for ObservedBody<B> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObservedBody").finish_non_exhaustive()
    }
}

impl<B: Body + Unpin> Body for ObservedBody<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        let polled = Pin::new(&mut self.inner).poll_frame(cx);
        match &polled {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(code) = frame.trailers_ref().and_then(status_of)
                    && let Some(r) = self.pending.take()
                {
                    r.record(code);
                }
            }
            Poll::Ready(Some(Err(_))) => {
                if let Some(r) = self.pending.take() {
                    r.record(Code::Internal);
                }
            }
            Poll::Ready(None) => {
                if let Some(r) = self.pending.take() {
                    r.record(Code::Unknown);
                }
            }
            Poll::Pending => {}
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

impl<B> Drop for ObservedBody<B> {
    fn drop(&mut self) {
        if let Some(r) = self.pending.take() {
            r.record(Code::Cancelled);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_labels_cover_every_rpc_of_the_proto_and_nothing_else() {
        let proto = include_str!("../../../../proto/uav_env/v1/uav_env.proto");
        for line in proto.lines() {
            if let Some(rest) = line.trim().strip_prefix("rpc ") {
                let name = rest.split('(').next().unwrap_or_default().trim();
                let path = format!("/uav_env.v1.UavEnv/{name}");
                assert_eq!(method_label(&path), &path[1..], "{name} has no label");
            }
        }
        assert_eq!(method_label("/uav_env.v1.UavEnv/Nope"), "other");
        assert_eq!(method_label("/x/y/../../z"), "other");
        assert_eq!(
            method_label("/grpc.health.v1.Health/Check"),
            "grpc.health.v1.Health/Check"
        );
    }
}
