//! The doorbell of a session's shared memory: Steps over a Unix socket instead of a gRPC call
//! each (`MapSharedMemoryRequest.doorbell`).
//!
//! With the tensors in the shared file, what a Step message still costs is the call itself:
//! HTTP/2 framing and, in Python, grpcio's threads (~350–450 µs of client CPU per message on
//! this project's VM, against ~5 µs for a byte over a pipe). On the doorbell a Step is one byte
//! in and a length-prefixed `DoorbellReply` out, served by the same step path as a gRPC Step
//! (`UavEnvService::doorbell_step`: same session lock, validation, metrics and errors).

use std::path::PathBuf;
use std::time::Duration;

use prost::Message;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UnixListener;
use tokio::sync::{oneshot, watch};
use tonic::Status;
use uav_env_proto::v1 as pb;

use crate::error::ServiceError;
use crate::service::UavEnvService;

/// How long a doorbell waits for its client to connect.
pub const ACCEPT_TIMEOUT: Duration = Duration::from_secs(60);

/// Binds the doorbell socket of session `id` next to the shared file `file` describes and
/// serves it on a task of its own; returns the socket's path.
///
/// The task waits [`ACCEPT_TIMEOUT`] for its client, or less if `replaced` resolves first (the
/// file was replaced or the session closed), so that unconnected doorbells do not pile up.
/// Once connected it serves until the client closes the socket or the server stops: a Step
/// of a closed session answers NOT_FOUND, one whose file was replaced FAILED_PRECONDITION.
pub fn open(
    service: UavEnvService,
    id: String,
    file: &pb::MapSharedMemoryResponse,
    shutdown: watch::Receiver<bool>,
    replaced: oneshot::Receiver<()>,
) -> Result<String, ServiceError> {
    let path = PathBuf::from(format!("{}.sock", file.path));
    let listener = UnixListener::bind(&path).map_err(|e| {
        ServiceError::Internal(format!("doorbell: binding {}: {e}", path.display()))
    })?;
    use std::os::unix::fs::PermissionsExt;
    if let Err(e) = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)) {
        let _ = std::fs::remove_file(&path);
        return Err(ServiceError::Internal(format!(
            "doorbell: restricting {}: {e}",
            path.display()
        )));
    }
    let shown = path.display().to_string();
    let token = file.token.clone();
    tokio::spawn(serve(
        service, id, token, listener, path, shutdown, replaced,
    ));
    Ok(shown)
}

async fn serve(
    service: UavEnvService,
    id: String,
    token: Vec<u8>,
    listener: UnixListener,
    path: PathBuf,
    mut shutdown: watch::Receiver<bool>,
    mut replaced: oneshot::Receiver<()>,
) {
    let accepted = tokio::select! {
        r = tokio::time::timeout(ACCEPT_TIMEOUT, listener.accept()) => r,
        () = crate::stopped(&mut shutdown) => Ok(Err(std::io::ErrorKind::Interrupted.into())),
        _ = &mut replaced => Ok(Err(std::io::ErrorKind::Interrupted.into())),
    };
    let _ = std::fs::remove_file(&path);
    drop(listener);
    let Ok(Ok((mut socket, _))) = accepted else {
        return;
    };
    let mut byte = [0u8; 1];
    loop {
        let read = tokio::select! {
            r = socket.read(&mut byte) => r,
            () = crate::stopped(&mut shutdown) => return,
        };
        if !matches!(read, Ok(1)) {
            return; // the client closed the socket (or it broke)
        }
        let reply = match service.doorbell_step(&id, token.clone()).await {
            Ok(response) => pb::doorbell_reply::Reply::Response(response),
            Err(e) => {
                let status = Status::from(e);
                pb::doorbell_reply::Reply::Error(pb::DoorbellError {
                    code: status.code() as i32,
                    message: status.message().to_owned(),
                })
            }
        };
        let body = pb::DoorbellReply { reply: Some(reply) }.encode_to_vec();
        let Ok(len) = u32::try_from(body.len()) else {
            return;
        };
        let mut frame = Vec::with_capacity(4 + body.len());
        frame.extend_from_slice(&len.to_le_bytes());
        frame.extend_from_slice(&body);
        if socket.write_all(&frame).await.is_err() {
            return;
        }
    }
}
