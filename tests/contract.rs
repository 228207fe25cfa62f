//! Every RPC, and every error code the contract names, each with a request that triggers it.

use tonic::Code;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

#[tokio::test]
async fn server_info_lists_versions_limits_and_presets() {
    let mut h = start(&["--max-sessions", "7"]).await;
    let info = h
        .client
        .get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("info")
        .into_inner();
    assert_eq!(info.protocol_version, "v1");
    assert!(!info.server_version.is_empty());
    assert_eq!(info.limits.expect("limits").max_sessions, 7);
    let names: Vec<_> = info.presets.iter().map(|p| p.name.as_str()).collect();
    for p in [
        "paper-crossing",
        "dense-static",
        "dynamic",
        "swarm-16",
        "city-3d",
    ] {
        assert!(names.contains(&p), "{p} missing from {names:?}");
    }
    assert!(info.presets.iter().all(|p| !p.description.is_empty()));
    assert!(info.capabilities.iter().any(|c| c == "step_stream"));
}

#[tokio::test]
async fn create_get_spec_reset_step_state_list_close() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 3, 11)).await;
    assert_eq!(id.len(), 32, "128-bit hex id");
    assert!(id.chars().all(|c| c.is_ascii_hexdigit()));
    assert_eq!(
        (spec.num_arenas, spec.uavs_per_arena, spec.act_dim),
        (3, 4, 2)
    );
    assert_eq!(spec.max_episode_steps, 300);
    assert_eq!(spec.reward_preset, "paper");
    let total: u32 = spec.obs_layout.iter().map(|s| s.length).sum();
    assert_eq!(total, spec.obs_dim);
    assert_eq!(spec.obs_low.len(), spec.obs_dim as usize);
    assert_eq!(spec.lidar.as_ref().expect("lidar").num_rays, 64);
    let lidar = spec
        .obs_layout
        .iter()
        .find(|s| s.name == "lidar")
        .expect("lidar segment");
    assert_eq!((lidar.length, lidar.low[0], lidar.high[0]), (64, 0.0, 1.0));

    let again = h
        .client
        .get_spec(pb::GetSpecRequest {
            session_id: id.clone(),
        })
        .await
        .expect("spec")
        .into_inner();
    assert_eq!(again.spec.as_ref(), Some(&spec));

    let r = h
        .client
        .reset(reset_all(&id))
        .await
        .expect("reset")
        .into_inner();
    let obs = r.observations.expect("obs");
    assert_eq!(obs.shape, vec![3, 4, spec.obs_dim as u64]);
    assert_eq!(obs.dtype, pb::DType::DtypeFloat32 as i32);
    let values = obs.to_f32_vec().expect("f32");
    assert!(
        values
            .iter()
            .zip(spec.obs_low.iter().cycle())
            .all(|(v, lo)| v >= lo)
    );
    assert!(
        values
            .iter()
            .zip(spec.obs_high.iter().cycle())
            .all(|(v, hi)| v <= hi)
    );
    assert_eq!(
        r.active.expect("active").to_bool_vec().expect("bool"),
        vec![true; 12]
    );

    let s = h
        .client
        .step(step_req(&id, &spec, &toward_targets(&spec, &values)))
        .await
        .expect("step")
        .into_inner();
    assert_eq!(s.step_index, 1);
    assert_eq!(
        s.observations.as_ref().expect("obs").shape,
        vec![3, 4, spec.obs_dim as u64]
    );
    for t in [
        &s.rewards,
        &s.terminated,
        &s.truncated,
        &s.active,
        &s.episode_start,
    ] {
        assert_eq!(t.as_ref().expect("tensor").shape, vec![3, 4]);
    }
    assert_eq!(s.arena_done.as_ref().expect("arena_done").shape, vec![3]);
    let rewards = s.rewards.expect("rewards").to_f32_vec().expect("f32");
    assert!(rewards.iter().all(|r| r.is_finite()));

    let st = h
        .client
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: id.clone(),
            arena: 2,
            include_trails: true,
            max_trail_points: 0,
        })
        .await
        .expect("state")
        .into_inner();
    assert_eq!(st.uavs.len(), 4);
    assert_eq!(
        st.obstacles.len(),
        4,
        "paper-crossing has 4 static obstacles"
    );
    assert_eq!(st.lidar.len(), 4);
    assert!(
        st.lidar
            .iter()
            .all(|l| l.hits.len() == 64 && l.ranges.len() == 64)
    );
    assert!(
        st.trails.iter().all(|t| t.points.len() == 2),
        "start + one step"
    );
    assert_eq!(st.episode_step, 1);

    let list = h
        .client
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .expect("list")
        .into_inner();
    assert_eq!(list.sessions.len(), 1);
    assert_eq!(list.sessions[0].steps, 1);
    assert_eq!(list.sessions[0].num_arenas, 3);

    h.client
        .close_session(pb::CloseSessionRequest {
            session_id: id.clone(),
        })
        .await
        .expect("close");
    h.client
        .close_session(pb::CloseSessionRequest {
            session_id: id.clone(),
        })
        .await
        .expect("closing twice is fine");
    let (code, _) = err(h.client.step(step_req(&id, &spec, &[0.0; 24])).await);
    assert_eq!(code, Code::NotFound);
    assert!(
        h.client
            .list_sessions(pb::ListSessionsRequest {})
            .await
            .expect("list")
            .into_inner()
            .sessions
            .is_empty()
    );
}

#[tokio::test]
async fn not_found_for_unknown_sessions_on_every_session_call() {
    let mut h = start(&[]).await;
    let (_, spec) = session(&mut h.client, create("paper-crossing", 1, 0)).await;
    let bogus = "00112233445566778899aabbccddeeff".to_string();
    let c = &mut h.client;
    assert_eq!(
        err(c
            .get_spec(pb::GetSpecRequest {
                session_id: bogus.clone()
            })
            .await)
        .0,
        Code::NotFound
    );
    assert_eq!(err(c.reset(reset_all(&bogus)).await).0, Code::NotFound);
    let (code, msg) = err(c.step(step_req(&bogus, &spec, &[0.0; 8])).await);
    assert_eq!(code, Code::NotFound);
    assert!(msg.contains(&bogus), "{msg}");
    let st = pb::GetArenaStateRequest {
        session_id: bogus.clone(),
        arena: 0,
        include_trails: false,
        max_trail_points: 0,
    };
    assert_eq!(err(c.get_arena_state(st).await).0, Code::NotFound);
    assert_eq!(
        err(c
            .close_session(pb::CloseSessionRequest { session_id: bogus })
            .await)
        .0,
        Code::NotFound
    );
}

#[tokio::test]
async fn invalid_argument_names_the_field_and_the_expected_shape() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 2, 0)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let c = &mut h.client;

    let wrong_shape = pb::StepRequest {
        session_id: id.clone(),
        actions: Some(f32_tensor(&[2, 4, 3], &[0.0; 24])),
        ..Default::default()
    };
    let (code, msg) = err(c.step(wrong_shape).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(
        msg.contains("actions") && msg.contains("[A=2, U=4, act_dim=2]"),
        "{msg}"
    );

    let wrong_dtype = pb::StepRequest {
        session_id: id.clone(),
        actions: Some(pb::Tensor::from_f64(vec![2, 4, 2], &[0.0; 16]).expect("tensor")),
        ..Default::default()
    };
    let (code, msg) = err(c.step(wrong_dtype).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.contains("DTYPE_FLOAT32"), "{msg}");

    let mut short = f32_tensor(&[2, 4, 2], &[0.0; 16]);
    short.data.truncate(60);
    let (code, msg) = err(c
        .step(pb::StepRequest {
            session_id: id.clone(),
            actions: Some(short),
            ..Default::default()
        })
        .await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.contains("actions"), "{msg}");

    let missing = pb::StepRequest {
        session_id: id.clone(),
        actions: None,
        ..Default::default()
    };
    assert_eq!(err(c.step(missing).await).0, Code::InvalidArgument);

    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut v = vec![0.0; 16];
        v[11] = bad;
        let (code, msg) = err(c.step(step_req(&id, &spec, &v)).await);
        assert_eq!(code, Code::InvalidArgument);
        assert!(msg.contains("actions[1, 1, 1]"), "{msg}");
    }

    let bad_mask = pb::ResetRequest {
        session_id: id.clone(),
        arena_mask: vec![true; 3],
        seeds: vec![],
    };
    let (code, msg) = err(c.reset(bad_mask).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.contains("arena_mask"), "{msg}");
    let bad_seed = pb::ResetRequest {
        session_id: id.clone(),
        arena_mask: vec![],
        seeds: vec![pb::ArenaSeed { arena: 5, seed: 1 }],
    };
    let (code, msg) = err(c.reset(bad_seed).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.contains("seeds[0].arena"), "{msg}");
    let st = pb::GetArenaStateRequest {
        session_id: id.clone(),
        arena: 9,
        include_trails: false,
        max_trail_points: 0,
    };
    assert_eq!(err(c.get_arena_state(st).await).0, Code::InvalidArgument);

    // The session still steps correctly after all of that.
    c.step(step_req(&id, &spec, &[0.1; 16]))
        .await
        .expect("still serving");
}

#[tokio::test]
async fn invalid_scenarios_and_modes_are_rejected_with_the_path() {
    let mut h = start(&[]).await;
    let c = &mut h.client;
    let cases = [
        (r#"{"uav": {"radius": -1}}"#, "uav.radius"),
        (
            r#"{"lidar": {"pattern": {"type": "planar", "rays": 0}}}"#,
            "lidar.pattern.rays",
        ),
        (r#"{"uav": {"count": 60}}"#, "uav.count"),
        (r#"{"uav": {"wings": 2}}"#, "wings"),
        (r#"{"dt": "fast"}"#, "dt"),
        (r#"not json"#, "config_json"),
        // A fixed layout: one point per UAV, each inside the box.
        (
            r#"{"layout": {"type": "fixed", "starts": [[18, 10, 2.5]], "targets": [[2, 10, 2.5]]}}"#,
            "layout.starts",
        ),
        (
            r#"{"layout": {"type": "fixed",
                "starts": [[18, 10, 2.5], [10, 18, 2.5], [2, 10, 2.5], [30, 2, 2.5]],
                "targets": [[2, 10, 2.5], [10, 2, 2.5], [18, 10, 2.5], [10, 18, 2.5]]}}"#,
            "config_json: layout.starts[3][0]: 30 m is not inside the box clear of the walls",
        ),
    ];
    for (json, path) in cases {
        let req = pb::CreateSessionRequest {
            config_json: json.into(),
            ..create("paper-crossing", 1, 0)
        };
        let (code, msg) = err(c.create_session(req).await);
        assert_eq!(code, Code::InvalidArgument, "{json}");
        assert!(msg.contains(path), "{json}: {msg}");
    }
    let (code, msg) = err(c.create_session(create("moon-base", 1, 0)).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(
        msg.contains("moon-base") && msg.contains("paper-crossing"),
        "{msg}"
    );

    let zero_autoreset = pb::CreateSessionRequest {
        autoreset_mode: 0,
        ..create("paper-crossing", 1, 0)
    };
    let (code, msg) = err(c.create_session(zero_autoreset).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.contains("autoreset_mode"), "{msg}");
    let zero_done = pb::CreateSessionRequest {
        agent_done_mode: 0,
        ..create("paper-crossing", 1, 0)
    };
    assert!(
        err(c.create_session(zero_done).await)
            .1
            .contains("agent_done_mode")
    );
    let respawn_disabled = pb::CreateSessionRequest {
        agent_done_mode: pb::AgentDoneMode::Respawn as i32,
        autoreset_mode: pb::AutoresetMode::Disabled as i32,
        ..create("paper-crossing", 1, 0)
    };
    assert_eq!(
        err(c.create_session(respawn_disabled).await).0,
        Code::InvalidArgument
    );
    assert_eq!(
        err(c.create_session(create("paper-crossing", 0, 0)).await).0,
        Code::InvalidArgument
    );
}

#[tokio::test]
async fn limits_are_resource_exhausted() {
    let mut h = start(&[
        "--max-sessions",
        "2",
        "--max-arenas-per-session",
        "16",
        "--max-message-bytes",
        "2000000",
    ])
    .await;
    let c = &mut h.client;
    let (code, msg) = err(c.create_session(create("paper-crossing", 17, 0)).await);
    assert_eq!(code, Code::ResourceExhausted);
    assert!(msg.contains("max_arenas_per_session"), "{msg}");

    let big = pb::CreateSessionRequest {
        config_json: r#"{"lidar": {"pattern": {"type": "planar", "rays": 4000}}}"#.into(),
        ..create("paper-crossing", 16, 0)
    };
    let (code, msg) = err(c.create_session(big).await);
    assert_eq!(code, Code::ResourceExhausted);
    assert!(msg.contains("max_message_bytes"), "{msg}");

    session(c, create("paper-crossing", 1, 0)).await;
    session(c, create("paper-crossing", 1, 0)).await;
    let (code, msg) = err(c.create_session(create("paper-crossing", 1, 0)).await);
    assert_eq!(code, Code::ResourceExhausted);
    assert!(msg.contains("2 sessions"), "{msg}");
}

#[tokio::test]
async fn step_before_reset_is_failed_precondition() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 2, 0)).await;
    let (code, msg) = err(h.client.step(step_req(&id, &spec, &[0.0; 16])).await);
    assert_eq!(code, Code::FailedPrecondition);
    assert!(msg.contains("Reset"), "{msg}");
}

#[tokio::test]
async fn another_client_cannot_see_or_step_a_session() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 1, 0)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let mut other = connect(h.server.addr()).await;
    let listed = other
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .expect("list")
        .into_inner();
    assert_eq!(listed.sessions.len(), 1);
    assert_ne!(
        listed.sessions[0].session_id, id,
        "ListSessions must not reveal ids"
    );
    assert!(
        !id.contains(&listed.sessions[0].session_id) || listed.sessions[0].session_id.len() < 16
    );
    let guess = listed.sessions[0].session_id.clone();
    assert_eq!(
        err(other.step(step_req(&guess, &spec, &[0.0; 8])).await).0,
        Code::NotFound
    );
    assert_eq!(
        err(other
            .close_session(pb::CloseSessionRequest { session_id: guess })
            .await)
        .0,
        Code::NotFound
    );
    // The owner is unaffected.
    h.client
        .step(step_req(&id, &spec, &[0.0; 8]))
        .await
        .expect("owner steps");
}

#[tokio::test]
async fn health_and_reflection_serve_generic_tools() {
    let h = start(&[]).await;
    let channel = channel(h.server.addr()).await;
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    for service in ["", "uav_env.v1.UavEnv"] {
        let r = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.into(),
            })
            .await
            .expect("health")
            .into_inner();
        assert_eq!(
            r.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32,
            "{service:?}"
        );
    }

    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let mut refl = ServerReflectionClient::new(channel);
    let req = tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut resp = refl
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .expect("reflection")
        .into_inner();
    let msg = resp
        .message()
        .await
        .expect("message")
        .expect("one response");
    let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else {
        panic!("unexpected reflection answer {msg:?}");
    };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"uav_env.v1.UavEnv"), "{names:?}");
    assert!(names.contains(&"grpc.health.v1.Health"), "{names:?}");
}

#[tokio::test]
async fn reflection_v1alpha_is_served_beside_v1() {
    // Python's grpcio-reflection client and older tools speak only v1alpha.
    use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse;
    let h = start(&[]).await;
    let channel = channel(h.server.addr()).await;
    let req = tonic_reflection::pb::v1alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::FileContainingSymbol(
            "uav_env.v1.UavEnv".into(),
        )),
    };
    let msg = ServerReflectionClient::new(channel)
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .expect("v1alpha reflection")
        .into_inner()
        .message()
        .await
        .expect("message")
        .expect("one response");
    let Some(MessageResponse::FileDescriptorResponse(files)) = msg.message_response else {
        panic!("unexpected v1alpha answer {msg:?}");
    };
    assert!(!files.file_descriptor_proto.is_empty());
}
