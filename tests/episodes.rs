//! All three autoreset modes and both agent-done modes over the wire, step by step.

use tonic::Code;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

struct Flight {
    steps: Vec<pb::StepResponse>,
}

/// Flies the single UAV straight at its target until `stop` says so (at most 300 steps).
async fn fly(
    h: &mut Harness,
    req: pb::CreateSessionRequest,
    stop: impl Fn(&pb::StepResponse) -> bool,
) -> (String, pb::EnvSpec, Flight) {
    let (id, spec) = session(&mut h.client, req).await;
    let r = h
        .client
        .reset(reset_all(&id))
        .await
        .expect("reset")
        .into_inner();
    let mut obs = r.observations.expect("obs").to_f32_vec().expect("f32");
    let mut steps = Vec::new();
    for _ in 0..300 {
        let s = h
            .client
            .step(step_req(&id, &spec, &toward_targets(&spec, &obs)))
            .await
            .expect("step")
            .into_inner();
        obs = s
            .observations
            .as_ref()
            .expect("obs")
            .to_f32_vec()
            .expect("f32");
        let done = stop(&s);
        steps.push(s);
        if done {
            break;
        }
    }
    (id, spec, Flight { steps })
}

fn flag(t: &Option<pb::Tensor>) -> bool {
    t.as_ref().expect("tensor").to_bool_vec().expect("bool")[0]
}

fn distance(spec: &pb::EnvSpec, obs: &[f32]) -> f64 {
    let seg = spec
        .obs_layout
        .iter()
        .find(|s| s.name == "target_distance")
        .expect("segment");
    let w = spec.world_size_m.as_ref().expect("size");
    obs[seg.offset as usize] as f64 * (w.x * w.x + w.y * w.y + w.z * w.z).sqrt()
}

#[tokio::test]
async fn same_step_returns_the_next_episode_and_the_final_observation_apart() {
    let mut h = start(&[]).await;
    let req = single_uav(pb::AutoresetMode::SameStep, pb::AgentDoneMode::Wait);
    let (_, spec, f) = fly(&mut h, req, |s| flag(&s.terminated)).await;
    let last = f.steps.last().expect("steps");
    assert!(
        flag(&last.terminated)
            && flag(&last.arena_done)
            && flag(&last.episode_start)
            && flag(&last.active)
    );
    assert_eq!(last.episode_ends.len(), 1);
    let end = &last.episode_ends[0];
    assert!(end.terminated && !end.truncated);
    let m = end.metrics.as_ref().expect("metrics");
    assert!(m.reached && !m.collided);
    assert_eq!(m.length as usize, f.steps.len());
    assert!(m.path_efficiency > 0.99);
    assert!((m.time_to_goal_s.expect("reached") - m.length as f64 * spec.dt_s).abs() < 1e-9);
    let final_obs = end
        .final_observation
        .as_ref()
        .expect("final")
        .to_f32_vec()
        .expect("f32");
    assert!(distance(&spec, &final_obs) < 0.5);
    let obs = last
        .observations
        .as_ref()
        .expect("obs")
        .to_f32_vec()
        .expect("f32");
    assert!(
        distance(&spec, &obs) > 15.0,
        "the returned observation starts the next episode"
    );
    assert!(
        f.steps[..f.steps.len() - 1]
            .iter()
            .all(|s| s.episode_ends.is_empty())
    );
}

#[tokio::test]
async fn next_step_returns_the_final_observation_then_resets() {
    let mut h = start(&[]).await;
    let req = single_uav(pb::AutoresetMode::NextStep, pb::AgentDoneMode::Wait);
    let (id, spec, f) = fly(&mut h, req, |s| flag(&s.terminated)).await;
    let last = f.steps.last().expect("steps");
    assert!(!flag(&last.episode_start));
    let obs = last
        .observations
        .as_ref()
        .expect("obs")
        .to_f32_vec()
        .expect("f32");
    assert!(
        distance(&spec, &obs) < 0.5,
        "the final observation is returned as the observation"
    );
    let next = h
        .client
        .step(step_req(&id, &spec, &[1.0, 0.0]))
        .await
        .expect("step")
        .into_inner();
    assert!(flag(&next.episode_start) && !flag(&next.active) && !flag(&next.terminated));
    assert_eq!(
        next.rewards.expect("r").to_f32_vec().expect("f32"),
        vec![0.0]
    );
    let obs = next
        .observations
        .as_ref()
        .expect("obs")
        .to_f32_vec()
        .expect("f32");
    assert!(distance(&spec, &obs) > 15.0);
}

#[tokio::test]
async fn disabled_needs_an_explicit_reset() {
    let mut h = start(&[]).await;
    let req = single_uav(pb::AutoresetMode::Disabled, pb::AgentDoneMode::Wait);
    let (id, spec, f) = fly(&mut h, req, |s| flag(&s.arena_done)).await;
    assert!(flag(&f.steps.last().expect("steps").arena_done));
    let (code, msg) = err(h.client.step(step_req(&id, &spec, &[1.0, 0.0])).await);
    assert_eq!(code, Code::FailedPrecondition);
    assert!(msg.contains("arena 0"), "{msg}");
    let masked = pb::ResetRequest {
        session_id: id.clone(),
        arena_mask: vec![true],
        seeds: vec![],
    };
    h.client.reset(masked).await.expect("reset");
    h.client
        .step(step_req(&id, &spec, &[1.0, 0.0]))
        .await
        .expect("steps after reset");
}

#[tokio::test]
async fn respawn_same_step_never_ends_the_arena() {
    let mut h = start(&[]).await;
    let req = single_uav(pb::AutoresetMode::SameStep, pb::AgentDoneMode::Respawn);
    let (id, spec, f) = fly(&mut h, req, |_| false).await;
    let ends: usize = f.steps.iter().map(|s| s.episode_ends.len()).sum();
    assert!(
        ends >= 3,
        "a 300-step flight holds several 80-step episodes, got {ends}"
    );
    for s in &f.steps {
        assert!(!flag(&s.arena_done) && flag(&s.active));
        assert_eq!(flag(&s.episode_start), !s.episode_ends.is_empty());
    }
    let st = h
        .client
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: id,
            arena: 0,
            include_trails: false,
            max_trail_points: 0,
        })
        .await
        .expect("state")
        .into_inner();
    assert!(!st.arena_done && st.uavs[0].active);
    let _ = spec;
}

#[tokio::test]
async fn respawn_next_step_sits_the_slot_out_for_one_step() {
    let mut h = start(&[]).await;
    let req = single_uav(pb::AutoresetMode::NextStep, pb::AgentDoneMode::Respawn);
    let (id, spec, f) = fly(&mut h, req, |s| flag(&s.terminated)).await;
    assert!(!flag(&f.steps.last().expect("steps").episode_start));
    let next = h
        .client
        .step(step_req(&id, &spec, &[1.0, 0.0]))
        .await
        .expect("step")
        .into_inner();
    assert!(flag(&next.episode_start) && !flag(&next.active));
    let after = h
        .client
        .step(step_req(&id, &spec, &[1.0, 0.0]))
        .await
        .expect("step")
        .into_inner();
    assert!(!flag(&after.episode_start) && flag(&after.active));
}
