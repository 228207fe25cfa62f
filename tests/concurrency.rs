//! Concurrency: calls on one session are serialized (never interleaved, never corrupting state),
//! many sessions step in parallel, and a client that vanishes mid-stream frees what it held.

use std::time::Duration;

use uav_env_contract_tests::*;

fn actions(n: usize, k: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (((i * 5 + k * 11) % 13) as f32 / 6.0) - 1.0)
        .collect()
}

#[tokio::test]
async fn concurrent_steps_on_one_session_are_serialized() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("dynamic", 3, 9)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    let mut tasks = Vec::new();
    for worker in 0..4 {
        let mut c = connect(h.server.addr()).await;
        let (id, spec) = (id.clone(), spec.clone());
        tasks.push(tokio::spawn(async move {
            let mut seen = Vec::new();
            for k in 0..25 {
                let a = actions(n, worker * 100 + k);
                let r = c
                    .step(step_req(&id, &spec, &a))
                    .await
                    .expect("step")
                    .into_inner();
                seen.push((r.step_index, a, step_bytes(&r)));
            }
            seen
        }));
    }
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.expect("join"));
    }
    all.sort_by_key(|(i, _, _)| *i);
    let indices: Vec<u64> = all.iter().map(|(i, _, _)| *i).collect();
    assert_eq!(
        indices,
        (1..=100).collect::<Vec<_>>(),
        "every step applied exactly once"
    );

    // Replaying the same actions in step_index order on a fresh session gives the same bytes:
    // the concurrent steps were applied one at a time, in that order, on uncorrupted state.
    let (replay, _) = session(&mut h.client, create("dynamic", 3, 9)).await;
    h.client.reset(reset_all(&replay)).await.expect("reset");
    for (i, a, bytes) in &all {
        let r = h
            .client
            .step(step_req(&replay, &spec, a))
            .await
            .expect("step")
            .into_inner();
        assert_eq!(&step_bytes(&r), bytes, "step {i}");
    }
}

#[tokio::test]
async fn many_sessions_step_in_parallel_without_affecting_each_other() {
    let mut h = start(&[]).await;
    let mut tasks = Vec::new();
    for s in 0..8u64 {
        let mut c = connect(h.server.addr()).await;
        tasks.push(tokio::spawn(async move {
            let (id, spec) = session(&mut c, create("paper-crossing", 4, s)).await;
            c.reset(reset_all(&id)).await.expect("reset");
            let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
            let mut bytes = Vec::new();
            for k in 0..30 {
                let r = c
                    .step(step_req(&id, &spec, &actions(n, k)))
                    .await
                    .expect("step")
                    .into_inner();
                bytes.extend(step_bytes(&r));
            }
            (s, spec, bytes)
        }));
    }
    for t in tasks {
        let (s, spec, parallel) = t.await.expect("join");
        let (id, _) = session(&mut h.client, create("paper-crossing", 4, s)).await;
        h.client.reset(reset_all(&id)).await.expect("reset");
        let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
        let mut alone = Vec::new();
        for k in 0..30 {
            let r = h
                .client
                .step(step_req(&id, &spec, &actions(n, k)))
                .await
                .expect("step")
                .into_inner();
            alone.extend(step_bytes(&r));
        }
        assert_eq!(parallel, alone, "session with seed {s}");
    }
}

#[tokio::test]
async fn a_client_that_vanishes_mid_stream_frees_the_session() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 2, 0)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    {
        let mut gone = connect(h.server.addr()).await;
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut out = gone
            .step_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .expect("stream")
            .into_inner();
        tx.send(step_req(&id, &spec, &actions(n, 0)))
            .await
            .expect("send");
        out.message().await.expect("message").expect("response");
        // One more request in flight, then the client disappears without reading or closing.
        tx.send(step_req(&id, &spec, &actions(n, 1)))
            .await
            .expect("send");
        drop(out);
        drop(gone);
        drop(tx);
    }
    // The session is not held by the dead stream: unary steps go on promptly.
    let r = tokio::time::timeout(
        Duration::from_secs(5),
        h.client.step(step_req(&id, &spec, &actions(n, 2))),
    )
    .await
    .expect("the session lock was released")
    .expect("step");
    let i = r.into_inner().step_index;
    assert!(
        i == 2 || i == 3,
        "the dead stream's last step may or may not have run: {i}"
    );
}

#[tokio::test]
async fn a_call_whose_deadline_passed_in_the_queue_is_dropped_not_run() {
    // One step thread and no rounds: a heavy step holds the pool while the light call waits.
    // A neighbour heavy enough to time on any machine (`heavy_city`), so no step-work cap.
    let args = [
        "--threads",
        "1",
        "--step-quantum-us",
        "0",
        "--max-step-work",
        "0",
    ];
    let mut h = start(&args).await;
    let (heavy, heavy_spec) = session(&mut h.client, heavy_city(48, 1)).await;
    let (light, light_spec) = session(&mut h.client, create("paper-crossing", 1, 2)).await;
    h.client.reset(reset_all(&heavy)).await.expect("reset");
    h.client.reset(reset_all(&light)).await.expect("reset");
    let n = |s: &uav_env_proto::v1::EnvSpec| (s.num_arenas * s.uavs_per_arena * s.act_dim) as usize;
    // How long one heavy step takes here, so the light call's deadline falls inside the next.
    let t = std::time::Instant::now();
    h.client
        .step(step_req(&heavy, &heavy_spec, &actions(n(&heavy_spec), 0)))
        .await
        .expect("heavy step");
    let heavy_step = t.elapsed();
    assert!(
        heavy_step > Duration::from_millis(20),
        "heavy step took {heavy_step:?}"
    );

    let mut pool_holder = h.client.clone();
    let req = step_req(&heavy, &heavy_spec, &actions(n(&heavy_spec), 1));
    let holder = tokio::spawn(async move { pool_holder.step(req).await });
    tokio::time::sleep(heavy_step / 4).await;
    let mut late = tonic::Request::new(step_req(&light, &light_spec, &actions(n(&light_spec), 0)));
    late.set_timeout(heavy_step / 8);
    let e = h.client.clone().step(late).await.expect_err("deadline");
    // tonic's server answers a passed deadline itself, as CANCELLED ("Timeout expired").
    assert!(
        matches!(
            e.code(),
            tonic::Code::DeadlineExceeded | tonic::Code::Cancelled
        ),
        "{e:?}"
    );
    holder.await.expect("join").expect("heavy step");
    // The light session was not stepped by the call it gave up on: its next step is its first.
    let r = h
        .client
        .step(step_req(&light, &light_spec, &actions(n(&light_spec), 1)))
        .await
        .expect("light step")
        .into_inner();
    assert_eq!(r.step_index, 1, "the expired call was run anyway");
}
