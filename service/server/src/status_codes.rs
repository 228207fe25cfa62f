//! gRPC status codes as the contract documents them where tonic's differ: a request message
//! over `--max-message-bytes` is RESOURCE_EXHAUSTED (gRPC's code for it), where tonic answers
//! OUT_OF_RANGE. An undecodable message stays INTERNAL, as gRPC specifies and tonic answers.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use tonic::{Code, Status};

/// How tonic's decoder begins the message of a request over the limit.
const TOO_LARGE: &str = "Error, decoded message length too large";

/// `status` with the code the contract documents.
pub fn documented(status: Status) -> Status {
    if status.code() == Code::OutOfRange && status.message().starts_with(TOO_LARGE) {
        Status::resource_exhausted(format!(
            "the request is larger than this server's max_message_bytes ({})",
            status.message()
        ))
    } else {
        status
    }
}

/// A tower layer that rewrites a trailers-only response's status (a unary call refused before
/// the handler ran) to [`documented`]'s. Streaming handlers map the statuses of the messages
/// they read themselves.
#[derive(Debug, Clone, Copy, Default)]
pub struct StatusCodesLayer;

impl<S> tower_layer::Layer<S> for StatusCodesLayer {
    type Service = StatusCodes<S>;

    fn layer(&self, inner: S) -> Self::Service {
        StatusCodes { inner }
    }
}

/// The service of [`StatusCodesLayer`].
#[derive(Debug, Clone)]
pub struct StatusCodes<S> {
    inner: S,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, ReqBody, ResBody> tower_service::Service<http::Request<ReqBody>> for StatusCodes<S>
where
    S: tower_service::Service<http::Request<ReqBody>, Response = http::Response<ResBody>>,
    S::Future: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<ReqBody>) -> Self::Future {
        let response = self.inner.call(request);
        Box::pin(async move {
            let mut response = response.await?;
            let headers = response.headers_mut();
            if let Some(status) = Status::from_header_map(headers)
                && status.code() == Code::OutOfRange
            {
                let mapped = documented(status);
                if mapped.code() != Code::OutOfRange {
                    // Cannot fail: the message is ours, percent-encoded by tonic.
                    let _ = mapped.add_header(headers);
                }
            }
            Ok(response)
        })
    }
}
