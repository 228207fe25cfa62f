//! Shared helpers of the contract tests: spawn the real server binary on port 0, connect the
//! generated client, and build requests.
//!
//! The tests talk to the wire through the generated `UavEnvClient`, not the typed client, so
//! they check exactly what any language's client sees.

use tonic::transport::Channel;
use uav_env_client::{LocalServer, LocalServerOptions};
use uav_env_proto::v1 as pb;
use uav_env_proto::v1::uav_env_client::UavEnvClient;

/// A running server and a raw client connected to it.
pub struct Harness {
    /// The child process (killed on drop).
    pub server: LocalServer,
    /// The generated client.
    pub client: UavEnvClient<Channel>,
}

/// The server binary under test: `UAV_ENV_SERVER` if set, else the one of this build profile
/// in the workspace target dir (so a stale binary of another profile is never picked up).
pub fn server_binary() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("UAV_ENV_SERVER") {
        return p.into();
    }
    let profile = if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    };
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"));
    target.join(profile).join("uav-env-server")
}

/// Starts a server with `args` and connects to it.
pub async fn start(args: &[&str]) -> Harness {
    let server = LocalServer::start_with(LocalServerOptions {
        binary: Some(server_binary()),
        extra_args: args.iter().map(Into::into).collect(),
        ..LocalServerOptions::default()
    })
    .expect("start uav-env-server (build it first: cargo build -p uav-env-server)");
    let client = connect(server.addr()).await;
    Harness { server, client }
}

/// A plaintext channel to `addr`, for the generated clients of any service (API, health,
/// reflection).
pub async fn channel(addr: &str) -> Channel {
    tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("endpoint")
        .tcp_nodelay(true)
        .connect()
        .await
        .expect("connect")
}

/// A raw client to `addr`.
pub async fn connect(addr: &str) -> UavEnvClient<Channel> {
    UavEnvClient::new(channel(addr).await)
        .max_decoding_message_size(256 << 20)
        .max_encoding_message_size(256 << 20)
}

/// A CreateSession request for `preset` with sensible modes.
pub fn create(preset: &str, num_arenas: u32, seed: u64) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        preset: preset.into(),
        config_json: String::new(),
        num_arenas,
        seed,
        autoreset_mode: pb::AutoresetMode::SameStep as i32,
        agent_done_mode: pb::AgentDoneMode::Wait as i32,
        agent_barrier: None,
    }
}

/// A `city-3d` session made heavy on purpose, for tests that need a neighbour holding a step
/// thread for tens of milliseconds on any machine: 4× the preset's LiDAR rows (32 × 32 rays
/// per UAV). 48 plain city arenas stepped in 12 ms in a debug server once the sim's dev build
/// was optimized. Start its server with `--max-step-work 0`.
pub fn heavy_city(num_arenas: u32, seed: u64) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        config_json: r#"{"lidar": {"pattern": {"type": "volumetric", "rows": 32, "cols": 32}}}"#
            .into(),
        ..create("city-3d", num_arenas, seed)
    }
}

/// One UAV flying from (18, 10) to (2, 10) in an empty box: it reaches its target in about
/// 80 steps when it flies straight.
pub fn single_uav(
    autoreset: pb::AutoresetMode,
    done: pb::AgentDoneMode,
) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        preset: "open".into(),
        config_json: r#"{"uav": {"count": 1}, "layout": {"type": "circle", "radius": 8, "jitter": 0, "random_rotation": false}}"#.into(),
        num_arenas: 1,
        seed: 5,
        autoreset_mode: autoreset as i32,
        agent_done_mode: done as i32,
        agent_barrier: None,
    }
}

/// Creates a session; returns its id and spec.
pub async fn session(
    client: &mut UavEnvClient<Channel>,
    req: pb::CreateSessionRequest,
) -> (String, pb::EnvSpec) {
    let r = client
        .create_session(req)
        .await
        .expect("create session")
        .into_inner();
    (r.session_id, r.spec.expect("spec"))
}

/// A float32 tensor.
pub fn f32_tensor(shape: &[u64], values: &[f32]) -> pb::Tensor {
    pb::Tensor::from_f32(shape.to_vec(), values).expect("tensor")
}

/// A Step request with `values` as `[A, U, act_dim]` actions.
pub fn step_req(id: &str, spec: &pb::EnvSpec, values: &[f32]) -> pb::StepRequest {
    let shape = [
        spec.num_arenas as u64,
        spec.uavs_per_arena as u64,
        spec.act_dim as u64,
    ];
    pb::StepRequest {
        session_id: id.into(),
        actions: Some(f32_tensor(&shape, values)),
        ..Default::default()
    }
}

/// Reset request for every arena.
pub fn reset_all(id: &str) -> pb::ResetRequest {
    pb::ResetRequest {
        session_id: id.into(),
        arena_mask: Vec::new(),
        seeds: Vec::new(),
    }
}

/// Actions pointing every UAV at its target, read from the `target_direction` segment.
pub fn toward_targets(spec: &pb::EnvSpec, obs: &[f32]) -> Vec<f32> {
    let seg = spec
        .obs_layout
        .iter()
        .find(|s| s.name == "target_direction")
        .expect("target_direction segment");
    let (od, ad) = (spec.obs_dim as usize, spec.act_dim as usize);
    obs.chunks(od)
        .flat_map(|o| o[seg.offset as usize..seg.offset as usize + ad].to_vec())
        .collect()
}

/// The status code and message of a failed call.
pub fn err<T: std::fmt::Debug>(
    r: Result<tonic::Response<T>, tonic::Status>,
) -> (tonic::Code, String) {
    let s = r.expect_err("call should fail");
    (s.code(), s.message().to_string())
}

/// Every output tensor of a step response as bytes, for byte-wise comparison.
pub fn step_bytes(r: &pb::StepResponse) -> Vec<u8> {
    let mut b = Vec::new();
    for t in [
        &r.observations,
        &r.rewards,
        &r.terminated,
        &r.truncated,
        &r.active,
        &r.arena_done,
        &r.episode_start,
    ]
    .into_iter()
    .flatten()
    {
        b.extend_from_slice(&t.data);
    }
    for e in &r.episode_ends {
        if let Some(f) = &e.final_observation {
            b.extend_from_slice(&f.data);
        }
    }
    b.extend(r.safety_overrides.iter().flat_map(|i| i.to_le_bytes()));
    b
}

/// The abstract address of a `doorbell_path` ("@name").
pub fn doorbell_addr(doorbell_path: &str) -> std::os::unix::net::SocketAddr {
    use std::os::linux::net::SocketAddrExt;
    let name = doorbell_path
        .strip_prefix('@')
        .unwrap_or_else(|| panic!("{doorbell_path:?} is not an abstract socket"));
    std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).expect("address")
}

/// A connection to the doorbell at `doorbell_path`.
pub fn connect_doorbell(doorbell_path: &str) -> std::io::Result<std::os::unix::net::UnixStream> {
    std::os::unix::net::UnixStream::connect_addr(&doorbell_addr(doorbell_path))
}

/// One doorbell Step: a byte in, a length-prefixed DoorbellReply out.
pub fn ring(socket: &mut std::os::unix::net::UnixStream) -> pb::doorbell_reply::Reply {
    use prost::Message;
    use std::io::{Read, Write};
    socket.write_all(&[1]).expect("ring");
    let mut len = [0u8; 4];
    socket.read_exact(&mut len).expect("reply length");
    let mut body = vec![0u8; u32::from_le_bytes(len) as usize];
    socket.read_exact(&mut body).expect("reply");
    pb::DoorbellReply::decode(body.as_slice())
        .expect("a DoorbellReply")
        .reply
        .expect("a reply")
}

/// Every output of a client-side Step as bytes (tensors, flags, episode ends, step index), to
/// compare two runs bytewise.
pub fn output_bytes(out: &uav_env_client::StepOutput) -> Vec<u8> {
    let mut b: Vec<u8> = out
        .observations
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    b.extend(out.rewards.iter().flat_map(|v| v.to_le_bytes()));
    for flags in [
        &out.terminated,
        &out.truncated,
        &out.active,
        &out.episode_start,
        &out.arena_done,
        &out.safety_overrides,
    ] {
        b.extend(flags.iter().map(|&f| u8::from(f)));
    }
    for end in &out.episode_ends {
        b.extend(format!("{end:?}").into_bytes());
    }
    b.extend(out.step_index.to_le_bytes());
    b
}
