//! Bounds every validated config stays within, so that no valid config overflows or allocates
//! without limit.

/// Largest number of UAVs in one arena.
pub const MAX_UAVS: u32 = 256;
/// Largest number of LiDAR rays per UAV.
pub const MAX_RAYS: u32 = 4096;
/// Largest number of obstacles (fixed + random) per arena.
pub const MAX_OBSTACLES: u32 = 1024;
/// Largest observation history (stacked frames).
pub const MAX_HISTORY: u32 = 16;
/// Largest number of neighbours in the cooperative observation segment.
pub const MAX_NEIGHBORS: u32 = 16;
/// Largest world box side, metres.
pub const MAX_WORLD_SIZE: f64 = 10_000.0;
/// Largest distance of any other kind (coordinates, ranges, radii, noise), metres: ten world
/// boxes, so that every squared distance and sum stays far from overflow.
pub const MAX_LENGTH: f64 = 100_000.0;
/// Largest speed (UAVs, obstacles), m/s.
pub const MAX_SPEED: f64 = 1_000.0;
/// Largest acceleration bound, m/s².
pub const MAX_ACCEL: f64 = 100_000.0;
