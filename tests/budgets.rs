//! Budgets admitted up front: the server-wide `--memory-budget` (sessions and shared-memory
//! files are charged before they are allocated, closing gives the charge back) and the per-step
//! `--max-step-work`, both refused at creation with RESOURCE_EXHAUSTED naming the flag; and
//! a mapping session whose GetArenaState maps would outgrow `--max-message-bytes`, refused
//! naming `mapping.cell_size`.

use tonic::Code;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// 64 paper-crossing arenas: about 4.2 MiB by the server's estimate
/// (`service/server/tests/memory_estimate.rs`), so a 10 MiB budget holds two of them.
fn medium() -> pb::CreateSessionRequest {
    create("paper-crossing", 64, 1)
}

#[tokio::test]
async fn sessions_are_refused_past_the_memory_budget_and_fit_again_after_a_close() {
    let mut h = start(&["--memory-budget", "10MiB"]).await;
    let c = &mut h.client;
    let (first, spec) = session(c, medium()).await;
    let (second, _) = session(c, medium()).await;
    let (code, msg) = err(c.create_session(medium()).await);
    assert_eq!(code, Code::ResourceExhausted, "{msg}");
    assert!(msg.contains("--memory-budget"), "{msg}");
    assert!(msg.contains("this session needs about"), "{msg}");
    assert!(msg.contains("of 10 MiB left"), "{msg}");

    // The refusal costs the sessions already there nothing.
    c.reset(reset_all(&first)).await.expect("reset the first");
    let values = vec![0.0; (64 * spec.uavs_per_arena * spec.act_dim) as usize];
    let r = c
        .step(step_req(&first, &spec, &values))
        .await
        .expect("step the first")
        .into_inner();
    assert_eq!(r.step_index, 1);
    let listed = c
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .expect("list")
        .into_inner();
    assert_eq!(listed.sessions.len(), 2);

    // A close gives the charge back: one more fits, and then no more.
    c.close_session(pb::CloseSessionRequest { session_id: second })
        .await
        .expect("close");
    session(c, medium()).await;
    let (code, _) = err(c.create_session(medium()).await);
    assert_eq!(code, Code::ResourceExhausted);
}

#[tokio::test]
async fn a_patrol_session_too_big_for_the_budget_is_refused() {
    let mut h = start(&["--memory-budget", "64MiB", "--max-step-work", "0"]).await;
    // 64 obstacles patrolling through 64 waypoints each, in 4096 arenas: ~430 MiB of patrol
    // polylines, which the old estimate did not count.
    let patrols: Vec<_> = (0..64)
        .map(|k| {
            let (x, y) = (2.0 + (k % 8) as f64 * 2.0, 2.0 + (k / 8) as f64 * 2.0);
            let waypoints: Vec<[f64; 3]> = (0..64).map(|w| [x + 0.01 * w as f64, y, 5.0]).collect();
            serde_json::json!({
                "shape": {"type": "sphere", "radius": 0.2},
                "center": [x, y, 5.0],
                "motion": {"type": "patrol", "waypoints": waypoints, "speed": 1.0},
            })
        })
        .collect();
    let req = pb::CreateSessionRequest {
        config_json: serde_json::json!({"obstacles": {"fixed": patrols}}).to_string(),
        ..create("open", 4096, 0)
    };
    let (code, msg) = err(h.client.create_session(req.clone()).await);
    assert_eq!(code, Code::ResourceExhausted, "{msg}");
    assert!(msg.contains("--memory-budget"), "{msg}");
    let needs: u64 = msg
        .split("needs about ")
        .nth(1)
        .and_then(|m| m.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no amount in {msg}"));
    assert!(needs > 400, "the patrol polylines are counted: {msg}");
    // The same scenario in 64 arenas fits.
    session(
        &mut h.client,
        pb::CreateSessionRequest {
            num_arenas: 64,
            ..req
        },
    )
    .await;
}

#[tokio::test]
async fn a_session_whose_step_costs_too_much_work_is_refused() {
    let mut h = start(&["--max-step-work", "100000000"]).await;
    let heavy = |arenas| pb::CreateSessionRequest {
        config_json: r#"{"lidar": {"pattern": {"type": "volumetric", "rows": 64, "cols": 64}}}"#
            .into(),
        ..create("city-3d", arenas, 0)
    };
    let (code, msg) = err(h.client.create_session(heavy(64)).await);
    assert_eq!(code, Code::ResourceExhausted, "{msg}");
    assert!(msg.contains("--max-step-work = 100000000"), "{msg}");
    assert!(msg.contains("64 arenas"), "{msg}");
    assert!(msg.contains("fewer arenas"), "{msg}");
    // A quarter of it fits.
    session(&mut h.client, heavy(16)).await;
}

#[tokio::test]
async fn the_default_step_work_limit_admits_the_documented_configurations() {
    // Every preset at 256 arenas (the largest batch the README and benchmarks use), and every
    // planar preset at the default 4096 arenas per session, passes every check before the
    // memory budget's: a 1 MiB budget then refuses it, naming the budget and not the step
    // work, and nothing is allocated. city-3d (volumetric LiDAR, ~0.13 ms per arena step on
    // one core) is admitted up to ~750 arenas per session.
    let mut h = start(&["--memory-budget", "1MiB"]).await;
    let presets = [
        "paper-crossing",
        "dense-static",
        "dynamic",
        "swarm-16",
        "city-3d",
        "open",
    ];
    for (p, arenas) in presets.iter().map(|p| (*p, 256)).chain(
        presets
            .iter()
            .filter(|p| **p != "city-3d")
            .map(|p| (*p, 4096)),
    ) {
        let (code, msg) = err(h.client.create_session(create(p, arenas, 0)).await);
        assert_eq!(code, Code::ResourceExhausted, "{p} x {arenas}: {msg}");
        assert!(msg.contains("--memory-budget"), "{p} x {arenas}: {msg}");
    }
    let (code, msg) = err(h.client.create_session(create("city-3d", 4096, 0)).await);
    assert_eq!(code, Code::ResourceExhausted, "{msg}");
    assert!(msg.contains("--max-step-work"), "{msg}");
}

#[tokio::test]
async fn bad_budget_flags_are_refused_at_start() {
    let out = std::process::Command::new(server_binary())
        .args(["--port", "0", "--memory-budget", "2 parsecs"])
        .output()
        .expect("run the server");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--memory-budget"), "{stderr}");
    assert!(stderr.contains("unknown unit"), "{stderr}");
}

/// A mapping session whose GetArenaState maps could not fit one message is refused at
/// creation, naming the cell size; the same scenario with coarser cells is admitted and its
/// maps arrive.
#[tokio::test]
async fn a_session_whose_maps_outgrow_a_message_is_refused_by_cell_size() {
    let mut h = start(&["--max-message-bytes", "1048576"]).await;
    let mapped = |cell: f64| pb::CreateSessionRequest {
        config_json: serde_json::json!({"mapping": {"enabled": true, "cell_size": cell}})
            .to_string(),
        ..create("paper-crossing", 1, 0)
    };
    // 20 m / 0.04 m = 500 cells a side: 5 x 250,000 bytes of maps, over 1 MiB.
    let (code, msg) = err(h.client.create_session(mapped(0.04)).await);
    assert_eq!(code, Code::ResourceExhausted, "{msg}");
    assert!(msg.starts_with("mapping.cell_size"), "{msg}");
    assert!(msg.len() < 1024, "{msg}");
    // 0.05 m: 5 x 160,000 bytes fit.
    let (id, _) = session(&mut h.client, mapped(0.05)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let state = h
        .client
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: id,
            arena: 0,
            ..Default::default()
        })
        .await
        .expect("the maps fit one message")
        .into_inner();
    let maps = state.maps.expect("maps");
    assert_eq!(maps.cells.expect("cells").shape, vec![4, 1, 400, 400]);
}
