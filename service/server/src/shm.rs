//! Same-host shared memory for a session's dense Step tensors (`MapSharedMemory`).
//!
//! The server creates a file (in `/dev/shm` where it exists), reserves its pages, maps it and
//! hands the client its path, a 16-byte token (also the file's first bytes) and the regions'
//! offsets. A Step with `shared_memory = true` then reads the actions from the file and writes
//! the outputs into it, and the gRPC messages carry only the episode ends: no tensor is
//! encoded, framed, sent, received or decoded. The messages still order the two processes'
//! accesses (the client writes the actions before it sends the request and reads the outputs
//! after the response arrives), so the file needs no locks of its own.
//!
//! What a client writes into the file is copied out once and then validated like any action
//! (the simulator rejects NaN and infinity). A client that scribbles on the file while its Step
//! is in flight can only corrupt its own session's numbers.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

use uav_env_proto::v1 as pb;
use uav_sim::{StepBuffers, StepOutputs};

use crate::error::ServiceError;

/// Byte offsets are multiples of this (a cache line), so numpy and Rust views are aligned.
const ALIGN: u64 = 64;
/// The token's length at offset 0.
const TOKEN_BYTES: usize = 16;

/// The regions of one session's file, in bytes from its start.
#[derive(Debug, Clone, Copy)]
struct Layout {
    actions: usize,
    obs: usize,
    rewards: usize,
    terminated: usize,
    truncated: usize,
    active: usize,
    arena_done: usize,
    episode_start: usize,
    size: usize,
}

impl Layout {
    fn new(a: u64, u: u64, obs_dim: u64, act_dim: u64) -> Self {
        let mut next = ALIGN;
        let mut region = |bytes: u64| {
            let at = next;
            next = (next + bytes).div_ceil(ALIGN) * ALIGN;
            at as usize
        };
        let slots = a * u;
        let actions = region(slots * act_dim * 4);
        let obs = region(slots * obs_dim * 4);
        let rewards = region(slots * 4);
        let terminated = region(slots);
        let truncated = region(slots);
        let active = region(slots);
        let arena_done = region(a);
        let episode_start = region(slots);
        Self {
            actions,
            obs,
            rewards,
            terminated,
            truncated,
            active,
            arena_done,
            episode_start,
            size: next as usize,
        }
    }
}

/// The size in bytes of the file of a session of `a` arenas × `u` UAVs (tmpfs pages, which
/// count against the server's memory: the budget charges them before the file is made).
pub fn file_bytes(a: u64, u: u64, obs_dim: u64, act_dim: u64) -> u64 {
    Layout::new(a, u, obs_dim, act_dim).size as u64
}

/// A session's mapped file. Dropping it unmaps it and removes its name if still there.
#[derive(Debug)]
pub struct SharedStep {
    map: memmap2::MmapMut,
    path: PathBuf,
    linked: bool,
    layout: Layout,
    token: [u8; TOKEN_BYTES],
}

/// Where the files go: tmpfs (`/dev/shm`) where the system has it, else the temp directory.
fn directory() -> PathBuf {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    }
}

fn io_error(what: &str, path: &Path, e: std::io::Error) -> ServiceError {
    if e.raw_os_error() == Some(libc::ENOSPC) {
        ServiceError::ResourceExhausted(format!(
            "shared memory: no space for {} ({e}); free space there or step without shared memory",
            path.display()
        ))
    } else {
        ServiceError::Internal(format!("shared memory: {what} {}: {e}", path.display()))
    }
}

/// Reserves the file's pages now, so that a full tmpfs fails here (RESOURCE_EXHAUSTED) instead
/// of faulting later when a page is first written.
fn reserve(file: &File, path: &Path, size: usize) -> Result<(), ServiceError> {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        // SAFETY: `posix_fallocate` only reads the descriptor, which `file` keeps open for the
        // duration of the call; it touches no memory of ours.
        #[allow(unsafe_code)]
        let rc = unsafe { libc::posix_fallocate(file.as_raw_fd(), 0, size as libc::off_t) };
        if rc != 0 {
            return Err(io_error(
                "reserving",
                path,
                std::io::Error::from_raw_os_error(rc),
            ));
        }
    }
    file.set_len(size as u64)
        .map_err(|e| io_error("sizing", path, e))
}

impl SharedStep {
    /// Creates, reserves and maps the file of a session of `a` arenas × `u` UAVs, and returns
    /// it with the response that describes it.
    pub fn create(
        a: u64,
        u: u64,
        obs_dim: u64,
        act_dim: u64,
    ) -> Result<(Self, pb::MapSharedMemoryResponse), ServiceError> {
        let layout = Layout::new(a, u, obs_dim, act_dim);
        let mut token = [0u8; TOKEN_BYTES];
        getrandom::fill(&mut token)
            .map_err(|e| ServiceError::Internal(format!("getrandom: {e}")))?;
        let mut name = [0u8; 16];
        getrandom::fill(&mut name)
            .map_err(|e| ServiceError::Internal(format!("getrandom: {e}")))?;
        // The name is random and unrelated to the session id (a credential: names in /dev/shm
        // are visible to every user).
        let hex: String = name.iter().map(|b| format!("{b:02x}")).collect();
        let path = directory().join(format!("uav-env-{hex}"));
        let mut options = OpenOptions::new();
        options.read(true).write(true).create_new(true);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
        let file = options
            .open(&path)
            .map_err(|e| io_error("creating", &path, e))?;
        let mapped = reserve(&file, &path, layout.size).and_then(|()| {
            // SAFETY: the file was just created (create_new) with mode 0600 under a random
            // name, so only this server's user can open it; nothing truncates it while it is
            // mapped (its size is fixed here). The client writing into it concurrently is the
            // protocol's misuse, and only changes the values this session reads.
            #[allow(unsafe_code)]
            let map = unsafe { memmap2::MmapMut::map_mut(&file) };
            map.map_err(|e| io_error("mapping", &path, e))
        });
        let mut map = match mapped {
            Ok(map) => map,
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                return Err(e);
            }
        };
        map[..TOKEN_BYTES].copy_from_slice(&token);
        let region = |offset: usize, dtype: pb::DType, shape: Vec<u64>| {
            Some(pb::SharedMemoryRegion {
                offset: offset as u64,
                dtype: dtype as i32,
                shape,
            })
        };
        let (f32, u8) = (pb::DType::DtypeFloat32, pb::DType::DtypeUint8);
        let response = pb::MapSharedMemoryResponse {
            path: path.display().to_string(),
            size_bytes: layout.size as u64,
            token: token.to_vec(),
            actions: region(layout.actions, f32, vec![a, u, act_dim]),
            observations: region(layout.obs, f32, vec![a, u, obs_dim]),
            rewards: region(layout.rewards, f32, vec![a, u]),
            terminated: region(layout.terminated, u8, vec![a, u]),
            truncated: region(layout.truncated, u8, vec![a, u]),
            active: region(layout.active, u8, vec![a, u]),
            arena_done: region(layout.arena_done, u8, vec![a]),
            episode_start: region(layout.episode_start, u8, vec![a, u]),
            doorbell_path: String::new(),
        };
        let shared = Self {
            map,
            path,
            linked: true,
            layout,
            token,
        };
        Ok((shared, response))
    }

    /// The file's token (its first bytes, and what identifies it to its doorbell).
    pub fn token(&self) -> &[u8] {
        &self.token
    }

    /// Removes the file's name: the mapping stays, and no leftover remains if the server dies.
    /// Called at the first shared-memory Step, when the client has mapped the file.
    pub fn unlink(&mut self) {
        if self.linked {
            self.linked = false;
            if let Err(e) = std::fs::remove_file(&self.path) {
                tracing::warn!(path = %self.path.display(), error = %e, "removing a shared-memory file");
            }
        }
    }

    /// Copies the actions region into `actions` (`[A, U, D]` values).
    pub fn read_actions(&self, actions: &mut [f32]) {
        let at = self.layout.actions;
        let bytes = &self.map[at..at + 4 * actions.len()];
        for (dst, src) in actions.iter_mut().zip(bytes.chunks_exact(4)) {
            *dst = f32::from_le_bytes([src[0], src[1], src[2], src[3]]);
        }
    }

    /// The outputs of a Step into the file: the observations and rewards are its regions
    /// themselves (the simulator writes them in place, with no copy after the step); the flags
    /// are those of the session's buffers `flags` (a `bool` must never be read from bytes the
    /// client can write), which [`SharedStep::finish`] copies in. `flags`' observations and
    /// rewards are not written.
    pub fn outputs<'a>(&'a mut self, flags: &'a mut StepBuffers) -> StepOutputs<'a> {
        let l = self.layout;
        let (obs_len, reward_len) = (flags.obs.len(), flags.reward.len());
        let (head, tail) = self.map.split_at_mut(l.rewards);
        StepOutputs {
            obs: f32_region(&mut head[l.obs..], obs_len),
            reward: f32_region(&mut tail[..], reward_len),
            terminated: &mut flags.terminated,
            truncated: &mut flags.truncated,
            active: &mut flags.active,
            episode_start: &mut flags.episode_start,
            arena_done: &mut flags.arena_done,
        }
    }

    /// Completes a Step written through [`SharedStep::outputs`]: the floats put in
    /// little-endian order (on a big-endian host) and the flags copied in.
    pub fn finish(&mut self, flags: &StepBuffers) {
        let l = self.layout;
        if cfg!(target_endian = "big") {
            for (at, len) in [(l.obs, flags.obs.len()), (l.rewards, flags.reward.len())] {
                for v in f32_region(&mut self.map[at..], len) {
                    *v = f32::from_bits(v.to_bits().to_le());
                }
            }
        }
        write_bool(&mut self.map[l.terminated..], &flags.terminated);
        write_bool(&mut self.map[l.truncated..], &flags.truncated);
        write_bool(&mut self.map[l.active..], &flags.active);
        write_bool(&mut self.map[l.arena_done..], &flags.arena_done);
        write_bool(&mut self.map[l.episode_start..], &flags.episode_start);
    }
}

/// The first `len` f32s of `bytes`, which starts at a region's offset: aligned, since the map
/// is page-aligned and every offset a multiple of [`ALIGN`], and long enough by the layout.
fn f32_region(bytes: &mut [u8], len: usize) -> &mut [f32] {
    bytemuck::cast_slice_mut(&mut bytes[..4 * len])
}

fn write_bool(dst: &mut [u8], values: &[bool]) {
    for (d, &v) in dst.iter_mut().zip(values) {
        *d = u8::from(v);
    }
}

impl Drop for SharedStep {
    fn drop(&mut self) {
        self.unlink();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_are_aligned_disjoint_and_inside_the_file() {
        let (a, u, od, ad) = (3u64, 5, 77, 3);
        let l = Layout::new(a, u, od, ad);
        let mut regions = [
            (l.actions, a * u * ad * 4),
            (l.obs, a * u * od * 4),
            (l.rewards, a * u * 4),
            (l.terminated, a * u),
            (l.truncated, a * u),
            (l.active, a * u),
            (l.arena_done, a),
            (l.episode_start, a * u),
        ];
        regions.sort_unstable();
        let mut end = TOKEN_BYTES;
        for (offset, len) in regions {
            assert_eq!(offset % ALIGN as usize, 0, "offset {offset}");
            assert!(
                offset >= end,
                "region at {offset} overlaps the one ending at {end}"
            );
            end = offset + len as usize;
        }
        assert!(
            end <= l.size,
            "last region ends at {end}, file is {}",
            l.size
        );
    }

    #[test]
    fn the_file_holds_the_token_and_loses_its_name_on_unlink() {
        let (mut shared, response) = SharedStep::create(2, 2, 10, 3).expect("create");
        let bytes = std::fs::read(&response.path).expect("read the file");
        assert_eq!(bytes.len() as u64, response.size_bytes);
        assert_eq!(&bytes[..TOKEN_BYTES], response.token.as_slice());
        shared.unlink();
        assert!(!Path::new(&response.path).exists());
        let (shared, response) = SharedStep::create(1, 1, 4, 3).expect("create");
        drop(shared);
        assert!(
            !Path::new(&response.path).exists(),
            "dropping removes the name"
        );
    }
}
