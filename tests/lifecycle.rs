//! Process lifecycle: the stdout announcement, graceful SIGTERM, streams ending on shutdown.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use uav_env_contract_tests::*;

#[tokio::test]
async fn sigterm_turns_health_off_finishes_and_exits_zero() {
    let (mut child, addr) = spawn_server(&[]);
    assert!(
        addr.starts_with("127.0.0.1:") && !addr.ends_with(":0"),
        "{addr}"
    );

    let mut client = connect(&addr).await;
    let (id, spec) = session(&mut client, create("paper-crossing", 64, 0)).await;
    client.reset(reset_all(&id)).await.expect("reset");
    // A step in flight while the signal arrives still completes.
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    let in_flight = {
        let mut c = client.clone();
        let req = step_req(&id, &spec, &vec![0.5; n]);
        tokio::spawn(async move { c.step(req).await })
    };
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let stepped = in_flight.await.expect("join");
    assert!(
        stepped.is_ok()
            || stepped.as_ref().err().map(|s| s.code()) == Some(tonic::Code::Unavailable)
    );

    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if let Some(code) = child.try_wait().expect("wait") {
            assert!(code.success(), "exit status {code:?}");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "server did not exit after SIGTERM"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn idle_sessions_are_reaped() {
    let mut h = start(&["--session-idle-timeout", "1"]).await;
    let (id, _) = session(&mut h.client, create("paper-crossing", 1, 0)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    // Timeout 1 s, reaper period 250 ms: 2.5 s without a call is well past it.
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let r = h
        .client
        .get_spec(uav_env_proto::v1::GetSpecRequest { session_id: id })
        .await;
    assert_eq!(r.expect_err("reaped").code(), tonic::Code::NotFound);
}

/// Starts the binary with `args` on a free loopback port; the child and its address.
fn spawn_server(args: &[&str]) -> (std::process::Child, String) {
    let mut child = Command::new(server_binary())
        .args(["--port", "0", "--host", "127.0.0.1"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("first line");
    let v: serde_json::Value = serde_json::from_str(&line).expect("the first stdout line is JSON");
    let addr = v["listening"].as_str().expect("listening").to_string();
    (child, addr)
}

#[tokio::test]
async fn streams_without_deadlines_do_not_hold_up_the_drain() {
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;

    let (mut child, addr) = spawn_server(&["--shutdown-grace", "1"]);
    let channel = channel(&addr).await;
    // A health Watch and a reflection stream, both left open with no deadline.
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let mut watch = health
        .watch(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("watch")
        .into_inner();
    assert!(watch.message().await.expect("watch message").is_some());
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    })
    .await
    .expect("queue");
    let mut reflection = ServerReflectionClient::new(channel)
        .server_reflection_info(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .expect("reflection")
        .into_inner();
    assert!(reflection.message().await.expect("reply").is_some());

    let sent = Instant::now();
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    // 1 s of grace, then the open streams are closed and the process exits 0.
    let deadline = sent + Duration::from_secs(10);
    let code = loop {
        if let Some(code) = child.try_wait().expect("wait") {
            break code;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("server still draining 10 s after SIGTERM with open streams");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(code.success(), "exit status {code:?}");
    assert!(
        sent.elapsed() >= Duration::from_millis(900),
        "it waited for the grace period"
    );
    drop(tx);
}

#[test]
fn a_shutdown_grace_that_is_not_a_duration_is_refused_at_start() {
    for bad in ["-1", "nan", "inf", "1e9"] {
        let out = Command::new(server_binary())
            .args(["--port", "0", &format!("--shutdown-grace={bad}")])
            .stdin(Stdio::null())
            .output()
            .expect("run");
        assert!(!out.status.success(), "{bad} accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("--shutdown-grace"), "{bad}: {stderr}");
    }
}
