//! [`StepStream`]: Step over the bidirectional `StepStream` RPC.

use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Streaming;
use uav_env_proto::v1::{StepRequest, StepResponse, Tensor};

use crate::raw::RawClient;

use crate::error::{ClientError, Result};
use crate::output::{BatchShape, StepOutput, actions_tensor, decode_step};
use crate::retry::{STEP_ATTEMPTS, StepIndex, worth_retrying};
use crate::shm::{Doorbell, SharedMemory};

/// The not yet awaited `StepStream` call (it resolves once the server has
/// answered with response headers).
type PendingCall = Pin<
    Box<
        dyn Future<Output = Result<tonic::Response<Streaming<StepResponse>>, tonic::Status>> + Send,
    >,
>;

enum State {
    /// Opened, no request answered yet.
    Pending(PendingCall),
    /// The response stream is flowing.
    Open(Streaming<StepResponse>),
    /// Ended; the reason.
    Closed(String),
}

/// A `StepStream` on one session: each [`StepStream::step`] sends one
/// request and awaits its response (the RPC answers exactly once per
/// request, in order).
///
/// Requests are fed to the gRPC request stream through a tokio mpsc channel.
/// The call itself is only started by the first step, with the first request
/// already queued, so it works whether the server sends its response headers
/// at once or only with the first response.
///
/// A step whose response is lost (a timeout, `UNAVAILABLE`, the stream or
/// doorbell broken under it) is sent again on a new stream, up to
/// [`crate::retry::STEP_ATTEMPTS`] attempts, with the step index it advances
/// from, so the server applies it exactly once ([`crate::retry`]). Any other
/// error status ends the stream on the server (earlier steps stay applied);
/// after it, or once the attempts are spent, every further step fails with
/// [`ClientError::StreamClosed`]. Open a new stream with
/// [`crate::Session::stream`] to continue.
pub struct StepStream {
    /// Opens the stream again after it broke under a step (boxed: it is large, and only a
    /// retry needs it).
    client: Box<RawClient>,
    /// The session's step index, shared with its handles.
    step_index: StepIndex,
    session_id: String,
    shape: BatchShape,
    timeout: Option<Duration>,
    /// Feeds the request stream; dropping it half-closes the stream.
    requests: Option<mpsc::Sender<StepRequest>>,
    state: State,
    /// The session's shared-memory file, when the stream steps through it.
    shared: Option<SharedMemory>,
    /// The file's doorbell, when steps go over it instead of the gRPC stream.
    doorbell: Option<Doorbell>,
}

impl std::fmt::Debug for StepStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = match &self.state {
            State::Pending(_) => "pending",
            State::Open(_) => "open",
            State::Closed(_) => "closed",
        };
        f.debug_struct("StepStream")
            .field("session_id", &self.session_id)
            .field("shape", &self.shape)
            .field("state", &state)
            .field("shared_memory", &self.shared.is_some())
            .finish_non_exhaustive()
    }
}

impl StepStream {
    pub(crate) fn open(
        client: RawClient,
        session_id: String,
        shape: BatchShape,
        timeout: Option<Duration>,
        step_index: StepIndex,
    ) -> Self {
        let (tx, call) = start_call(client.clone());
        Self {
            client: Box::new(client),
            step_index,
            session_id,
            shape,
            timeout,
            requests: Some(tx),
            state: State::Pending(call),
            shared: None,
            doorbell: None,
        }
    }

    /// The same stream, stepping through `shared` (the session's mapped file), over `doorbell`
    /// when there is one.
    pub(crate) fn with_shared_memory(
        self,
        shared: Option<SharedMemory>,
        doorbell: Option<Doorbell>,
    ) -> Self {
        let doorbell = if shared.is_some() { doorbell } else { None };
        Self {
            shared,
            doorbell,
            ..self
        }
    }

    /// Whether steps go through the session's shared memory (see
    /// [`crate::Session::stream_shared`]).
    #[must_use]
    pub fn uses_shared_memory(&self) -> bool {
        self.shared.is_some()
    }

    /// Whether steps go over the shared memory's doorbell socket rather than
    /// the gRPC stream.
    #[must_use]
    pub fn uses_doorbell(&self) -> bool {
        self.doorbell.is_some()
    }

    /// The session this stream steps.
    #[must_use]
    pub fn session_id(&self) -> &str {
        &self.session_id
    }

    /// Whether the stream has ended (further steps fail).
    #[must_use]
    pub fn is_closed(&self) -> bool {
        matches!(self.state, State::Closed(_))
    }

    /// Steps the session with `actions`, row-major `[A, U, D]`, exactly as
    /// [`crate::Session::step`] does.
    ///
    /// # Errors
    /// [`ClientError::Status`] with the server's status for this request
    /// (the stream then ends), [`ClientError::Timeout`] after the per-call
    /// timeout of the last attempt (the stream is then abandoned; a lost step
    /// is first sent again, see [`StepStream`]), [`ClientError::StreamClosed`]
    /// once the stream has ended, [`ClientError::Tensor`] or
    /// [`ClientError::Protocol`] for a malformed response.
    ///
    /// Through shared memory, the actions go into the file and the response
    /// carries no tensors; a slice of the wrong length is sent in the message
    /// instead, for the server to reject with the expected shape.
    pub async fn step(&mut self, actions: &[f32]) -> Result<StepOutput> {
        if let Some(shared) = self.shared.as_mut()
            && shared.write_actions(actions)
        {
            let expected = self.step_index.expected();
            let request = StepRequest {
                session_id: self.session_id.clone(),
                actions: None,
                shared_memory: true,
                expected_step_index: expected,
            };
            let response = if self.doorbell.is_some() {
                match self.ring().await {
                    Ok(response) => response,
                    // The ring may have stepped the session: the same Step over gRPC, through
                    // the same file and from the same index, is applied once.
                    Err(e)
                        if expected.is_some()
                            && worth_retrying(&e)
                            && self
                                .step_index
                                .applies_steps_once(RawClient::clone(&self.client), self.timeout)
                                .await =>
                    {
                        self.reopen();
                        self.send(request).await?
                    }
                    Err(e) => return Err(e),
                }
            } else {
                self.send(request).await?
            };
            return match &self.shared {
                Some(shared) if response.shared_memory => shared.read_step(response),
                _ => Err(ClientError::Protocol(
                    "a shared-memory Step was answered with in-message tensors".to_owned(),
                )),
            };
        }
        self.step_tensor(actions_tensor(self.shape, actions)).await
    }

    /// Steps the session with a ready-made `actions` tensor.
    ///
    /// # Errors
    /// As [`StepStream::step`].
    pub async fn step_tensor(&mut self, actions: Tensor) -> Result<StepOutput> {
        let request = StepRequest {
            session_id: self.session_id.clone(),
            actions: Some(actions),
            shared_memory: false,
            expected_step_index: self.step_index.expected(),
        };
        let response = self.send(request).await?;
        decode_step(self.shape, response)
    }

    /// One doorbell Step within the per-call timeout. A broken socket or a
    /// timeout ends the doorbell and the stream, as it would a gRPC stream
    /// (the caller may send the Step again on a new one).
    async fn ring(&mut self) -> Result<StepResponse> {
        if let State::Closed(reason) = &self.state {
            return Err(ClientError::StreamClosed(reason.clone()));
        }
        let Some(doorbell) = self.doorbell.as_mut() else {
            return Err(ClientError::StreamClosed("no doorbell".to_owned()));
        };
        let result = match self.timeout {
            Some(after) => match tokio::time::timeout(after, doorbell.step()).await {
                Ok(result) => result,
                Err(_) => {
                    self.doorbell = None;
                    self.close_with(format!("a step timed out after {after:?}"));
                    return Err(ClientError::Timeout {
                        operation: "doorbell Step",
                        after,
                    });
                }
            },
            None => doorbell.step().await,
        };
        if let Ok(response) = &result {
            self.step_index.seen(response.step_index);
        }
        if let Err(ClientError::Status {
            code: tonic::Code::Unavailable,
            message,
        }) = &result
        {
            let reason = message.clone();
            self.doorbell = None;
            self.close_with(reason);
        }
        result
    }

    /// Exchanges one request for its response, sending it again on a new stream while it is
    /// lost and it has an expected step index (a stream already closed stays closed).
    async fn send(&mut self, request: StepRequest) -> Result<StepResponse> {
        let attempts = if request.expected_step_index.is_some() {
            STEP_ATTEMPTS
        } else {
            1
        };
        let mut attempt = 1;
        loop {
            let was_closed = self.is_closed();
            match self.send_once(request.clone()).await {
                Ok(response) => {
                    self.step_index.seen(response.step_index);
                    return Ok(response);
                }
                Err(e) => {
                    let retry = !was_closed
                        && attempt < attempts
                        && worth_retrying(&e)
                        && self
                            .step_index
                            .applies_steps_once(RawClient::clone(&self.client), self.timeout)
                            .await;
                    if !retry {
                        return Err(e);
                    }
                    attempt += 1;
                    self.reopen();
                }
            }
        }
    }

    /// Exchanges one request for its response within the per-call timeout.
    async fn send_once(&mut self, request: StepRequest) -> Result<StepResponse> {
        match self.timeout {
            Some(after) => match tokio::time::timeout(after, self.exchange(request)).await {
                Ok(response) => response,
                Err(_) => {
                    self.close_with(format!("a step timed out after {after:?}"));
                    Err(ClientError::Timeout {
                        operation: "StepStream",
                        after,
                    })
                }
            },
            None => self.exchange(request).await,
        }
    }

    /// Half-closes the request stream and waits for the server to end the
    /// response stream.
    ///
    /// # Errors
    /// [`ClientError::Status`] if the server ends the stream with an error,
    /// [`ClientError::Timeout`].
    pub async fn close(mut self) -> Result<()> {
        self.requests = None;
        let State::Open(mut responses) =
            std::mem::replace(&mut self.state, State::Closed(String::new()))
        else {
            // Never started (nothing to wait for) or already ended.
            return Ok(());
        };
        let drain = async move {
            while responses.message().await?.is_some() {}
            Ok::<(), ClientError>(())
        };
        match self.timeout {
            Some(after) => {
                tokio::time::timeout(after, drain)
                    .await
                    .map_err(|_| ClientError::Timeout {
                        operation: "StepStream close",
                        after,
                    })?
            }
            None => drain.await,
        }
    }

    /// A new `StepStream` call in place of the one that broke (not started until the next
    /// request).
    fn reopen(&mut self) {
        let (tx, call) = start_call(RawClient::clone(&self.client));
        self.requests = Some(tx);
        self.state = State::Pending(call);
    }

    fn close_with(&mut self, reason: String) {
        self.requests = None;
        self.state = State::Closed(reason);
    }

    /// Sends one request and receives its response.
    async fn exchange(&mut self, request: StepRequest) -> Result<StepResponse> {
        if let State::Closed(reason) = &self.state {
            return Err(ClientError::StreamClosed(reason.clone()));
        }
        let sent = match &self.requests {
            Some(tx) => tx.send(request).await.is_ok(),
            None => false,
        };
        if let State::Pending(call) = &mut self.state {
            match call.await {
                Ok(response) => self.state = State::Open(response.into_inner()),
                Err(status) => {
                    self.close_with(format!("the server refused the stream: {status}"));
                    return Err(status.into());
                }
            }
        }
        let State::Open(responses) = &mut self.state else {
            return Err(ClientError::StreamClosed("stream state lost".to_owned()));
        };
        match responses.message().await {
            Ok(Some(response)) if sent => Ok(response),
            Ok(Some(_)) => {
                self.close_with("response without a request".to_owned());
                Err(ClientError::Protocol(
                    "StepStream answered a request that was not sent".to_owned(),
                ))
            }
            Ok(None) => {
                self.close_with("the server ended the stream".to_owned());
                Err(ClientError::StreamClosed(
                    "the server ended the stream".to_owned(),
                ))
            }
            Err(status) => {
                self.close_with(format!("ended by status {status}"));
                Err(status.into())
            }
        }
    }
}

/// A new `StepStream` call's request sender and the call, not started yet.
fn start_call(mut client: RawClient) -> (mpsc::Sender<StepRequest>, PendingCall) {
    // One request is in flight at a time, so a single slot suffices.
    let (tx, rx) = mpsc::channel(1);
    let call: PendingCall =
        Box::pin(async move { client.step_stream(ReceiverStream::new(rx)).await });
    (tx, call)
}
