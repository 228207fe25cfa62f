//! Same-host shared memory for a session's dense Step tensors (`MapSharedMemory`).
//!
//! The server creates an anonymous file (a memfd), reserves its pages, seals its size, maps it
//! and hands the client its name (`/proc/<server pid>/fd/<n>`), a 16-byte token (also the
//! file's first bytes) and the regions' offsets. A Step with `shared_memory = true` then reads
//! the actions from the file and writes the outputs into it, and the gRPC messages carry only
//! the episode ends: no tensor is encoded, framed, sent, received or decoded. The messages
//! still order the two processes' accesses (the client writes the actions before it sends the
//! request and reads the outputs after the response arrives), so the file needs no locks of
//! its own.
//!
//! What the client can do to the file cannot reach the server or another session:
//! - its size is sealed (`F_SEAL_SHRINK | F_SEAL_GROW`, then `F_SEAL_SEAL`): `ftruncate` fails
//!   with EPERM, so the server's mapping can never lose its pages (a truncated file would
//!   SIGBUS the whole server at its next access), and no later seal can be added;
//! - it has no name in any directory: nothing to squat in `/dev/shm`, and nothing is left
//!   behind when the server dies, however it dies (the kernel frees the file with the last
//!   descriptor or mapping);
//! - only the server's user can open its `/proc` name (the kernel's check for another process's
//!   descriptors), as the 0600 files before it; the server closes the descriptor at the first
//!   shared-memory Step, when the client has mapped the file;
//! - what it writes is copied out once and then validated like any action (the simulator
//!   rejects NaN and infinity): scribbling on the file while a Step is in flight can only
//!   corrupt its own session's numbers.

use std::fs::File;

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

/// The size in bytes of the file of a session of `a` arenas × `u` UAVs (memfd pages, which
/// count against the server's memory: the budget charges them before the file is made).
pub fn file_bytes(a: u64, u: u64, obs_dim: u64, act_dim: u64) -> u64 {
    Layout::new(a, u, obs_dim, act_dim).size as u64
}

/// A session's mapped file. Dropping it unmaps it (and closes its descriptor if still open).
#[derive(Debug)]
pub struct SharedStep {
    map: memmap2::MmapMut,
    /// The memfd, open until the client has mapped it: its `/proc` path is the file's name.
    file: Option<File>,
    layout: Layout,
    token: [u8; TOKEN_BYTES],
}

fn io_error(what: &str, e: std::io::Error) -> ServiceError {
    if matches!(e.raw_os_error(), Some(libc::ENOSPC | libc::ENOMEM)) {
        ServiceError::ResourceExhausted(format!(
            "shared memory: no memory for the file ({e}); step without shared memory"
        ))
    } else {
        ServiceError::Internal(format!("shared memory: {what} the file: {e}"))
    }
}

/// A new memfd of `size` bytes: its pages reserved now (so that a lack of memory fails here,
/// RESOURCE_EXHAUSTED, instead of faulting later when a page is first written), then its size
/// sealed for good.
#[cfg(target_os = "linux")]
fn sealed_file(size: usize) -> Result<File, ServiceError> {
    use rustix::fs::{FallocateFlags, MemfdFlags, SealFlags};
    let fd = rustix::fs::memfd_create(
        "uav-env-step",
        MemfdFlags::CLOEXEC | MemfdFlags::ALLOW_SEALING,
    )
    .map_err(|e| io_error("creating", e.into()))?;
    rustix::fs::fallocate(&fd, FallocateFlags::empty(), 0, size as u64)
        .map_err(|e| io_error("reserving", e.into()))?;
    rustix::fs::fcntl_add_seals(&fd, SealFlags::SHRINK | SealFlags::GROW | SealFlags::SEAL)
        .map_err(|e| io_error("sealing", e.into()))?;
    Ok(File::from(fd))
}

/// Without memfd seals a client could truncate the file under the server's mapping.
#[cfg(not(target_os = "linux"))]
fn sealed_file(_size: usize) -> Result<File, ServiceError> {
    Err(ServiceError::FailedPrecondition(
        "shared memory needs a Linux server (sealed memfds); step without shared memory".into(),
    ))
}

/// The name of descriptor `file` of this process, as other processes of its user open it.
fn proc_path(file: &File) -> String {
    use std::os::fd::AsRawFd;
    format!("/proc/{}/fd/{}", std::process::id(), file.as_raw_fd())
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
        let file = sealed_file(layout.size)?;
        // SAFETY: the file's size is sealed (it can neither shrink nor grow, whoever holds
        // it), so every page of the mapping stays backed for its whole life. The client
        // writing into it concurrently is the protocol's misuse, and only changes the values
        // this session reads.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::MmapMut::map_mut(&file) };
        let mut map = map.map_err(|e| io_error("mapping", e))?;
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
            path: proc_path(&file),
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
            file: Some(file),
            layout,
            token,
        };
        Ok((shared, response))
    }

    /// The file's token (its first bytes, and what identifies it to its doorbell).
    pub fn token(&self) -> &[u8] {
        &self.token
    }

    /// Closes the descriptor whose `/proc` path is the file's name: the mapping stays, and no
    /// other process can open the file any more. Called at the first shared-memory Step, when
    /// the client has mapped the file.
    pub fn forget_name(&mut self) {
        self.file = None;
    }

    /// Copies the actions region into `actions` (`[A, U, D]` values).
    pub fn read_actions(&self, actions: &mut [f32]) {
        let at = self.layout.actions;
        let bytes = &self.map[at..at + 4 * actions.len()];
        for (dst, src) in actions.iter_mut().zip(bytes.chunks_exact(4)) {
            *dst = f32::from_le_bytes([src[0], src[1], src[2], src[3]]);
        }
    }

    /// Whether the actions region holds `actions` (`[A, U, D]` values), bit for bit.
    pub fn holds_actions(&self, actions: &[f32]) -> bool {
        let at = self.layout.actions;
        crate::exactly_once::same_values(&self.map[at..at + 4 * actions.len()], actions)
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

    /// The file's token as another process would read it at `path`, if it opens there (a
    /// closed descriptor's number may already name another file of this test process).
    fn token_at(path: &str) -> Option<Vec<u8>> {
        let bytes = std::fs::read(path).ok()?;
        Some(bytes.get(..TOKEN_BYTES)?.to_vec())
    }

    #[test]
    fn the_file_holds_the_token_and_loses_its_name() {
        let (mut shared, response) = SharedStep::create(2, 2, 10, 3).expect("create");
        let bytes = std::fs::read(&response.path).expect("read the file");
        assert_eq!(bytes.len() as u64, response.size_bytes);
        assert_eq!(&bytes[..TOKEN_BYTES], response.token.as_slice());
        shared.forget_name();
        assert_ne!(token_at(&response.path), Some(response.token.clone()));
        let (shared, response) = SharedStep::create(1, 1, 4, 3).expect("create");
        drop(shared);
        assert_ne!(
            token_at(&response.path),
            Some(response.token),
            "dropping closes the file"
        );
    }

    #[test]
    fn the_file_cannot_be_resized_by_whoever_opens_it() {
        let (mut shared, response) = SharedStep::create(2, 3, 10, 3).expect("create");
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&response.path)
            .expect("open as a client does");
        for size in [0, 64, response.size_bytes - 1, response.size_bytes + 4096] {
            let e = file.set_len(size).expect_err("the size is sealed");
            assert_eq!(e.raw_os_error(), Some(libc::EPERM), "set_len({size}): {e}");
        }
        // Every page of the server's mapping is still there: writing all outputs touches them.
        let slots = 2 * 3;
        let mut flags = StepBuffers {
            obs: vec![0.0; slots * 10],
            reward: vec![0.0; slots],
            terminated: vec![true; slots],
            truncated: vec![false; slots],
            active: vec![true; slots],
            episode_start: vec![false; slots],
            arena_done: vec![true; 2],
        };
        let out = shared.outputs(&mut flags);
        out.obs.fill(1.5);
        out.reward.fill(2.5);
        shared.finish(&flags);
        assert_eq!(file.metadata().expect("stat").len(), response.size_bytes);
    }
}
