//! gRPC contract of **uav-env**, a service hosting batched multi-UAV
//! collision-avoidance reinforcement-learning arenas.
//!
//! This crate compiles the `uav_env.v1` protocol (`proto/uav_env/v1/*.proto`)
//! once for every Rust user of the API, server and clients alike:
//!
//! - [`v1`]: the generated messages (prost), the client
//!   ([`v1::uav_env_client::UavEnvClient`]) and the server trait
//!   ([`v1::uav_env_server::UavEnv`], [`v1::uav_env_server::UavEnvServer`]);
//! - [`FILE_DESCRIPTOR_SET`]: the encoded `FileDescriptorSet` of the
//!   protocol (with source comments), for `tonic-reflection`;
//! - [`tensor`]: helpers to build and read [`v1::Tensor`]s
//!   (little-endian, row-major) with shape/dtype checking, e.g.
//!   [`v1::Tensor::from_f32`] and [`v1::Tensor::to_f32_vec`];
//! - protocol constants ([`PROTOCOL_VERSION`], [`PROTOCOL_MINOR`],
//!   [`SERVICE_NAME`], [`capabilities`]).
//!
//! The protocol documentation lives in the `.proto` files and is carried
//! over to the generated items. v1 only evolves compatibly; the test
//! `tests/compat.rs` checks the descriptor against the committed
//! `uav_env/v1/descriptor_snapshot.json` (regenerate it deliberately with
//! `UPDATE_PROTO_SNAPSHOT=1 cargo test -p uav-env-proto`).

pub mod tensor;

pub use tensor::{Element, TensorError, element_count};

/// Generated code for protobuf package `uav_env.v1`.
#[allow(missing_docs)]
#[allow(clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("uav_env.v1");
}

/// Encoded `google.protobuf.FileDescriptorSet` of all `uav_env.v1` files
/// (including source info), for gRPC server reflection
/// (`tonic_reflection::server::Builder::register_encoded_file_descriptor_set`)
/// and for descriptor inspection with `prost-types`.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("uav_env_v1_descriptor");

/// Protocol major version, as reported in
/// [`v1::GetServerInfoResponse::protocol_version`].
pub const PROTOCOL_VERSION: &str = "v1";

/// Protocol minor version of this crate's `.proto` files, as reported in
/// [`v1::GetServerInfoResponse::protocol_minor`]. Bump it with every
/// compatible addition to v1.
pub const PROTOCOL_MINOR: u32 = 6;

/// Fully qualified gRPC service name.
pub const SERVICE_NAME: &str = "uav_env.v1.UavEnv";

/// Well-known capability names for
/// [`v1::GetServerInfoResponse::capabilities`]. Clients must ignore names
/// they do not know.
pub mod capabilities {
    /// The `StepStream` bidirectional-streaming RPC is implemented.
    pub const STEP_STREAM: &str = "step_stream";
    /// LiDAR rays may leave the horizontal plane (3-D scans).
    pub const LIDAR_3D: &str = "lidar_3d";
    /// Obstacles may move during an episode.
    pub const MOVING_OBSTACLES: &str = "moving_obstacles";
    /// Independent learners drive one session together: AttachAgent, AgentReset, AgentStep,
    /// DetachAgent (protocol_minor 1).
    pub const AGENT_VIEW: &str = "agent_view";
    /// Same-host shared memory for Step tensors: MapSharedMemory and
    /// `StepRequest.shared_memory` (protocol_minor 2).
    pub const SHARED_MEMORY: &str = "shared_memory";
    /// The scenario's `safety` section (detect-and-avoid: off, monitor, shield),
    /// `StepResponse.safety_overrides`, `AgentStepResponse.safety_overrides`,
    /// `UavState.safety_override` and the intervention metrics (protocol_minor 3).
    pub const SAFETY_SHIELD: &str = "safety_shield";
    /// The scenario's `lidar.faults` section: frozen scans, blind sectors, stuck rays and
    /// blackouts (protocol_minor 3).
    pub const LIDAR_FAULTS: &str = "lidar_faults";
    /// The scenario's `mapping` section: per-UAV occupancy maps fused over a lossy link, the
    /// `map_crop` observation segment, `EpisodeMetrics.mapping` and `GetArenaStateResponse.maps`
    /// (protocol_minor 4).
    pub const MAPPING: &str = "mapping";
    /// The scenario's `observation.global_state`: `EnvSpec.state_dim` and `state_layout`,
    /// `ResetResponse.states` and `StepResponse.states`, for centralized critics
    /// (protocol_minor 5).
    pub const GLOBAL_STATE: &str = "global_state";
    /// `StepRequest.expected_step_index`: a Step retried with the index it advances from is
    /// applied exactly once, a retry of the last applied Step answered with its response again
    /// (protocol_minor 6).
    pub const EXACTLY_ONCE_STEPS: &str = "exactly_once_steps";
}

impl v1::Vec3 {
    /// Creates a vector from its world-frame components (x east, y north,
    /// z up).
    #[must_use]
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }

    /// The components as `[x, y, z]`.
    #[must_use]
    pub const fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

impl From<[f64; 3]> for v1::Vec3 {
    fn from([x, y, z]: [f64; 3]) -> Self {
        Self { x, y, z }
    }
}

impl From<v1::Vec3> for [f64; 3] {
    fn from(v: v1::Vec3) -> Self {
        v.to_array()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_name_matches_generated_code() {
        assert_eq!(v1::uav_env_server::SERVICE_NAME, SERVICE_NAME);
    }

    #[test]
    fn descriptor_set_is_present() {
        assert!(!FILE_DESCRIPTOR_SET.is_empty());
    }
}
