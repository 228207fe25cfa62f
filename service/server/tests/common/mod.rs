//! A server of this crate on `127.0.0.1:0` in the test's own runtime, and a client of it.

#![allow(dead_code)]

use std::net::SocketAddr;

use tokio::sync::oneshot;
use uav_env_proto::v1 as pb;
use uav_env_proto::v1::uav_env_client::UavEnvClient;
use uav_env_server::ServerConfig;

/// A running server; dropping it shuts the server down.
pub struct TestServer {
    /// Where it listens.
    pub addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

/// Serves `config` on a free loopback port.
pub async fn start(config: ServerConfig) -> TestServer {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let addr = listener.local_addr().expect("addr");
    let (stop, stopped) = oneshot::channel::<()>();
    tokio::spawn(async move {
        uav_env_server::run(config, listener, async {
            let _ = stopped.await;
        })
        .await
        .expect("server runs");
    });
    TestServer {
        addr,
        stop: Some(stop),
    }
}

/// A client of `server` that accepts responses of any size.
pub async fn client(server: &TestServer) -> UavEnvClient<tonic::transport::Channel> {
    UavEnvClient::connect(format!("http://{}", server.addr))
        .await
        .expect("connect")
        .max_decoding_message_size(usize::MAX)
        .max_encoding_message_size(usize::MAX)
}

/// A CreateSession of `arenas` arenas of `preset` with `config_json` over it.
pub fn create(preset: &str, config_json: &str, arenas: u32) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        preset: preset.into(),
        config_json: config_json.into(),
        num_arenas: arenas,
        seed: 7,
        autoreset_mode: pb::AutoresetMode::NextStep as i32,
        agent_done_mode: pb::AgentDoneMode::Wait as i32,
        ..Default::default()
    }
}

/// `[A, U, act_dim]` actions of `value` for a session of `spec`.
pub fn actions(spec: &pb::EnvSpec, value: f32) -> pb::Tensor {
    let shape = vec![
        u64::from(spec.num_arenas),
        u64::from(spec.uavs_per_arena),
        u64::from(spec.act_dim),
    ];
    let n = (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize;
    pb::Tensor::from_f32(shape, &vec![value; n]).expect("tensor")
}
