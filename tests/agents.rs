//! Agent views: independent learners, one per UAV slot, driving one session through a barrier.

use std::time::{Duration, Instant};

use tonic::Code;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

const U: usize = 4; // paper-crossing

fn respawn(arenas: u32, seed: u64, barrier: Option<pb::AgentBarrier>) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        autoreset_mode: pb::AutoresetMode::SameStep as i32,
        agent_done_mode: pb::AgentDoneMode::Respawn as i32,
        agent_barrier: barrier,
        ..create("paper-crossing", arenas, seed)
    }
}

/// Two UAVs in an open box (so one learner can be missing from a pair).
fn pair(seed: u64, barrier: Option<pb::AgentBarrier>) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        preset: "open".into(),
        config_json: r#"{"uav": {"count": 2}}"#.into(),
        num_arenas: 1,
        ..respawn(1, seed, barrier)
    }
}

fn barrier(ms: u32, on_missing: pb::MissingAgentPolicy) -> Option<pb::AgentBarrier> {
    Some(pb::AgentBarrier {
        timeout_ms: ms,
        on_missing: on_missing as i32,
    })
}

/// Full-batch actions `[A, U, D]` of step `k`, steering every UAV roughly at its target with
/// a per-slot wobble, so that episodes end and respawn during the test.
fn batch_actions(spec: &pb::EnvSpec, obs: &[f32], k: usize) -> Vec<f32> {
    toward_targets(spec, obs)
        .iter()
        .enumerate()
        .map(|(i, v)| v + 0.3 * (((i * 7 + k * 3) % 5) as f32 / 4.0 - 0.5))
        .collect()
}

/// UAV `u`'s `[A, D]` slice of `[A, U, D]` values.
fn column(values: &[f32], arenas: usize, d: usize, u: usize) -> Vec<f32> {
    (0..arenas)
        .flat_map(|a| values[(a * U + u) * d..(a * U + u + 1) * d].to_vec())
        .collect()
}

fn uav_slice(t: &Option<pb::Tensor>, u: usize) -> Vec<u8> {
    let t = t.as_ref().expect("tensor");
    let (a, n) = (t.shape[0] as usize, t.shape[1] as usize);
    let row = t.data.len() / (a * n);
    (0..a)
        .flat_map(|arena| t.data[(arena * n + u) * row..(arena * n + u + 1) * row].to_vec())
        .collect()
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

type Client = uav_env_proto::v1::uav_env_client::UavEnvClient<tonic::transport::Channel>;

fn agent_step(id: &str, token: &str, arenas: u64, d: u64, values: &[f32]) -> pb::AgentStepRequest {
    pb::AgentStepRequest {
        session_id: id.into(),
        attachment_id: token.into(),
        actions: Some(f32_tensor(&[arenas, d], values)),
    }
}

fn agent_reset(id: &str, token: &str) -> pb::AgentResetRequest {
    pb::AgentResetRequest {
        session_id: id.into(),
        attachment_id: token.into(),
    }
}

#[tokio::test]
async fn independent_learners_step_the_session_exactly_as_one_batched_client() {
    let mut h = start(&[]).await;
    let steps = 60;
    // The reference: one client stepping the whole batch.
    let (plain, spec) = session(&mut h.client, respawn(3, 11, None)).await;
    let first = h.client.reset(reset_all(&plain)).await.expect("reset");
    let mut obs = first
        .into_inner()
        .observations
        .expect("obs")
        .to_f32_vec()
        .expect("f32");
    let mut reference = Vec::new();
    let mut all_actions = Vec::new();
    for k in 0..steps {
        let a = batch_actions(&spec, &obs, k);
        let r = h
            .client
            .step(step_req(&plain, &spec, &a))
            .await
            .expect("step")
            .into_inner();
        obs = r
            .observations
            .clone()
            .expect("obs")
            .to_f32_vec()
            .expect("f32");
        all_actions.push(a);
        reference.push(r);
    }
    let ended: usize = reference.iter().map(|r| r.episode_ends.len()).sum();
    assert!(
        ended > 0,
        "some episodes should end and respawn within {steps} steps"
    );

    // The same session, driven by four learners, each on its own connection and task.
    let (shared, _) = session(&mut h.client, respawn(3, 11, None)).await;
    let (arenas, d) = (spec.num_arenas as usize, spec.act_dim as usize);
    let mut tasks = Vec::new();
    for u in 0..U {
        let mut c = connect(h.server.addr()).await;
        let token = attach(&mut c, &shared, u as u32).await;
        let (id, actions) = (shared.clone(), all_actions.clone());
        tasks.push(tokio::spawn(async move {
            let reset = c
                .agent_reset(agent_reset(&id, &token))
                .await
                .expect("agent reset")
                .into_inner();
            let mut seen = vec![reset.observations.expect("obs").data.to_vec()];
            for a in &actions {
                let mine = column(a, arenas, d, u);
                let r = c
                    .agent_step(agent_step(&id, &token, arenas as u64, d as u64, &mine))
                    .await
                    .expect("agent step")
                    .into_inner();
                assert!(
                    r.hovered_uavs.is_empty(),
                    "nobody hovers: {:?}",
                    r.hovered_uavs
                );
                seen.push(r.observations.clone().expect("obs").data.to_vec());
                seen.push(r.rewards.clone().expect("rewards").data.to_vec());
                seen.push(r.terminated.clone().expect("t").data.to_vec());
                seen.push(r.truncated.clone().expect("t").data.to_vec());
                seen.push(r.episode_start.clone().expect("s").data.to_vec());
                seen.push(r.step_index.to_le_bytes().to_vec());
                let mut ends: Vec<u32> = r.episode_ends.iter().map(|e| e.uav).collect();
                ends.dedup();
                assert!(
                    ends.iter().all(|&e| e == u as u32),
                    "only this UAV's episode ends"
                );
                seen.push(r.episode_ends.iter().map(|e| e.arena as u8).collect());
            }
            seen
        }));
    }
    let first = first_reset_obs(&mut h.client, &spec).await;
    for (u, t) in tasks.into_iter().enumerate() {
        let seen = t.await.expect("join");
        assert_eq!(seen[0], uav_slice(&Some(first.clone()), u), "uav {u} reset");
        for (k, r) in reference.iter().enumerate() {
            let got = &seen[1 + 7 * k..1 + 7 * (k + 1)];
            let want = [
                uav_slice(&r.observations, u),
                uav_slice(&r.rewards, u),
                uav_slice(&r.terminated, u),
                uav_slice(&r.truncated, u),
                uav_slice(&r.episode_start, u),
                r.step_index.to_le_bytes().to_vec(),
                r.episode_ends
                    .iter()
                    .filter(|e| e.uav as usize == u)
                    .map(|e| e.arena as u8)
                    .collect(),
            ];
            assert_eq!(got, &want[..], "uav {u}, step {k}");
        }
    }
}

/// The first observation of a fresh `respawn(3, 11)` session.
async fn first_reset_obs(c: &mut Client, _spec: &pb::EnvSpec) -> pb::Tensor {
    let (id, _) = session(c, respawn(3, 11, None)).await;
    c.reset(reset_all(&id))
        .await
        .expect("reset")
        .into_inner()
        .observations
        .expect("obs")
}

#[tokio::test]
async fn plain_reset_and_step_are_refused_while_learners_are_attached() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, respawn(2, 0, None)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let token = attach(&mut h.client, &id, 0).await;
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    let (code, msg) = err(h.client.step(step_req(&id, &spec, &vec![0.0; n])).await);
    assert_eq!(code, Code::FailedPrecondition, "{msg}");
    assert!(msg.contains("AttachAgent"), "{msg}");
    let (code, _) = err(h.client.reset(reset_all(&id)).await);
    assert_eq!(code, Code::FailedPrecondition);
    h.client
        .detach_agent(pb::DetachAgentRequest {
            session_id: id.clone(),
            attachment_id: token.clone(),
        })
        .await
        .expect("detach");
    // Detaching twice is fine, and the session is a plain one again.
    h.client
        .detach_agent(pb::DetachAgentRequest {
            session_id: id.clone(),
            attachment_id: token,
        })
        .await
        .expect("detach again");
    h.client
        .step(step_req(&id, &spec, &vec![0.0; n]))
        .await
        .expect("step after detach");
}

#[tokio::test]
async fn bad_agent_requests_get_precise_errors() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, respawn(2, 0, None)).await;
    let token = attach(&mut h.client, &id, 1).await;

    let cases = [
        (
            h.client
                .attach_agent(pb::AttachAgentRequest {
                    session_id: id.clone(),
                    uav: 4,
                })
                .await
                .map(|_| ()),
            Code::InvalidArgument,
            "uav: is 4, must be < uavs_per_arena = 4",
        ),
        (
            h.client
                .attach_agent(pb::AttachAgentRequest {
                    session_id: id.clone(),
                    uav: 1,
                })
                .await
                .map(|_| ()),
            Code::FailedPrecondition,
            "uav 1 already has a learner attached",
        ),
        (
            h.client
                .agent_step(agent_step(&id, &token, 3, 2, &[0.0; 6]))
                .await
                .map(|_| ()),
            Code::InvalidArgument,
            "actions.shape: is [3, 2], expected [A=2, act_dim=2]",
        ),
        (
            h.client
                .agent_step(agent_step(&id, &token, 2, 2, &[0.0, f32::NAN, 0.0, 0.0]))
                .await
                .map(|_| ()),
            Code::InvalidArgument,
            "actions",
        ),
        (
            h.client
                .agent_reset(agent_reset(&id, "feedface"))
                .await
                .map(|_| ()),
            Code::InvalidArgument,
            "attachment_id: is not an attachment of this session",
        ),
        (
            h.client
                .agent_reset(agent_reset("feedfacefeedfacefeedfacefeedface", &token))
                .await
                .map(|_| ()),
            Code::NotFound,
            "not found",
        ),
        (
            h.client
                .create_session(respawn(
                    1,
                    0,
                    Some(pb::AgentBarrier {
                        timeout_ms: 100,
                        on_missing: 0,
                    }),
                ))
                .await
                .map(|_| ()),
            Code::InvalidArgument,
            "agent_barrier.on_missing: is 0",
        ),
        (
            h.client
                .create_session(respawn(
                    1,
                    0,
                    barrier(600_001, pb::MissingAgentPolicy::Fail),
                ))
                .await
                .map(|_| ()),
            Code::InvalidArgument,
            "agent_barrier.timeout_ms: is 600001, must be at most 600000",
        ),
    ];
    for (result, code, text) in cases {
        let s = result.expect_err(text);
        assert_eq!(s.code(), code, "{text}: {}", s.message());
        assert!(s.message().contains(text), "{text}: {}", s.message());
    }
    let _ = spec;
}

#[tokio::test]
async fn a_missing_learner_fails_the_round_with_deadline_exceeded_and_nothing_applied() {
    let mut h = start(&[]).await;
    let (id, _) = session(
        &mut h.client,
        pair(3, barrier(300, pb::MissingAgentPolicy::Fail)),
    )
    .await;
    let t0 = attach(&mut h.client, &id, 0).await;
    let t1 = attach(&mut h.client, &id, 1).await;
    let (code, msg) = err(h.client.agent_reset(agent_reset(&id, &t0)).await);
    assert_eq!(code, Code::DeadlineExceeded, "{msg}");
    assert!(
        msg.contains("uav [1] (never attached: [])") && msg.contains("nothing was applied"),
        "{msg}"
    );
    // Nothing was applied: the arena was never reset, so it cannot be drawn.
    let (code, _) = err(h
        .client
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: id.clone(),
            arena: 0,
            ..Default::default()
        })
        .await);
    assert_eq!(code, Code::FailedPrecondition);
    // A later round with both learners goes through.
    let mut c1 = connect(h.server.addr()).await;
    let (id1, t1c) = (id.clone(), t1.clone());
    let other = tokio::spawn(async move { c1.agent_reset(agent_reset(&id1, &t1c)).await });
    h.client
        .agent_reset(agent_reset(&id, &t0))
        .await
        .expect("reset with both");
    other.await.expect("join").expect("reset of uav 1");
}

async fn position(c: &mut Client, id: &str, uav: usize) -> (f64, f64) {
    let s = c
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: id.into(),
            arena: 0,
            ..Default::default()
        })
        .await
        .expect("state")
        .into_inner();
    let p = s.uavs[uav].position.expect("position");
    (p.x, p.y)
}

#[tokio::test]
async fn under_hover_a_missing_learner_hovers_and_later_rounds_stop_waiting_for_it() {
    let mut h = start(&[]).await;
    let deadline = 1000;
    let (id, spec) = session(
        &mut h.client,
        pair(3, barrier(deadline, pb::MissingAgentPolicy::Hover)),
    )
    .await;
    let d = spec.act_dim as u64;
    let t0 = attach(&mut h.client, &id, 0).await;
    let t1 = attach(&mut h.client, &id, 1).await;
    let mut c1 = connect(h.server.addr()).await;
    let (id1, t1c) = (id.clone(), t1.clone());
    let other = tokio::spawn(async move { c1.agent_reset(agent_reset(&id1, &t1c)).await });
    h.client
        .agent_reset(agent_reset(&id, &t0))
        .await
        .expect("reset");
    other.await.expect("join").expect("reset of uav 1");

    // Learner 1 goes silent. The first round waits out the deadline, then goes ahead.
    let before = position(&mut h.client, &id, 1).await;
    let started = Instant::now();
    let r = h
        .client
        .agent_step(agent_step(&id, &t0, 1, d, &[1.0, 0.0]))
        .await
        .expect("step")
        .into_inner();
    let first = started.elapsed();
    assert!(
        first >= Duration::from_millis(u64::from(deadline)),
        "{first:?}"
    );
    assert_eq!(r.hovered_uavs, vec![1], "uav 1 missed it");
    // Later rounds no longer wait for it: five of them take less than the first one did.
    let started = Instant::now();
    for _ in 0..5 {
        let r = h
            .client
            .agent_step(agent_step(&id, &t0, 1, d, &[1.0, 0.0]))
            .await
            .expect("step")
            .into_inner();
        assert_eq!(r.hovered_uavs, vec![1]);
        assert_eq!(r.episode_ends.len(), 0);
    }
    assert!(
        started.elapsed() < first,
        "{:?} vs {first:?}",
        started.elapsed()
    );
    assert_eq!(
        position(&mut h.client, &id, 1).await,
        before,
        "uav 1 hovered"
    );

    // Learner 1 comes back: it joins the next round, and rounds wait for it again.
    let mut c1 = connect(h.server.addr()).await;
    let (id1, t1c) = (id.clone(), t1.clone());
    let back = tokio::spawn(async move {
        c1.agent_step(agent_step(&id1, &t1c, 1, d, &[0.0, 1.0]))
            .await
            .map(|r| r.into_inner())
    });
    // Its call opens the round (uav 1 is no longer lapsed) and waits for uav 0's.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let r = h
        .client
        .agent_step(agent_step(&id, &t0, 1, d, &[1.0, 0.0]))
        .await
        .expect("step")
        .into_inner();
    let r1 = back.await.expect("join").expect("uav 1 step");
    assert_eq!(r.step_index, r1.step_index);
    assert!(r.hovered_uavs.is_empty(), "{:?}", r.hovered_uavs);
    assert_ne!(
        position(&mut h.client, &id, 1).await,
        before,
        "uav 1 flies again"
    );
}

#[tokio::test]
async fn a_learner_that_detaches_releases_the_round_it_was_holding_up() {
    let mut h = start(&[]).await;
    // A long deadline: only the detach can release the round in time.
    let (id, spec) = session(
        &mut h.client,
        pb::CreateSessionRequest {
            num_arenas: 2,
            ..pair(5, barrier(600_000, pb::MissingAgentPolicy::Fail))
        },
    )
    .await;
    let d = spec.act_dim as u64;
    let t0 = attach(&mut h.client, &id, 0).await;
    let t1 = attach(&mut h.client, &id, 1).await;
    let mut c0 = connect(h.server.addr()).await;
    let (id0, t0c) = (id.clone(), t0.clone());
    let waiting = tokio::spawn(async move { c0.agent_reset(agent_reset(&id0, &t0c)).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(!waiting.is_finished(), "the round waits for uav 1");
    h.client
        .detach_agent(pb::DetachAgentRequest {
            session_id: id.clone(),
            attachment_id: t1,
        })
        .await
        .expect("detach");
    let reset = waiting.await.expect("join").expect("released").into_inner();
    assert_eq!(
        reset.observations.expect("obs").shape,
        vec![2, spec.obs_dim as u64]
    );
    let r = h
        .client
        .agent_step(agent_step(&id, &t0, 2, d, &[0.0; 4]))
        .await
        .expect("step alone")
        .into_inner();
    assert_eq!(r.hovered_uavs, vec![1]);
    assert_eq!(r.step_index, 1);
}

#[tokio::test]
async fn a_stopping_server_releases_learners_waiting_in_a_round() {
    let mut h = start(&[]).await;
    // A 10-minute deadline: only the shutdown can end this round early.
    let (id, _) = session(
        &mut h.client,
        pair(1, barrier(600_000, pb::MissingAgentPolicy::Fail)),
    )
    .await;
    let token = attach(&mut h.client, &id, 0).await;
    let mut c = connect(h.server.addr()).await;
    let waiting = tokio::spawn(async move { c.agent_reset(agent_reset(&id, &token)).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let status = std::process::Command::new("kill")
        .args(["-TERM", &h.server.pid().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let r = tokio::time::timeout(Duration::from_secs(30), waiting)
        .await
        .expect("released long before the round's deadline")
        .expect("join");
    let s = r.expect_err("the round cannot complete");
    assert_eq!(s.code(), Code::Unavailable, "{}", s.message());
}

#[tokio::test]
async fn a_learner_making_another_call_than_its_round_or_calling_twice_is_refused() {
    let mut h = start(&[]).await;
    let (id, spec) = session(
        &mut h.client,
        pair(2, barrier(600_000, pb::MissingAgentPolicy::Fail)),
    )
    .await;
    let d = spec.act_dim as u64;
    let t0 = attach(&mut h.client, &id, 0).await;
    let t1 = attach(&mut h.client, &id, 1).await;
    // uav 0 opens a reset round and waits in it.
    let mut c0 = connect(h.server.addr()).await;
    let (id0, t0c) = (id.clone(), t0.clone());
    let waiting = tokio::spawn(async move { c0.agent_reset(agent_reset(&id0, &t0c)).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let (code, msg) = err(h
        .client
        .agent_step(agent_step(&id, &t1, 1, d, &[0.0, 0.0]))
        .await);
    assert_eq!(code, Code::FailedPrecondition, "{msg}");
    assert!(
        msg.contains("uav 1 sent AgentStep while the other learners' round is an AgentReset"),
        "{msg}"
    );
    let (code, msg) = err(h.client.agent_reset(agent_reset(&id, &t0)).await);
    assert_eq!(code, Code::FailedPrecondition, "{msg}");
    assert!(msg.contains("uav 0 already sent its AgentReset"), "{msg}");
    let (code, msg) = err(h
        .client
        .agent_step(pb::AgentStepRequest {
            session_id: id.clone(),
            attachment_id: t1.clone(),
            actions: None,
        })
        .await);
    assert_eq!(code, Code::InvalidArgument, "{msg}");
    assert!(
        msg.contains("actions: is missing; expected a float32 tensor of shape [A=1, act_dim=2]"),
        "{msg}"
    );
    // The round is intact: uav 1's reset completes it.
    h.client
        .agent_reset(agent_reset(&id, &t1))
        .await
        .expect("uav 1 joins the reset");
    waiting.await.expect("join").expect("uav 0's reset");
}
