//! Occupancy mapping and decentralized map fusion (the paper's §II-C and §III).
//!
//! With `mapping.enabled`, every UAV keeps its own occupancy grid of the arena
//! ([`grid::MapGrid`]: the flight plane for a planar scenario, the layers of the flight band
//! otherwise) and updates it from its **measured** scan every time it scans — noise, dropouts
//! and faults included; the true world is never read. Each ray marks every cell it crosses
//! before its reading as free; a reading below `lidar.max_range` marks the cell of its end point
//! occupied (a reading of the range, a miss or a dropout, marks free cells only). End points
//! on the box's walls (within [`WALL`]) or outside the grid (above or below a flight band) mark
//! nothing occupied: the map is of the box's inside.
//!
//! # Cells hold counts
//! A cell holds two saturating `u16` counts: how many rays ended in it (`hits`) and how many
//! crossed it (`misses`); it is *known* when either is non-zero and *occupied* when
//! `hits > misses`. Counts rather than log-odds because they make fusion a lattice join:
//!
//! # Fusion: the element-wise maximum
//! A received map is fused into the receiver's with `max` on both counts of every cell. That is
//! commutative, associative and idempotent, so a message received twice, or evidence coming
//! back through a relay, is never counted twice (a log-odds sum would grow more certain each
//! time the same map went round). It is conservative: two UAVs that each saw a cell free five
//! times fuse to five, not ten.
//!
//! # The link
//! On every arena-episode step that is a multiple of `share_every`, once every UAV has scanned,
//! each UAV in the world sends a snapshot of its fused map to every other UAV in the world whose
//! centre is within `comm_range`. Each message (one sender, one receiver) is lost with
//! probability `drop_prob`: for each sender in index order, each receiver in index order, one
//! uniform draw from the arena's mapping RNG stream (stream 3; no draw when `drop_prob` is 0,
//! none at all when mapping is off), lost when below `drop_prob`. A message sent on step `t` is
//! fused on step `t + latency` (the same step when 0), after that step's scans, if its receiver
//! is still in the world. Fusion reads the snapshots, never a map fused on the same step, so
//! one exchange carries knowledge one hop.
//!
//! # Episodes and metrics
//! A UAV's map starts empty with its episode (a reset or a respawn). The team's record — which
//! UAV slots observed each cell themselves — spans the arena episode. When a UAV's episode
//! ends, [`MappingMetrics`] reports, against the true grid of the **static** obstacles (a cell
//! is occupied when its centre is inside one; moving obstacles and UAVs are transient):
//! - `exploration_rate`: the fraction of the true free cells known in its fused map;
//! - `team_exploration_rate`: the fraction of the true free cells some UAV observed itself;
//! - `overlap`: of the cells some UAV observed itself, the fraction two or more did;
//! - `map_accuracy`: of the cells known in its fused map, the fraction whose state (occupied or
//!   free) is the true one (0 when it knows none).
//!
//! # The coverage task
//! The team's record also drives the coverage rewards and the end of a coverage mission
//! (`reward.discovery_reward`, `reward.overlap_penalty`, `mapping.coverage_goal`). Before a
//! step's scans the record is *settled*: the union of every slot's observations so far. A cell
//! a UAV's scan observes on the step for the first time in its slot's arena episode is then
//! a **discovery** when no slot had observed it before the step, and an **overlap** when one
//! had ([`ScanGain`]). Two UAVs that first see a cell on the same step both discover it: the
//! counts do not depend on the order the UAVs scan in. These are training signals computed
//! from the team's record, which no UAV reads (its observation holds only its own fused
//! map). After the step's scans the record is settled again, and the team's **coverage** is
//! the fraction of the true free cells in it: the `team_exploration_rate` every UAV whose
//! episode ends reports.

pub mod grid;
mod views;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::config::ScenarioConfig;
use crate::geometry::Vec3;
use crate::metrics::MappingMetrics;
use crate::obstacle::Obstacle;
use grid::{MapGrid, Walk};

/// A scan end point this close to a wall plane (metres) is on the wall.
pub const WALL: f64 = 1e-6;

/// Fuses `src` into `dst` (equal lengths): the element-wise maximum of every count.
pub fn fuse(dst: &mut [u16], src: &[u16]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = (*d).max(*s);
    }
}

/// Walks `a` (lane 0) and `b` (lane 1) side by side, calling `visit(lane, cell)` with every
/// cell of each. One walk is a chain of dependent steps; two independent chains overlap, in
/// about the time of one.
fn walk_pair(a: Option<Walk>, b: Option<Walk>, mut visit: impl FnMut(usize, usize)) {
    match (a, b) {
        (Some(a), Some(b)) if a.planar() && b.planar() => walk_both::<true>(a, b, &mut visit),
        (Some(a), Some(b)) => walk_both::<false>(a, b, &mut visit),
        (Some(a), None) => walk_one(0, a, &mut visit),
        (None, Some(b)) => walk_one(1, b, &mut visit),
        (None, None) => {}
    }
}

fn walk_both<const PLANAR: bool>(mut a: Walk, mut b: Walk, visit: &mut impl FnMut(usize, usize)) {
    loop {
        visit(0, a.cell());
        visit(1, b.cell());
        match (a.advance::<PLANAR>(), b.advance::<PLANAR>()) {
            (true, true) => {}
            (true, false) => return walk_rest::<PLANAR>(0, a, visit),
            (false, true) => return walk_rest::<PLANAR>(1, b, visit),
            (false, false) => return,
        }
    }
}

/// Walks `w` from its first cell.
fn walk_one(lane: usize, w: Walk, visit: &mut impl FnMut(usize, usize)) {
    visit(lane, w.cell());
    let mut w = w;
    if w.planar() {
        if w.advance::<true>() {
            walk_rest::<true>(lane, w, visit);
        }
    } else if w.advance::<false>() {
        walk_rest::<false>(lane, w, visit);
    }
}

/// Walks `w` on from its current cell, not yet visited.
fn walk_rest<const PLANAR: bool>(lane: usize, mut w: Walk, visit: &mut impl FnMut(usize, usize)) {
    visit(lane, w.cell());
    while w.advance::<PLANAR>() {
        visit(lane, w.cell());
    }
}

/// Whether `p` lies on a wall plane of the box of `size`.
fn on_wall(p: Vec3, size: Vec3) -> bool {
    (0..3).any(|k| p[k].abs() <= WALL || (p[k] - size[k]).abs() <= WALL)
}

/// One message fused on the last step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Delivery {
    /// The sending UAV.
    pub from: usize,
    /// The receiving UAV.
    pub to: usize,
    /// The arena-episode step it was sent on.
    pub sent: u32,
}

/// What one UAV's scans of the current step added to the team's record.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ScanGain {
    /// Cells no UAV had observed before the step.
    pub discovered: u32,
    /// Cells this UAV's slot observed for the first time that another slot had observed.
    pub overlapped: u32,
}

/// A read-only view of one UAV's fused map.
#[derive(Debug, Clone, Copy)]
pub struct MapView<'a> {
    /// Per cell, rays that ended in it.
    pub hits: &'a [u16],
    /// Per cell, rays that crossed it.
    pub misses: &'a [u16],
}

impl MapView<'_> {
    /// Whether cell `c` is known (some ray ended in it or crossed it).
    pub fn known(&self, c: usize) -> bool {
        self.hits[c] > 0 || self.misses[c] > 0
    }

    /// Whether cell `c` is believed occupied.
    pub fn occupied(&self, c: usize) -> bool {
        self.hits[c] > self.misses[c]
    }
}

/// The mapping of one arena: every UAV's map, the team's record (which cells each UAV slot
/// observed itself), the messages in flight. Every
/// buffer is sized at construction (all empty when mapping is off), so a step allocates nothing.
#[derive(Debug, Clone)]
pub struct MapState {
    enabled: bool,
    grid: MapGrid,
    /// The box's size.
    size: Vec3,
    uavs: usize,
    cells: usize,
    comm_range: f64,
    share_every: u32,
    drop_prob: f64,
    latency: u32,
    /// `[U, 2 · cells]`: UAV `i`'s hits, then its misses.
    maps: Vec<u16>,
    /// `[U, words]`: bit `c` set when UAV slot `i` observed cell `c` itself this arena episode.
    own: Vec<u64>,
    words: usize,
    /// `[words]`: the union of `own` when it was last settled.
    team: Vec<u64>,
    /// `[words]`: bit `c` set when cell `c` is truly free.
    free_mask: Vec<u64>,
    /// Truly free cells in `team`.
    team_free: usize,
    /// Per UAV, what its scans of this step added to the team's record.
    gains: Vec<ScanGain>,
    /// Per cell, whether a static obstacle holds its centre.
    truth: Vec<bool>,
    free_cells: usize,
    /// `[D, U, 2 · cells]`: the snapshots of the `D` sends in flight.
    snapshots: Vec<u16>,
    /// `[D, U, U]`: `links[d][from][to]`, send `d` goes from `from` to `to` (not lost).
    links: Vec<bool>,
    /// Per send slot, (the step it was sent, the step it is due) while in flight.
    due: Vec<Option<(u32, u32)>>,
    sends: usize,
    deliveries: Vec<Delivery>,
}

impl MapState {
    /// The mapping of an arena of validated `cfg`.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let m = &cfg.mapping;
        let grid = MapGrid::new(m.grid(cfg));
        let on = m.enabled;
        let u = cfg.uav.count as usize;
        let cells = if on { grid.cells() } else { 0 };
        let d = if on { m.in_flight() as usize } else { 0 };
        let words = cells.div_ceil(64);
        Self {
            enabled: on,
            grid,
            size: Vec3::from_array(cfg.world.size),
            uavs: u,
            cells,
            comm_range: m.comm_range,
            share_every: m.share_every,
            drop_prob: m.drop_prob,
            latency: m.latency,
            maps: vec![0; if on { u * 2 * cells } else { 0 }],
            own: vec![0; if on { u * words } else { 0 }],
            words,
            team: vec![0; words],
            free_mask: vec![0; words],
            team_free: 0,
            gains: vec![ScanGain::default(); if on { u } else { 0 }],
            truth: vec![false; cells],
            free_cells: 0,
            snapshots: vec![0; d * u * 2 * cells],
            links: vec![false; d * u * u],
            due: vec![None; d],
            sends: 0,
            deliveries: Vec::with_capacity(if on { u * u } else { 0 }),
        }
    }

    /// Heap bytes [`MapState::new`] allocates, each buffer with the allocator's `overhead`.
    pub fn heap_bytes(cfg: &ScenarioConfig, overhead: u64) -> u64 {
        let m = &cfg.mapping;
        if !m.enabled {
            return 0;
        }
        let buf = |bytes: u64| if bytes == 0 { 0 } else { bytes + overhead };
        let u = u64::from(cfg.uav.count);
        let cells = m.grid(cfg).cells();
        let d = m.in_flight();
        let map_bytes = 4 * cells * u;
        let words = cells.div_ceil(64) * 8;
        buf(map_bytes) + buf(d * map_bytes) // maps, snapshots
            + buf(u * words)
            + 2 * buf(words) // team, free_mask
            + buf(u * std::mem::size_of::<ScanGain>() as u64)
            + buf(cells) // truth
            + buf(d * u * u)
            + buf(d * std::mem::size_of::<Option<(u32, u32)>>() as u64)
            + buf(u * u * std::mem::size_of::<Delivery>() as u64)
    }

    /// Whether mapping runs.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The grid's geometry.
    pub fn grid(&self) -> &MapGrid {
        &self.grid
    }

    /// UAV `i`'s fused map (empty slices when mapping is off).
    pub fn map(&self, i: usize) -> MapView<'_> {
        let m = self.map_range(i);
        let (hits, misses) = self.maps[m].split_at(self.cells);
        MapView { hits, misses }
    }

    /// Per cell, whether a static obstacle holds its centre (for drawing and tests).
    pub fn truth(&self) -> &[bool] {
        &self.truth
    }

    /// How many UAV slots observed cell `c` themselves this arena episode.
    pub fn observed_by(&self, c: usize) -> usize {
        let bit = 1_u64 << (c % 64);
        let words = self.own.chunks(self.words.max(1));
        words.filter(|own| own[c / 64] & bit != 0).count()
    }

    /// The messages fused on the last step, in fusion order.
    pub fn deliveries(&self) -> &[Delivery] {
        &self.deliveries
    }

    fn map_range(&self, i: usize) -> std::ops::Range<usize> {
        let len = 2 * self.cells;
        (i * len).min(self.maps.len())..((i + 1) * len).min(self.maps.len())
    }

    /// Starts an arena episode: every map, the team's record and the link empty; the true grid
    /// of the static obstacles in `obstacles`.
    pub(crate) fn start_arena_episode(&mut self, obstacles: &[Obstacle]) {
        if !self.enabled {
            return;
        }
        self.maps.fill(0);
        self.own.fill(0);
        self.due.fill(None);
        self.sends = 0;
        self.deliveries.clear();
        self.truth.fill(false);
        for ob in obstacles.iter().filter(|ob| !ob.is_moving()) {
            self.mark_truth(ob);
        }
        self.free_cells = self.truth.iter().filter(|t| !**t).count();
        self.team.fill(0);
        self.team_free = 0;
        self.free_mask.fill(0);
        for (c, _) in self.truth.iter().enumerate().filter(|(_, t)| !**t) {
            self.free_mask[c / 64] |= 1 << (c % 64);
        }
    }

    /// Before a step's scans: settles the team's record and forgets the last step's gains.
    pub(crate) fn begin_scans(&mut self) {
        if !self.enabled {
            return;
        }
        self.settle();
        self.gains.fill(ScanGain::default());
    }

    /// Folds every slot's observations into the team's record (and its count of free cells).
    fn settle(&mut self) {
        for w in 0..self.words {
            let union = self.own[w..]
                .iter()
                .step_by(self.words)
                .fold(0, |acc, own| acc | own);
            let new = union & !self.team[w];
            self.team_free += (new & self.free_mask[w]).count_ones() as usize;
            self.team[w] |= new;
        }
    }

    /// What UAV `i`'s scans of this step added to the team's record.
    pub fn gain(&self, i: usize) -> ScanGain {
        self.gains.get(i).copied().unwrap_or_default()
    }

    /// The fraction of the true free cells the team has observed, as of the last settling
    /// (after the last step's scans); 0 when mapping is off or nothing is free.
    pub fn coverage(&self) -> f64 {
        if self.free_cells == 0 {
            return 0.0;
        }
        self.team_free as f64 / self.free_cells as f64
    }

    /// Marks the cells whose centre `ob` holds, searching the cells of its bounding box.
    fn mark_truth(&mut self, ob: &Obstacle) {
        let g = self.grid;
        let h = ob.shape.half_extents();
        let lo = [0.0, 0.0, g.z0];
        let mut range = [(0, 0); 3];
        for k in 0..3 {
            let a = ((ob.center[k] - h[k] - lo[k]) / g.cell - 0.5)
                .floor()
                .max(0.0);
            let b = ((ob.center[k] + h[k] - lo[k]) / g.cell - 0.5).ceil();
            let b = b.min(g.n[k] as f64 - 1.0);
            if b < a {
                return;
            }
            range[k] = (a as usize, b as usize);
        }
        for iz in range[2].0..=range[2].1 {
            for iy in range[1].0..=range[1].1 {
                for ix in range[0].0..=range[0].1 {
                    let c = g.index([ix, iy, iz]);
                    if ob.shape.distance(ob.center, g.center(c)) <= 0.0 {
                        self.truth[c] = true;
                    }
                }
            }
        }
    }

    /// Starts UAV `i`'s episode with an empty map.
    pub(crate) fn start_uav_episode(&mut self, i: usize) {
        let m = self.map_range(i);
        self.maps[m].fill(0);
    }

    /// Integrates UAV `i`'s scan, taken at `origin`: `ranges[k]` metres along `dirs[k]`.
    pub(crate) fn integrate(
        &mut self,
        i: usize,
        origin: Vec3,
        dirs: &[Vec3],
        ranges: &[f64],
        max: f64,
    ) {
        if !self.enabled {
            return;
        }
        let (grid, cells, words) = (self.grid, self.cells, self.words);
        let m = self.map_range(i);
        let (hits, misses) = self.maps[m].split_at_mut(cells);
        let own = &mut self.own[i * words..(i + 1) * words];
        let (team, gain) = (&self.team, &mut self.gains[i]);
        let mut observe = |c: usize| {
            let (w, bit) = (c / 64, 1_u64 << (c % 64));
            if own[w] & bit == 0 {
                own[w] |= bit;
                if team[w] & bit == 0 {
                    gain.discovered += 1;
                } else {
                    gain.overlapped += 1;
                }
            }
        };
        let size = self.size;
        let ray = |d: Vec3, r: f64| {
            let p = origin + d * r;
            let end = (r < max && !on_wall(p, size)).then(|| grid.cell_of(p));
            (Walk::new(&grid, origin, d, r.min(max)), end.flatten())
        };
        // Two rays at a time: every count is a saturating sum of ones and the record a set, so
        // the order the cells are visited in changes nothing.
        for (d, r) in dirs.chunks(2).zip(ranges.chunks(2)) {
            let (a, end_a) = ray(d[0], r[0]);
            let (b, end_b) = d.get(1).map_or((None, None), |d| ray(*d, r[1]));
            let ends = [end_a, end_b];
            walk_pair(a, b, |lane, c| {
                if Some(c) != ends[lane] {
                    misses[c] = misses[c].saturating_add(1);
                    observe(c);
                }
            });
            for c in ends.into_iter().flatten() {
                hits[c] = hits[c].saturating_add(1);
                observe(c);
            }
        }
    }

    /// The link's work on arena-episode step `step`, after every UAV scanned: sends when `step`
    /// is a share step, then fuses the messages due, then settles the team's record.
    pub(crate) fn exchange(
        &mut self,
        step: u32,
        positions: &[Vec3],
        present: &[bool],
        rng: &mut ChaCha8Rng,
    ) {
        if !self.enabled {
            return;
        }
        self.deliveries.clear();
        if step.is_multiple_of(self.share_every) {
            self.send(step, positions, present, rng);
        }
        for d in 0..self.due.len() {
            if matches!(self.due[d], Some((_, due)) if due == step) {
                self.deliver(d, present);
            }
        }
        self.settle();
    }

    /// Snapshots every map and decides which messages of this send arrive.
    fn send(&mut self, step: u32, positions: &[Vec3], present: &[bool], rng: &mut ChaCha8Rng) {
        let (u, len) = (self.uavs, 2 * self.cells);
        let d = self.sends % self.due.len();
        self.sends += 1;
        let snap = &mut self.snapshots[d * u * len..(d + 1) * u * len];
        snap.copy_from_slice(&self.maps);
        let links = &mut self.links[d * u * u..(d + 1) * u * u];
        let reach = self.comm_range * self.comm_range;
        for from in 0..u {
            for to in 0..u {
                let near = (positions[to] - positions[from]).length_squared() <= reach;
                let linked = from != to && present[from] && present[to] && near;
                let lost = linked && self.drop_prob > 0.0 && rng.random::<f64>() < self.drop_prob;
                links[from * u + to] = linked && !lost;
            }
        }
        self.due[d] = Some((step, step.saturating_add(self.latency)));
    }

    /// Fuses send `d` into the maps of its receivers still in the world.
    fn deliver(&mut self, d: usize, present: &[bool]) {
        let (u, len) = (self.uavs, 2 * self.cells);
        let sent = self.due[d].map_or(0, |(sent, _)| sent);
        self.due[d] = None;
        for to in (0..u).filter(|to| present[*to]) {
            for from in 0..u {
                if self.links[(d * u + from) * u + to] {
                    let src = &self.snapshots[(d * u + from) * len..(d * u + from + 1) * len];
                    fuse(&mut self.maps[to * len..(to + 1) * len], src);
                    self.deliveries.push(Delivery { from, to, sent });
                }
            }
        }
    }

    /// UAV `i`'s mapping metrics now (none when mapping is off).
    pub fn metrics(&self, i: usize) -> Option<MappingMetrics> {
        if !self.enabled {
            return None;
        }
        let map = self.map(i);
        let (mut known_free, mut known, mut right) = (0_usize, 0_usize, 0_usize);
        for c in 0..self.cells {
            if map.known(c) {
                known += 1;
                right += usize::from(map.occupied(c) == self.truth[c]);
                known_free += usize::from(!self.truth[c]);
            }
        }
        // Per 64 cells: those some slot observed (`once`), those two or more did (`twice`).
        let (mut team_free, mut seen, mut shared) = (0_usize, 0_usize, 0_usize);
        for w in 0..self.words {
            let (mut once, mut twice) = (0_u64, 0_u64);
            for own in self.own.chunks(self.words) {
                twice |= once & own[w];
                once |= own[w];
            }
            seen += once.count_ones() as usize;
            shared += twice.count_ones() as usize;
            let lo = w * 64;
            let truth = &self.truth[lo..(lo + 64).min(self.cells)];
            let free = truth
                .iter()
                .enumerate()
                .filter(|(b, t)| !**t && once >> b & 1 == 1);
            team_free += free.count();
        }
        let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        Some(MappingMetrics {
            exploration_rate: ratio(known_free, self.free_cells),
            team_exploration_rate: ratio(team_free, self.free_cells),
            overlap: ratio(shared, seen),
            map_accuracy: ratio(right, known),
        })
    }
}
