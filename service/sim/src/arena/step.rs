//! One step of one arena, one function per phase, in the order of the module docs.

use super::state::State;
use super::{ArenaOutput, AutoresetMode, DoneMode, Template};
use crate::config::{ActionMode, DistanceTo};
use crate::geometry::{Vec3, wall_distance};
use crate::metrics::{ArenaEpisodeMetrics, CollisionKind, EpisodeEnd};
use crate::reward::RewardInputs;
use crate::safety::Sensed;

/// How close UAV `i` is to every other body once all UAVs have moved.
struct Contact {
    /// Distance to the nearest wall.
    wall: f64,
    /// Distance to the nearest obstacle surface.
    obstacle: f64,
    /// Distance between centres to the nearest other UAV in the world.
    separation: f64,
    /// Distance to the nearest obstacle as `collision.distance_to` measures it (to its surface,
    /// or to its centre): what collisions and proximity are judged on.
    obstacle_judged: f64,
    /// Distance to the nearest other UAV as `collision.distance_to` measures it.
    uav_judged: f64,
    /// The nearest body within the collision threshold, if one is.
    collision: Option<CollisionKind>,
}

impl State {
    /// Advances one step. `actions` is `[U, act_dim]`, finite. Returns whether the arena's
    /// episode ended on this step (WAIT mode, or a coverage mission in either mode).
    pub(super) fn step(
        &mut self,
        template: &Template,
        actions: &[f32],
        mut out: ArenaOutput<'_>,
    ) -> bool {
        self.clear_step_records(&mut out);
        self.safety.begin_step();
        if self.arena_reset_pending {
            self.step_as_reset(template, &mut out);
            return false;
        }
        self.restart_pending_uavs(template, &mut out);
        self.episode_step += 1;
        self.advance_obstacles(template);
        self.decode_actions(template, actions, out.active);
        // Commands are final from here on (the safety layer has filtered them in
        // `decode_actions`).
        self.integrate_motion(template, out.active);
        self.judge_outcomes(template, &mut out);
        self.mapping.begin_scans();
        self.observe_moved(template);
        let (positions, present) = (&self.positions, &self.present);
        let step = self.episode_step;
        self.mapping
            .exchange(step, positions, present, &mut self.map_rng);
        self.pay_coverage(template, &mut out);
        let mission_over = self.end_mission(template, &mut out);
        self.close_ended_episodes(template, &mut out, mission_over);
        let arena_done = self.close_arena_episode(template, &mut out, mission_over);
        out.obs.copy_from_slice(&self.observations);
        arena_done
    }

    /// Forgets the last step's ended episodes and zeroes this step's outputs.
    fn clear_step_records(&mut self, out: &mut ArenaOutput<'_>) {
        self.episode_ends.fill(None);
        self.finished_arena_metrics = None;
        out.reward.fill(0.0);
        out.terminated.fill(false);
        out.truncated.fill(false);
        out.episode_start.fill(false);
    }

    /// NEXT_STEP autoreset of the arena: this step is the reset; nobody acts.
    fn step_as_reset(&mut self, template: &Template, out: &mut ArenaOutput<'_>) {
        self.reset_episode(template);
        out.obs.copy_from_slice(&self.observations);
        out.active.fill(false);
        out.episode_start.fill(true);
    }

    /// RESPAWN + NEXT_STEP: UAVs whose episode ended last step restart now and sit this step
    /// out.
    fn restart_pending_uavs(&mut self, template: &Template, out: &mut ArenaOutput<'_>) {
        for i in 0..template.uavs() {
            self.respawned_this_step[i] = self.respawn_pending[i];
            if self.respawn_pending[i] {
                self.respawn(template, i);
                out.episode_start[i] = true;
            }
        }
    }

    /// Moves the moving obstacles by `dt` (which invalidates the cached cross-sections).
    fn advance_obstacles(&mut self, template: &Template) {
        if !self.moving_ids.is_empty() {
            for &k in &self.moving_ids {
                self.obstacles[k as usize].advance(template.cfg.dt, template.size);
            }
            self.solids_z = None;
        }
    }

    /// Marks who acts this step (in the world, not just respawned) and turns each of their
    /// actions into a command: clipped to norm 1, then through the safety layer when it is on
    /// (which may replace an unsafe command). Records how much each command changed.
    fn decode_actions(&mut self, template: &Template, actions: &[f32], active: &mut [bool]) {
        let act_dim = template.act_dim();
        for i in 0..template.uavs() {
            active[i] = self.present[i] && !self.respawned_this_step[i];
            if !active[i] {
                continue;
            }
            let a = &actions[i * act_dim..(i + 1) * act_dim];
            let mut command = match template.cfg.action {
                ActionMode::Planar => Vec3::new(a[0] as f64, a[1] as f64, 0.0),
                ActionMode::Spatial => Vec3::new(a[0] as f64, a[1] as f64, a[2] as f64),
            };
            let norm = command.length();
            if norm > 1.0 {
                command /= norm;
            }
            if self.safety.enabled() {
                command = self.filter_command(template, i, command);
            }
            self.action_change[i] = (command - self.commands[i]).length();
            self.commands[i] = command;
        }
    }

    /// The safety layer's command for UAV `i` in place of `command`, judged on what the UAV
    /// itself sensed: its last scan and observation frame (neighbour slots included).
    fn filter_command(&mut self, template: &Template, i: usize, command: Vec3) -> Vec3 {
        let (rays, obs_dim) = (template.rays.len(), template.obs_dim());
        let sensed = Sensed {
            dirs: &template.rays.dirs,
            scan: &self.ranges[i * rays..(i + 1) * rays],
            frame: &self.observations[i * obs_dim..i * obs_dim + template.layout.frame_dim],
            slots: template.offsets.neighbor_slots(),
        };
        let velocity = self.velocities[i];
        self.safety
            .filter(i, command, velocity, sensed, &mut self.metrics[i])
    }

    /// Flies every active UAV for `dt`: its velocity moves towards command × cruise speed, by
    /// at most `max_accel × dt`, and its position by the new velocity.
    fn integrate_motion(&mut self, template: &Template, active: &[bool]) {
        let cfg = &template.cfg;
        let speed = cfg.uav.speed;
        let max_dv = cfg.uav.max_accel.map(|a| a * cfg.dt);
        for (i, &acts) in active.iter().enumerate() {
            if !acts {
                continue;
            }
            let mut dv = self.commands[i] * speed - self.velocities[i];
            if let Some(m) = max_dv {
                let l = dv.length();
                if l > m {
                    dv *= m / l;
                }
            }
            self.velocities[i] += dv;
            self.positions[i] += self.velocities[i] * cfg.dt;
            let m = &mut self.metrics[i];
            m.path_length += self.velocities[i].length() * cfg.dt;
            m.energy += self.velocities[i].length_squared() * cfg.dt;
        }
    }

    /// For every active UAV, with everyone moved: collision, arrival, reward, termination
    /// flags and metrics; its trail grows by its new position.
    fn judge_outcomes(&mut self, template: &Template, out: &mut ArenaOutput<'_>) {
        let cfg = &template.cfg;
        for i in 0..template.uavs() {
            if !out.active[i] {
                continue;
            }
            let contact = self.contact(template, i);
            let distance = (self.targets[i] - self.positions[i]).length();
            let reached = contact.collision.is_none()
                && distance < cfg.goal_radius
                && !cfg.mapping.coverage_task();
            let mut proximity = contact.obstacle_judged.min(contact.uav_judged);
            if cfg.reward.proximity_includes_walls {
                proximity = proximity.min(contact.wall);
            }
            let reward = cfg.reward.reward(&RewardInputs {
                prev_distance: self.previous_distance[i],
                distance,
                action_change: self.action_change[i],
                proximity,
                reached,
                collided: contact.collision.is_some(),
                intervened: self.safety.flagged(i),
            });
            self.previous_distance[i] = distance;
            out.reward[i] = reward as f32;
            let end = self.record_outcome(template, i, &contact, reward, reached);
            out.terminated[i] = matches!(end, Some(EpisodeEnd::Reached | EpisodeEnd::Collided));
            out.truncated[i] = end == Some(EpisodeEnd::Truncated);
            self.episode_ends[i] = end;
            self.push_trail(i);
        }
    }

    /// UAV `i`'s distances to the walls, the obstacles and the other UAVs in the world, and the
    /// nearest of them within the collision threshold.
    fn contact(&self, template: &Template, i: usize) -> Contact {
        let p = self.positions[i];
        let centres = template.cfg.collision.distance_to == DistanceTo::Centre;
        let mut obstacle = f64::INFINITY;
        let mut obstacle_centre = f64::INFINITY;
        for ob in &self.obstacles {
            obstacle = obstacle.min(ob.shape.distance(ob.center, p));
            if centres {
                obstacle_centre = obstacle_centre.min((ob.center - p).length());
            }
        }
        let wall = wall_distance(template.size, p);
        let mut separation = f64::INFINITY;
        for j in 0..template.uavs() {
            if j != i && self.present[j] {
                separation = separation.min((self.positions[j] - p).length());
            }
        }
        let uav_body = separation - template.cfg.uav.radius;
        let (obstacle_judged, uav_judged) = if centres {
            (obstacle_centre, separation)
        } else {
            (obstacle, uav_body)
        };
        let d_limit = template.cfg.collision.d_limit;
        let collision = [
            (wall, CollisionKind::Wall),
            (obstacle_judged, CollisionKind::Obstacle),
            (uav_judged, CollisionKind::Uav),
        ]
        .into_iter()
        .filter(|(d, _)| *d < d_limit)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, k)| k);
        Contact {
            wall,
            obstacle,
            separation,
            obstacle_judged,
            uav_judged,
            collision,
        }
    }

    /// Adds this step to UAV `i`'s episode metrics (and a collision to the arena's count) and
    /// says whether and how its episode ends.
    fn record_outcome(
        &mut self,
        template: &Template,
        i: usize,
        contact: &Contact,
        reward: f64,
        reached: bool,
    ) -> Option<EpisodeEnd> {
        let cfg = &template.cfg;
        let m = &mut self.metrics[i];
        m.episode_return += reward;
        m.length += 1;
        m.min_separation = m.min_separation.min(contact.separation);
        m.min_clearance = m.min_clearance.min(contact.obstacle.min(contact.wall));
        let collided = contact.collision.is_some();
        if collided {
            m.collisions += 1;
            self.episode_collisions += 1;
            if m.first_collision.is_none() {
                m.first_collision = contact.collision;
            }
        }
        m.reached = reached;
        let terminated = reached || (collided && cfg.collision.ends_episode);
        if reached {
            Some(EpisodeEnd::Reached)
        } else if terminated {
            Some(EpisodeEnd::Collided)
        } else if m.length >= cfg.max_steps {
            Some(EpisodeEnd::Truncated)
        } else {
            None
        }
    }

    /// Every UAV that acted observes the world as the step left it.
    fn observe_moved(&mut self, template: &Template) {
        for i in 0..template.uavs() {
            if self.present[i] && !self.respawned_this_step[i] {
                self.observe(template, i, false);
            }
        }
    }

    /// The coverage terms of the reward (`reward.discovery_reward`, `reward.overlap_penalty`)
    /// for every UAV that acted, from what its scans of this step added to the team's record.
    fn pay_coverage(&mut self, template: &Template, out: &mut ArenaOutput<'_>) {
        let r = &template.cfg.reward;
        if r.discovery_reward == 0.0 && r.overlap_penalty == 0.0 {
            return;
        }
        for i in 0..template.uavs() {
            if out.active[i] {
                let g = self.mapping.gain(i);
                self.add_reward(i, r.coverage_terms(g.discovered, g.overlapped), out);
            }
        }
    }

    /// Adds `extra` to UAV `i`'s reward of this step and to its episode's return.
    fn add_reward(&mut self, i: usize, extra: f64, out: &mut ArenaOutput<'_>) {
        out.reward[i] = (f64::from(out.reward[i]) + extra) as f32;
        self.metrics[i].episode_return += extra;
    }

    /// The coverage task (`mapping.coverage_goal`): on the step the team's coverage reaches the
    /// goal, every UAV in the world ends its episode reached (terminated; `reach_reward` paid
    /// to those that acted), except one that collided on it; at `max_steps` arena steps, every
    /// one not ended yet is truncated. Returns whether the mission (the arena episode) ended.
    fn end_mission(&mut self, template: &Template, out: &mut ArenaOutput<'_>) -> bool {
        let cfg = &template.cfg;
        if !cfg.mapping.coverage_task() {
            return false;
        }
        let covered = self.mapping.coverage() >= cfg.mapping.coverage_goal;
        if !covered && self.episode_step < cfg.max_steps {
            return false;
        }
        for i in 0..template.uavs() {
            if !self.present[i] || self.episode_ends[i] == Some(EpisodeEnd::Collided) {
                continue;
            }
            if covered {
                if out.active[i] {
                    self.add_reward(i, cfg.reward.reach_reward, out);
                }
                self.metrics[i].reached = true;
                self.episode_ends[i] = Some(EpisodeEnd::Reached);
                out.terminated[i] = true;
                out.truncated[i] = false;
            } else {
                self.episode_ends[i] = Some(EpisodeEnd::Truncated);
                out.truncated[i] = true;
            }
        }
        true
    }

    /// Keeps each ended episode's last observation and metrics, and applies the done mode:
    /// the UAV leaves (WAIT, or when the mission is over: the arena restarts everyone),
    /// respawns now (RESPAWN + SAME_STEP) or on the next step.
    fn close_ended_episodes(
        &mut self,
        template: &Template,
        out: &mut ArenaOutput<'_>,
        mission_over: bool,
    ) {
        let obs_dim = template.obs_dim();
        for i in 0..template.uavs() {
            if self.episode_ends[i].is_none() {
                continue;
            }
            let own = i * obs_dim..(i + 1) * obs_dim;
            self.final_observations[own.clone()].copy_from_slice(&self.observations[own]);
            self.metrics[i].mapping = self.mapping.metrics(i);
            self.final_metrics[i] = self.metrics[i];
            match (template.done_mode, template.autoreset) {
                _ if mission_over => self.present[i] = false,
                (DoneMode::Wait, _) => self.present[i] = false,
                (DoneMode::Respawn, AutoresetMode::SameStep) => {
                    self.respawn(template, i);
                    out.episode_start[i] = true;
                }
                (DoneMode::Respawn, _) => self.respawn_pending[i] = true,
            }
        }
    }

    /// Once every UAV has left (WAIT mode) or the mission is over (either mode), the arena
    /// episode ends; its metrics are kept and the autoreset mode restarts it now, on the next
    /// step, or never. Returns whether it ended.
    fn close_arena_episode(
        &mut self,
        template: &Template,
        out: &mut ArenaOutput<'_>,
        mission_over: bool,
    ) -> bool {
        let all_left = template.done_mode == DoneMode::Wait && !self.present.iter().any(|p| *p);
        if !(mission_over || all_left) {
            return false;
        }
        self.finished_arena_metrics = Some(ArenaEpisodeMetrics {
            all_reached: self.final_metrics.iter().all(|m| m.reached),
            collisions: self.episode_collisions,
            length: self.episode_step,
        });
        match template.autoreset {
            AutoresetMode::SameStep => {
                self.reset_episode(template);
                out.episode_start.fill(true);
            }
            AutoresetMode::NextStep => self.arena_reset_pending = true,
            AutoresetMode::Disabled => self.arena_ended = true,
        }
        true
    }
}
