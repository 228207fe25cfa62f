//! Connection admission against the binary: idle sockets are closed after
//! `--handshake-timeout`, at most `--max-connections` are held (at most
//! `--max-connections-per-ip` from one address), and a real client is served however many idle
//! sockets are open.

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use uav_env_client::{LocalServer, LocalServerOptions};
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

const PREFACE: &[u8] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";

fn server(args: &[&str]) -> LocalServer {
    LocalServer::start_with(LocalServerOptions {
        binary: Some(server_binary()),
        extra_args: args.iter().map(Into::into).collect(),
        ..LocalServerOptions::default()
    })
    .expect("start uav-env-server")
}

/// Reads until the server closes `s` (EOF or reset); how long that took, or `None` if it was
/// still open after `limit`.
async fn closed_within(s: &mut TcpStream, limit: Duration) -> Option<Duration> {
    let start = Instant::now();
    let mut buf = [0_u8; 4096];
    tokio::time::timeout(limit, async {
        loop {
            match s.read(&mut buf).await {
                Ok(0) | Err(_) => return start.elapsed(),
                Ok(_) => {}
            }
        }
    })
    .await
    .ok()
}

/// Connects a fresh gRPC channel and makes one call; how long both took.
async fn serve_one_client(addr: &str) -> Duration {
    let start = Instant::now();
    let mut client = connect(addr).await;
    client
        .get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("GetServerInfo");
    start.elapsed()
}

/// Open file descriptors of process `pid` (Linux), or `None` where /proc is missing.
fn open_fds(pid: u32) -> Option<usize> {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .ok()
        .map(Iterator::count)
}

#[tokio::test]
async fn idle_sockets_are_closed_after_the_handshake_timeout_and_free_their_slots() {
    // Every socket here comes from 127.0.0.1: no limit per address, to test the total alone.
    let s = server(&[
        "--max-connections",
        "8",
        "--max-connections-per-ip",
        "0",
        "--handshake-timeout",
        "1",
    ]);
    // A real client that connected before: it sent its preface, so it stays, idle or not.
    let mut early = connect(s.addr()).await;
    // 7 sockets fill the remaining slots: one sends nothing, one half a preface.
    let mut idle = Vec::new();
    for k in 0..7 {
        let mut sock = TcpStream::connect(s.addr()).await.expect("connect");
        if k == 1 {
            sock.write_all(&PREFACE[..10]).await.expect("write");
        }
        idle.push(sock);
    }
    // The server is full: a new client waits in the backlog until an idle socket is reaped.
    let addr = s.addr().to_string();
    let late = tokio::spawn(async move { serve_one_client(&addr).await });
    let started = Instant::now();
    for (k, sock) in idle.iter_mut().enumerate() {
        let after = closed_within(sock, Duration::from_secs(10))
            .await
            .unwrap_or_else(|| panic!("idle socket {k} still open after 10 s"));
        assert!(
            started.elapsed() >= Duration::from_millis(800),
            "socket {k} closed after {after:?}, before the 1 s handshake timeout"
        );
    }
    let waited = tokio::time::timeout(Duration::from_secs(10), late)
        .await
        .expect("the new client was not served within 10 s")
        .expect("join");
    assert!(
        waited >= Duration::from_millis(500),
        "served after {waited:?}: the 8-connection limit did not hold it back"
    );
    tokio::time::sleep(Duration::from_millis(1500)).await;
    early
        .get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("an established idle client outlives the handshake timeout");
}

#[tokio::test]
async fn a_peer_that_stops_answering_pings_is_disconnected() {
    let s = server(&["--keepalive-interval", "1", "--handshake-timeout", "1"]);
    let mut sock = TcpStream::connect(s.addr()).await.expect("connect");
    // The preface and an empty SETTINGS frame, then silence: no SETTINGS ack, no PING ack.
    sock.write_all(PREFACE).await.expect("preface");
    sock.write_all(&[0, 0, 0, 4, 0, 0, 0, 0, 0])
        .await
        .expect("settings");
    let after = closed_within(&mut sock, Duration::from_secs(15))
        .await
        .expect("a silent HTTP/2 peer is disconnected by keepalive");
    assert!(
        after >= Duration::from_millis(900),
        "closed after {after:?}"
    );
}

/// Raises this process's soft open-files limit to the hard one; the soft limit then.
fn raise_open_files_limit() -> u64 {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit and setrlimit only read and write the struct passed by pointer.
    #[allow(unsafe_code)]
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &raw mut lim) != 0 {
            return 0;
        }
        let raised = libc::rlimit {
            rlim_cur: lim.rlim_max,
            rlim_max: lim.rlim_max,
        };
        if libc::setrlimit(libc::RLIMIT_NOFILE, &raw const raised) == 0 {
            lim.rlim_cur = lim.rlim_max;
        }
    }
    #[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every target
    let soft = lim.rlim_cur as u64;
    soft
}

#[tokio::test]
async fn a_client_is_served_under_two_thousand_idle_sockets() {
    const IDLE: usize = 2000;
    let limit = raise_open_files_limit();
    if limit < IDLE as u64 + 200 {
        println!("skipped: the open-files limit is {limit}, {IDLE} idle sockets need more");
        return;
    }
    // The default --max-connections (1024 here, less with a low open-files limit). The idle
    // sockets are all open before the first is reaped, so the client queues behind them: the
    // worst case, served once the first ones time out.
    // No limit per address (every socket comes from 127.0.0.1): the total alone is tested.
    let s = server(&["--handshake-timeout", "8", "--max-connections-per-ip", "0"]);
    let before = open_fds(s.pid());
    let mut idle: Vec<TcpStream> = Vec::with_capacity(IDLE);
    // In batches of 100, so that the kernel's SYN queue does not overflow.
    for _ in 0..IDLE / 100 {
        let mut connects = tokio::task::JoinSet::new();
        for _ in 0..100 {
            let addr = s.addr().to_string();
            // Past the connection limit and a full listen backlog the kernel drops SYNs: those
            // connects would wait for retransmits, so give each a moment only.
            connects.spawn(async move {
                tokio::time::timeout(Duration::from_millis(300), TcpStream::connect(addr))
                    .await
                    .ok()
                    .and_then(Result::ok)
            });
        }
        idle.extend(connects.join_all().await.into_iter().flatten());
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let held = before
        .zip(open_fds(s.pid()))
        .map(|(b, a)| a.saturating_sub(b));
    if let Some(held) = held {
        assert!(
            held <= 1024 + 8,
            "the server holds {held} sockets, over --max-connections"
        );
    }
    let held = held.map_or_else(|| "unknown".to_string(), |h| h.to_string());
    let served = tokio::time::timeout(Duration::from_secs(30), serve_one_client(s.addr()))
        .await
        .expect("a new client is served within 30 s under 2000 idle sockets");
    println!(
        "{} of {IDLE} idle sockets connected, the server holding {held} of them: a new client \
         was served in {:.2} s (--handshake-timeout 8)",
        idle.len(),
        served.as_secs_f64()
    );
    assert!(
        idle.len() >= 1024,
        "only {} idle sockets connected",
        idle.len()
    );
    // Served once the first idle sockets time out, not when some client-side limit gave up.
    assert!(
        served < Duration::from_secs(8 + 5),
        "served after {served:?}"
    );
    drop(idle);
}

/// A channel to `addr` whose connection comes from `source`, after one call on it succeeded;
/// the call's error if it failed.
async fn client_from(
    addr: &str,
    source: std::net::IpAddr,
) -> Result<uav_env_proto::v1::uav_env_client::UavEnvClient<tonic::transport::Channel>, tonic::Status>
{
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("endpoint")
        .local_address(Some(source))
        .connect_lazy();
    let mut client = uav_env_proto::v1::uav_env_client::UavEnvClient::new(channel);
    client.get_server_info(pb::GetServerInfoRequest {}).await?;
    Ok(client)
}

#[tokio::test]
async fn one_address_is_held_to_its_limit_while_others_connect() {
    let s = server(&["--max-connections-per-ip", "2", "--handshake-timeout", "30"]);
    let one: std::net::IpAddr = "127.0.0.1".parse().expect("ip");
    let two: std::net::IpAddr = "127.0.0.2".parse().expect("ip");
    if std::net::TcpListener::bind((two, 0)).is_err() {
        println!("skipped: 127.0.0.2 cannot be bound here");
        return;
    }
    let first = client_from(s.addr(), one)
        .await
        .expect("first from 127.0.0.1");
    let second = client_from(s.addr(), one)
        .await
        .expect("second from 127.0.0.1");
    let Err(refused) = client_from(s.addr(), one).await else {
        panic!("a third connection from 127.0.0.1 was served");
    };
    // Reset as it is accepted: a transport error to tonic's client (UNAVAILABLE, or UNKNOWN
    // "transport error" when the reset beats its handshake; grpcio says UNAVAILABLE).
    assert!(
        matches!(
            refused.code(),
            tonic::Code::Unavailable | tonic::Code::Unknown
        ),
        "{refused:?}"
    );
    // A raw socket over the limit is reset at once (maybe before connect returns), long before
    // the 30 s handshake timeout.
    if let Ok(mut raw) = TcpStream::connect(s.addr()).await {
        assert!(
            closed_within(&mut raw, Duration::from_secs(10))
                .await
                .is_some(),
            "a third socket from 127.0.0.1 stayed open"
        );
    }
    // Other addresses are not held back by 127.0.0.1's count.
    let mut others = Vec::new();
    for _ in 0..2 {
        others.push(client_from(s.addr(), two).await.expect("from 127.0.0.2"));
    }
    // A connection that closes frees its address's slot (the server sees the close soon after).
    drop(first);
    let mut again = None;
    for _ in 0..100 {
        if let Ok(c) = client_from(s.addr(), one).await {
            again = Some(c);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        again.is_some(),
        "127.0.0.1 got no slot back after closing a connection"
    );
    drop((second, others));
}
