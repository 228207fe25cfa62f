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

/// The encoded responses of a full Reset, two steps, and a Reset of some arenas with new seeds,
/// of a 64-arena `city-3d` session on a one-thread server with `flags`.
async fn resets(flags: &[&str]) -> Vec<Vec<u8>> {
    use prost::Message;
    let mut args = vec!["--threads", "1", "--max-step-work", "0"];
    args.extend_from_slice(flags);
    let mut h = start(&args).await;
    let (id, spec) = session(&mut h.client, create("city-3d", 64, 21)).await;
    let mut out = Vec::new();
    let full = h.client.reset(reset_all(&id)).await.expect("reset");
    out.push(full.into_inner().encode_to_vec());
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    for k in 0..2 {
        let actions: Vec<f32> = (0..n).map(|i| ((i + k) % 5) as f32 / 4.0 - 0.5).collect();
        let r = h.client.step(step_req(&id, &spec, &actions)).await;
        out.push(r.expect("step").into_inner().encode_to_vec());
    }
    let some = pb::ResetRequest {
        session_id: id.clone(),
        arena_mask: (0..64).map(|i| i % 3 != 1).collect(),
        seeds: vec![
            pb::ArenaSeed { arena: 0, seed: 5 },
            pb::ArenaSeed { arena: 62, seed: 6 },
        ],
    };
    let partial = h.client.reset(some).await.expect("partial reset");
    out.push(partial.into_inner().encode_to_vec());
    out
}

#[tokio::test]
async fn a_paced_reset_gives_the_bytes_of_an_unpaced_one() {
    // One thread and ~0.4 ms per arena: the default 100 µs quantum resets one arena a round.
    let unpaced = resets(&["--step-quantum-us", "0"]).await;
    let paced = resets(&[]).await;
    assert_eq!(paced.len(), unpaced.len());
    for (k, (p, u)) in paced.iter().zip(&unpaced).enumerate() {
        assert!(
            p == u,
            "response {k} differs between a paced and an unpaced server"
        );
    }
}
