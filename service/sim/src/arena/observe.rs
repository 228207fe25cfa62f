//! What one UAV senses: its LiDAR scan and its observation frame (layout in
//! [`crate::observation`]).

use super::Template;
use super::state::State;
use crate::geometry::{Shape, Vec3};
use crate::lidar::{PlanarSolid, Scene, apply_imperfections, scan_planar_table};

impl State {
    /// Scans UAV `i`'s LiDAR and writes its observation into the arena's buffer, shifting the
    /// history (or filling every history frame when `fresh`).
    pub(super) fn observe(&mut self, template: &Template, i: usize, fresh: bool) {
        self.scan_lidar(template, i, fresh);
        if template.offsets.neighbors > 0 {
            self.find_neighbors(template, i);
        }
        self.write_observation(template, i, fresh);
    }

    /// Casts UAV `i`'s rays into `scratch_ranges`, adds the sensor's noise and dropouts, then
    /// its faults when any are configured (`fresh`: the scan starts an episode), and keeps the
    /// result in `ranges` (and in its map, with mapping on). With `lidar_rate` it first takes
    /// each ray's change from the last scan into `scratch_rates` (0 when `fresh`).
    fn scan_lidar(&mut self, template: &Template, i: usize, fresh: bool) {
        let origin = self.positions[i];
        let max_range = template.cfg.lidar.max_range;
        if template.rays.planar {
            self.planar_solids(template, origin.z, i);
            scan_planar_table(
                template.rays.table(),
                template.size,
                origin,
                &self.solids,
                max_range,
                &mut self.scratch_ranges,
            );
        } else {
            let scene = Scene {
                size: template.size,
                obstacles: &self.obstacles,
                static_bvh: &self.static_bvh,
                static_ids: &self.static_ids,
                moving_ids: &self.moving_ids,
                uavs: &self.positions,
                present: &self.present,
                uav_radius: template.cfg.uav.radius,
            };
            for (r, d) in self.scratch_ranges.iter_mut().zip(&template.rays.dirs) {
                *r = scene.cast(origin, *d, max_range, i);
            }
        }
        let ranges = &mut self.scratch_ranges;
        apply_imperfections(&template.cfg.lidar, &mut self.sensor_rng, ranges);
        let rays = template.rays.len();
        if template.cfg.lidar.faults.any() {
            let last = &self.ranges[i * rays..(i + 1) * rays];
            let rng = &mut self.fault_rng;
            self.faults.apply(i, fresh, rng, max_range, last, ranges);
        }
        let last = &mut self.ranges[i * rays..(i + 1) * rays];
        if template.offsets.lidar_rate.is_some() {
            let dt = template.cfg.dt;
            for ((rate, r), l) in self.scratch_rates.iter_mut().zip(ranges.iter()).zip(&*last) {
                *rate = if fresh { 0.0 } else { (r - l) / dt };
            }
        }
        last.copy_from_slice(ranges);
        let dirs = &template.rays.dirs;
        self.mapping.integrate(i, origin, dirs, ranges, max_range);
    }

    /// Fills `neighbors` with the other UAVs in the world within LiDAR range of UAV `i`,
    /// nearest first (ties by index).
    fn find_neighbors(&mut self, template: &Template, i: usize) {
        let origin = self.positions[i];
        self.neighbors.clear();
        for j in 0..self.positions.len() {
            if j != i && self.present[j] {
                let d = (self.positions[j] - origin).length();
                if d <= template.cfg.lidar.max_range {
                    self.neighbors.push((d, j));
                }
            }
        }
        // `sort_unstable_by` sorts in place and never allocates.
        self.neighbors
            .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    }

    /// Writes UAV `i`'s newest frame from its state, its scan (`scratch_ranges`) and its
    /// `neighbors`, after shifting the older frames back (or copies it into every history
    /// frame when `fresh`).
    fn write_observation(&mut self, template: &Template, i: usize, fresh: bool) {
        let cfg = &template.cfg;
        let f = template.offsets;
        let max_range = cfg.lidar.max_range;
        let obs_dim = template.obs_dim();
        let frame_dim = template.layout.frame_dim;
        let obs = &mut self.observations[i * obs_dim..(i + 1) * obs_dim];
        if !fresh && template.layout.history > 1 {
            obs.copy_within(0..obs_dim - frame_dim, frame_dim);
        }
        let frame = &mut obs[..frame_dim];
        let dims = f.dims;
        let origin = self.positions[i];
        let to = self.targets[i] - origin;
        let dist = to.length();
        let dir = if dist > 1e-12 { to / dist } else { Vec3::ZERO };
        let speed = cfg.uav.speed;
        for k in 0..dims {
            frame[f.target_direction + k] = dir[k] as f32;
            frame[f.velocity + k] = (self.velocities[i][k] / speed).clamp(-1.0, 1.0) as f32;
            frame[f.last_action + k] = self.commands[i][k].clamp(-1.0, 1.0) as f32;
        }
        frame[f.target_distance] = (dist / template.diagonal).min(1.0) as f32;
        for (k, r) in self.scratch_ranges.iter().enumerate() {
            frame[f.lidar + k] = (r / max_range) as f32;
        }
        if let Some(o) = f.lidar_rate {
            let norm = 2.0 * speed;
            for (k, rate) in self.scratch_rates.iter().enumerate() {
                frame[o + k] = (rate / norm).clamp(-1.0, 1.0) as f32;
            }
        }
        for slot in 0..f.neighbors {
            let base = f.neighbor_states + slot * 2 * dims;
            if let Some(&(_, j)) = self.neighbors.get(slot) {
                let rel = self.positions[j] - origin;
                let rv = self.velocities[j] - self.velocities[i];
                for k in 0..dims {
                    frame[base + k] = (rel[k] / max_range).clamp(-1.0, 1.0) as f32;
                    frame[base + dims + k] = (rv[k] / (2.0 * speed)).clamp(-1.0, 1.0) as f32;
                }
                frame[f.neighbor_mask + slot] = 1.0;
            } else {
                frame[base..base + 2 * dims].fill(0.0);
                frame[f.neighbor_mask + slot] = 0.0;
            }
        }
        if self.safety.enabled() {
            let (active, correction) = (f.daa_active, f.daa_correction);
            self.safety.observe(i, fresh, frame, active, correction);
        }
        if let Some(o) = f.map_crop {
            let crop = &mut frame[o..o + f.crop_side * f.crop_side];
            self.mapping.write_crop(i, origin, f.crop_side, crop);
        }
        if let Some(o) = f.map_overview {
            let (side, block) = f.overview;
            let overview = &mut frame[o..o + side * side];
            self.mapping
                .write_overview(i, origin, side, block, overview);
        }
        if fresh {
            for h in 1..template.layout.history {
                obs.copy_within(0..frame_dim, h * frame_dim);
            }
        }
    }

    /// Fills `solids` with the cross-sections at altitude `z` of every solid but UAV `skip`,
    /// in [`Scene::sections`]' order. The obstacles' part is computed once per altitude and
    /// step and shared by every UAV flying at it (all of them, in the paper's setup).
    fn planar_solids(&mut self, template: &Template, z: f64, skip: usize) {
        if self.solids_z != Some(z) {
            self.solids.clear();
            for ob in &self.obstacles {
                if let Some(s) = ob.shape.section(ob.center, z) {
                    self.solids.push(PlanarSolid::new(s));
                }
            }
            self.obstacle_solids = self.solids.len();
            self.solids_z = Some(z);
        }
        self.solids.truncate(self.obstacle_solids);
        let ball = Shape::Sphere {
            radius: template.cfg.uav.radius,
        };
        for (j, (c, p)) in self.positions.iter().zip(&self.present).enumerate() {
            if j != skip
                && *p
                && let Some(s) = ball.section(*c, z)
            {
                self.solids.push(PlanarSolid::new(s));
            }
        }
    }
}
