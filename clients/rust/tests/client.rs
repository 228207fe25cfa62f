//! Integration tests of the client against a real `uav-env-server` started
//! with [`LocalServer`] (build it first: `cargo build -p uav-env-server`).

use uav_env_client::{
    AgentDoneMode, AutoresetMode, Client, ClientError, Code, LocalServer, Session, SessionOptions,
    StepOutput,
};

type TestResult = Result<(), Box<dyn std::error::Error>>;

async fn connect() -> Result<(LocalServer, Client), ClientError> {
    let server = LocalServer::start()?;
    let client = Client::connect(server.addr()).await?;
    Ok((server, client))
}

fn options(num_arenas: u32, seed: u64) -> SessionOptions {
    SessionOptions {
        preset: "paper-crossing".to_owned(),
        config_json: None,
        num_arenas,
        seed,
        autoreset: AutoresetMode::SameStep,
        done_mode: AgentDoneMode::Wait,
        agent_barrier: None,
    }
}

/// Deterministic actions that vary per step and per UAV, finite and inside
/// the unit disc.
fn actions(session: &Session, step: usize) -> Vec<f32> {
    (0..session.shape().action_len())
        .map(|k| (((k * 7 + step * 3) % 11) as f32 / 5.0 - 1.0) * 0.7)
        .collect()
}

#[tokio::test]
async fn create_reset_step_close_round_trip() -> TestResult {
    let (_server, client) = connect().await?;
    let info = client.server_info().await?;
    assert_eq!(info.protocol_version, "v1");
    assert!(info.presets.iter().any(|p| p.name == "paper-crossing"));

    let session = client.create_session(options(3, 11)).await?;
    let spec = session.spec();
    assert_eq!(session.num_arenas(), 3);
    assert_eq!(spec.num_arenas, 3);
    assert_eq!(session.uavs_per_arena(), 4);
    assert_eq!(session.act_dim(), 2);
    assert_eq!(spec.lidar.as_ref().map(|l| l.num_rays), Some(64));
    assert_eq!(session.obs_dim(), spec.obs_dim as usize);
    let target = session
        .obs_segment("target_direction")
        .ok_or("no target_direction segment")?;
    assert_eq!(target.length, 2);

    // ListSessions shows only a redacted prefix of each id.
    let listed = client.list_sessions().await?;
    let prefix = session.id().get(..8).ok_or("short session id")?;
    assert!(
        listed.iter().any(|s| s.session_id.starts_with(prefix)),
        "{listed:?}"
    );

    let (a, u, o) = (3, 4, session.obs_dim());
    let reset = session.reset(None, &[]).await?;
    assert_eq!(reset.observations.len(), a * u * o);
    assert_eq!(reset.active, vec![true; a * u]);
    assert_eq!(reset.step_index, 0);

    for step in 1..=5u64 {
        let out = session.step(&actions(&session, step as usize)).await?;
        assert_eq!(out.step_index, step);
        assert_eq!(out.observations.len(), a * u * o);
        for flags in [
            &out.terminated,
            &out.truncated,
            &out.active,
            &out.episode_start,
        ] {
            assert_eq!(flags.len(), a * u);
        }
        assert_eq!(out.rewards.len(), a * u);
        assert_eq!(out.arena_done.len(), a);
        assert!(out.observations.iter().all(|x| x.is_finite()));
        assert_eq!(out.obs(2, 3).len(), o);
    }

    // A partial reset with a new seed keeps the step counter.
    let partial = session
        .reset(Some(&[false, true, false]), &[(1, 99)])
        .await?;
    assert_eq!(partial.step_index, 5);

    let state = session.state(1, true).await?;
    assert_eq!(state.arena, 1);
    assert_eq!(state.uavs.len(), u);
    assert_eq!(state.episode_step, 0);

    session.close().await?;
    Ok(())
}

#[tokio::test]
async fn wrong_action_shape_is_invalid_argument_naming_the_shape() -> TestResult {
    let (_server, client) = connect().await?;
    let session = client.create_session(options(2, 1)).await?;
    session.reset(None, &[]).await?;

    let too_short = vec![0.0f32; session.shape().action_len() - 1];
    let err = session
        .step(&too_short)
        .await
        .err()
        .ok_or("a wrong-shape step succeeded")?;
    assert_eq!(err.code(), Some(Code::InvalidArgument), "{err}");
    let message = err.status_message().unwrap_or_default();
    assert!(message.contains("actions"), "{message}");
    // The expected shape [A, U, D] = [2, 4, 2], in either spelling.
    assert!(
        message.contains("[2, 4, 2]") || message.contains("A=2, U=4, act_dim=2"),
        "{message}"
    );

    // Non-finite actions are rejected the same way, on the stream too.
    let mut nan = vec![0.0f32; session.shape().action_len()];
    nan[3] = f32::NAN;
    let err = session
        .step(&nan)
        .await
        .err()
        .ok_or("a NaN step succeeded")?;
    assert_eq!(err.code(), Some(Code::InvalidArgument), "{err}");
    let mut stream = session.stream();
    let err = stream
        .step(&too_short)
        .await
        .err()
        .ok_or("a wrong-shape stream step succeeded")?;
    assert_eq!(err.code(), Some(Code::InvalidArgument), "{err}");
    assert!(stream.is_closed());
    assert!(matches!(
        stream.step(&nan).await,
        Err(ClientError::StreamClosed(_))
    ));

    // The session survives the refused requests.
    session.step(&actions(&session, 0)).await?;
    session.close().await?;
    Ok(())
}

#[tokio::test]
async fn closed_session_is_not_found() -> TestResult {
    let (_server, client) = connect().await?;
    let session = client.create_session(options(1, 2)).await?;
    session.reset(None, &[]).await?;
    let other_handle = client.open_session(session.id()).await?;
    assert_eq!(other_handle.spec(), session.spec());
    session.close().await?;

    let not_found = |result: Result<_, ClientError>, what: &str| match result {
        Err(e) if e.code() == Some(Code::NotFound) => Ok(()),
        Err(e) => Err(format!("{what}: expected NOT_FOUND, got {e}")),
        Ok(_) => Err(format!("{what}: succeeded on a closed session")),
    };
    not_found(
        other_handle
            .step(&actions(&other_handle, 0))
            .await
            .map(drop),
        "step",
    )?;
    not_found(session.reset(None, &[]).await.map(drop), "reset")?;
    not_found(session.state(0, false).await.map(drop), "state")?;
    // Closing is idempotent.
    session.close().await?;
    not_found(
        client.open_session(session.id()).await.map(drop),
        "get spec",
    )?;
    let mut stream = session.stream();
    not_found(
        stream.step(&actions(&session, 0)).await.map(drop),
        "stream step",
    )?;
    Ok(())
}

#[tokio::test]
async fn step_before_reset_is_failed_precondition() -> TestResult {
    let (_server, client) = connect().await?;
    let session = client.create_session(options(1, 3)).await?;
    let err = session
        .step(&actions(&session, 0))
        .await
        .err()
        .ok_or("step before reset succeeded")?;
    assert_eq!(err.code(), Some(Code::FailedPrecondition), "{err}");
    session.close().await?;
    Ok(())
}

/// Every field of a step as bits, so "identical" means identical bytes
/// (including signed zeros and NaN payloads).
#[derive(Debug, PartialEq)]
struct Fingerprint {
    observations: Vec<u32>,
    rewards: Vec<u32>,
    flags: [Vec<bool>; 5],
    /// The protobuf encoding of the episode ends, final observations and
    /// metrics included.
    episode_ends: Vec<u8>,
    step_index: u64,
}

fn fingerprint(out: &StepOutput) -> Fingerprint {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    Fingerprint {
        observations: bits(&out.observations),
        rewards: bits(&out.rewards),
        flags: [
            out.terminated.clone(),
            out.truncated.clone(),
            out.active.clone(),
            out.episode_start.clone(),
            out.arena_done.clone(),
        ],
        episode_ends: out
            .episode_ends
            .iter()
            .flat_map(prost::Message::encode_to_vec)
            .collect(),
        step_index: out.step_index,
    }
}

#[tokio::test]
async fn streaming_matches_unary_bit_for_bit() -> TestResult {
    let (_server, client) = connect().await?;
    let unary = client.create_session(options(4, 2024)).await?;
    let streamed = client.create_session(options(4, 2024)).await?;
    let first_unary = unary.reset(None, &[]).await?;
    let first_streamed = streamed.reset(None, &[]).await?;
    assert_eq!(first_unary, first_streamed);

    let mut stream = streamed.stream();
    let mut ended = 0;
    // Long enough for episodes to end and be reset automatically.
    for step in 0..320 {
        let a = actions(&unary, step);
        let u = unary.step(&a).await?;
        let s = stream.step(&a).await?;
        ended += u
            .terminated
            .iter()
            .chain(&u.truncated)
            .filter(|&&e| e)
            .count();
        assert_eq!(fingerprint(&u), fingerprint(&s), "step {step}");
    }
    assert!(ended > 0, "no episode ended in 320 steps");
    stream.close().await?;
    unary.close().await?;
    streamed.close().await?;
    Ok(())
}

#[tokio::test]
async fn every_ended_episode_is_reported_with_metrics() -> TestResult {
    let (_server, client) = connect().await?;
    let session = client.create_session(options(4, 5)).await?;
    let target = session
        .obs_segment("target_direction")
        .ok_or("no target_direction segment")?
        .offset as usize;
    let (o, d, u) = (
        session.obs_dim(),
        session.act_dim(),
        session.uavs_per_arena(),
    );
    let mut obs = session.reset(None, &[]).await?.observations;
    let mut arena_episodes = 0;
    for step in 0..400 {
        // Straight at the target: the crossing paths make UAVs collide,
        // others reach their targets or time out.
        let actions: Vec<f32> = obs
            .chunks(o)
            .flat_map(|row| row[target..target + d].to_vec())
            .collect();
        let out = session.step(&actions).await?;
        let flagged: Vec<(u32, u32)> = (0..out.terminated.len())
            .filter(|&k| out.terminated[k] || out.truncated[k])
            .map(|k| ((k / u) as u32, (k % u) as u32))
            .collect();
        let reported: Vec<(u32, u32)> = out.episode_ends.iter().map(|e| (e.arena, e.uav)).collect();
        assert_eq!(reported, flagged, "step {step}: episode_ends vs flags");
        for end in &out.episode_ends {
            let k = end.arena as usize * u + end.uav as usize;
            assert_eq!(end.terminated, out.terminated[k]);
            assert_eq!(end.truncated, out.truncated[k]);
            let m = end.metrics.ok_or("episode end without metrics")?;
            assert!(m.length >= 1 && m.length <= session.spec().max_episode_steps);
            let final_obs = end
                .final_observation
                .as_ref()
                .ok_or("no final observation")?
                .to_f32_vec()?;
            assert_eq!(final_obs.len(), o);
        }
        arena_episodes += out.arena_done.iter().filter(|&&x| x).count();
        obs = out.observations;
    }
    assert!(arena_episodes > 0, "no arena episode ended");
    session.close().await?;
    Ok(())
}

#[tokio::test]
async fn agent_views_step_a_shared_session_together() -> TestResult {
    let (_server, client) = connect().await?;
    let session = client
        .create_session(SessionOptions {
            done_mode: AgentDoneMode::Respawn,
            ..options(2, 3)
        })
        .await?;
    let mut views = Vec::new();
    for uav in 0..session.uavs_per_arena() as u32 {
        views.push(uav_env_client::AgentView::attach(&client, session.id(), uav).await?);
    }
    let resets = futures::future::join_all(views.iter().map(|v| v.reset())).await;
    for (k, r) in resets.into_iter().enumerate() {
        let r = r?;
        assert_eq!(
            r.observations.map(|t| t.shape),
            Some(vec![2, session.obs_dim() as u64]),
            "uav {k}"
        );
    }
    let zeros = vec![0.0; 2 * session.act_dim()];
    let steps = futures::future::join_all(views.iter().map(|v| v.step(&zeros))).await;
    for r in steps {
        let r = r?;
        assert_eq!(r.step_index, 1);
        assert!(r.hovered_uavs.is_empty());
    }
    // A wrong action length is the server's INVALID_ARGUMENT, naming the shape.
    match views[0].step(&[0.0; 3]).await {
        Err(ClientError::Status { code, message, .. }) => {
            assert_eq!(code, Code::InvalidArgument);
            assert!(message.contains("actions.shape"), "{message}");
        }
        other => panic!("expected INVALID_ARGUMENT, got {other:?}"),
    }
    for v in &views {
        v.detach().await?;
    }
    Ok(())
}
