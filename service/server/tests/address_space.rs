//! The default memory budget respects RLIMIT_AS: a server started under `ulimit -v` refuses a
//! session larger than the room the limit leaves (RESOURCE_EXHAUSTED naming --memory-budget)
//! instead of admitting it and aborting when its allocations cannot be mapped, and keeps
//! serving.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use tonic::Code;
use uav_env_proto::v1 as pb;
use uav_env_proto::v1::uav_env_client::UavEnvClient;
use uav_env_server::admission;

/// The address-space limit of the child server, KiB (`ulimit -v`).
const LIMIT_KIB: u64 = 1536 << 10;

/// A paper-crossing config with many rays and the fewest arenas whose estimate reaches `bytes`
/// (the estimate grows by one arena's bytes per arena, so it stays under the 2 GiB a session
/// may hold).
fn session_of_at_least(bytes: u64) -> (String, u32) {
    let json = r#"{"lidar": {"pattern": {"type": "planar", "rays": 1024}}}"#.to_string();
    let cfg = uav_sim::scenario::load(
        Some("paper-crossing"),
        Some(serde_json::from_str(&json).expect("json")),
    )
    .expect("valid");
    let estimate = |a: u32| admission::session_memory_bytes(&cfg, u64::from(a));
    let per_arena = estimate(2) - estimate(1);
    let mut arenas = (bytes.saturating_sub(estimate(1)) / per_arena) as u32 + 1;
    while estimate(arenas) < bytes {
        arenas += 1;
    }
    (json, arenas)
}

#[tokio::test]
async fn a_server_under_ulimit_v_refuses_what_it_could_not_map() {
    let limit = LIMIT_KIB << 10;
    // 80 % of the limit: more than any budget the limit leaves room for, less than the
    // 2 GiB a session may hold.
    let (json, arenas) = session_of_at_least(limit / 5 * 4);
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {LIMIT_KIB} && exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_uav-env-server"))
        .args([
            "--port",
            "0",
            "--max-step-work",
            "0",
            "--max-message-bytes",
            "0",
            "--max-arenas-per-session",
            "0",
            "--log-format",
            "json",
            "--exit-on-stdin-eof",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the server under ulimit -v");
    let mut first = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut first)
        .expect("the announcement");
    let announced: serde_json::Value = serde_json::from_str(&first).expect("json line");
    let addr = announced["listening"]
        .as_str()
        .expect("listening")
        .to_string();
    // The budget it logged: within the limit.
    let mut stderr = BufReader::new(child.stderr.take().expect("stderr"));
    let budget_mib = loop {
        let mut line = String::new();
        assert!(
            stderr.read_line(&mut line).expect("a log line") > 0,
            "no settings logged"
        );
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
            continue;
        };
        if let Some(b) = v["fields"]["memory_budget_mib"].as_u64() {
            break b;
        }
    };
    assert!(
        budget_mib << 20 <= limit / 4 * 3,
        "budget {budget_mib} MiB under a {} MiB address-space limit",
        limit >> 20
    );

    let mut c = UavEnvClient::connect(format!("http://{addr}"))
        .await
        .expect("connect");
    let refused = c
        .create_session(pb::CreateSessionRequest {
            preset: "paper-crossing".into(),
            config_json: json,
            num_arenas: arenas,
            autoreset_mode: pb::AutoresetMode::NextStep as i32,
            agent_done_mode: pb::AgentDoneMode::Wait as i32,
            ..Default::default()
        })
        .await
        .expect_err("more than the address space leaves room for");
    assert_eq!(refused.code(), Code::ResourceExhausted, "{refused:?}");
    assert!(refused.message().contains("--memory-budget"), "{refused:?}");
    c.get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("still serving");
    drop(child.stdin.take());
    let status = child.wait().expect("the server exits");
    assert!(status.success(), "{status}");
}
