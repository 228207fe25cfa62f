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
            // For `f >= 0`, `as` is `floor`; and `floor(f) < n` exactly when `f < n`.
            let f = (p[k] - lo[k]) / self.cell;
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
        if let Some(mut walk) = Walk::new(self, origin, dir, len) {
            visit(walk.cell());
            while walk.advance::<false>() {
                visit(walk.cell());
            }
        }
    }
}

/// One ray's walk through the grid, cell by cell ([`MapGrid::trace`] is the whole walk). A
/// walk is a value, so that several can advance side by side: one walk is a chain of
/// dependent steps, and independent chains overlap.
#[derive(Clone, Copy)]
pub struct Walk {
    x: Axis,
    y: Axis,
    z: Axis,
    /// The current cell's index.
    index: i64,
    /// The ray parameter where the walk ends.
    t1: f64,
    n: [u64; 3],
    stride: [i64; 3],
}

impl Walk {
    /// The walk of the segment `origin + t·dir`, `t ∈ [0, len]`, at its first cell inside
    /// `grid`; `None` when the segment misses the grid.
    pub fn new(grid: &MapGrid, origin: Vec3, dir: Vec3, len: f64) -> Option<Self> {
        let lo = grid.lower();
        let (mut t0, mut t1) = (0.0_f64, len);
        for k in 0..3 {
            let hi = lo[k] + grid.n[k] as f64 * grid.cell;
            if dir[k].abs() < PARALLEL {
                if origin[k] < lo[k] || origin[k] >= hi {
                    return None;
                }
            } else {
                let a = (lo[k] - origin[k]) / dir[k];
                let b = (hi - origin[k]) / dir[k];
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        if t0 >= t1 {
            return None;
        }
        let start = origin + dir * t0;
        let axis = |k: usize| {
            // `as` truncates toward 0 where `floor` would go below it, and the clamp takes both
            // to cell 0: the same cell without a call to `floor`.
            let c = ((start[k] - lo[k]) / grid.cell) as i64;
            let idx = c.clamp(0, grid.n[k] as i64 - 1);
            if dir[k] >= PARALLEL {
                let next = (lo[k] + (idx + 1) as f64 * grid.cell - origin[k]) / dir[k];
                let delta = grid.cell / dir[k];
                Axis {
                    idx,
                    step: 1,
                    next,
                    delta,
                }
            } else if dir[k] <= -PARALLEL {
                let next = (lo[k] + idx as f64 * grid.cell - origin[k]) / dir[k];
                let delta = -grid.cell / dir[k];
                Axis {
                    idx,
                    step: -1,
                    next,
                    delta,
                }
            } else {
                // Never crossed: `next` is never the nearest face before the walk ends.
                Axis {
                    idx,
                    step: 0,
                    next: f64::INFINITY,
                    delta: 0.0,
                }
            }
        };
        let (x, y, z) = (axis(0), axis(1), axis(2));
        let stride = [1, grid.n[0] as i64, (grid.n[0] * grid.n[1]) as i64];
        Some(Self {
            x,
            y,
            z,
            index: x.idx + y.idx * stride[1] + z.idx * stride[2],
            t1,
            n: grid.n.map(|k| k as u64),
            stride,
        })
    }

    /// The current cell.
    #[inline(always)]
    pub fn cell(&self) -> usize {
        self.index as usize
    }

    /// Whether the ray is parallel to the grid's layers (it never changes layer).
    pub fn planar(&self) -> bool {
        self.z.step == 0
    }

    /// Steps to the next cell along the ray; `false` (and the walk is over) when the segment
    /// ends or leaves the grid first. `PLANAR` (only for a [`Walk::planar`] walk) leaves out
    /// the z axis, whose face is at infinity: the same steps, fewer instructions.
    ///
    /// The nearest face (ties to x, then y) is found by comparisons only: no NaN arises, and
    /// `f64::min` would add NaN handling to the critical path. The branches on its outcome
    /// measured faster than masks, which lengthen the chain from one step to the next.
    #[inline(always)]
    pub fn advance<const PLANAR: bool>(&mut self) -> bool {
        let (x, y, z) = (self.x.next, self.y.next, self.z.next);
        if x >= self.t1 && y >= self.t1 && (PLANAR || z >= self.t1) {
            return false;
        }
        let on_y = y < x;
        let on_z = !PLANAR && z < x && z < y;
        let (on_x, on_y) = (!on_y && !on_z, on_y && !on_z);
        self.index += self.x.advance(on_x) + self.y.advance(on_y) * self.stride[1];
        if !PLANAR {
            self.index += self.z.advance(on_z) * self.stride[2];
        }
        let n = self.n;
        let inside = (self.x.idx as u64) < n[0] && (self.y.idx as u64) < n[1];
        inside && (PLANAR || (self.z.idx as u64) < n[2])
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
    /// Crosses the next face when `on`; returns the index step taken.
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
