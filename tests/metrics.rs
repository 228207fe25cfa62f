//! Observability: the Prometheus endpoint counts the steps taken and the errors by code, and
//! `--log-format json` writes one JSON object per log line.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, Stdio};

use tokio_stream::StreamExt;
use uav_env_client::{LocalServer, LocalServerOptions};
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// `GET path` over plain HTTP/1.1; (status line, body).
fn http_get(addr: &str, path: &str) -> (String, String) {
    let mut s = std::net::TcpStream::connect(addr).expect("connect to the metrics port");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .expect("send");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("read");
    let (head, body) = text.split_once("\r\n\r\n").expect("an HTTP response");
    (
        head.lines().next().unwrap_or_default().to_owned(),
        body.to_owned(),
    )
}

/// The value of the sample `name` (with its labels, exactly as exposed).
fn sample(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
}

#[tokio::test]
async fn metrics_report_the_steps_taken_and_errors_by_code() {
    let dir = std::env::temp_dir().join(format!("uav-env-metrics-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let tokens = dir.join("tokens");
    std::fs::write(&tokens, "t0ken\n").expect("token file");
    let server = LocalServer::start_with(LocalServerOptions {
        binary: Some(server_binary()),
        extra_args: vec![
            "--metrics-port".into(),
            "0".into(),
            "--auth-token-file".into(),
            tokens.clone().into(),
        ],
        ..LocalServerOptions::default()
    })
    .expect("start");
    let _ = std::fs::remove_dir_all(&dir);
    let metrics = server
        .metrics_addr()
        .expect("announced metrics address")
        .to_owned();

    let (status, body) = http_get(&metrics, "/metrics");
    assert!(status.contains(" 200 "), "{status}");
    assert_eq!(sample(&body, "uav_env_steps_total"), Some(0.0));

    let client = uav_env_client::Client::connect_with(
        server.addr(),
        uav_env_client::ClientOptions {
            token: Some("t0ken".into()),
            ..uav_env_client::ClientOptions::default()
        },
    )
    .await
    .expect("connect");
    let session = client
        .create_session(uav_env_client::SessionOptions::new("paper-crossing", 4))
        .await
        .expect("create");
    session.reset(None, &[]).await.expect("reset");
    let actions = vec![0.1; session.shape().action_len()];
    for _ in 0..5 {
        session.step(&actions).await.expect("step");
    }
    let mut stream = session.stream();
    for _ in 0..3 {
        stream.step(&actions).await.expect("stream step");
    }
    drop(stream);
    // Two rings of the shared-memory doorbell count as steps too.
    let mut rung = session.stream_shared().await.expect("shared memory");
    assert!(rung.uses_doorbell(), "a local server offers the doorbell");
    for _ in 0..2 {
        rung.step(&actions).await.expect("doorbell step");
    }
    drop(rung);
    // Two failed Steps: an unknown session, and a malformed action tensor.
    let mut raw = client.raw();
    let unknown = raw
        .step(pb::StepRequest {
            session_id: "0".repeat(32),
            actions: None,
            ..Default::default()
        })
        .await;
    assert_eq!(err(unknown).0, tonic::Code::NotFound);
    let malformed = session.step(&[0.0; 3]).await;
    assert_eq!(
        malformed.err().and_then(|e| e.code()),
        Some(tonic::Code::InvalidArgument)
    );
    // A call without the token.
    let mut anonymous = connect(server.addr()).await;
    let denied = anonymous.get_server_info(pb::GetServerInfoRequest {}).await;
    assert_eq!(err(denied).0, tonic::Code::Unauthenticated);
    // A failing StepStream message ends its stream with the error in the trailers.
    let bad = pb::StepRequest {
        session_id: session.id().to_owned(),
        actions: None,
        ..Default::default()
    };
    let mut replies = raw
        .step_stream(tokio_stream::iter(vec![bad]))
        .await
        .expect("stream opens")
        .into_inner();
    let first = replies.next().await.expect("a reply");
    assert_eq!(
        first.expect_err("bad step").code(),
        tonic::Code::InvalidArgument
    );

    let (_, body) = http_get(&metrics, "/metrics");
    let expect = [
        ("uav_env_steps_total", 10.0),
        ("uav_env_arena_steps_total", 40.0),
        ("uav_env_step_duration_seconds_count", 10.0),
        ("uav_env_sessions", 1.0),
        ("uav_env_arenas", 4.0),
        (
            "uav_env_rpcs_total{code=\"OK\",method=\"uav_env.v1.UavEnv/Step\"}",
            5.0,
        ),
        (
            "uav_env_rpc_errors_total{code=\"NOT_FOUND\",method=\"uav_env.v1.UavEnv/Step\"}",
            1.0,
        ),
        (
            "uav_env_rpc_errors_total{code=\"INVALID_ARGUMENT\",method=\"uav_env.v1.UavEnv/Step\"}",
            1.0,
        ),
        (
            "uav_env_rpc_errors_total{code=\"UNAUTHENTICATED\",method=\"uav_env.v1.UavEnv/GetServerInfo\"}",
            1.0,
        ),
        (
            "uav_env_rpc_errors_total{code=\"INVALID_ARGUMENT\",method=\"uav_env.v1.UavEnv/StepStream\"}",
            1.0,
        ),
    ];
    for (name, value) in expect {
        assert_eq!(sample(&body, name), Some(value), "{name} in\n{body}");
    }
    let sum = sample(&body, "uav_env_step_duration_seconds_sum").expect("latency sum");
    assert!(sum > 0.0 && sum < 60.0, "{sum}");

    let (status, _) = http_get(&metrics, "/nope");
    assert!(status.contains(" 404 "), "{status}");
}

#[test]
fn json_logs_are_one_object_per_line() {
    let mut child = Command::new(server_binary())
        .args(["--port", "0", "--log-format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
    let mut announcement = String::new();
    stdout.read_line(&mut announcement).expect("announcement");
    let mut stderr = BufReader::new(child.stderr.take().expect("stderr"));
    let mut line = String::new();
    stderr.read_line(&mut line).expect("a log line");
    let _ = child.kill();
    let _ = child.wait();
    let v: serde_json::Value = serde_json::from_str(&line).expect("a JSON log line");
    assert_eq!(v["level"], "INFO", "{line}");
    assert_eq!(v["fields"]["message"], "serving uav_env.v1", "{line}");
}
