//! What a UAV observes of its own fused map: the `map_crop` and `map_overview` segments (their
//! layout and values are documented in [`crate::observation`]).

use super::MapState;
use crate::geometry::Vec3;

impl MapState {
    /// The cell `(x, y)` that `position` is in (possibly outside the grid) and its layer (the
    /// nearest one): where a crop and an overview are centred.
    fn cell_at(&self, position: Vec3) -> (i64, i64, usize) {
        let g = self.grid;
        let cell = |v: f64, lo: f64| ((v - lo) / g.cell).floor().clamp(-1e9, 1e9) as i64;
        let iz = cell(position.z, g.z0).clamp(0, g.n[2] as i64 - 1) as usize;
        (cell(position.x, 0.0), cell(position.y, 0.0), iz)
    }

    /// Writes the `k × k` crop of UAV `i`'s map around `position` into `out` (layout and values
    /// in [`crate::observation`]).
    pub(crate) fn write_crop(&self, i: usize, position: Vec3, k: usize, out: &mut [f32]) {
        let (g, map) = (self.grid, self.map(i));
        let (cx, cy, iz) = self.cell_at(position);
        let h = (k / 2) as i64;
        for (r, row) in out.chunks_mut(k).enumerate() {
            let iy = cy - h + r as i64;
            for (c, v) in row.iter_mut().enumerate() {
                let ix = cx - h + c as i64;
                let inside = (0..g.n[0] as i64).contains(&ix) && (0..g.n[1] as i64).contains(&iy);
                *v = if inside {
                    let x = g.index([ix as usize, iy as usize, iz]);
                    let (hit, miss) = (f32::from(map.hits[x]), f32::from(map.misses[x]));
                    if hit + miss > 0.0 {
                        (hit - miss) / (hit + miss)
                    } else {
                        0.0
                    }
                } else {
                    1.0
                };
            }
        }
    }

    /// Writes the `side × side` overview of UAV `i`'s map around `position`, blocks of
    /// `block × block` cells, into `out` (layout and values in [`crate::observation`]).
    pub(crate) fn write_overview(
        &self,
        i: usize,
        position: Vec3,
        side: usize,
        block: usize,
        out: &mut [f32],
    ) {
        let (g, map) = (self.grid, self.map(i));
        let (cx, cy, iz) = self.cell_at(position);
        let (h, b) = ((side / 2) as i64, block as i64);
        // The cells of one block along one axis, clipped to the grid's `n` cells.
        let span = |c: i64, k: i64, n: usize| {
            let lo = c - b / 2 + k * b;
            lo.clamp(0, n as i64) as usize..(lo + b).clamp(0, n as i64) as usize
        };
        for (r, row) in out.chunks_mut(side).enumerate() {
            let ys = span(cy, r as i64 - h, g.n[1]);
            for (c, v) in row.iter_mut().enumerate() {
                let xs = span(cx, c as i64 - h, g.n[0]);
                let inside = ys.len() * xs.len();
                let mut known = 0_usize;
                for iy in ys.clone() {
                    let first = g.index([xs.start, iy, iz]);
                    for x in first..first + xs.len() {
                        known += usize::from(map.known(x));
                    }
                }
                *v = if inside == 0 {
                    1.0
                } else {
                    known as f32 / inside as f32
                };
            }
        }
    }
}
