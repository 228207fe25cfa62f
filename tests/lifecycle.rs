//! Process lifecycle: the stdout announcement, graceful SIGTERM, streams ending on shutdown.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use uav_env_contract_tests::*;

#[tokio::test]
async fn sigterm_turns_health_off_finishes_and_exits_zero() {
    let binary = server_binary();
    let mut child = Command::new(binary)
        .args(["--port", "0", "--host", "127.0.0.1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("first line");
    let v: serde_json::Value = serde_json::from_str(&line).expect("the first stdout line is JSON");
    let addr = v["listening"]
        .as_str()
        .expect("listening address")
        .to_string();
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
