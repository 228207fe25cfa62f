//! The safety layer and LiDAR faults over the wire: the capability, bad sections refused with
//! the field's path, and a shielded head-on pair whose overrides and metrics reach the client.

use tonic::Code;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

#[tokio::test]
async fn server_info_advertises_the_shield_and_the_faults() {
    let mut h = start(&[]).await;
    let info = h
        .client
        .get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("info")
        .into_inner();
    assert!(info.protocol_minor >= 3, "{}", info.protocol_minor);
    for c in ["safety_shield", "lidar_faults"] {
        assert!(info.capabilities.iter().any(|x| x == c), "{c} missing");
    }
}

#[tokio::test]
async fn bad_safety_and_fault_sections_are_invalid_argument_naming_the_field() {
    let mut h = start(&[]).await;
    let cases = [
        (
            r#"{"safety": {"mode": "shield", "horizon": -1}}"#,
            "safety.horizon",
        ),
        (r#"{"safety": {"margin": -0.1}}"#, "safety.margin"),
        (r#"{"safety": {"mode": "always"}}"#, "safety.mode"),
        (r#"{"safety": {"cooperative": true}}"#, "safety.cooperative"),
        (
            r#"{"lidar": {"faults": {"frozen": {"probability": 1.5}}}}"#,
            "lidar.faults.frozen.probability",
        ),
        (
            r#"{"lidar": {"faults": {"blackout": {"steps": 0}}}}"#,
            "lidar.faults.blackout.steps",
        ),
        (
            r#"{"reward": {"intervention_penalty": 1e9}}"#,
            "reward.intervention_penalty",
        ),
    ];
    for (json, path) in cases {
        let req = pb::CreateSessionRequest {
            config_json: json.into(),
            ..create("paper-crossing", 1, 0)
        };
        let (code, msg) = err(h.client.create_session(req).await);
        assert_eq!(code, Code::InvalidArgument, "{json}");
        assert!(msg.contains(path), "{json}: {msg}");
    }
}

#[tokio::test]
async fn a_shielded_head_on_pair_reports_its_overrides_and_never_collides() {
    let mut h = start(&[]).await;
    let c = &mut h.client;
    let req = pb::CreateSessionRequest {
        preset: "open".into(),
        config_json: r#"{"uav": {"count": 2},
            "layout": {"type": "circle", "radius": 8, "jitter": 0, "random_rotation": false},
            "safety": {"mode": "shield", "observe": "active"}}"#
            .into(),
        ..create("open", 2, 7)
    };
    let (id, spec) = session(c, req).await;
    let active = spec
        .obs_layout
        .iter()
        .find(|s| s.name == "daa_active")
        .expect("daa_active segment")
        .offset as usize;
    let od = spec.obs_dim as usize;
    let mut obs = c
        .reset(reset_all(&id))
        .await
        .expect("reset")
        .into_inner()
        .observations
        .expect("obs")
        .to_f32_vec()
        .expect("f32");
    let (mut overrides, mut ends) = (0, Vec::new());
    for _ in 0..200 {
        let r = c
            .step(step_req(&id, &spec, &toward_targets(&spec, &obs)))
            .await
            .expect("step")
            .into_inner();
        obs = r.observations.expect("obs").to_f32_vec().expect("f32");
        // Flat indices arena * U + uav, and the observation agrees with them.
        for (k, row) in obs.chunks(od).enumerate() {
            let listed = r.safety_overrides.contains(&(k as u32));
            assert_eq!(row[active] == 1.0, listed, "row {k}");
        }
        overrides += r.safety_overrides.len();
        ends.extend(r.episode_ends);
        if ends.len() == 4 {
            break;
        }
    }
    assert!(overrides > 0);
    assert_eq!(ends.len(), 4, "both UAVs of both arenas finish");
    for e in ends {
        let m = e.metrics.expect("metrics");
        assert!(m.reached && !m.collided, "{m:?}");
        assert!(m.intervention_steps >= m.interventions && m.interventions > 0);
        assert!(m.min_time_to_collision_s < 1.0);
    }
}

/// The shielded head-on pair of `a_shielded_head_on_pair_...`, with the `daa_active` segment
/// (the sim's own record of each UAV's flag, written into its observation).
const HEAD_ON: &str = r#"{"uav": {"count": 2},
    "layout": {"type": "circle", "radius": 8, "jitter": 0, "random_rotation": false},
    "safety": {"mode": "shield", "observe": "active"}}"#;

/// How a trajectory of the Rust client is stepped.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Path {
    /// Unary Step calls, tensors in the messages.
    Unary,
    /// StepStream, tensors in the messages.
    Stream,
    /// StepStream messages without tensors, the tensors in shared memory.
    Shared,
    /// The shared memory's doorbell.
    Doorbell,
}

/// `StepOutput.safety_overrides` of every step of 120 steps of two shielded head-on pairs flown
/// at their targets, stepped along `path`; each step checked against the observations'
/// `daa_active` flags and, on the unary path, against GetArenaState's `safety_override`.
async fn overrides_along(client: &uav_env_client::Client, path: Path) -> Vec<Vec<bool>> {
    let session = client
        .create_session(uav_env_client::SessionOptions {
            config_json: Some(HEAD_ON.into()),
            seed: 7,
            ..uav_env_client::SessionOptions::new("open", 2)
        })
        .await
        .expect("create");
    let spec = session.spec().clone();
    let flag = session
        .obs_segment("daa_active")
        .expect("daa_active")
        .offset as usize;
    let od = session.obs_dim();
    let mut obs = session.reset(None, &[]).await.expect("reset").observations;
    let mut stream = match path {
        Path::Unary => None,
        Path::Stream => Some(session.stream()),
        Path::Shared => Some(session.stream_shared_with(false).await.expect("map")),
        Path::Doorbell => Some(session.stream_shared().await.expect("map")),
    };
    if let Some(s) = &stream {
        assert_eq!(
            s.uses_shared_memory(),
            matches!(path, Path::Shared | Path::Doorbell)
        );
        assert_eq!(s.uses_doorbell(), path == Path::Doorbell);
    }
    let mut all = Vec::new();
    for _ in 0..120 {
        let actions = toward_targets(&spec, &obs);
        let out = match &mut stream {
            None => session.step(&actions).await,
            Some(s) => s.step(&actions).await,
        }
        .expect("step");
        for (k, row) in out.observations.chunks(od).enumerate() {
            assert_eq!(
                row[flag] == 1.0,
                out.safety_overrides[k],
                "{path:?} row {k}"
            );
        }
        if path == Path::Unary {
            for arena in 0..2 {
                let state = session.state(arena, false).await.expect("state");
                for (u, uav) in state.uavs.iter().enumerate() {
                    let listed = out.safety_overrides[arena as usize * 2 + u];
                    assert_eq!(uav.safety_override, listed, "arena {arena} uav {u}");
                }
            }
        }
        obs = out.observations;
        all.push(out.safety_overrides);
    }
    if let Some(s) = stream {
        s.close().await.expect("close stream");
    }
    session.close().await.expect("close");
    all
}

#[tokio::test]
async fn every_step_path_carries_the_overrides_and_the_arena_state_shows_them() {
    let h = start(&[]).await;
    let client = uav_env_client::Client::connect(h.server.addr())
        .await
        .expect("connect");
    let unary = overrides_along(&client, Path::Unary).await;
    let flagged = unary.iter().filter(|s| s.contains(&true)).count();
    assert!(flagged > 0, "the shield must act on some step");
    assert!(flagged < unary.len(), "and stay out of others");
    for path in [Path::Stream, Path::Shared, Path::Doorbell] {
        assert_eq!(overrides_along(&client, path).await, unary, "{path:?}");
    }
}

#[tokio::test]
async fn each_agent_view_sees_the_arenas_where_its_uav_was_overridden() {
    let mut h = start(&[]).await;
    let req = pb::CreateSessionRequest {
        preset: "open".into(),
        config_json: HEAD_ON.into(),
        agent_done_mode: pb::AgentDoneMode::Respawn as i32,
        ..create("open", 2, 7)
    };
    // The reference: one client stepping the batch, recording each step's flat overrides.
    let (plain, spec) = session(&mut h.client, req.clone()).await;
    let first = h.client.reset(reset_all(&plain)).await.expect("reset");
    let mut obs = first
        .into_inner()
        .observations
        .expect("obs")
        .to_f32_vec()
        .expect("f32");
    let (mut actions, mut reference) = (Vec::new(), Vec::new());
    for _ in 0..120 {
        let a = toward_targets(&spec, &obs);
        let r = h
            .client
            .step(step_req(&plain, &spec, &a))
            .await
            .expect("step")
            .into_inner();
        obs = r.observations.expect("obs").to_f32_vec().expect("f32");
        reference.push(r.safety_overrides);
        actions.push(a);
    }
    assert!(
        reference.iter().any(|o| !o.is_empty()),
        "the shield must act"
    );
    // Two learners, one per UAV, step the same scenario with the same actions.
    let (shared, _) = session(&mut h.client, req).await;
    let (mut c0, mut c1) = (h.client.clone(), h.client.clone());
    let t0 = attach(&mut c0, &shared, 0).await;
    let t1 = attach(&mut c1, &shared, 1).await;
    let reset = |t: &str| pb::AgentResetRequest {
        session_id: shared.clone(),
        attachment_id: t.into(),
    };
    let (r0, r1) = tokio::join!(c0.agent_reset(reset(&t0)), c1.agent_reset(reset(&t1)));
    r0.expect("agent reset 0");
    r1.expect("agent reset 1");
    let (d, u) = (spec.act_dim as usize, 2);
    let step = |t: &str, a: &[f32], uav: usize| {
        let mine: Vec<f32> = (0..2)
            .flat_map(|arena| a[(arena * u + uav) * d..(arena * u + uav + 1) * d].to_vec())
            .collect();
        pb::AgentStepRequest {
            session_id: shared.clone(),
            attachment_id: t.into(),
            actions: Some(f32_tensor(&[2, d as u64], &mine)),
        }
    };
    for (k, a) in actions.iter().enumerate() {
        let (r0, r1) = tokio::join!(
            c0.agent_step(step(&t0, a, 0)),
            c1.agent_step(step(&t1, a, 1))
        );
        for (uav, r) in [r0, r1].into_iter().enumerate() {
            let got = r.expect("agent step").into_inner().safety_overrides;
            let expected: Vec<u32> = reference[k]
                .iter()
                .filter(|&&flat| flat as usize % u == uav)
                .map(|&flat| flat / u as u32)
                .collect();
            assert_eq!(got, expected, "step {k} uav {uav}");
        }
    }
}

async fn attach(c: &mut Client, id: &str, uav: u32) -> String {
    c.attach_agent(pb::AttachAgentRequest {
        session_id: id.into(),
        uav,
    })
    .await
    .expect("attach")
    .into_inner()
    .attachment_id
}

type Client = pb::uav_env_client::UavEnvClient<tonic::transport::Channel>;
