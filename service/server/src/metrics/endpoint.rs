//! The Prometheus endpoint: `GET /metrics` over HTTP/1.1.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use http_body_util::Full;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinSet;

use super::Metrics;
use crate::registry::SessionRegistry;

/// Serves `GET /metrics` (Prometheus text format) over HTTP/1.1 on `listener` until `stop`
/// turns true.
pub async fn serve(
    listener: TcpListener,
    metrics: Arc<Metrics>,
    sessions: Arc<SessionRegistry>,
    mut stop: watch::Receiver<bool>,
) {
    let mut connections = JoinSet::new();
    loop {
        let accepted = tokio::select! {
            a = listener.accept() => a,
            _ = crate::stopped(&mut stop) => break,
        };
        let (stream, _) = match accepted {
            Ok(a) => a,
            Err(e) => {
                // Out of file descriptors and the like: wait instead of spinning.
                tracing::warn!(error = %e, "metrics endpoint: accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let (metrics, sessions) = (Arc::clone(&metrics), Arc::clone(&sessions));
        let service = hyper::service::service_fn(move |req| {
            let response = respond(&req, &metrics, &sessions);
            async move { Ok::<_, Infallible>(response) }
        });
        connections.spawn(async move {
            let served = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(Duration::from_secs(10))
                .serve_connection(TokioIo::new(stream), service)
                .await;
            if let Err(e) = served {
                tracing::debug!(error = %e, "metrics connection ended");
            }
        });
        // Reap finished connections so the set does not grow with every scrape.
        while connections.try_join_next().is_some() {}
    }
    connections.abort_all();
}

fn respond<B>(
    req: &http::Request<B>,
    metrics: &Metrics,
    sessions: &SessionRegistry,
) -> http::Response<Full<Bytes>> {
    let reply = |status: http::StatusCode, content_type: &'static str, body: String| {
        let mut r = http::Response::new(Full::new(Bytes::from(body)));
        *r.status_mut() = status;
        r.headers_mut().insert(
            http::header::CONTENT_TYPE,
            http::HeaderValue::from_static(content_type),
        );
        r
    };
    let text = "text/plain; charset=utf-8";
    if req.method() != http::Method::GET && req.method() != http::Method::HEAD {
        return reply(
            http::StatusCode::METHOD_NOT_ALLOWED,
            text,
            "GET only\n".into(),
        );
    }
    match req.uri().path() {
        "/metrics" => reply(
            http::StatusCode::OK,
            "text/plain; version=0.0.4; charset=utf-8",
            metrics.render(sessions),
        ),
        "/" => reply(
            http::StatusCode::OK,
            text,
            "uav-env-server: Prometheus metrics at /metrics\n".into(),
        ),
        _ => reply(http::StatusCode::NOT_FOUND, text, "not found\n".into()),
    }
}
