//! Admission of connections on the gRPC port, so that idle or hostile sockets cannot lock
//! other clients out.
//!
//! - At most `max_connections` are open at once. At the limit the listener is not accepted
//!   from: new connections wait in the kernel's listen backlog until a slot frees (each
//!   [`Conn`] holds a slot and frees it when dropped), instead of being refused.
//! - At most `max_connections_per_ip` of them from one address ([`crate::per_address`]): a
//!   connection over it is accepted (its address is known only then) and reset at once.
//! - A connection must send the 24-byte HTTP/2 preface within `handshake_timeout` of being
//!   accepted, or it is closed; over TLS the handshake and then the preface, decrypted, within
//!   that time together. The TLS handshake runs here (a task per connection, holding its slots),
//!   not in tonic: tonic's handshake timeout ends with the handshake, so a client that
//!   completes it and then sends nothing would hold its slot for good. hyper has no such timeout
//!   of its own, and its HTTP/2 keepalive pings only start after the preface.
//! - Accept errors never spin: running out of file descriptors (EMFILE, ENFILE) or memory backs
//!   off for [`ACCEPT_BACKOFF`] (tonic's own loop retries at once, at 100% CPU).
//! - Accepted sockets get `TCP_NODELAY` and TCP keepalive.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio::time::{Instant, Sleep};
use tokio_rustls::TlsAcceptor;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::server::{Connected, TcpConnectInfo};

use crate::per_address::{AddressCounts, AddressSlot};
use crate::stream::Transport;

/// Where accepted connections go, as tonic's `serve_with_incoming` takes them.
type Accepted = mpsc::Sender<Result<Conn, io::Error>>;

/// Length of the HTTP/2 client connection preface (`PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n`).
pub const PREFACE_LEN: usize = 24;

/// How long accepting pauses after an error that retrying at once cannot fix (no file
/// descriptors or memory left).
pub const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// Least time between two "connection limit reached" warnings.
const WARN_EVERY: Duration = Duration::from_secs(60);

/// File descriptors kept for everything but connections (sessions' shared-memory files and
/// doorbells, the metrics port, logs) when the default connection limit is derived.
pub const RESERVED_FDS: u64 = 256;

/// What [`incoming`] admits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Admission {
    /// Connections open at once, at most (at least 1).
    pub max_connections: usize,
    /// Connections open at once from one address, at most; `None`: no limit per address.
    pub max_connections_per_ip: Option<usize>,
    /// Time a connection gets to complete its TLS handshake (with TLS) and send the HTTP/2
    /// preface; `None` waits forever.
    pub preface_timeout: Option<Duration>,
    /// Idle time before TCP keepalive probes start; `None` leaves keepalive off.
    pub tcp_keepalive: Option<Duration>,
}

/// The accepted connections of `listener`, as tonic's `serve_with_incoming` takes them, after
/// a TLS handshake with `tls` when given. It never yields an error; accepting stops (and the
/// listener closes) once the stream is dropped.
pub fn incoming(
    listener: TcpListener,
    admission: Admission,
    tls: Option<TlsAcceptor>,
) -> ReceiverStream<Result<Conn, io::Error>> {
    let (tx, rx) = mpsc::channel(1);
    let slots = Arc::new(Semaphore::new(admission.max_connections.max(1)));
    let addresses = AddressCounts::new(admission.max_connections_per_ip);
    tokio::spawn(accept_loop(listener, slots, addresses, tx, admission, tls));
    ReceiverStream::new(rx)
}

async fn accept_loop(
    listener: TcpListener,
    slots: Arc<Semaphore>,
    addresses: Arc<AddressCounts>,
    tx: Accepted,
    admission: Admission,
    tls: Option<TlsAcceptor>,
) {
    // Each warning at most once a minute: a flood must not flood the log too.
    let mut warned_full: Option<Instant> = None;
    let mut warned_error: Option<Instant> = None;
    let mut warned_address: Option<Instant> = None;
    loop {
        if slots.available_permits() == 0 && warned_full.is_none_or(|t| t.elapsed() > WARN_EVERY) {
            warned_full = Some(Instant::now());
            tracing::warn!(
                max_connections = admission.max_connections,
                "connection limit reached: new connections wait in the listen backlog until one closes"
            );
        }
        let slot = tokio::select! {
            s = Arc::clone(&slots).acquire_owned() => match s {
                Ok(s) => s,
                Err(_) => return,
            },
            () = tx.closed() => return,
        };
        let accepted = tokio::select! {
            r = listener.accept() => r,
            () = tx.closed() => return,
        };
        let (stream, peer) = match accepted {
            Ok(accepted) => accepted,
            Err(e) => {
                drop(slot);
                if let Some(pause) = accept_error_pause(&e) {
                    if warned_error.is_none_or(|t| t.elapsed() > WARN_EVERY) {
                        warned_error = Some(Instant::now());
                        tracing::warn!(error = %e, open = admission.max_connections - slots.available_permits(),
                            "cannot accept connections (file descriptors or memory exhausted): retrying every {} ms",
                            pause.as_millis());
                    }
                    tokio::time::sleep(pause).await;
                } else {
                    tracing::debug!(error = %e, "accept failed");
                }
                continue;
            }
        };
        let Some(address) = addresses.admit(peer.ip()) else {
            drop(slot);
            if warned_address.is_none_or(|t| t.elapsed() > WARN_EVERY) {
                warned_address = Some(Instant::now());
                tracing::warn!(peer = %peer.ip(), max_connections_per_ip = addresses.limit(),
                    "connection limit per address reached: resetting that address's new connections");
            }
            reset(&stream);
            continue;
        };
        configure(&stream, admission.tcp_keepalive);
        let deadline = admission.preface_timeout.map(|t| Instant::now() + t);
        let slots = Slots {
            _total: slot,
            _address: address,
        };
        match &tls {
            None => {
                let conn = Conn::new(Transport::Plain(stream), slots, deadline);
                if tx.send(Ok(conn)).await.is_err() {
                    return;
                }
            }
            // Concurrently: a slow handshake must not hold up the next accept.
            Some(acceptor) => {
                tokio::spawn(handshake(
                    acceptor.clone(),
                    stream,
                    slots,
                    deadline,
                    tx.clone(),
                ));
            }
        }
    }
}

/// Completes the TLS handshake of `stream` before `deadline` and hands the connection to tonic;
/// a connection whose handshake fails or runs out of time is closed (its slots freed).
async fn handshake(
    acceptor: TlsAcceptor,
    stream: TcpStream,
    slots: Slots,
    deadline: Option<Instant>,
    tx: Accepted,
) {
    let accept = acceptor.accept(stream);
    let done = match deadline {
        Some(d) => match tokio::time::timeout_at(d, accept).await {
            Ok(done) => done,
            Err(_) => {
                tracing::debug!(
                    "closing a connection whose TLS handshake outlasted the handshake timeout"
                );
                return;
            }
        },
        None => accept.await,
    };
    match done {
        Ok(tls) => {
            let conn = Conn::new(Transport::Tls(Box::new(tls)), slots, deadline);
            let _ = tx.send(Ok(conn)).await;
        }
        Err(e) => tracing::debug!(error = %e, "TLS handshake failed"),
    }
}

/// How long to pause after accept error `e`: [`ACCEPT_BACKOFF`] when resources are exhausted,
/// a millisecond for an unexpected error, `None` for a peer that went away (retry at once).
fn accept_error_pause(e: &io::Error) -> Option<Duration> {
    match e.raw_os_error() {
        Some(libc::EMFILE | libc::ENFILE | libc::ENOBUFS | libc::ENOMEM) => Some(ACCEPT_BACKOFF),
        _ => match e.kind() {
            io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::Interrupted
            | io::ErrorKind::WouldBlock => None,
            _ => Some(Duration::from_millis(1)),
        },
    }
}

/// Makes dropping `stream` send a reset rather than a FIN: the client learns at once that it was
/// refused, and no socket lingers in TIME_WAIT here.
fn reset(stream: &TcpStream) {
    if let Err(e) = socket2::SockRef::from(stream).set_linger(Some(Duration::ZERO)) {
        tracing::debug!(error = %e, "cannot set SO_LINGER");
    }
}

fn configure(stream: &TcpStream, keepalive: Option<Duration>) {
    if let Err(e) = stream.set_nodelay(true) {
        tracing::debug!(error = %e, "cannot set TCP_NODELAY");
    }
    if let Some(idle) = keepalive {
        let ka = socket2::TcpKeepalive::new().with_time(idle).with_interval(
            idle.min(Duration::from_secs(10))
                .max(Duration::from_secs(1)),
        );
        if let Err(e) = socket2::SockRef::from(stream).set_tcp_keepalive(&ka) {
            tracing::debug!(error = %e, "cannot set TCP keepalive");
        }
    }
}

/// What an open connection holds until it closes: one of the `max_connections` slots and one
/// of its address's.
#[derive(Debug)]
struct Slots {
    _total: OwnedSemaphorePermit,
    _address: AddressSlot,
}

/// An accepted connection (past its TLS handshake, with TLS): holds its [`Slots`] until
/// dropped, and fails its reads and writes once the preface deadline passes before the
/// preface (counted in plaintext bytes) arrived.
#[derive(Debug)]
pub struct Conn {
    stream: Transport,
    _slots: Slots,
    /// Pending until the preface is in; then `None`.
    deadline: Option<Pin<Box<Sleep>>>,
    received: usize,
}

impl Conn {
    fn new(stream: Transport, slots: Slots, deadline: Option<Instant>) -> Self {
        Self {
            stream,
            _slots: slots,
            deadline: deadline.map(|d| Box::pin(tokio::time::sleep_until(d))),
            received: 0,
        }
    }

    /// An error once the deadline has passed (and registers for its wake-up otherwise).
    fn expired(&mut self, cx: &mut Context<'_>) -> Option<io::Error> {
        let deadline = self.deadline.as_mut()?;
        deadline.as_mut().poll(cx).is_ready().then(|| {
            tracing::debug!(
                received = self.received,
                "closing a connection that sent no HTTP/2 preface within the handshake timeout"
            );
            io::Error::new(
                io::ErrorKind::TimedOut,
                "no HTTP/2 preface within the handshake timeout",
            )
        })
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        if let Some(e) = this.expired(cx) {
            return Poll::Ready(Err(e));
        }
        let before = buf.filled().len();
        let r = Pin::new(&mut this.stream).poll_read(cx, buf);
        if this.deadline.is_some() && matches!(r, Poll::Ready(Ok(()))) {
            this.received += buf.filled().len() - before;
            if this.received >= PREFACE_LEN {
                this.deadline = None;
            }
        }
        r
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        if let Some(e) = this.expired(cx) {
            return Poll::Ready(Err(e));
        }
        Pin::new(&mut this.stream).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        if let Some(e) = this.expired(cx) {
            return Poll::Ready(Err(e));
        }
        Pin::new(&mut this.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_shutdown(cx)
    }
}

impl Connected for Conn {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}

/// Raises this process's soft limit on open files to its hard limit (capped at 1,048,576) and
/// returns the soft limit then in force; `None` where it cannot be read.
pub fn raise_open_files_limit() -> Option<u64> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit and setrlimit only read and write the struct passed by pointer.
    #[allow(unsafe_code)]
    let got = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &raw mut lim) };
    if got != 0 {
        return None;
    }
    let want = lim.rlim_max.min(1 << 20);
    if want > lim.rlim_cur {
        let raised = libc::rlimit {
            rlim_cur: want,
            rlim_max: lim.rlim_max,
        };
        #[allow(unsafe_code)]
        // SAFETY: as above.
        let set = unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raw const raised) };
        if set == 0 {
            lim.rlim_cur = want;
        }
    }
    #[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every target
    Some(lim.rlim_cur as u64)
}

/// The most connections `open_files` (the soft RLIMIT_NOFILE) leaves room for, keeping
/// [`RESERVED_FDS`] (or half, when the limit is small) for everything else.
pub fn connection_capacity(open_files: u64) -> usize {
    let reserve = RESERVED_FDS.min(open_files / 2);
    usize::try_from(open_files.saturating_sub(reserve))
        .unwrap_or(usize::MAX)
        .max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capacity_keeps_a_reserve() {
        assert_eq!(connection_capacity(1024), 768);
        assert_eq!(connection_capacity(100), 50);
        assert_eq!(connection_capacity(0), 1);
    }

    #[test]
    fn exhaustion_backs_off_and_aborted_peers_do_not() {
        let emfile = io::Error::from_raw_os_error(libc::EMFILE);
        assert_eq!(accept_error_pause(&emfile), Some(ACCEPT_BACKOFF));
        let aborted = io::Error::from(io::ErrorKind::ConnectionAborted);
        assert_eq!(accept_error_pause(&aborted), None);
    }
}
