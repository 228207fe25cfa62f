//! Determinism over the wire: one seed gives identical bytes in two sessions, over unary and
//! streaming calls, and in two server processes.

use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// Steps a fresh `dynamic` session with a fixed action pattern and returns every output byte.
async fn trajectory(h: &mut Harness, seed: u64, stream: bool) -> Vec<u8> {
    let mut req = create("dynamic", 4, seed);
    req.config_json = r#"{"lidar": {"noise_std": 0.1, "dropout": 0.05}}"#.into();
    let (id, spec) = session(&mut h.client, req).await;
    let r = h
        .client
        .reset(reset_all(&id))
        .await
        .expect("reset")
        .into_inner();
    let mut bytes = r.observations.expect("obs").data;
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    let actions = |k: usize| -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7 + k * 13) % 17) as f32 / 8.0) - 1.0)
            .collect()
    };
    if stream {
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        let mut out = h
            .client
            .step_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .expect("stream")
            .into_inner();
        for k in 0..60 {
            tx.send(step_req(&id, &spec, &actions(k)))
                .await
                .expect("send");
            let s = out.message().await.expect("message").expect("response");
            bytes.extend(step_bytes(&s));
        }
    } else {
        for k in 0..60 {
            let s = h
                .client
                .step(step_req(&id, &spec, &actions(k)))
                .await
                .expect("step")
                .into_inner();
            bytes.extend(step_bytes(&s));
        }
    }
    bytes
}

#[tokio::test]
async fn same_seed_same_bytes_across_sessions_calls_and_processes() {
    let mut a = start(&["--threads", "1"]).await;
    let mut b = start(&["--threads", "2"]).await;
    let unary = trajectory(&mut a, 42, false).await;
    assert_eq!(
        unary,
        trajectory(&mut a, 42, false).await,
        "two sessions, one server"
    );
    assert_eq!(
        unary,
        trajectory(&mut a, 42, true).await,
        "StepStream equals unary Step"
    );
    assert_eq!(
        unary,
        trajectory(&mut b, 42, false).await,
        "another server process"
    );
    assert_ne!(
        unary,
        trajectory(&mut b, 43, false).await,
        "another seed differs"
    );
}

#[tokio::test]
async fn per_arena_seeds_reproduce_a_fresh_session() {
    // Reseeding arena 0 with s equals arena 0 of a fresh session with seed s.
    let mut h = start(&[]).await;
    let (id, _) = session(&mut h.client, create("paper-crossing", 2, 1)).await;
    let reseeded = pb::ResetRequest {
        session_id: id,
        arena_mask: vec![],
        seeds: vec![pb::ArenaSeed { arena: 0, seed: 77 }],
    };
    let a = h
        .client
        .reset(reseeded)
        .await
        .expect("reset")
        .into_inner()
        .observations
        .expect("obs")
        .data;
    let (fresh, _) = session(&mut h.client, create("paper-crossing", 1, 77)).await;
    let b = h
        .client
        .reset(reset_all(&fresh))
        .await
        .expect("reset")
        .into_inner()
        .observations
        .expect("obs")
        .data;
    assert_eq!(&a[..b.len()], &b[..]);
}
