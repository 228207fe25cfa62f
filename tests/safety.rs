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
