//! [`SharedMemory`]: the same-host fast path of `MapSharedMemory`.
//!
//! When the client runs on the server's host, the session's Step tensors can live in a file
//! both processes map: the client writes the actions there, the Step messages carry no tensors
//! at all, and the client reads the outputs back from the file. With a [`Doorbell`] the Step
//! messages leave gRPC too: a byte on a Unix socket steps the session and the reply comes back
//! on it. It is opt-in per [`StepStream`](crate::StepStream)
//! ([`Session::stream_shared`](crate::Session::stream_shared)), and falls back to in-message
//! tensors by itself when the server is elsewhere.

use std::fs::OpenOptions;

use prost::Message;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UnixStream;
use uav_env_proto::v1::{
    DType, DoorbellReply, MapSharedMemoryResponse, SharedMemoryRegion, StepResponse, doorbell_reply,
};

use crate::error::{ClientError, Result};
use crate::output::{BatchShape, StepOutput, override_flags};

/// One region of the file, checked against the session's shape.
#[derive(Debug, Clone, Copy)]
struct Region {
    offset: usize,
    len: usize,
}

/// The regions of one session's file.
#[derive(Debug, Clone, Copy)]
struct Regions {
    actions: Region,
    observations: Region,
    rewards: Region,
    terminated: Region,
    truncated: Region,
    active: Region,
    arena_done: Region,
    episode_start: Region,
}

/// A session's shared-memory file, mapped read-write.
///
/// Owned by one stream: a session's shared memory serves one Step at a time.
pub struct SharedMemory {
    map: memmap2::MmapMut,
    shape: BatchShape,
    regions: Regions,
}

impl std::fmt::Debug for SharedMemory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SharedMemory")
            .field("bytes", &self.map.len())
            .field("shape", &self.shape)
            .finish_non_exhaustive()
    }
}

fn region(
    field: &'static str,
    r: Option<&SharedMemoryRegion>,
    dtype: DType,
    shape: &[u64],
    size: usize,
) -> Result<Region> {
    let r = r.ok_or_else(|| ClientError::Protocol(format!("MapSharedMemory lacks `{field}`")))?;
    if r.dtype != dtype as i32 || r.shape != shape {
        return Err(ClientError::Protocol(format!(
            "MapSharedMemory `{field}` is dtype {} shape {:?}, expected {} {shape:?}",
            r.dtype,
            r.shape,
            dtype.as_str_name()
        )));
    }
    let item = if dtype == DType::DtypeFloat32 { 4 } else { 1 };
    let len = shape.iter().product::<u64>() as usize * item;
    let offset = usize::try_from(r.offset).unwrap_or(usize::MAX);
    if offset.checked_add(len).is_none_or(|end| end > size) {
        return Err(ClientError::Protocol(format!(
            "MapSharedMemory `{field}` ({len} bytes at {offset}) lies outside the {size}-byte file"
        )));
    }
    Ok(Region { offset, len })
}

impl SharedMemory {
    /// Maps the file `response` describes. `Ok(None)` when this process cannot open it or
    /// does not find the token in it: the server is on another host (or another user's).
    ///
    /// # Errors
    /// [`ClientError::Protocol`] when the regions do not match `shape`.
    pub(crate) fn open(
        shape: BatchShape,
        response: &MapSharedMemoryResponse,
    ) -> Result<Option<Self>> {
        let Ok(file) = OpenOptions::new()
            .read(true)
            .write(true)
            .open(&response.path)
        else {
            return Ok(None);
        };
        let size = match file.metadata() {
            Ok(m) if m.len() == response.size_bytes && response.token.len() >= 16 => {
                m.len() as usize
            }
            _ => return Ok(None),
        };
        // SAFETY: the server created the file for this session and never resizes it; the
        // protocol (one Step in flight, outputs read after its response) keeps the two
        // processes from touching a region at the same time.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::MmapMut::map_mut(&file) };
        let Ok(map) = map else {
            return Ok(None);
        };
        if map.len() != size || map[..response.token.len()] != response.token[..] {
            return Ok(None);
        }
        let (a, u) = (shape.num_arenas as u64, shape.uavs_per_arena as u64);
        let agents = [a, u];
        let (f32, u8) = (DType::DtypeFloat32, DType::DtypeUint8);
        let r = response;
        let regions = Regions {
            actions: region(
                "actions",
                r.actions.as_ref(),
                f32,
                &shape.action_shape(),
                size,
            )?,
            observations: region(
                "observations",
                r.observations.as_ref(),
                f32,
                &[a, u, shape.obs_dim as u64],
                size,
            )?,
            rewards: region("rewards", r.rewards.as_ref(), f32, &agents, size)?,
            terminated: region("terminated", r.terminated.as_ref(), u8, &agents, size)?,
            truncated: region("truncated", r.truncated.as_ref(), u8, &agents, size)?,
            active: region("active", r.active.as_ref(), u8, &agents, size)?,
            arena_done: region("arena_done", r.arena_done.as_ref(), u8, &[a], size)?,
            episode_start: region("episode_start", r.episode_start.as_ref(), u8, &agents, size)?,
        };
        Ok(Some(Self {
            map,
            shape,
            regions,
        }))
    }

    /// Writes `[A, U, D]` actions into the actions region; false (nothing written) when the
    /// slice has the wrong length.
    pub(crate) fn write_actions(&mut self, actions: &[f32]) -> bool {
        let r = self.regions.actions;
        if actions.len() * 4 != r.len {
            return false;
        }
        for (dst, v) in self.map[r.offset..r.offset + r.len]
            .chunks_exact_mut(4)
            .zip(actions)
        {
            dst.copy_from_slice(&v.to_le_bytes());
        }
        true
    }

    fn f32s(&self, r: Region) -> Vec<f32> {
        self.map[r.offset..r.offset + r.len]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    fn bools(&self, field: &'static str, r: Region) -> Result<Vec<bool>> {
        self.map[r.offset..r.offset + r.len]
            .iter()
            .map(|&b| match b {
                0 => Ok(false),
                1 => Ok(true),
                _ => Err(ClientError::Protocol(format!(
                    "shared-memory `{field}` holds {b}, expected 0 or 1"
                ))),
            })
            .collect()
    }

    /// The step's outputs: the dense tensors from the file, the rest from `response`.
    pub(crate) fn read_step(&self, response: StepResponse) -> Result<StepOutput> {
        let r = self.regions;
        Ok(StepOutput {
            shape: self.shape,
            observations: self.f32s(r.observations),
            rewards: self.f32s(r.rewards),
            terminated: self.bools("terminated", r.terminated)?,
            truncated: self.bools("truncated", r.truncated)?,
            active: self.bools("active", r.active)?,
            episode_start: self.bools("episode_start", r.episode_start)?,
            arena_done: self.bools("arena_done", r.arena_done)?,
            safety_overrides: override_flags(self.shape, &response.safety_overrides)?,
            episode_ends: response.episode_ends,
            step_index: response.step_index,
        })
    }
}

/// Connects to the abstract Unix socket `name` (a local connect does not block: the server's
/// listener takes it into its backlog).
#[cfg(target_os = "linux")]
fn connect_abstract(name: &str) -> std::io::Result<UnixStream> {
    use std::os::linux::net::SocketAddrExt;
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
    let socket = std::os::unix::net::UnixStream::connect_addr(&addr)?;
    socket.set_nonblocking(true)?;
    UnixStream::from_std(socket)
}

#[cfg(not(target_os = "linux"))]
fn connect_abstract(_name: &str) -> std::io::Result<UnixStream> {
    Err(std::io::ErrorKind::Unsupported.into())
}

/// A session's doorbell socket (`MapSharedMemoryResponse.doorbell_path`).
#[derive(Debug)]
pub(crate) struct Doorbell {
    socket: UnixStream,
}

impl Doorbell {
    /// Connects to the doorbell at `path` (`@name`: Linux's abstract namespace); `None` where
    /// it cannot (another host).
    pub(crate) async fn connect(path: &str) -> Option<Self> {
        let socket = match path.strip_prefix('@') {
            Some(name) => connect_abstract(name).ok()?,
            None => UnixStream::connect(path).await.ok()?,
        };
        Some(Self { socket })
    }

    /// One Step through shared memory: a byte out, the length-prefixed reply in.
    ///
    /// # Errors
    /// The Step's own error as [`ClientError::Status`]; `UNAVAILABLE` when the socket breaks
    /// (the server is gone); [`ClientError::Protocol`] for a reply that does not decode.
    pub(crate) async fn step(&mut self) -> Result<StepResponse> {
        let gone = |e: std::io::Error| ClientError::Status {
            code: tonic::Code::Unavailable,
            message: format!("doorbell: {e}"),
        };
        self.socket.write_all(&[1]).await.map_err(gone)?;
        let mut len = [0u8; 4];
        self.socket.read_exact(&mut len).await.map_err(gone)?;
        let mut body = vec![0u8; u32::from_le_bytes(len) as usize];
        self.socket.read_exact(&mut body).await.map_err(gone)?;
        let reply = DoorbellReply::decode(body.as_slice())
            .map_err(|e| ClientError::Protocol(format!("doorbell reply: {e}")))?;
        match reply.reply {
            Some(doorbell_reply::Reply::Response(response)) => Ok(response),
            Some(doorbell_reply::Reply::Error(e)) => Err(ClientError::Status {
                code: tonic::Code::from(e.code),
                message: e.message,
            }),
            None => Err(ClientError::Protocol("an empty doorbell reply".to_owned())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape() -> BatchShape {
        BatchShape {
            num_arenas: 1,
            uavs_per_arena: 2,
            obs_dim: 3,
            act_dim: 2,
        }
    }

    /// Writes `bytes` at `offset` of the file, in place (no truncation under the mapping).
    fn poke(path: &std::path::Path, offset: u64, bytes: &[u8]) {
        use std::io::{Seek, SeekFrom, Write};
        let mut f = OpenOptions::new().write(true).open(path).expect("open");
        f.seek(SeekFrom::Start(offset)).expect("seek");
        f.write_all(bytes).expect("write");
    }

    /// A file laid out like the server's, and its description.
    fn file(name: &str) -> (std::path::PathBuf, MapSharedMemoryResponse) {
        let path =
            std::env::temp_dir().join(format!("uav-env-client-test-{name}-{}", std::process::id()));
        let token: Vec<u8> = (1..=16).collect();
        let mut bytes = vec![0u8; 512];
        bytes[..16].copy_from_slice(&token);
        std::fs::write(&path, &bytes).expect("write");
        let region = |offset, dtype: DType, shape: Vec<u64>| {
            Some(SharedMemoryRegion {
                offset,
                dtype: dtype as i32,
                shape,
            })
        };
        let (f, b) = (DType::DtypeFloat32, DType::DtypeUint8);
        let response = MapSharedMemoryResponse {
            path: path.display().to_string(),
            size_bytes: 512,
            token,
            actions: region(64, f, vec![1, 2, 2]),
            observations: region(128, f, vec![1, 2, 3]),
            rewards: region(192, f, vec![1, 2]),
            terminated: region(256, b, vec![1, 2]),
            truncated: region(320, b, vec![1, 2]),
            active: region(384, b, vec![1, 2]),
            arena_done: region(448, b, vec![1]),
            episode_start: region(480, b, vec![1, 2]),
            doorbell_path: String::new(),
        };
        (path, response)
    }

    #[test]
    fn a_file_on_another_host_or_with_another_token_is_not_used() -> Result<()> {
        let (path, mut response) = file("token");
        assert!(SharedMemory::open(shape(), &response)?.is_some());
        response.token[0] ^= 1;
        assert!(
            SharedMemory::open(shape(), &response)?.is_none(),
            "another token"
        );
        response.token[0] ^= 1;
        response.size_bytes = 1024;
        assert!(
            SharedMemory::open(shape(), &response)?.is_none(),
            "another size"
        );
        std::fs::remove_file(&path).expect("remove");
        response.size_bytes = 512;
        assert!(
            SharedMemory::open(shape(), &response)?.is_none(),
            "no such file here"
        );
        Ok(())
    }

    #[test]
    fn regions_that_do_not_fit_the_file_or_the_shape_are_protocol_errors() {
        let (path, mut response) = file("regions");
        let good = response.clone();
        response.episode_start = Some(SharedMemoryRegion {
            offset: 511,
            dtype: DType::DtypeUint8 as i32,
            shape: vec![1, 2],
        });
        assert!(matches!(
            SharedMemory::open(shape(), &response),
            Err(ClientError::Protocol(_))
        ));
        let mut response = good;
        if let Some(r) = response.observations.as_mut() {
            r.shape = vec![1, 2, 4];
        }
        assert!(matches!(
            SharedMemory::open(shape(), &response),
            Err(ClientError::Protocol(_))
        ));
        std::fs::remove_file(&path).expect("remove");
    }

    #[test]
    fn actions_go_in_and_outputs_come_out_little_endian() -> Result<()> {
        let (path, response) = file("values");
        let mut shared = SharedMemory::open(shape(), &response)?.expect("mapped");
        assert!(
            !shared.write_actions(&[1.0; 3]),
            "wrong length: not written"
        );
        assert!(shared.write_actions(&[0.5, -1.0, 0.25, 2.0]));
        let bytes = std::fs::read(&path).expect("read");
        assert_eq!(&bytes[64..68], &0.5f32.to_le_bytes());
        assert_eq!(&bytes[76..80], &2.0f32.to_le_bytes());
        poke(&path, 128, &7.5f32.to_le_bytes());
        poke(&path, 257, &[1]);
        let out = shared.read_step(StepResponse {
            step_index: 4,
            ..StepResponse::default()
        })?;
        assert_eq!(out.observations[0], 7.5);
        assert_eq!(out.terminated, vec![false, true]);
        assert_eq!(out.step_index, 4);
        poke(&path, 385, &[2]);
        assert!(matches!(
            shared.read_step(StepResponse::default()),
            Err(ClientError::Protocol(_))
        ));
        std::fs::remove_file(&path).expect("remove");
        Ok(())
    }
}
