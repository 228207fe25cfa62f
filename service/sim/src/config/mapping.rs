//! The `mapping` section: each UAV's occupancy grid and the lossy map exchange between UAVs
//! ([`crate::mapping`]). Off by default; off, nothing of it runs or allocates.

use serde::{Deserialize, Serialize};

use super::ScenarioConfig;
use super::check::Check;
use crate::error::ConfigError;

/// Largest number of cells in one UAV's grid (cell indices fit `u32`, a grid fits a few MiB).
pub const MAX_MAP_CELLS: u64 = 1 << 22;
/// Largest number of bytes of an arena's grids (maps and messages in flight).
pub const MAX_MAP_BYTES: u64 = 1 << 30;
/// Largest `mapping.observe_crop`, in cells.
pub const MAX_MAP_CROP: u32 = 63;
/// Largest `mapping.observe_overview`, in blocks.
pub const MAX_MAP_OVERVIEW: u32 = 31;
/// Largest `mapping.overview_block`, in cells.
pub const MAX_OVERVIEW_BLOCK: u32 = 64;
/// Largest `mapping.latency` and `mapping.share_every`, in steps.
pub const MAX_MAP_STEPS: u32 = 100_000;

/// The `mapping` section of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingConfig {
    /// Whether UAVs map and share maps at all.
    pub enabled: bool,
    /// Side of a square (cubic for a flight band) grid cell, metres, in `[0.01, 100]`.
    pub cell_size: f64,
    /// Two UAVs exchange maps when their centres are at most this far apart (metres).
    pub comm_range: f64,
    /// Maps are sent on every episode step that is a multiple of this (steps, >= 1).
    pub share_every: u32,
    /// Probability in `[0, 1]` that one message (one sender to one receiver) is lost.
    pub drop_prob: f64,
    /// Steps between sending a message and fusing it (0: the same step).
    pub latency: u32,
    /// Side `k` (odd, at most [`MAX_MAP_CROP`]) of the `map_crop` observation segment: the
    /// k × k cells of the UAV's fused map around it; 0 (the default) for none.
    pub observe_crop: u32,
    /// Side `k` (odd, at most [`MAX_MAP_OVERVIEW`]) of the `map_overview` observation segment:
    /// k × k blocks of `overview_block` × `overview_block` cells of the UAV's fused map around
    /// it, each the fraction of its cells the UAV knows (where to explore, far beyond the
    /// crop); 0 (the default) for none.
    pub observe_overview: u32,
    /// Side of one `map_overview` block, in cells (1 to [`MAX_OVERVIEW_BLOCK`]; default 8).
    pub overview_block: u32,
    /// The coverage task: when in `(0, 1]`, the arena episode is a mission that ends, for every
    /// UAV, on the step the team has observed this fraction of the true free cells (each UAV
    /// *reached*: terminated, `reach_reward` paid) or at `max_steps` arena steps (truncated).
    /// Targets then end nothing. 0 (the default): no coverage task.
    pub coverage_goal: f64,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            cell_size: 0.25,
            comm_range: 10.0,
            share_every: 1,
            drop_prob: 0.0,
            latency: 0,
            observe_crop: 0,
            observe_overview: 0,
            overview_block: 8,
            coverage_goal: 0.0,
        }
    }
}

/// Checks the side of a window centred on the UAV: 0 (none) or odd, at most `max`.
fn centred_side(path: &str, side: u32, max: u32) -> Result<(), ConfigError> {
    Check::count(path, side, 0, max)?;
    if side.is_multiple_of(2) && side > 0 {
        return Err(ConfigError::new(
            path,
            format!("must be odd (centred on the UAV), got {side}"),
        ));
    }
    Ok(())
}

/// The shape of a UAV's grid: `nx × ny` cells of side `cell` over the box's floor plan, and `nz`
/// layers from altitude `z0` up. A planar scenario (`uav.altitude` min = max) has one layer
/// centred on the flight altitude; a flight band has layers centred from its bottom to its top.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridShape {
    /// Cell side, metres.
    pub cell: f64,
    /// Cells along x, y and z.
    pub n: [u64; 3],
    /// Altitude of the bottom of the lowest layer, metres.
    pub z0: f64,
}

impl GridShape {
    /// Cells of one grid.
    pub fn cells(&self) -> u64 {
        self.n[0] * self.n[1] * self.n[2]
    }
}

impl MappingConfig {
    /// Whether this is the default section (skipped when a config is serialized).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The grid of `cfg` (whose world, altitude and this section are valid).
    pub fn grid(&self, cfg: &ScenarioConfig) -> GridShape {
        let c = self.cell_size;
        let [sx, sy, _] = cfg.world.size;
        let [lo, hi] = cfg.uav.altitude;
        GridShape {
            cell: c,
            n: [
                (sx / c).ceil().max(1.0) as u64,
                (sy / c).ceil().max(1.0) as u64,
                ((hi - lo) / c).ceil() as u64 + 1,
            ],
            z0: lo - c / 2.0,
        }
    }

    /// `(side, block)` of the `map_overview` segment when it exists.
    pub fn overview(&self) -> Option<(usize, usize)> {
        (self.enabled && self.observe_overview > 0)
            .then_some((self.observe_overview as usize, self.overview_block as usize))
    }

    /// Whether the arena runs the coverage task (`coverage_goal` set).
    pub fn coverage_task(&self) -> bool {
        self.enabled && self.coverage_goal > 0.0
    }

    /// Side of the `map_crop` segment when it exists.
    pub fn crop(&self) -> Option<usize> {
        (self.enabled && self.observe_crop > 0).then_some(self.observe_crop as usize)
    }

    /// Messages in flight at once per sender: the ring of map snapshots.
    pub fn in_flight(&self) -> u64 {
        u64::from(self.latency / self.share_every.max(1)) + 1
    }

    /// Bytes of an arena's grids: per UAV its map (two `u16` counts a cell) and one snapshot
    /// per message in flight.
    pub fn grid_bytes(&self, cfg: &ScenarioConfig) -> u64 {
        let per_map = 4 * self.grid(cfg).cells();
        per_map * u64::from(cfg.uav.count) * (1 + self.in_flight())
    }

    /// Checks every field of the section of `cfg`; the error names the first bad one.
    pub fn validate(&self, cfg: &ScenarioConfig) -> Result<(), ConfigError> {
        Check::positive("mapping.cell_size", self.cell_size)?;
        if !(0.01..=100.0).contains(&self.cell_size) {
            return Err(ConfigError::new(
                "mapping.cell_size",
                format!("must be in [0.01, 100] m, got {}", self.cell_size),
            ));
        }
        Check::non_negative("mapping.comm_range", self.comm_range)?;
        Check::bounded("mapping.comm_range", self.comm_range, super::MAX_LENGTH)?;
        Check::count("mapping.share_every", self.share_every, 1, MAX_MAP_STEPS)?;
        Check::finite("mapping.drop_prob", self.drop_prob)?;
        if !(0.0..=1.0).contains(&self.drop_prob) {
            return Err(ConfigError::new(
                "mapping.drop_prob",
                format!("must be in [0, 1], got {}", self.drop_prob),
            ));
        }
        Check::count("mapping.latency", self.latency, 0, MAX_MAP_STEPS)?;
        centred_side("mapping.observe_crop", self.observe_crop, MAX_MAP_CROP)?;
        centred_side(
            "mapping.observe_overview",
            self.observe_overview,
            MAX_MAP_OVERVIEW,
        )?;
        Check::count(
            "mapping.overview_block",
            self.overview_block,
            1,
            MAX_OVERVIEW_BLOCK,
        )?;
        Check::finite("mapping.coverage_goal", self.coverage_goal)?;
        if !(0.0..=1.0).contains(&self.coverage_goal) {
            return Err(ConfigError::new(
                "mapping.coverage_goal",
                format!(
                    "must be in [0, 1] (0: no coverage task), got {}",
                    self.coverage_goal
                ),
            ));
        }
        if !self.enabled {
            let needs = [
                (
                    "mapping.observe_crop",
                    self.observe_crop > 0,
                    "the crop is of the UAV's map",
                ),
                (
                    "mapping.observe_overview",
                    self.observe_overview > 0,
                    "the overview is of the UAV's map",
                ),
                (
                    "mapping.coverage_goal",
                    self.coverage_goal > 0.0,
                    "coverage is measured on the UAVs' maps",
                ),
                (
                    "reward.discovery_reward",
                    cfg.reward.discovery_reward != 0.0,
                    "discoveries are cells of the UAVs' maps",
                ),
                (
                    "reward.overlap_penalty",
                    cfg.reward.overlap_penalty != 0.0,
                    "overlap is counted on the UAVs' maps",
                ),
            ];
            if let Some((path, _, why)) = needs.into_iter().find(|n| n.1) {
                return Err(ConfigError::new(
                    path,
                    format!("needs mapping.enabled: {why}"),
                ));
            }
            return Ok(());
        }
        let cells = self.grid(cfg).cells();
        if cells > MAX_MAP_CELLS {
            return Err(ConfigError::new(
                "mapping.cell_size",
                format!(
                    "{} m cells make a grid of {cells} cells, more than {MAX_MAP_CELLS}",
                    self.cell_size
                ),
            ));
        }
        let bytes = self.grid_bytes(cfg);
        if bytes > MAX_MAP_BYTES {
            return Err(ConfigError::new(
                "mapping.latency",
                format!(
                    "{} maps in flight per UAV make {bytes} bytes of grids, more than \
                     {MAX_MAP_BYTES}: lower the latency, share less often or use larger cells",
                    self.in_flight()
                ),
            ));
        }
        Ok(())
    }
}
