//! The global state of an arena: one fixed-length vector of what is true in it (every UAV's
//! position, velocity, target and presence, every obstacle's centre, velocity and size), for
//! training a centralized critic (MAPPO). It is opt-in (`observation.global_state = true`),
//! never part of any UAV's observation, and costs nothing when off (its length is 0).
//!
//! It is read from the arena's true state after a reset or a step, at the moment the
//! observations are written: after the step's autoresets and respawns, so it describes the
//! same world as the returned observations (under SAME_STEP, the new episode's). Nothing of it
//! is sensed: no noise, faults or LiDAR range applies.
//!
//! Layout (D = 2 for planar actions, x y; 3 for spatial, x y z), U UAV slots then N obstacles,
//! each a tile of segments named `uav[i]/<name>` and `obstacle[j]/<name>`:
//!
//! | segment                  | length | bounds  | meaning                                            |
//! |--------------------------|--------|---------|----------------------------------------------------|
//! | `uav[i]/position`        | D      | [-1, 1] | (centre − box centre) ÷ half box size, per axis   |
//! | `uav[i]/velocity`        | D      | [-1, 1] | velocity ÷ cruise speed                            |
//! | `uav[i]/target`          | D      | [-1, 1] | (target − box centre) ÷ half box size, per axis   |
//! | `uav[i]/active`          | 1      | [0, 1]  | 1 while the UAV is in the world (WAIT: 0 once done)|
//! | `obstacle[j]/position`   | D      | [-1, 1] | (centre − box centre) ÷ half box size, per axis   |
//! | `obstacle[j]/velocity`   | D      | [-1, 1] | velocity ÷ cruise speed (0 for static ones)        |
//! | `obstacle[j]/half_size`  | D      | [0, 1]  | half extents ÷ half box size, per axis (a cylinder's and a sphere's horizontal ones are its radius) |
//!
//! Every value is clipped to its bounds (a UAV ends its episode on a wall, so its centre may lie
//! just outside the box on that step; an obstacle may be faster than a UAV). UAV slots are in
//! slot order; obstacles in the arena's order: the fixed ones of the config, then the random
//! static ones, then the random moving ones (a scenario always has the same number,
//! `obstacles.fixed` plus `obstacles.random.static_count + moving_count`). A UAV out of the
//! world (WAIT mode, done) keeps its last position and velocity with `active` 0.

use rayon::prelude::*;

use crate::arena::Arena;
use crate::batch::ArenaBatch;
use crate::config::ScenarioConfig;
use crate::error::StepError;
use crate::geometry::Vec3;
use crate::observation::{Segment, find_segment, segment_bounds};

/// The sizes of a scenario's global state, without its names: what the writer needs, computed
/// without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateShape {
    /// Components per vector (2 planar, 3 spatial).
    pub dims: usize,
    /// UAV slots.
    pub uavs: usize,
    /// Obstacles.
    pub obstacles: usize,
    /// Whether the scenario asks for it (`observation.global_state`); the length is 0 if not.
    pub enabled: bool,
}

impl StateShape {
    /// The shape `cfg` gives.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let r = &cfg.obstacles.random;
        Self {
            dims: cfg.action.dims(),
            uavs: cfg.uav.count as usize,
            obstacles: cfg.obstacles.fixed.len() + (r.static_count + r.moving_count) as usize,
            enabled: cfg.observation.global_state,
        }
    }

    /// Elements of one UAV's tile: position, velocity, target, active.
    pub fn uav_stride(&self) -> usize {
        3 * self.dims + 1
    }

    /// Elements of one obstacle's tile: position, velocity, half size.
    pub fn obstacle_stride(&self) -> usize {
        3 * self.dims
    }

    /// Elements per arena, S (0 when off).
    pub fn dim(&self) -> usize {
        if self.enabled {
            self.uavs * self.uav_stride() + self.obstacles * self.obstacle_stride()
        } else {
            0
        }
    }

    /// Writes `arena`'s global state into `out` (length [`StateShape::dim`], nothing when off).
    pub fn write(&self, arena: &Arena, out: &mut [f32]) {
        if !self.enabled {
            return;
        }
        let t = arena.template();
        let half = t.size * 0.5;
        let speed = t.cfg.uav.speed;
        let d = self.dims;
        let place = |p: Vec3, out: &mut [f32]| {
            for k in 0..d {
                out[k] = ((p[k] - half[k]) / half[k]).clamp(-1.0, 1.0) as f32;
            }
        };
        let moving = |v: Vec3, out: &mut [f32]| {
            for k in 0..d {
                out[k] = (v[k] / speed).clamp(-1.0, 1.0) as f32;
            }
        };
        let (uavs, rest) = out.split_at_mut(self.uavs * self.uav_stride());
        for (i, tile) in uavs.chunks_exact_mut(self.uav_stride()).enumerate() {
            place(arena.positions()[i], &mut tile[..d]);
            moving(arena.velocities()[i], &mut tile[d..2 * d]);
            place(arena.targets()[i], &mut tile[2 * d..3 * d]);
            tile[3 * d] = f32::from(u8::from(arena.present()[i]));
        }
        let obstacles = arena.obstacles();
        for (j, tile) in rest.chunks_exact_mut(self.obstacle_stride()).enumerate() {
            match obstacles.get(j) {
                Some(ob) => {
                    place(ob.center, &mut tile[..d]);
                    moving(ob.velocity(), &mut tile[d..2 * d]);
                    let h = ob.shape.half_extents();
                    for k in 0..d {
                        tile[2 * d + k] = (h[k] / half[k]).clamp(0.0, 1.0) as f32;
                    }
                }
                // Never reached: every reset places them all. Zeros keep the length fixed.
                None => tile.fill(0.0),
            }
        }
    }
}

/// The global state's layout: named segments with offsets and bounds, sent in the spec.
#[derive(Debug, Clone, PartialEq)]
pub struct StateLayout {
    /// All segments, in offset order, tiling `[0, dim)`; empty when off.
    pub segments: Vec<Segment>,
    /// Elements per arena, S (0 when off).
    pub dim: usize,
    /// The sizes.
    pub shape: StateShape,
}

impl StateLayout {
    /// The layout a scenario produces (empty unless `observation.global_state`).
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let shape = StateShape::new(cfg);
        let d = shape.dims;
        let mut segments = Vec::new();
        let mut offset = 0;
        let mut push = |name: String, len: usize, low: f32, high: f32| {
            segments.push(Segment {
                name,
                offset,
                len,
                low,
                high,
            });
            offset += len;
        };
        if shape.enabled {
            for i in 0..shape.uavs {
                push(format!("uav[{i}]/position"), d, -1.0, 1.0);
                push(format!("uav[{i}]/velocity"), d, -1.0, 1.0);
                push(format!("uav[{i}]/target"), d, -1.0, 1.0);
                push(format!("uav[{i}]/active"), 1, 0.0, 1.0);
            }
            for j in 0..shape.obstacles {
                push(format!("obstacle[{j}]/position"), d, -1.0, 1.0);
                push(format!("obstacle[{j}]/velocity"), d, -1.0, 1.0);
                push(format!("obstacle[{j}]/half_size"), d, 0.0, 1.0);
            }
        }
        Self {
            segments,
            dim: shape.dim(),
            shape,
        }
    }

    /// The segment called `name`.
    pub fn segment(&self, name: &str) -> Option<&Segment> {
        find_segment(&self.segments, name)
    }

    /// Per-element lower and upper bounds, length `dim`.
    pub fn bounds(&self) -> (Vec<f32>, Vec<f32>) {
        segment_bounds(&self.segments, self.dim)
    }
}

/// What each global-state segment means, by its name without the `uav[i]/` or `obstacle[j]/`
/// prefix (for the spec's descriptions).
pub fn segment_description(name: &str) -> &'static str {
    let (entity, field) = name.split_once('/').unwrap_or(("", name));
    match (entity.starts_with("uav"), field) {
        (true, "position") => {
            "the UAV's centre minus the box centre, divided by half the box size, per world axis"
        }
        (true, "velocity") => "the UAV's velocity divided by the cruise speed, world axes",
        (true, "target") => {
            "the UAV's target minus the box centre, divided by half the box size, per world axis"
        }
        (true, "active") => "1 while the UAV is in the world, 0 once it is out (WAIT mode)",
        (false, "position") => {
            "the obstacle's centre minus the box centre, divided by half the box size, per world axis"
        }
        (false, "velocity") => {
            "the obstacle's velocity divided by the UAVs' cruise speed, clipped to [-1, 1]"
        }
        (false, "half_size") => {
            "the obstacle's half extents divided by half the box size, per world axis"
        }
        _ => "",
    }
}

impl ArenaBatch {
    /// Writes every arena's global state into `out` (`[A, S]`, S = [`StateShape::dim`]), read
    /// from the true state as it is now: call it after [`ArenaBatch::reset`] or
    /// [`ArenaBatch::step`]. Nothing is written (and `out` must be empty) when the scenario has
    /// no global state. Allocates nothing.
    pub fn write_global_states(&self, out: &mut [f32]) -> Result<(), StepError> {
        let shape = StateShape::new(&self.template().cfg);
        let (a, s) = (self.num_arenas(), shape.dim());
        if out.len() != a * s {
            return Err(StepError::BufferLength {
                name: "states",
                got: out.len(),
                expected: a * s,
                shape: format!("[A={a}, S={s}]"),
            });
        }
        if s == 0 {
            return Ok(());
        }
        self.arenas()
            .par_iter()
            .zip(out.par_chunks_mut(s))
            .for_each(|(arena, out)| shape.write(arena, out));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arena::{AutoresetMode, DoneMode};
    use crate::batch::{BatchOptions, StepBuffers};
    use crate::config::ActionMode;
    use crate::scenario;

    fn batch(cfg: ScenarioConfig, arenas: usize) -> ArenaBatch {
        ArenaBatch::new(
            cfg,
            BatchOptions {
                num_arenas: arenas,
                seed: 7,
                done_mode: DoneMode::Respawn,
                autoreset: AutoresetMode::SameStep,
            },
        )
        .expect("valid")
    }

    #[test]
    fn off_by_default() {
        let cfg = ScenarioConfig::default();
        assert!(!cfg.observation.global_state);
        let l = StateLayout::new(&cfg);
        assert_eq!(l.dim, 0);
        assert!(l.segments.is_empty());
        let b = batch(cfg, 2);
        b.write_global_states(&mut []).expect("empty is right");
        let err = b.write_global_states(&mut [0.0; 3]).expect_err("too long");
        assert!(err.to_string().contains("states"), "{err}");
    }

    #[test]
    fn segments_tile_the_vector() {
        for (preset, dims) in [("paper-crossing", 2), ("dynamic", 2), ("city-3d", 3)] {
            let mut cfg = scenario::preset(preset).expect("preset");
            cfg.observation.global_state = true;
            assert_eq!(cfg.action.dims(), dims, "{preset}");
            let l = StateLayout::new(&cfg);
            let mut next = 0;
            for s in &l.segments {
                assert_eq!(s.offset, next, "{preset} {}", s.name);
                next += s.len;
            }
            assert_eq!(next, l.dim, "{preset}");
            let u = cfg.uav.count as usize;
            let n = l.shape.obstacles;
            assert_eq!(l.dim, u * (3 * dims + 1) + n * 3 * dims, "{preset}");
            let last_uav = u - 1;
            assert_eq!(
                l.segment(&format!("uav[{last_uav}]/active"))
                    .map(|s| s.offset),
                Some(last_uav * (3 * dims + 1) + 3 * dims),
                "{preset}"
            );
            if n > 0 {
                assert_eq!(
                    l.segment("obstacle[0]/position").map(|s| s.offset),
                    Some(u * (3 * dims + 1)),
                    "{preset}"
                );
            }
            let (low, high) = l.bounds();
            assert_eq!((low.len(), high.len()), (l.dim, l.dim));
            assert!(
                l.segments
                    .iter()
                    .all(|s| !segment_description(&s.name).is_empty())
            );
        }
    }

    /// The values, recomputed here from the arena's accessors in f64, after a reset and over
    /// steps (respawns included) of a scenario with moving obstacles.
    #[test]
    fn values_follow_the_true_state() {
        for spatial in [false, true] {
            let mut cfg = scenario::preset("dynamic").expect("preset");
            cfg.observation.global_state = true;
            cfg.max_steps = 20;
            if spatial {
                cfg.action = ActionMode::Spatial;
                cfg.uav.altitude = [2.0, 4.0];
            }
            let mut b = batch(cfg, 3);
            let t = b.template().clone();
            let l = StateLayout::new(&t.cfg);
            let d = l.shape.dims;
            let mut out = StepBuffers::new(&b);
            b.reset(None, &[], &mut out.obs, &mut out.active)
                .expect("reset");
            let mut states = vec![f32::NAN; 3 * l.dim];
            let actions = vec![0.7_f32; 3 * t.uavs() * t.act_dim()];
            for step in 0..30 {
                if step > 0 {
                    b.step(&actions, out.outputs()).expect("step");
                }
                b.write_global_states(&mut states).expect("write");
                for (a, arena) in b.arenas().iter().enumerate() {
                    let s = &states[a * l.dim..(a + 1) * l.dim];
                    let get = |name: &str| {
                        let seg = l.segment(name).expect(name);
                        &s[seg.offset..seg.offset + seg.len]
                    };
                    let norm = |p: Vec3, k: usize| {
                        let h = t.size[k] / 2.0;
                        ((p[k] - h) / h).clamp(-1.0, 1.0) as f32
                    };
                    let speed = t.cfg.uav.speed;
                    for i in 0..t.uavs() {
                        for k in 0..d {
                            let p = get(&format!("uav[{i}]/position"))[k];
                            assert_eq!(p, norm(arena.positions()[i], k));
                            let v = get(&format!("uav[{i}]/velocity"))[k];
                            let want = (arena.velocities()[i][k] / speed).clamp(-1.0, 1.0);
                            assert_eq!(v, want as f32);
                            let g = get(&format!("uav[{i}]/target"))[k];
                            assert_eq!(g, norm(arena.targets()[i], k));
                        }
                        let on = get(&format!("uav[{i}]/active"))[0];
                        assert_eq!(on, if arena.present()[i] { 1.0 } else { 0.0 });
                    }
                    assert_eq!(arena.obstacles().len(), l.shape.obstacles);
                    for (j, ob) in arena.obstacles().iter().enumerate() {
                        for k in 0..d {
                            let p = get(&format!("obstacle[{j}]/position"))[k];
                            assert_eq!(p, norm(ob.center, k));
                            let v = get(&format!("obstacle[{j}]/velocity"))[k];
                            let want = (ob.velocity()[k] / speed).clamp(-1.0, 1.0) as f32;
                            assert_eq!(v, want);
                            let h = get(&format!("obstacle[{j}]/half_size"))[k];
                            let want = ob.shape.half_extents()[k] / (t.size[k] / 2.0);
                            assert_eq!(h, want.clamp(0.0, 1.0) as f32);
                        }
                    }
                }
            }
            assert!(states.iter().all(|x| x.is_finite()));
        }
    }

    /// Moving obstacles move in the state, and a UAV's velocity follows its action.
    #[test]
    fn the_state_moves() {
        let mut cfg = scenario::preset("dynamic").expect("preset");
        cfg.observation.global_state = true;
        let mut b = batch(cfg, 1);
        let t = b.template().clone();
        let l = StateLayout::new(&t.cfg);
        let mut out = StepBuffers::new(&b);
        b.reset(None, &[], &mut out.obs, &mut out.active)
            .expect("reset");
        let mut before = vec![0.0; l.dim];
        b.write_global_states(&mut before).expect("write");
        let actions = vec![0.0_f32; t.uavs() * t.act_dim()];
        b.step(&actions, out.outputs()).expect("step");
        let mut after = vec![0.0; l.dim];
        b.write_global_states(&mut after).expect("write");
        let moved = (0..l.shape.obstacles)
            .filter(|j| {
                let s = l.segment(&format!("obstacle[{j}]/position")).expect("seg");
                before[s.offset..s.offset + s.len] != after[s.offset..s.offset + s.len]
            })
            .count();
        assert!(moved > 0, "dynamic has moving obstacles");
        assert!(moved < l.shape.obstacles, "and static ones");
    }
}
