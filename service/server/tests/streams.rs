//! `--max-streams-per-connection`: the server advertises SETTINGS_MAX_CONCURRENT_STREAMS, a
//! client that opens more streams anyway gets the extra ones refused (RST_STREAM
//! REFUSED_STREAM) while the ones within the limit stay open, and another connection keeps
//! working. The client here writes raw HTTP/2 frames, because well-behaved clients (h2, grpc)
//! queue calls past the limit instead of sending them.

mod common;

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use uav_env_proto::v1 as pb;
use uav_env_server::ServerConfig;

const PREFACE: &[u8] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";
const DATA: u8 = 0x0;
const HEADERS: u8 = 0x1;
const RST_STREAM: u8 = 0x3;
const SETTINGS: u8 = 0x4;
const PING: u8 = 0x6;
const GOAWAY: u8 = 0x7;
const END_HEADERS: u8 = 0x4;
const ACK: u8 = 0x1;
const SETTINGS_MAX_CONCURRENT_STREAMS: u16 = 0x3;
const REFUSED_STREAM: u32 = 0x7;

/// One HTTP/2 frame.
struct Frame {
    kind: u8,
    flags: u8,
    stream: u32,
    payload: Vec<u8>,
}

async fn write_frame(io: &mut TcpStream, kind: u8, flags: u8, stream: u32, payload: &[u8]) {
    let len = payload.len() as u32;
    let mut frame = vec![(len >> 16) as u8, (len >> 8) as u8, len as u8, kind, flags];
    frame.extend_from_slice(&stream.to_be_bytes());
    frame.extend_from_slice(payload);
    io.write_all(&frame).await.expect("write a frame");
}

async fn read_frame(io: &mut TcpStream) -> Frame {
    let mut head = [0_u8; 9];
    io.read_exact(&mut head).await.expect("read a frame header");
    let len = (usize::from(head[0]) << 16) | (usize::from(head[1]) << 8) | usize::from(head[2]);
    let mut payload = vec![0_u8; len];
    io.read_exact(&mut payload)
        .await
        .expect("read a frame payload");
    Frame {
        kind: head[3],
        flags: head[4],
        stream: u32::from_be_bytes([head[5], head[6], head[7], head[8]]) & 0x7fff_ffff,
        payload,
    }
}

/// An HPACK string literal (no Huffman coding; every string here is under 127 bytes).
fn literal(out: &mut Vec<u8>, s: &str) {
    out.push(s.len() as u8);
    out.extend_from_slice(s.as_bytes());
}

/// The header block of a gRPC call to health Check: the handler waits for the request message,
/// which never comes, so the stream stays open.
fn health_check_headers() -> Vec<u8> {
    let mut h = vec![0x83, 0x86]; // :method POST, :scheme http (static table 3 and 6)
    h.push(0x04); // :path, a literal value without indexing (static name 4)
    literal(&mut h, "/grpc.health.v1.Health/Check");
    h.push(0x01); // :authority (static name 1)
    literal(&mut h, "localhost");
    for (name, value) in [("content-type", "application/grpc"), ("te", "trailers")] {
        h.push(0x00); // a literal name and value without indexing
        literal(&mut h, name);
        literal(&mut h, value);
    }
    h
}

/// Reads frames until `done` says so, answering nothing; panics on GOAWAY.
async fn read_until(io: &mut TcpStream, mut done: impl FnMut(&Frame) -> bool) {
    loop {
        let f = read_frame(io).await;
        assert_ne!(f.kind, GOAWAY, "the server closed the connection");
        if done(&f) {
            return;
        }
    }
}

#[tokio::test]
async fn streams_past_the_limit_are_refused_and_other_connections_keep_working() {
    const LIMIT: u32 = 8;
    const EXTRA: u32 = 5;
    let server = common::start(ServerConfig {
        max_streams_per_connection: LIMIT,
        ..ServerConfig::default()
    })
    .await;
    // A hang here would be a bug, not slowness: the guard only turns it into a failure.
    tokio::time::timeout(Duration::from_secs(50), async {
        let mut io = TcpStream::connect(server.addr).await.expect("connect");
        io.write_all(PREFACE).await.expect("preface");
        write_frame(&mut io, SETTINGS, 0, 0, &[]).await;
        // The server's SETTINGS advertise the limit.
        let mut advertised = None;
        read_until(&mut io, |f| {
            if f.kind == SETTINGS && f.flags & ACK == 0 {
                for e in f.payload.chunks_exact(6) {
                    if u16::from_be_bytes([e[0], e[1]]) == SETTINGS_MAX_CONCURRENT_STREAMS {
                        advertised = Some(u32::from_be_bytes([e[2], e[3], e[4], e[5]]));
                    }
                }
                return true;
            }
            false
        })
        .await;
        assert_eq!(advertised, Some(LIMIT), "SETTINGS_MAX_CONCURRENT_STREAMS");
        write_frame(&mut io, SETTINGS, ACK, 0, &[]).await;

        // LIMIT + EXTRA streams, none of them ever finished by the client.
        let headers = health_check_headers();
        let ids: Vec<u32> = (0..LIMIT + EXTRA).map(|k| 2 * k + 1).collect();
        for &id in &ids {
            write_frame(&mut io, HEADERS, END_HEADERS, id, &headers).await;
        }
        // Frames are handled in order: once the ping's answer is back, every HEADERS was seen.
        write_frame(&mut io, PING, 0, 0, b"12345678").await;
        let mut refused = Vec::new();
        let mut other = Vec::new();
        let mut pong = false;
        read_until(&mut io, |f| {
            match f.kind {
                RST_STREAM => {
                    let code = u32::from_be_bytes([
                        f.payload[0],
                        f.payload[1],
                        f.payload[2],
                        f.payload[3],
                    ]);
                    assert_eq!(code, REFUSED_STREAM, "stream {}", f.stream);
                    refused.push(f.stream);
                }
                PING if f.flags & ACK != 0 => pong = true,
                HEADERS | DATA => other.push(f.stream),
                _ => {}
            }
            pong && refused.len() >= EXTRA as usize
        })
        .await;
        refused.sort_unstable();
        assert_eq!(refused, ids[LIMIT as usize..], "the streams past the limit");
        assert!(
            other.is_empty(),
            "streams within the limit are answered only once their request ends: {other:?}"
        );

        // The connection holds LIMIT open streams; another connection is served meanwhile.
        let mut c = common::client(&server).await;
        let info = c
            .get_server_info(pb::GetServerInfoRequest {})
            .await
            .expect("another connection works")
            .into_inner();
        assert!(!info.server_version.is_empty());

        // And the held streams were not reset meanwhile: a second ping comes back with no
        // RST_STREAM before it.
        write_frame(&mut io, PING, 0, 0, b"87654321").await;
        read_until(&mut io, |f| {
            assert_ne!(f.kind, RST_STREAM, "stream {} reset", f.stream);
            f.kind == PING && f.flags & ACK != 0
        })
        .await;
    })
    .await
    .expect("the server answers");
}
