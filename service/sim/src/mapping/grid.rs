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
        let axis = |k: usize| {
            let c = ((start[k] - lo[k]) / self.cell).floor() as i64;
            let idx = c.clamp(0, self.n[k] as i64 - 1);
            if dir[k] >= PARALLEL {
                let next = (lo[k] + (idx + 1) as f64 * self.cell - origin[k]) / dir[k];
                Axis {
                    idx,
                    step: 1,
                    next,
                    delta: self.cell / dir[k],
                }
            } else if dir[k] <= -PARALLEL {
                let next = (lo[k] + idx as f64 * self.cell - origin[k]) / dir[k];
                Axis {
                    idx,
                    step: -1,
                    next,
                    delta: -self.cell / dir[k],
                }
            } else {
                let inf = f64::INFINITY;
                Axis {
                    idx,
                    step: 0,
                    next: inf,
                    delta: inf,
                }
            }
        };
        let (mut x, mut y, mut z) = (axis(0), axis(1), axis(2));
        let n = self.n.map(|k| k as u64);
        let stride = [1, self.n[0] as i64, (self.n[0] * self.n[1]) as i64];
        let mut index = x.idx + y.idx * stride[1] + z.idx * stride[2];
        // The axis is picked by selects, not branches: which face comes first is data the
        // branch predictor cannot learn, and the walk is most of the mapping's cost. The three
        // axes live in locals (not arrays indexed by the axis), so the walk stays in registers.
        loop {
            visit(index as usize);
            // The nearest face (ties to x, then y) by comparisons only: no NaN arises, and
            // `f64::min` would add NaN handling to the loop's critical path.
            let on_y = y.next < x.next;
            let on_z = z.next < x.next && z.next < y.next;
            if x.next >= t1 && y.next >= t1 && z.next >= t1 {
                return;
            }
            let (on_x, on_y) = (!on_y && !on_z, on_y && !on_z);
            index += x.advance(on_x) + y.advance(on_y) * stride[1] + z.advance(on_z) * stride[2];
            if x.idx as u64 >= n[0] || y.idx as u64 >= n[1] || z.idx as u64 >= n[2] {
                return;
            }
        }
    }
}

/// One axis of a walk: the cell index along it, its step (-1, 0 or 1), the ray parameter of
/// the next cell face (infinite when the ray is parallel to the axis) and the parameter between
/// two faces (0 when parallel).
#[derive(Clone, Copy)]
struct Axis {
    idx: i64,
    step: i64,
    next: f64,
    delta: f64,
}

impl Axis {
    /// Crosses the next face when `on` (without a branch); returns the index step taken.
    #[inline(always)]
    fn advance(&mut self, on: bool) -> i64 {
        let step = if on { self.step } else { 0 };
        self.idx += step;
        self.next = if on {
            self.next + self.delta
        } else {
            self.next
        };
        step
    }
}
