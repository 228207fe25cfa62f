//! Scans the safety layer does not trust, and the hits it holds instead.
//!
//! A failing LiDAR can report a scan that cannot be true of a world the UAV just saw: a
//! *blank* scan (no return on any ray) while something it saw a moment ago must still be in
//! range, or a *frozen* one (byte for byte the scan before, with returns, although the UAV
//! moved). For such a scan the shield judges the command against the last scan it trusted
//! instead, each of its points moved by the UAV's own displacement since (its velocity × dt,
//! step by step: a point of the world, dead-reckoned): its hits, and where each ray that saw
//! nothing stopped seeing (the ray at `max_range`: what lies beyond was never seen, so the UAV
//! stays inside what it knows to be free until its sensor is believable again). Hits of moving
//! bodies go stale this way, and something unseen may cross the edge: so every held point
//! also grows by what the fastest other mover of the scenario (another UAV, a moving obstacle)
//! can fly since the scan was trusted (its speed × dt per untrusted step), and the known free
//! space shrinks at that speed. A static world is over-covered by that much; a moving one is
//! covered; a world where nothing else moves is not over-covered at all. A scan that reads 0 on
//! every ray (a blackout reading "touching") is trusted: it already makes every direction
//! unsafe.
//!
//! Nothing here runs with the safety layer off; `monitor` judges with the same threats.

use crate::geometry::Vec3;

/// A held point covers at most this many times the spread a surface facing the sensor gives.
const GRAZING: f64 = 4.0;

/// Per UAV: the last trusted scan and how far the UAV has moved since. Holding a scan is one
/// copy; its points are worked out only for a scan that is not trusted (rare).
#[derive(Debug, Clone)]
pub(crate) struct HeldScans {
    rays: usize,
    max_range: f64,
    /// Largest angle between neighbouring rays, radians.
    ray_gap: f64,
    /// `[U, rays]`: the last trusted scan, metres, in ray order, while it is not the scan
    /// judged last (`held_is_previous`): a trusted scan is copied once, into `previous`, and
    /// here only when a scan after it is not trusted.
    trusted: Vec<f64>,
    /// Per UAV: the last trusted scan is `previous` (the scan judged last was trusted).
    held_is_previous: Vec<bool>,
    /// Per UAV: its displacement since the last trusted scan.
    shift: Vec<Vec3>,
    /// Per UAV: the scans not trusted since the last trusted one.
    age: Vec<u32>,
    /// How far the fastest other mover of the scenario flies in one step (metres): what a
    /// held point grows by per untrusted scan.
    drift: f64,
    /// `[U, rays]`: the scan judged last.
    previous: Vec<f64>,
    /// Per UAV: no scan judged yet this episode.
    fresh: Vec<bool>,
}

impl HeldScans {
    /// Empty when `on` is false (nothing is ever judged then). `drift`: how far anything but
    /// the UAV itself can move in one step, metres.
    pub(crate) fn new(
        uavs: usize,
        rays: usize,
        max_range: f64,
        ray_gap: f64,
        drift: f64,
        on: bool,
    ) -> Self {
        let (u, r) = if on { (uavs, rays) } else { (0, 0) };
        Self {
            rays,
            max_range,
            ray_gap,
            trusted: vec![0.0; u * r],
            held_is_previous: vec![false; u],
            shift: vec![Vec3::ZERO; u],
            age: vec![0; u],
            drift,
            previous: vec![0.0; u * r],
            fresh: vec![true; u],
        }
    }

    /// Heap bytes of [`HeldScans::new`] with `on`, each buffer with the allocator's `overhead`.
    pub(crate) fn heap_bytes(uavs: u64, rays: u64, overhead: u64) -> u64 {
        let per_ray = (2 * std::mem::size_of::<f64>()) as u64;
        let per_uav = (std::mem::size_of::<Vec3>() + std::mem::size_of::<u32>() + 2) as u64;
        uavs * rays * per_ray + uavs * per_uav + 6 * overhead
    }

    /// UAV `i` starts an episode: nothing is held.
    pub(crate) fn start_episode(&mut self, i: usize) {
        if let Some(f) = self.fresh.get_mut(i) {
            *f = true;
        }
    }

    /// Judges UAV `i`'s `scan` (ray directions `dirs`), taken after it moved by
    /// `displacement` since the scan judged before; returns whether it is trusted, and holds
    /// it when it is.
    pub(crate) fn judge(
        &mut self,
        i: usize,
        dirs: &[Vec3],
        scan: &[f64],
        displacement: Vec3,
    ) -> bool {
        let (r, max) = (self.rays, self.max_range);
        let fresh = std::mem::replace(&mut self.fresh[i], false);
        self.shift[i] += displacement;
        // Each test stops at its first telling ray, which for a believable scan is nearly
        // always one of the first: a return, a ray not touching, a ray unlike the scan before.
        let returns = scan.iter().any(|x| *x < max);
        let frozen = returns
            && displacement != Vec3::ZERO
            && scan.iter().any(|x| *x != 0.0)
            && scan == &self.previous[i * r..(i + 1) * r];
        let blank = !fresh && !returns && {
            let shift = self.shift[i];
            self.held(i)
                .iter()
                .zip(dirs)
                .any(|(x, d)| *x < max && (*d * *x - shift).length() < max)
        };
        let trusted = fresh || !(frozen || blank);
        if trusted {
            self.held_is_previous[i] = true;
            self.shift[i] = Vec3::ZERO;
            self.age[i] = 0;
        } else {
            if std::mem::replace(&mut self.held_is_previous[i], false) {
                let own = i * r..(i + 1) * r;
                self.trusted[own.clone()].copy_from_slice(&self.previous[own]);
            }
            self.age[i] += 1;
        }
        self.previous[i * r..(i + 1) * r].copy_from_slice(scan);
        trusted
    }

    /// UAV `i`'s last trusted scan.
    fn held(&self, i: usize) -> &[f64] {
        let r = self.rays;
        let buf = if self.held_is_previous[i] {
            &self.previous
        } else {
            &self.trusted
        };
        &buf[i * r..(i + 1) * r]
    }

    /// UAV `i`'s held points, each relative to where the UAV is now, with its spread: the
    /// last trusted scan's hits first, then each no-return ray's end at `max_range`, in ray
    /// order. The spread is half the larger gap to the neighbouring rays' points (a surface
    /// seen at a grazing angle has hits far apart), at most `GRAZING` times what a surface
    /// facing the sensor gives (so a depth jump between two bodies does not fill the space
    /// between them), plus what anything can have moved since the scan.
    pub(crate) fn points<'a>(
        &'a self,
        i: usize,
        dirs: &'a [Vec3],
    ) -> impl Iterator<Item = (Vec3, f64)> + 'a {
        let r = self.rays;
        let scan = self.held(i);
        let (shift, moved) = (self.shift[i], self.drift * f64::from(self.age[i]));
        let range = move |k: usize| scan[k].min(self.max_range);
        let point = move |k: usize| dirs[k] * range(k);
        let spread = move |k: usize| {
            let cap = GRAZING * range(k) * self.ray_gap;
            let gap = [(k + r - 1) % r, (k + 1) % r]
                .iter()
                .map(|&j| (point(j) - point(k)).length())
                .filter(|g| *g <= cap)
                .fold(range(k) * self.ray_gap, f64::max);
            0.5 * gap + moved
        };
        let hits = (0..r).filter(move |&k| scan[k] < self.max_range);
        let edges = (0..r).filter(move |&k| scan[k] >= self.max_range);
        hits.chain(edges)
            .map(move |k| (point(k) - shift, spread(k)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dirs() -> Vec<Vec3> {
        vec![Vec3::X, Vec3::Y, -Vec3::X, -Vec3::Y]
    }

    #[test]
    fn a_blank_scan_after_hits_in_range_is_not_trusted_and_the_hits_move_with_the_uav() {
        let mut h = HeldScans::new(1, 4, 10.0, std::f64::consts::FRAC_PI_2, 0.0, true);
        let d = dirs();
        assert!(h.judge(0, &d, &[3.0, 10.0, 10.0, 10.0], Vec3::ZERO));
        let step = Vec3::new(0.5, 0.0, 0.0);
        assert!(
            !h.judge(0, &d, &[10.0; 4], step),
            "the wall 3 m ahead cannot vanish"
        );
        assert!(!h.judge(0, &d, &[10.0; 4], step));
        let held: Vec<(Vec3, f64)> = h.points(0, &d).collect();
        let shift = Vec3::new(1.0, 0.0, 0.0);
        assert_eq!(
            held[0].0,
            Vec3::new(3.0, 0.0, 0.0) - shift,
            "3 m less 2 × 0.5 m"
        );
        // Its spread: half the larger gap to the neighbouring rays' points, (0, ±10) m, within
        // the grazing cap (4 × 3 m × 90°).
        let gap = (Vec3::new(0.0, 10.0, 0.0) - Vec3::new(3.0, 0.0, 0.0)).length();
        assert!((held[0].1 - gap / 2.0).abs() < 1e-12, "{}", held[0].1);
        // The rays that saw nothing end the known free space, 10 m out when seen.
        let edges: Vec<Vec3> = held[1..].iter().map(|(p, _)| *p).collect();
        let seen = [Vec3::Y * 10.0, -Vec3::X * 10.0, -Vec3::Y * 10.0];
        assert_eq!(edges, seen.map(|p| p - shift).to_vec());
        // Flying away until the held hit is out of range: a blank scan is then believable.
        assert!(h.judge(0, &d, &[10.0; 4], Vec3::new(-12.0, 0.0, 0.0)));
        assert!(
            h.points(0, &d)
                .all(|(p, _)| (p.length() - 10.0).abs() < 1e-12)
        );
    }

    #[test]
    fn a_repeated_scan_while_moving_is_not_trusted_a_repeated_one_at_rest_is() {
        let mut h = HeldScans::new(1, 4, 10.0, std::f64::consts::FRAC_PI_2, 0.0, true);
        let d = dirs();
        let scan = [3.0, 4.0, 10.0, 10.0];
        assert!(h.judge(0, &d, &scan, Vec3::ZERO));
        assert!(
            h.judge(0, &d, &scan, Vec3::ZERO),
            "at rest the world looks the same"
        );
        assert!(!h.judge(0, &d, &scan, Vec3::new(0.2, 0.0, 0.0)), "frozen");
        let moved = [2.8, 4.0, 10.0, 10.0];
        assert!(h.judge(0, &d, &moved, Vec3::new(0.2, 0.0, 0.0)));
        // A scan reading 0 everywhere is trusted (it already forbids every direction), and a
        // new episode trusts its first scan whatever it is.
        assert!(h.judge(0, &d, &[0.0; 4], Vec3::new(0.2, 0.0, 0.0)));
        assert!(h.judge(0, &d, &[0.0; 4], Vec3::new(0.2, 0.0, 0.0)));
        h.start_episode(0);
        assert!(h.judge(0, &d, &[10.0; 4], Vec3::ZERO));
    }

    #[test]
    fn held_points_grow_by_what_the_fastest_mover_can_fly_while_untrusted() {
        let mut h = HeldScans::new(1, 4, 10.0, std::f64::consts::FRAC_PI_2, 0.25, true);
        let d = dirs();
        assert!(h.judge(0, &d, &[3.0, 10.0, 10.0, 10.0], Vec3::ZERO));
        let base: Vec<f64> = h.points(0, &d).map(|(_, s)| s).collect();
        for untrusted in 1..=3 {
            assert!(!h.judge(0, &d, &[10.0; 4], Vec3::ZERO));
            let grown: Vec<f64> = h.points(0, &d).map(|(_, s)| s).collect();
            for (g, b) in grown.iter().zip(&base) {
                let expected = b + 0.25 * f64::from(untrusted);
                assert!(
                    (g - expected).abs() < 1e-12,
                    "{untrusted}: {g} vs {expected}"
                );
            }
        }
        // A trusted scan starts over.
        assert!(h.judge(0, &d, &[3.0, 10.0, 10.0, 10.0], Vec3::ZERO));
        let again: Vec<f64> = h.points(0, &d).map(|(_, s)| s).collect();
        assert_eq!(again, base);
    }
}
