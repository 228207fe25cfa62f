//! The contract at the edges of client input, against the binary: Reset seeds, the returned
//! `scenario_json` taken back, bounded echoes of client strings, limits of 0, start-up flag
//! checks, and the status codes of oversize and undecodable messages.

use std::process::{Command, Stdio};

use tonic::Code;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

fn seed(arena: u32, seed: u64) -> pb::ArenaSeed {
    pb::ArenaSeed { arena, seed }
}

#[tokio::test]
async fn reset_seeds_are_listed_once_and_only_for_reset_arenas() {
    let mut h = start(&[]).await;
    let (id, _) = session(&mut h.client, create("open", 3, 0)).await;
    let reset = |mask: Vec<bool>, seeds| pb::ResetRequest {
        session_id: id.clone(),
        arena_mask: mask,
        seeds,
    };
    let (code, msg) = err(h
        .client
        .reset(reset(vec![], vec![seed(1, 5), seed(1, 6)]))
        .await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.starts_with("seeds[1].arena: "), "{msg}");
    assert!(msg.contains("seeds[0]"), "{msg}");
    let masked = reset(vec![true, false, true], vec![seed(1, 5)]);
    let (code, msg) = err(h.client.reset(masked).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.starts_with("seeds[0].arena: "), "{msg}");
    assert!(msg.contains("arena_mask[1]"), "{msg}");
    let fine = reset(vec![true, false, true], vec![seed(0, 1), seed(2, 2)]);
    h.client
        .reset(fine)
        .await
        .expect("distinct seeds of reset arenas");
}

#[tokio::test]
async fn every_presets_scenario_json_is_accepted_back_unchanged() {
    let mut h = start(&[]).await;
    let info = h
        .client
        .get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("info")
        .into_inner();
    assert!(info.presets.len() >= 6);
    for p in &info.presets {
        // With the preset named, and alone (on the default preset).
        for preset in [p.name.as_str(), ""] {
            let (a, spec) = session(&mut h.client, create(&p.name, 2, 9)).await;
            let what = format!("{} as config_json with preset {preset:?}", p.name);
            let mut req = create(preset, 2, 9);
            req.config_json = spec.scenario_json.clone();
            let r = h.client.create_session(req).await;
            let r = r
                .unwrap_or_else(|e| panic!("{what}: {}", e.message()))
                .into_inner();
            let (b, mut again) = (r.session_id, r.spec.expect("spec"));
            again.preset = spec.preset.clone();
            assert_eq!(again, spec, "{what}: another spec");
            let ra = h
                .client
                .reset(reset_all(&a))
                .await
                .expect("reset")
                .into_inner();
            let rb = h
                .client
                .reset(reset_all(&b))
                .await
                .expect("reset")
                .into_inner();
            assert_eq!(
                ra.observations, rb.observations,
                "{what}: reset observations"
            );
            let obs = ra.observations.expect("obs").to_f32_vec().expect("f32");
            let actions = toward_targets(&spec, &obs);
            for _ in 0..3 {
                let sa = h
                    .client
                    .step(step_req(&a, &spec, &actions))
                    .await
                    .expect("step");
                let sb = h
                    .client
                    .step(step_req(&b, &spec, &actions))
                    .await
                    .expect("step");
                assert!(
                    step_bytes(sa.get_ref()) == step_bytes(sb.get_ref()),
                    "{what}: steps differ"
                );
            }
            for session_id in [a, b] {
                let close = pb::CloseSessionRequest { session_id };
                h.client.close_session(close).await.expect("close");
            }
        }
    }
}

#[tokio::test]
async fn error_messages_echo_only_a_bounded_prefix_of_client_input() {
    let mut h = start(&[]).await;
    let big = "x".repeat(1 << 20);
    let with_config = |json: String| pb::CreateSessionRequest {
        config_json: json,
        ..create("open", 1, 0)
    };
    let mut failures = vec![
        (
            "session id",
            err(h
                .client
                .get_spec(pb::GetSpecRequest {
                    session_id: big.clone(),
                })
                .await),
        ),
        (
            "preset",
            err(h.client.create_session(create(&big, 1, 0)).await),
        ),
        (
            "unknown key",
            err(h
                .client
                .create_session(with_config(format!(r#"{{"{big}": 1}}"#)))
                .await),
        ),
        (
            "string value",
            err(h
                .client
                .create_session(with_config(format!(r#"{{"uav": {{"radius": "{big}"}}}}"#)))
                .await),
        ),
        (
            "variant",
            err(h
                .client
                .create_session(with_config(format!(r#"{{"layout": {{"type": "{big}"}}}}"#)))
                .await),
        ),
    ];
    let closed = pb::CloseSessionRequest {
        session_id: big.clone(),
    };
    failures.push(("close", err(h.client.close_session(closed).await)));
    for (what, (code, msg)) in failures {
        assert_ne!(code, Code::Ok);
        assert!(
            msg.len() <= 1100,
            "{what}: a {} byte message: {}…",
            msg.len(),
            &msg[..200]
        );
        assert!(msg.contains("xxxxxxxx"), "{what}: {msg}");
    }
}

#[tokio::test]
async fn limits_of_zero_mean_no_limit() {
    let mut h = start(&[
        "--max-sessions",
        "0",
        "--max-arenas-per-session",
        "0",
        "--max-message-bytes",
        "0",
    ])
    .await;
    let limits = h
        .client
        .get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("info")
        .into_inner()
        .limits
        .expect("limits");
    assert_eq!(
        (
            limits.max_sessions,
            limits.max_arenas_per_session,
            limits.max_message_bytes
        ),
        (0, 0, 0)
    );
    // More sessions than the default 64, and more arenas than the default 4096.
    for _ in 0..70 {
        session(&mut h.client, create("open", 1, 0)).await;
    }
    let (id, _) = session(&mut h.client, create("open", 5000, 0)).await;
    h.client
        .reset(reset_all(&id))
        .await
        .expect("reset 5000 arenas");
}

/// Runs the binary with `args`, expecting it to refuse to start; its stderr.
fn refused_start(args: &[&str]) -> String {
    let out = Command::new(server_binary())
        .args(["--port", "0"])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run");
    assert!(!out.status.success(), "{args:?} started");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn connection_flags_are_checked_at_start() {
    let e = refused_start(&["--max-connections", "0"]);
    assert!(e.contains("--max-connections must be at least 1"), "{e}");
    let e = refused_start(&["--max-connections", "1000000000000"]);
    assert!(
        e.contains("--max-connections") && e.contains("RLIMIT_NOFILE"),
        "{e}"
    );
    for bad in ["0", "nan", "-1", "1e9"] {
        let e = refused_start(&[&format!("--handshake-timeout={bad}")]);
        assert!(e.contains("--handshake-timeout must be"), "{bad}: {e}");
    }
    let e = refused_start(&["--keepalive-interval", "inf"]);
    assert!(e.contains("--keepalive-interval must be"), "{e}");
}

#[tokio::test]
async fn oversize_requests_are_resource_exhausted_and_undecodable_ones_internal() {
    let mut h = start(&["--max-message-bytes", "4096"]).await;
    let big = pb::GetSpecRequest {
        session_id: "x".repeat(10_000),
    };
    let (code, msg) = err(h.client.get_spec(big.clone()).await);
    assert_eq!(code, Code::ResourceExhausted, "{msg}");
    assert!(msg.contains("max_message_bytes"), "{msg}");
    // The same over StepStream ends the stream with that status.
    let steps = tokio_stream::iter([pb::StepRequest {
        session_id: "x".repeat(10_000),
        ..Default::default()
    }]);
    let mut replies = h
        .client
        .step_stream(steps)
        .await
        .expect("stream")
        .into_inner();
    let (code, msg) = match replies.message().await {
        Err(s) => (s.code(), s.message().to_string()),
        Ok(r) => panic!("an oversize step was answered: {r:?}"),
    };
    assert_eq!(code, Code::ResourceExhausted, "{msg}");

    // An ArenaSeed's bytes (field 1 a varint) where GetSpecRequest has a string.
    let mut raw = tonic::client::Grpc::new(channel(h.server.addr()).await);
    raw.ready().await.expect("ready");
    let codec = tonic_prost::ProstCodec::<pb::ArenaSeed, pb::GetSpecResponse>::default();
    let path = http::uri::PathAndQuery::from_static("/uav_env.v1.UavEnv/GetSpec");
    let r = raw
        .unary(tonic::Request::new(seed(5, 0)), path, codec)
        .await;
    let (code, msg) = err(r);
    assert_eq!(code, Code::Internal, "{msg}");
}
