//! Sensor faults beyond noise: what a failing LiDAR reports instead of its scan.
//!
//! Every fault is off by default; with all of them off nothing here runs, no random number is
//! drawn and every output is byte-identical to a scenario without the `faults` section. Faults
//! act on the scan as measured (after dropout, noise and bias), per UAV, in this order:
//!
//! 1. **blackout** (`lidar.faults.blackout`): on each scan that is not the first of a UAV
//!    episode and not already blacked out, the sensor blacks out with probability
//!    `probability`; that scan and the next `steps − 1` read `reads` on every ray.
//! 2. **frozen** (`lidar.faults.frozen`): on each scan that is not the first of an episode and
//!    not already frozen, the sensor freezes with probability `probability`; that scan and the
//!    next `steps − 1` repeat the last scan it reported, byte for byte. A blackout takes
//!    precedence over a freeze on the same scan (both counters run).
//! 3. **blind sector** (`lidar.faults.blind_sector`): every ray whose azimuth (counter-clockwise
//!    from +x, degrees in `[0, 360)`) lies in `[start_deg, start_deg + width_deg)` (taken
//!    modulo 360) reads `reads`, on every scan.
//! 4. **stuck rays** (`lidar.faults.stuck`): at the first scan of each UAV episode every ray is
//!    stuck with probability `probability`; a stuck ray reports the range it reported on that
//!    first scan (blind sector applied) for the whole episode.
//!
//! Random draws come from the arena's own fault stream (independent of noise and layout), in
//! this order per scan of UAV `i`: on a first scan, one uniform per ray when `stuck` is on; on
//! any other scan, one uniform for `blackout` (when on and not blacked out), then one for
//! `frozen` (when on and not frozen). Blind sectors draw nothing.

use crate::config::{BlindSector, FaultReading, LidarFaults};
use crate::geometry::Vec3;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

impl FaultReading {
    fn metres(self, max_range: f64) -> f64 {
        match self {
            Self::MaxRange => max_range,
            Self::Zero => 0.0,
        }
    }
}

/// The faults' per-arena state. Every buffer is sized at construction (and empty when its
/// fault is off), so applying faults never allocates.
#[derive(Debug, Clone)]
pub struct FaultState {
    cfg: LidarFaults,
    rays: usize,
    /// Scans of blackout left, per UAV.
    blackout_left: Vec<u32>,
    /// Scans of freeze left, per UAV.
    frozen_left: Vec<u32>,
    /// Per ray: inside the blind sector.
    blind: Vec<bool>,
    /// `[U, rays]`: the ray is stuck this episode.
    stuck: Vec<bool>,
    /// `[U, rays]`: the value a stuck ray reports.
    stuck_value: Vec<f64>,
}

/// Whether azimuth `az` (radians, any value) lies in the arc `[start, start + width)` degrees.
fn in_sector(az: f64, s: &BlindSector) -> bool {
    let deg = az.to_degrees().rem_euclid(360.0);
    (deg - s.start_deg).rem_euclid(360.0) < s.width_deg
}

impl FaultState {
    /// The state for `uavs` UAVs scanning along `dirs` (the pattern's unit directions).
    pub fn new(cfg: &LidarFaults, dirs: &[Vec3], uavs: usize) -> Self {
        let rays = dirs.len();
        let per_uav = |on: bool| if on { uavs } else { 0 };
        let stuck_len = if cfg.stuck.is_some() { uavs * rays } else { 0 };
        Self {
            cfg: cfg.clone(),
            rays,
            blackout_left: vec![0; per_uav(cfg.blackout.is_some())],
            frozen_left: vec![0; per_uav(cfg.frozen.is_some())],
            blind: match &cfg.blind_sector {
                Some(s) => dirs.iter().map(|d| in_sector(d.y.atan2(d.x), s)).collect(),
                None => Vec::new(),
            },
            stuck: vec![false; stuck_len],
            stuck_value: vec![0.0; stuck_len],
        }
    }

    /// Heap bytes the state of `uavs` UAVs with `rays` rays holds under `cfg`, each buffer
    /// with the allocator's `overhead` (the arena's memory estimate).
    pub fn heap_bytes(cfg: &LidarFaults, rays: usize, uavs: usize, overhead: u64) -> u64 {
        let (rays, uavs) = (rays as u64, uavs as u64);
        let mut b = 0;
        if cfg.blackout.is_some() {
            b += 4 * uavs + overhead;
        }
        if cfg.frozen.is_some() {
            b += 4 * uavs + overhead;
        }
        if cfg.blind_sector.is_some() {
            b += rays + overhead;
        }
        if cfg.stuck.is_some() {
            b += 9 * uavs * rays + 2 * overhead;
        }
        b
    }

    /// Whether ray `k` of UAV `i` is stuck in its current episode.
    pub fn is_stuck(&self, i: usize, k: usize) -> bool {
        self.stuck.get(i * self.rays + k).copied().unwrap_or(false)
    }

    /// Whether ray `k` lies in the blind sector.
    pub fn is_blind(&self, k: usize) -> bool {
        self.blind.get(k).copied().unwrap_or(false)
    }

    /// Applies the faults to UAV `i`'s measured `scan` in place. `first` marks the first scan
    /// of a UAV episode; `last` is the scan it reported before (its length is the ray count).
    pub fn apply(
        &mut self,
        i: usize,
        first: bool,
        rng: &mut ChaCha8Rng,
        max_range: f64,
        last: &[f64],
        scan: &mut [f64],
    ) {
        let n = self.rays;
        if first {
            if let Some(s) = &self.cfg.stuck {
                for st in &mut self.stuck[i * n..(i + 1) * n] {
                    *st = rng.random::<f64>() < s.probability;
                }
            }
            self.blackout_left.fill_at(i, 0);
            self.frozen_left.fill_at(i, 0);
        } else {
            if let Some(b) = &self.cfg.blackout
                && self.blackout_left[i] == 0
                && rng.random::<f64>() < b.probability
            {
                self.blackout_left[i] = b.steps;
            }
            if let Some(f) = &self.cfg.frozen
                && self.frozen_left[i] == 0
                && rng.random::<f64>() < f.probability
            {
                self.frozen_left[i] = f.steps;
            }
        }
        let blackout = self.blackout_left.tick(i);
        let frozen = self.frozen_left.tick(i);
        if blackout {
            let reads = self
                .cfg
                .blackout
                .as_ref()
                .map_or(FaultReading::MaxRange, |b| b.reads);
            scan.fill(reads.metres(max_range));
            return;
        }
        if frozen {
            scan.copy_from_slice(last);
            return;
        }
        if let Some(s) = &self.cfg.blind_sector {
            let v = s.reads.metres(max_range);
            for (r, b) in scan.iter_mut().zip(&self.blind) {
                if *b {
                    *r = v;
                }
            }
        }
        if self.cfg.stuck.is_some() {
            let stuck = &self.stuck[i * n..(i + 1) * n];
            let value = &mut self.stuck_value[i * n..(i + 1) * n];
            for ((r, st), v) in scan.iter_mut().zip(stuck).zip(value) {
                if first {
                    *v = *r;
                } else if *st {
                    *r = *v;
                }
            }
        }
    }
}

/// Per-UAV countdowns that may be absent (an empty vector when the fault is off).
trait Countdown {
    fn fill_at(&mut self, i: usize, v: u32);
    /// Whether the fault is active on this scan; counts it down.
    fn tick(&mut self, i: usize) -> bool;
}

impl Countdown for Vec<u32> {
    fn fill_at(&mut self, i: usize, v: u32) {
        if let Some(c) = self.get_mut(i) {
            *c = v;
        }
    }
    fn tick(&mut self, i: usize) -> bool {
        match self.get_mut(i) {
            Some(c) if *c > 0 => {
                *c -= 1;
                true
            }
            _ => false,
        }
    }
}
