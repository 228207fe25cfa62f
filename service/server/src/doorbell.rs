//! The doorbell of a session's shared memory: Steps over a Unix socket instead of a gRPC call
//! each (`MapSharedMemoryRequest.doorbell`).
//!
//! With the tensors in the shared file, what a Step message still costs is the call itself:
//! HTTP/2 framing and, in Python, grpcio's threads (far more client CPU per message than a byte
//! over a pipe: BENCHMARKS.md, "The Python client"). On the doorbell a Step is one byte
//! in and a length-prefixed `DoorbellReply` out, served by the same step path as a gRPC Step
//! (a [`Stepper`], the server's `UavEnvService`: same session lock, validation, metrics and errors).
//!
//! The reactor reads the bytes, and the pool thread that ran the step writes its reply itself
//! (on a second descriptor of the socket, non-blocking; the reactor sends whatever the socket's
//! buffer did not take). That saves the step a wake-up of the reactor before the client's
//! (its cost on a 256-arena step: BENCHMARKS.md, "The service over loopback").

use std::sync::Arc;
use std::time::Duration;

use prost::Message;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{oneshot, watch};
use tonic::Status;
use uav_env_proto::v1 as pb;

use crate::error::ServiceError;

/// What a doorbell rings: the server's step path.
pub trait Stepper: Send + Sync + 'static {
    /// One Step of session `id` through the shared-memory file whose token is `token`, refused
    /// if the session's file has been replaced since. `answer` gets the outcome on the pool
    /// thread that stepped, so the reply leaves without a hand-off back to the reactor; what
    /// it returns comes back as `Ok`. An error before the step ran (an unknown session) is the
    /// `Err`, with `answer` never called.
    fn step_shared<T: Send + 'static>(
        &self,
        id: &str,
        token: Vec<u8>,
        answer: impl FnOnce(Result<pb::StepResponse, ServiceError>) -> T + Send + 'static,
    ) -> impl Future<Output = Result<T, ServiceError>> + Send;
}

/// How long a doorbell waits for its client to connect.
pub const ACCEPT_TIMEOUT: Duration = Duration::from_secs(60);

/// Binds the doorbell socket of session `id` (the shared file `file` describes) and serves it
/// on a task of its own; returns the socket's address as `doorbell_path` shows it.
///
/// The socket lives in Linux's abstract namespace under a random name (shown with a leading
/// `@`): binding it is atomic, so no other process can have squatted the name (a taken name
/// fails the bind), and it has no file, so nothing is left behind when the server dies. An
/// abstract socket has no file permissions: connections from another user are closed and the
/// doorbell goes on waiting for its own client.
///
/// The task waits [`ACCEPT_TIMEOUT`] for its client, or less if `replaced` resolves first (the
/// file was replaced or the session closed), so that unconnected doorbells do not pile up.
/// Once connected it serves until the client closes the socket or the server stops: a Step
/// of a closed session answers NOT_FOUND, one whose file was replaced FAILED_PRECONDITION.
pub fn open(
    service: impl Stepper,
    id: String,
    file: &pb::MapSharedMemoryResponse,
    shutdown: watch::Receiver<bool>,
    replaced: oneshot::Receiver<()>,
) -> Result<String, ServiceError> {
    let (listener, shown) = bind()?;
    let token = file.token.clone();
    tokio::spawn(serve(service, id, token, listener, shutdown, replaced));
    Ok(shown)
}

/// A listening socket under a new random abstract name, and that name with a leading `@`.
#[cfg(target_os = "linux")]
fn bind() -> Result<(UnixListener, String), ServiceError> {
    use std::os::linux::net::SocketAddrExt;
    let failed = |what: &str, e: std::io::Error| {
        ServiceError::Internal(format!("doorbell: {what} the socket: {e}"))
    };
    let mut random = [0u8; 16];
    getrandom::fill(&mut random).map_err(|e| ServiceError::Internal(format!("getrandom: {e}")))?;
    let name: String = std::iter::once("uav-env-".to_owned())
        .chain(random.iter().map(|b| format!("{b:02x}")))
        .collect();
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())
        .map_err(|e| failed("naming", e))?;
    let listener =
        std::os::unix::net::UnixListener::bind_addr(&addr).map_err(|e| failed("binding", e))?;
    listener
        .set_nonblocking(true)
        .map_err(|e| failed("configuring", e))?;
    let listener = UnixListener::from_std(listener).map_err(|e| failed("registering", e))?;
    Ok((listener, format!("@{name}")))
}

#[cfg(not(target_os = "linux"))]
fn bind() -> Result<(UnixListener, String), ServiceError> {
    Err(ServiceError::FailedPrecondition(
        "doorbells need a Linux server (abstract Unix sockets)".into(),
    ))
}

/// The first connection from this server's own user; others are closed as they come (logged
/// at debug level only: another user looping on connects must not flood the log).
async fn accept_own(listener: &UnixListener) -> std::io::Result<UnixStream> {
    let own = rustix::process::geteuid().as_raw();
    loop {
        let (socket, _) = listener.accept().await?;
        match socket.peer_cred() {
            Ok(cred) if cred.uid() == own => return Ok(socket),
            Ok(cred) => {
                tracing::debug!(
                    uid = cred.uid(),
                    "doorbell: refused a connection from another user"
                );
            }
            Err(e) => {
                tracing::debug!(error = %e, "doorbell: refused a connection without credentials")
            }
        }
    }
}

async fn serve(
    service: impl Stepper,
    id: String,
    token: Vec<u8>,
    listener: UnixListener,
    mut shutdown: watch::Receiver<bool>,
    mut replaced: oneshot::Receiver<()>,
) {
    let accepted = tokio::select! {
        r = tokio::time::timeout(ACCEPT_TIMEOUT, accept_own(&listener)) => r,
        () = crate::stopped(&mut shutdown) => Ok(Err(std::io::ErrorKind::Interrupted.into())),
        _ = &mut replaced => Ok(Err(std::io::ErrorKind::Interrupted.into())),
    };
    // Closing the listener frees its name: nobody else can connect from now on.
    drop(listener);
    let Ok(Ok(socket)) = accepted else {
        return;
    };
    // The reactor reads the bytes; the pool thread that ran a step writes its reply (a
    // descriptor of the same socket), so the reply leaves without a hand-off back here.
    let Ok((mut socket, writer)) = split(socket) else {
        return;
    };
    let writer = Arc::new(writer);
    let mut byte = [0u8; 1];
    loop {
        let read = tokio::select! {
            r = socket.read(&mut byte) => r,
            () = crate::stopped(&mut shutdown) => return,
        };
        if !matches!(read, Ok(1)) {
            return; // the client closed the socket (or it broke)
        }
        let w = Arc::clone(&writer);
        let unsent = match service
            .step_shared(&id, token.clone(), move |r| send_now(&w, frame(r)))
            .await
        {
            Ok(unsent) => unsent,
            Err(e) => Ok(frame(Err(e))),
        };
        // The rest of a reply the socket's buffer could not take at once.
        let sent = match unsent {
            Ok(rest) if rest.is_empty() => Ok(()),
            Ok(rest) => socket.write_all(&rest).await,
            Err(e) => Err(e),
        };
        if sent.is_err() {
            return;
        }
    }
}

/// The socket as a tokio stream to read from and a second descriptor of it to write to.
fn split(socket: UnixStream) -> std::io::Result<(UnixStream, std::os::unix::net::UnixStream)> {
    let socket = socket.into_std()?;
    let writer = socket.try_clone()?;
    Ok((UnixStream::from_std(socket)?, writer))
}

/// A doorbell reply: a little-endian u32 length, then the encoded `DoorbellReply` (the
/// response, or the error's gRPC code and message).
fn frame(outcome: Result<pb::StepResponse, ServiceError>) -> Vec<u8> {
    let reply = match outcome {
        Ok(response) => pb::doorbell_reply::Reply::Response(response),
        Err(e) => {
            let status = Status::from(e);
            pb::doorbell_reply::Reply::Error(pb::DoorbellError {
                code: status.code() as i32,
                message: status.message().to_owned(),
            })
        }
    };
    let reply = pb::DoorbellReply { reply: Some(reply) };
    let Ok(len) = u32::try_from(reply.encoded_len()) else {
        return frame(Err(ServiceError::ResourceExhausted(
            "the step's reply exceeds the doorbell's 4 GiB frame: use fewer arenas".into(),
        )));
    };
    let mut frame = Vec::with_capacity(4 + len as usize);
    frame.extend_from_slice(&len.to_le_bytes());
    reply.encode_raw(&mut frame);
    frame
}

/// Writes what the (non-blocking) socket takes of `frame` now; returns the rest.
fn send_now(
    socket: &std::os::unix::net::UnixStream,
    mut frame: Vec<u8>,
) -> std::io::Result<Vec<u8>> {
    use std::io::{ErrorKind, Write};
    let mut sent = 0;
    while sent < frame.len() {
        match (&*socket).write(&frame[sent..]) {
            Ok(0) => return Err(ErrorKind::WriteZero.into()),
            Ok(n) => sent += n,
            Err(e) if e.kind() == ErrorKind::WouldBlock => break,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    frame.drain(..sent);
    Ok(frame)
}
