//! Seeded placement of starts, targets and obstacles, with spacing constraints.
//!
//! At an arena reset the UAVs are placed first (spaced from each other), then the random
//! obstacles (kept `clearance + d_limit` away from every start and target). A respawning UAV is
//! placed against the world as it is: away from the UAVs in it, their targets, and every
//! obstacle. Rejection sampling is bounded; when no candidate meets every constraint (only
//! possible in configs near the validated packing limit) the candidate with the largest margin
//! is used.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::config::{LayoutConfig, ScenarioConfig, ShapeKind};
use crate::geometry::{Shape, Vec3};
use crate::obstacle::{Motion, Obstacle};

/// Candidates tried per placement.
const TRIES: usize = 256;

/// The part of the world a new UAV must keep clear of.
pub(crate) struct Occupancy<'a> {
    /// Centres of the UAVs already in the world.
    pub uavs: &'a [Vec3],
    /// Which of `uavs` count.
    pub present: &'a [bool],
    /// Their targets.
    pub targets: &'a [Vec3],
    /// Obstacles.
    pub obstacles: &'a [Obstacle],
}

fn uniform(rng: &mut ChaCha8Rng, range: [f64; 2]) -> f64 {
    if range[1] > range[0] {
        rng.random_range(range[0]..range[1])
    } else {
        range[0]
    }
}

fn box_center(cfg: &ScenarioConfig) -> Vec3 {
    let [x, y, _] = cfg.world.size;
    Vec3::new(x / 2.0, y / 2.0, 0.0)
}

/// Margin of a candidate (start, target) against the occupancy: the smallest slack over every
/// constraint, negative when one is violated.
fn margin(
    cfg: &ScenarioConfig,
    start: Vec3,
    target: Vec3,
    occ: &Occupancy<'_>,
    skip: usize,
) -> f64 {
    let spacing = match cfg.layout {
        LayoutConfig::Random { min_spacing, .. } => min_spacing.max(cfg.spawn_uav_spacing()),
        LayoutConfig::Circle { .. } | LayoutConfig::Fixed { .. } => cfg.spawn_uav_spacing(),
    };
    let mut m = f64::INFINITY;
    for (j, ((p, t), here)) in occ
        .uavs
        .iter()
        .zip(occ.targets)
        .zip(occ.present)
        .enumerate()
    {
        if j == skip || !*here {
            continue;
        }
        m = m.min((*p - start).length() - spacing);
        m = m.min((*t - target).length() - spacing);
    }
    let keep = cfg.collision.d_limit + cfg.obstacles.random.clearance.min(0.5);
    for ob in occ.obstacles {
        m = m.min(ob.shape.distance(ob.center, start) - keep);
        m = m.min(ob.shape.distance(ob.center, target) - cfg.goal_radius - cfg.collision.d_limit);
    }
    m
}

/// Draws a start and a target for UAV `index`, clear of `occ` (ignoring `occ`'s own entry for
/// `index`). `slot_angle` is the circle layout's angle for this UAV at a full reset, `None` at a
/// respawn (a random angle is drawn).
pub(crate) fn place_uav(
    cfg: &ScenarioConfig,
    rng: &mut ChaCha8Rng,
    index: usize,
    slot_angle: Option<f64>,
    occ: &Occupancy<'_>,
) -> (Vec3, Vec3) {
    if matches!(cfg.layout, LayoutConfig::Fixed { .. }) {
        // Its one candidate, whatever the occupancy: the UAV's own start and target.
        return candidate(cfg, rng, index, slot_angle);
    }
    let mut best = (Vec3::ZERO, Vec3::ZERO, f64::NEG_INFINITY);
    for _ in 0..TRIES {
        let (start, target) = candidate(cfg, rng, index, slot_angle);
        let m = margin(cfg, start, target, occ, index);
        if m >= 0.0 {
            return (start, target);
        }
        if m > best.2 {
            best = (start, target, m);
        }
    }
    (best.0, best.1)
}

fn candidate(
    cfg: &ScenarioConfig,
    rng: &mut ChaCha8Rng,
    index: usize,
    slot_angle: Option<f64>,
) -> (Vec3, Vec3) {
    let alt = cfg.uav.altitude;
    match cfg.layout {
        LayoutConfig::Circle { radius, jitter, .. } => {
            let base = slot_angle.unwrap_or_else(|| rng.random_range(0.0..std::f64::consts::TAU));
            let a = if jitter > 0.0 {
                base + rng.random_range(-jitter..jitter)
            } else {
                base
            };
            let c = box_center(cfg);
            let dir = Vec3::new(a.cos(), a.sin(), 0.0) * radius;
            let start = Vec3::new(c.x + dir.x, c.y + dir.y, uniform(rng, alt));
            let target = Vec3::new(c.x - dir.x, c.y - dir.y, uniform(rng, alt));
            (start, target)
        }
        LayoutConfig::Random {
            margin, min_travel, ..
        } => {
            let [sx, sy, _] = cfg.world.size;
            let m = margin.max(cfg.spawn_wall_margin());
            let point = |rng: &mut ChaCha8Rng| {
                Vec3::new(
                    rng.random_range(m..sx - m),
                    rng.random_range(m..sy - m),
                    uniform(rng, alt),
                )
            };
            let start = point(rng);
            let mut target = point(rng);
            for _ in 0..TRIES {
                if (target - start).length() >= min_travel {
                    break;
                }
                target = point(rng);
            }
            (start, target)
        }
        // Validation checked one start and one target per UAV; nothing is drawn.
        LayoutConfig::Fixed {
            ref starts,
            ref targets,
        } => (
            Vec3::from_array(starts[index]),
            Vec3::from_array(targets[index]),
        ),
    }
}

/// Places every UAV of a fresh episode; writes `starts` and `targets` (length = UAV count).
pub(crate) fn place_all_uavs(
    cfg: &ScenarioConfig,
    rng: &mut ChaCha8Rng,
    starts: &mut [Vec3],
    targets: &mut [Vec3],
    placed: &mut [bool],
) {
    let n = starts.len();
    let base = match cfg.layout {
        LayoutConfig::Circle {
            random_rotation: true,
            ..
        } => rng.random_range(0.0..std::f64::consts::TAU),
        _ => 0.0,
    };
    placed.fill(false);
    for i in 0..n {
        let slot = matches!(cfg.layout, LayoutConfig::Circle { .. })
            .then(|| base + std::f64::consts::TAU * i as f64 / n as f64);
        let occ = Occupancy {
            uavs: starts,
            present: placed,
            targets,
            obstacles: &[],
        };
        let (s, t) = place_uav(cfg, rng, i, slot, &occ);
        starts[i] = s;
        targets[i] = t;
        placed[i] = true;
    }
}

/// Builds the obstacles of a fresh episode: the fixed ones, then the random ones, clear of every
/// start and target. Rewrites `out` in place: the obstacles of the last episode lend their
/// buffers, so a reset allocates nothing once the arena has had one.
pub(crate) fn place_obstacles(
    cfg: &ScenarioConfig,
    rng: &mut ChaCha8Rng,
    starts: &[Vec3],
    targets: &[Vec3],
    out: &mut Vec<Obstacle>,
) {
    let r = &cfg.obstacles.random;
    let total = r.static_count + r.moving_count;
    out.truncate(cfg.obstacles.fixed.len() + total as usize);
    let mut slot = 0;
    for spec in &cfg.obstacles.fixed {
        match out.get_mut(slot) {
            Some(ob) => ob.assign_spec(spec),
            None => out.push(Obstacle::from_spec(spec)),
        }
        slot += 1;
    }
    let keep = r.clearance + cfg.collision.d_limit;
    for k in 0..total {
        let moving = k >= r.static_count;
        let mut best: Option<(Drawn, f64)> = None;
        for _ in 0..TRIES {
            let ob = random_obstacle(cfg, rng, moving, (k - r.static_count.min(k)) % 2 == 0);
            let m = starts
                .iter()
                .chain(targets)
                .map(|p| ob.shape.distance(ob.center, *p) - keep)
                .fold(f64::INFINITY, f64::min);
            if best.as_ref().is_none_or(|(_, bm)| m > *bm) {
                best = Some((ob, m));
            }
            if m >= 0.0 {
                break;
            }
        }
        if let Some((ob, _)) = best {
            if slot == out.len() {
                out.push(Obstacle {
                    shape: ob.shape,
                    center: ob.center,
                    motion: Motion::Static,
                });
            }
            ob.write(&mut out[slot]);
            slot += 1;
        }
    }
    out.truncate(slot);
}

/// A random obstacle as drawn, before it is written into an arena's obstacle list: plain data,
/// so rejection sampling allocates nothing.
#[derive(Debug, Clone, Copy)]
struct Drawn {
    shape: Shape,
    center: Vec3,
    motion: DrawnMotion,
}

#[derive(Debug, Clone, Copy)]
enum DrawnMotion {
    Static,
    /// Back and forth between the centre and `other`.
    Patrol {
        other: Vec3,
        speed: f64,
    },
    Bounce {
        velocity: Vec3,
    },
}

impl Drawn {
    /// Makes `ob` this obstacle, reusing its buffers.
    fn write(&self, ob: &mut Obstacle) {
        ob.shape = self.shape;
        ob.center = self.center;
        match self.motion {
            DrawnMotion::Static => ob.motion = Motion::Static,
            DrawnMotion::Patrol { other, speed } => ob.set_patrol(std::iter::once(other), speed),
            DrawnMotion::Bounce { velocity } => ob.motion = Motion::Bounce { velocity },
        }
    }
}

fn random_obstacle(
    cfg: &ScenarioConfig,
    rng: &mut ChaCha8Rng,
    moving: bool,
    patrol: bool,
) -> Drawn {
    let r = &cfg.obstacles.random;
    let [sx, sy, sz] = cfg.world.size;
    let kind = r.kinds[rng.random_range(0..r.kinds.len())];
    let size = uniform(rng, r.size);
    let height = uniform(rng, r.height).min(sz);
    let (shape, z) = match kind {
        ShapeKind::Box => (
            Shape::Box {
                half: Vec3::new(size, uniform(rng, r.size), height / 2.0),
            },
            height / 2.0,
        ),
        ShapeKind::Cylinder => (
            Shape::Cylinder {
                radius: size,
                half_height: height / 2.0,
            },
            height / 2.0,
        ),
        ShapeKind::Sphere => (
            Shape::Sphere { radius: size },
            uniform(rng, cfg.uav.altitude).clamp(size.min(sz / 2.0), (sz - size).max(sz / 2.0)),
        ),
    };
    let half = shape.half_extents();
    let xy = |rng: &mut ChaCha8Rng| {
        Vec3::new(
            rng.random_range(half.x..(sx - half.x).max(half.x + 1e-9)),
            rng.random_range(half.y..(sy - half.y).max(half.y + 1e-9)),
            z,
        )
    };
    let center = xy(rng);
    let motion = if !moving {
        DrawnMotion::Static
    } else {
        let speed = uniform(rng, r.speed);
        if patrol {
            let other = xy(rng);
            DrawnMotion::Patrol { other, speed }
        } else {
            let a = rng.random_range(0.0..std::f64::consts::TAU);
            DrawnMotion::Bounce {
                velocity: Vec3::new(a.cos() * speed, a.sin() * speed, 0.0),
            }
        }
    };
    Drawn {
        shape,
        center,
        motion,
    }
}
