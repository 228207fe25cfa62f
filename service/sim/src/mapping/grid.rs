//! The grid's geometry: which cell holds a point, and which cells a ray segment crosses.

use crate::config::GridShape;
use crate::geometry::Vec3;

/// Direction components smaller than this are treated as zero (the ray never leaves its slab).
const PARALLEL: f64 = 1e-12;

/// A grid of `n[0] × n[1] × n[2]` cubic cells of side `cell`, spanning `[0, n·cell]` in x and y
/// and `[z0, z0 + n[2]·cell]` in z. Cell `(ix, iy, iz)` has index `(iz·n[1] + iy)·n[0] + ix`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapGrid {
    /// Cell side, metres.
    pub cell: f64,
    /// Cells along x, y, z.
    pub n: [usize; 3],
    /// Altitude of the bottom of the lowest layer.
    pub z0: f64,
}

impl MapGrid {
    /// The grid of a validated shape (at most [`crate::config::MAX_MAP_CELLS`] cells).
    pub fn new(shape: GridShape) -> Self {
        Self {
            cell: shape.cell,
            n: shape.n.map(|k| k as usize),
            z0: shape.z0,
        }
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    fn lower(&self) -> [f64; 3] {
        [0.0, 0.0, self.z0]
    }

    /// The index of cell `(ix, iy, iz)`.
    pub fn index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.n[1] + c[1]) * self.n[0] + c[0]
    }

    /// The `(ix, iy, iz)` of cell `index`.
    pub fn coords(&self, index: usize) -> [usize; 3] {
        let plane = self.n[0] * self.n[1];
        [
            index % self.n[0],
            (index % plane) / self.n[0],
            index / plane,
        ]
    }

    /// The centre of cell `index`.
    pub fn center(&self, index: usize) -> Vec3 {
        let c = self.coords(index);
        let lo = self.lower();
        Vec3::new(
            lo[0] + (c[0] as f64 + 0.5) * self.cell,
            lo[1] + (c[1] as f64 + 0.5) * self.cell,
            lo[2] + (c[2] as f64 + 0.5) * self.cell,
        )
    }

    /// The cell holding `p` (cells are half-open, `[lo, lo + cell)`), if it is in the grid.
    pub fn cell_of(&self, p: Vec3) -> Option<usize> {
        let lo = self.lower();
        let mut c = [0; 3];
        for k in 0..3 {
            let f = ((p[k] - lo[k]) / self.cell).floor();
            if !(f >= 0.0 && f < self.n[k] as f64) {
                return None;
            }
            c[k] = f as usize;
        }
        Some(self.index(c))
    }

    /// Calls `visit` with every cell that the segment `origin + t·dir`, `t ∈ [0, len]`, crosses
    /// inside the grid, in order along the ray (a 3-D digital differential analyser: the ray
    /// is clipped to the grid's box, then steps to whichever cell face it reaches first).
    /// `dir` is a unit vector.
    pub fn trace(&self, origin: Vec3, dir: Vec3, len: f64, mut visit: impl FnMut(usize)) {
        let lo = self.lower();
        let (mut t0, mut t1) = (0.0_f64, len);
        for k in 0..3 {
            let hi = lo[k] + self.n[k] as f64 * self.cell;
            if dir[k].abs() < PARALLEL {
                if origin[k] < lo[k] || origin[k] >= hi {
                    return;
                }
            } else {
                let a = (lo[k] - origin[k]) / dir[k];
                let b = (hi - origin[k]) / dir[k];
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        if t0 >= t1 {
            return;
        }
        let start = origin + dir * t0;
        let mut idx = [0_i64; 3];
        let mut step = [0_i64; 3];
        let mut next = [f64::INFINITY; 3];
        let mut delta = [f64::INFINITY; 3];
        for k in 0..3 {
            let c = ((start[k] - lo[k]) / self.cell).floor() as i64;
            idx[k] = c.clamp(0, self.n[k] as i64 - 1);
            if dir[k] >= PARALLEL {
                step[k] = 1;
                next[k] = (lo[k] + (idx[k] + 1) as f64 * self.cell - origin[k]) / dir[k];
                delta[k] = self.cell / dir[k];
            } else if dir[k] <= -PARALLEL {
                step[k] = -1;
                next[k] = (lo[k] + idx[k] as f64 * self.cell - origin[k]) / dir[k];
                delta[k] = -self.cell / dir[k];
            }
        }
        // The axis is picked by selects, not branches: which face comes first is data the
        // branch predictor cannot learn, and the walk is most of the mapping's cost.
        let stride = [1, self.n[0] as i64, (self.n[0] * self.n[1]) as i64];
        let mut index = idx[0] + idx[1] * stride[1] + idx[2] * stride[2];
        loop {
            visit(index as usize);
            let k01 = usize::from(next[1] < next[0]);
            let k = if next[2] < next[k01] { 2 } else { k01 };
            if next[k] >= t1 {
                return;
            }
            idx[k] += step[k];
            if idx[k] as u64 >= self.n[k] as u64 {
                return;
            }
            index += step[k] * stride[k];
            next[k] += delta[k];
        }
    }
}
