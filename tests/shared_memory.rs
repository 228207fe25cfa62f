//! Same-host shared memory (MapSharedMemory, `StepRequest.shared_memory`): the same bytes as
//! in-message tensors, the file's life cycle, every misuse answered with its code, and a
//! hostile same-host client (truncating its file, squatting names) harming nobody else.

use tonic::Code;
use uav_env_client::{AgentDoneMode, AutoresetMode, Client, SessionOptions};
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// How a trajectory is stepped.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Path {
    /// StepStream with in-message tensors.
    Messages,
    /// StepStream messages without tensors, the tensors in shared memory.
    Shared,
    /// The shared memory's doorbell.
    Doorbell,
}

/// Every output of 80 steps of a fresh session (episodes of 25 steps, so that ends, autoresets
/// and final observations all occur), stepped along `path`.
async fn trajectory(client: &Client, autoreset: AutoresetMode, path: Path) -> Vec<u8> {
    run(client, autoreset, path, 3, 25, 80).await.0
}

/// Every output of `steps` steps of a fresh session of `arenas` arenas and episodes of at
/// most `max_steps` steps, stepped along `path`; and the most bytes of final observations
/// that one step returned.
async fn run(
    client: &Client,
    autoreset: AutoresetMode,
    path: Path,
    arenas: u32,
    max_steps: u32,
    steps: usize,
) -> (Vec<u8>, usize) {
    let config = format!(r#"{{"max_steps": {max_steps}, "lidar": {{"noise_std": 0.1}}}}"#);
    let session = client
        .create_session(SessionOptions {
            preset: "dynamic".into(),
            config_json: Some(config),
            num_arenas: arenas,
            seed: 11,
            autoreset,
            done_mode: AgentDoneMode::Respawn,
            agent_barrier: None,
        })
        .await
        .expect("create");
    session.reset(None, &[]).await.expect("reset");
    let mut stream = match path {
        Path::Messages => session.stream(),
        Path::Shared => session.stream_shared_with(false).await.expect("map"),
        Path::Doorbell => session.stream_shared().await.expect("map"),
    };
    assert_eq!(stream.uses_shared_memory(), path != Path::Messages);
    assert_eq!(stream.uses_doorbell(), path == Path::Doorbell);
    let n = session.shape().action_len();
    let mut all = Vec::new();
    let (mut ends, mut most_final_bytes) = (0, 0);
    for k in 0..steps {
        let actions: Vec<f32> = (0..n)
            .map(|i| (((i * 5 + k * 11) % 13) as f32 / 6.0) - 1.0)
            .collect();
        let out = stream.step(&actions).await.expect("step");
        ends += out.episode_ends.len();
        let final_bytes = out
            .episode_ends
            .iter()
            .filter_map(|e| e.final_observation.as_ref());
        most_final_bytes = most_final_bytes.max(final_bytes.map(|t| t.data.len()).sum());
        all.extend(output_bytes(&out));
    }
    assert!(ends > 0, "the trajectory must include episode ends");
    stream.close().await.expect("close stream");
    session.close().await.expect("close");
    (all, most_final_bytes)
}

#[tokio::test]
async fn shared_memory_steps_give_the_bytes_of_in_message_steps() {
    let h = start(&[]).await;
    let client = Client::connect(h.server.addr()).await.expect("connect");
    for mode in [AutoresetMode::SameStep, AutoresetMode::NextStep] {
        let plain = trajectory(&client, mode, Path::Messages).await;
        for path in [Path::Shared, Path::Doorbell] {
            let shared = trajectory(&client, mode, path).await;
            assert_eq!(plain, shared, "{mode:?} {path:?}");
        }
    }
}

/// A doorbell reply larger than a socket's buffer (every UAV of 1,024 arenas truncated at once,
/// each with its final observation) arrives whole, as the Step RPC's response would.
#[tokio::test]
async fn a_doorbell_reply_larger_than_the_socket_buffer_arrives_whole() {
    let h = start(&[]).await;
    let client = Client::connect(h.server.addr()).await.expect("connect");
    let (arenas, max_steps) = (1024, 2);
    let mode = AutoresetMode::SameStep;
    let (plain, _) = run(&client, mode, Path::Messages, arenas, max_steps, 3).await;
    let (rung, most) = run(&client, mode, Path::Doorbell, arenas, max_steps, 3).await;
    // Several times the kernel's default send buffer of a Unix socket (208 KiB).
    assert!(
        most > 1 << 20,
        "a reply of {most} bytes of final observations"
    );
    assert!(
        plain == rung,
        "the doorbell's outputs differ from the Step RPC's"
    );
}

/// Whether `path` opens here as the file whose token is `token` (a closed descriptor's number
/// may already name another file of the server).
fn holds(path: &str, token: &[u8]) -> bool {
    use std::io::Read;
    let mut head = [0u8; 16];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|()| head == token)
}

#[tokio::test]
async fn the_file_holds_the_token_and_loses_its_name_at_the_first_step_or_close() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 2, 3)).await;
    let map = |id: &str| pb::MapSharedMemoryRequest {
        session_id: id.into(),
        doorbell: false,
    };
    let m = h
        .client
        .map_shared_memory(map(&id))
        .await
        .expect("map")
        .into_inner();
    let file = std::fs::read(&m.path).expect("the file is there before the first step");
    assert_eq!(file.len() as u64, m.size_bytes);
    assert_eq!(&file[..16], m.token.as_slice());
    assert_eq!(m.token.len(), 16);
    let obs = m.observations.expect("observations region");
    assert_eq!(
        obs.shape,
        [2, u64::from(spec.uavs_per_arena), u64::from(spec.obs_dim)]
    );
    assert_eq!(obs.offset % 64, 0);

    h.client.reset(reset_all(&id)).await.expect("reset");
    let r = h
        .client
        .step(pb::StepRequest {
            session_id: id.clone(),
            actions: None,
            shared_memory: true,
            expected_step_index: None,
        })
        .await
        .expect("shared step (the zeroed actions region is a valid hover)")
        .into_inner();
    assert!(r.shared_memory);
    assert!(r.observations.is_none() && r.rewards.is_none() && r.active.is_none());
    assert_eq!(r.step_index, 1);
    assert!(
        !holds(&m.path, &m.token),
        "no name after the first shared step"
    );

    // Mapped but never stepped: closing removes the file.
    let (id2, _) = session(&mut h.client, create("paper-crossing", 1, 3)).await;
    let m2 = h
        .client
        .map_shared_memory(map(&id2))
        .await
        .expect("map")
        .into_inner();
    assert!(holds(&m2.path, &m2.token));
    h.client
        .close_session(pb::CloseSessionRequest {
            session_id: id2.clone(),
        })
        .await
        .expect("close");
    assert!(!holds(&m2.path, &m2.token), "gone at close");

    let unknown = h.client.map_shared_memory(map(&"0".repeat(32))).await;
    assert_eq!(unknown.err().map(|s| s.code()), Some(Code::NotFound));
}

#[tokio::test]
async fn misuse_of_shared_memory_gets_precise_errors_and_the_session_survives() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 2, 3)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let shared_step = |actions: Option<pb::Tensor>| pb::StepRequest {
        session_id: id.clone(),
        actions,
        shared_memory: true,
        expected_step_index: None,
    };

    let before_map = h
        .client
        .step(shared_step(None))
        .await
        .expect_err("no map yet");
    assert_eq!(before_map.code(), Code::FailedPrecondition);
    assert!(
        before_map.message().contains("MapSharedMemory"),
        "{}",
        before_map.message()
    );

    let m = h
        .client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: false,
        })
        .await
        .expect("map")
        .into_inner();
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    let both = h
        .client
        .step(shared_step(Some(f32_tensor(
            &[2, u64::from(spec.uavs_per_arena), u64::from(spec.act_dim)],
            &vec![0.0; n],
        ))))
        .await
        .expect_err("actions in both places");
    assert_eq!(both.code(), Code::InvalidArgument);
    assert!(both.message().starts_with("actions"), "{}", both.message());

    // A NaN written into the actions region is rejected like one in a message.
    let actions = m.actions.expect("actions region");
    {
        use std::io::{Seek, SeekFrom, Write};
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open(&m.path)
            .expect("open the file");
        f.seek(SeekFrom::Start(actions.offset)).expect("seek");
        f.write_all(&f32::NAN.to_le_bytes()).expect("write");
    }
    let nan = h
        .client
        .step(shared_step(None))
        .await
        .expect_err("NaN action");
    assert_eq!(nan.code(), Code::InvalidArgument);

    // The session still steps, over messages and over shared memory.
    h.client
        .step(step_req(&id, &spec, &vec![0.0; n]))
        .await
        .expect("in-message step after the errors");
    let remapped = h
        .client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: false,
        })
        .await
        .expect("a second map replaces the first")
        .into_inner();
    assert_ne!(remapped.token, m.token);
    assert!(holds(&remapped.path, &remapped.token));
    let ok = h
        .client
        .step(shared_step(None))
        .await
        .expect("shared step on the new (zeroed) file")
        .into_inner();
    assert!(ok.shared_memory);
}

#[tokio::test]
async fn the_doorbell_steps_through_shared_memory_without_grpc_calls() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, create("paper-crossing", 2, 3)).await;
    let m = h
        .client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: true,
        })
        .await
        .expect("map")
        .into_inner();
    let mut socket = connect_doorbell(&m.doorbell_path).expect("connect");
    socket
        .set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .expect("timeout");
    // The Step's own error comes back on the socket, with its gRPC code.
    match ring(&mut socket) {
        pb::doorbell_reply::Reply::Error(e) => {
            assert_eq!(e.code, Code::FailedPrecondition as i32, "{}", e.message);
        }
        other => panic!("a Step before Reset succeeded: {other:?}"),
    }
    assert!(
        connect_doorbell(&m.doorbell_path).is_err(),
        "the name goes once the client is connected"
    );
    h.client.reset(reset_all(&id)).await.expect("reset");
    for k in 1..=3 {
        match ring(&mut socket) {
            pb::doorbell_reply::Reply::Response(r) => {
                assert!(r.shared_memory && r.observations.is_none());
                assert_eq!(r.step_index, k);
            }
            other => panic!("step {k}: {other:?}"),
        }
    }
    // gRPC Steps and doorbell Steps count on one session.
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    let r = h
        .client
        .step(step_req(&id, &spec, &vec![0.0; n]))
        .await
        .expect("gRPC step")
        .into_inner();
    assert_eq!(r.step_index, 4);
    // A later map replaces the file: the old doorbell refuses to step the new one.
    h.client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: false,
        })
        .await
        .expect("remap");
    match ring(&mut socket) {
        pb::doorbell_reply::Reply::Error(e) => {
            assert_eq!(e.code, Code::FailedPrecondition as i32);
            assert!(e.message.contains("replaced"), "{}", e.message);
        }
        other => panic!("a replaced doorbell stepped: {other:?}"),
    }
    // A closed session answers NOT_FOUND on the doorbell.
    h.client
        .close_session(pb::CloseSessionRequest {
            session_id: id.clone(),
        })
        .await
        .expect("close");
    match ring(&mut socket) {
        pb::doorbell_reply::Reply::Error(e) => assert_eq!(e.code, Code::NotFound as i32),
        other => panic!("a closed session stepped: {other:?}"),
    }
}

/// The names under /dev/shm that start with `uav-env`.
fn shm_names() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.starts_with("uav-env"))
                .collect()
        })
        .unwrap_or_default()
}

#[tokio::test]
async fn a_client_that_truncates_or_scribbles_on_its_file_harms_only_its_own_session() {
    let mut h = start(&[]).await;
    let (victim, spec) = session(&mut h.client, create("paper-crossing", 2, 3)).await;
    let (hostile, _) = session(&mut h.client, create("paper-crossing", 2, 4)).await;
    h.client.reset(reset_all(&victim)).await.expect("reset");
    h.client.reset(reset_all(&hostile)).await.expect("reset");
    let m = h
        .client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: hostile.clone(),
            doorbell: false,
        })
        .await
        .expect("map")
        .into_inner();
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&m.path)
        .expect("the client opens its file");
    // The size is sealed: neither shrinking (what used to SIGBUS the server) nor growing.
    for size in [0, 16, m.size_bytes / 2, m.size_bytes + 1] {
        let e = file.set_len(size).expect_err("truncating the file");
        assert_eq!(e.raw_os_error(), Some(1), "set_len({size}) is EPERM: {e}");
    }
    assert_eq!(file.metadata().expect("stat").len(), m.size_bytes);
    // Garbage everywhere (NaN actions, a wrong token, bytes in every flag): its own steps fail
    // or give garbage, nobody else's.
    {
        use std::io::Write;
        (&file)
            .write_all(&vec![0xff; m.size_bytes as usize])
            .expect("scribble");
    }
    let shared_step = pb::StepRequest {
        session_id: hostile.clone(),
        actions: None,
        shared_memory: true,
        expected_step_index: None,
    };
    let e = h
        .client
        .step(shared_step.clone())
        .await
        .expect_err("NaN actions from the file");
    assert_eq!(e.code(), Code::InvalidArgument, "{}", e.message());
    // The victim steps on as a fresh server would step it.
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    let mut got = Vec::new();
    for _ in 0..5 {
        let r = h
            .client
            .step(step_req(&victim, &spec, &vec![0.3; n]))
            .await
            .expect("the victim's step")
            .into_inner();
        got.push(step_bytes(&r));
    }
    let mut fresh = start(&[]).await;
    let (replay, _) = session(&mut fresh.client, create("paper-crossing", 2, 3)).await;
    fresh.client.reset(reset_all(&replay)).await.expect("reset");
    for (k, want) in got.iter().enumerate() {
        let r = fresh
            .client
            .step(step_req(&replay, &spec, &vec![0.3; n]))
            .await
            .expect("replay")
            .into_inner();
        assert_eq!(
            &step_bytes(&r),
            want,
            "victim step {k} differs from a fresh replay"
        );
    }
    // And the hostile session itself recovers once its file holds valid actions again.
    {
        use std::io::{Seek, SeekFrom, Write};
        let actions = m.actions.expect("actions region");
        let mut f = &file;
        f.seek(SeekFrom::Start(actions.offset)).expect("seek");
        f.write_all(&vec![0u8; 4 * n]).expect("zero actions");
    }
    let ok = h
        .client
        .step(shared_step)
        .await
        .expect("valid actions step again")
        .into_inner();
    assert!(ok.shared_memory);
}

#[tokio::test]
async fn nothing_is_left_in_dev_shm_and_doorbell_names_cannot_be_squatted() {
    let before = shm_names();
    let mut h = start(&[]).await;
    let (id, _) = session(&mut h.client, create("paper-crossing", 1, 3)).await;
    let m = h
        .client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: true,
        })
        .await
        .expect("map")
        .into_inner();
    let pid = h.server.pid();
    assert!(
        m.path.starts_with(&format!("/proc/{pid}/fd/")),
        "the file has no name in a directory: {}",
        m.path
    );
    // The doorbell's name is random (16 bytes) and already taken: nobody can bind it first or
    // bind it now.
    let name = m
        .doorbell_path
        .strip_prefix("@uav-env-")
        .expect("abstract name");
    assert_eq!(name.len(), 32, "{}", m.doorbell_path);
    let squat = std::os::unix::net::UnixListener::bind_addr(&doorbell_addr(&m.doorbell_path));
    assert_eq!(
        squat.err().map(|e| e.kind()),
        Some(std::io::ErrorKind::AddrInUse)
    );
    let _socket = connect_doorbell(&m.doorbell_path).expect("connect");
    assert_eq!(shm_names(), before, "nothing new in /dev/shm");
    // SIGKILLed, the server leaves nothing behind either.
    let killed = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    for _ in 0..100 {
        if !std::path::Path::new(&format!("/proc/{pid}/fd")).exists() {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert_eq!(
        shm_names(),
        before,
        "nothing left in /dev/shm after SIGKILL"
    );
}
