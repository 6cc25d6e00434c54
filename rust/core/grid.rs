//! Uniform-grid spatial index of the corners detected in one frame.
//!
//! `rebuild` is a counting sort of the point indices into square cells covering
//! the bounding box of the points, O(n + cells); `for_each_in_box` visits the
//! points of every cell the query box overlaps, a superset of the points inside
//! the box (callers do the exact distance test). The buffers are kept between
//! frames, so after warm-up a rebuild allocates nothing.

/// Spatial index over a frame's corners. Build with [`Grid::rebuild`].
#[derive(Debug, Clone, Default)]
pub struct Grid {
    /// Side of a cell in pixels (may exceed the requested one, see `rebuild`).
    cell: f64,
    /// Lower-left corner of the bounding box (min x, min y).
    x0: f64,
    y0: f64,
    /// Number of cells along x and y (0 when empty).
    nx: usize,
    ny: usize,
    /// Cell c holds `items[start[c]..start[c + 1]]`; cells are numbered `iy·nx + ix`.
    start: Vec<usize>,
    /// Point indices sorted by cell, increasing within a cell.
    items: Vec<usize>,
    /// Cell of each point (scratch for the counting sort).
    cell_of: Vec<usize>,
}

/// Cells allowed for n points: `4n + 64`. A finer requested cell size is
/// coarsened (doubled until it fits) so memory stays O(n).
fn max_cells(n: usize) -> f64 {
    4.0 * n as f64 + 64.0
}

impl Grid {
    /// An empty grid (no points); no allocation until the first rebuild.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// True when no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Cell side actually used by the last rebuild, pixels (0 when empty).
    pub fn cell_size(&self) -> f64 {
        self.cell
    }

    /// Cell index along one axis of coordinate `v` (`v ≥ origin`).
    #[inline]
    fn axis_cell(v: f64, origin: f64, cell: f64, n: usize) -> usize {
        // ⌊(v − origin) / cell⌋, clamped to [0, n − 1] (`as` saturates, NaN → 0)
        (((v - origin) / cell).floor() as usize).min(n.saturating_sub(1))
    }

    /// Index the points `(xs[i], ys[i])`, `i < min(xs.len(), ys.len())`.
    ///
    /// Cells are squares of side `cell` pixels anchored at the bounding box's
    /// minimum: point i lies in cell `(⌊(xᵢ − x_min)/c⌋, ⌊(yᵢ − y_min)/c⌋)`, with
    /// `nx = ⌊(x_max − x_min)/c⌋ + 1` columns and likewise rows. When that would
    /// give more than `4n + 64` cells, `c` is doubled until it does not; when
    /// `cell` is not a positive finite number, all points share one cell.
    /// Coordinates must be finite (validated upstream). Indices within a cell
    /// stay in increasing order (stable counting sort).
    pub fn rebuild(&mut self, xs: &[f64], ys: &[f64], cell: f64) {
        let n = xs.len().min(ys.len());
        self.items.clear();
        self.start.clear();
        self.cell_of.clear();
        if n == 0 {
            self.cell = 0.0;
            self.nx = 0;
            self.ny = 0;
            return;
        }
        // bounding box
        let (mut x0, mut y0) = (f64::INFINITY, f64::INFINITY);
        let (mut x1, mut y1) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (&x, &y) in xs.iter().zip(ys) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        // cell size: coarsen until nx·ny ≤ 4n + 64
        let mut c = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            f64::INFINITY
        };
        let cap = max_cells(n);
        let cells_along = |span: f64, c: f64| (span / c).floor() + 1.0;
        for _ in 0..2100 {
            let count = cells_along(x1 - x0, c) * cells_along(y1 - y0, c);
            if count <= cap {
                break;
            }
            c *= 2.0;
        }
        let count = cells_along(x1 - x0, c) * cells_along(y1 - y0, c);
        if count.is_nan() || count > cap {
            c = f64::INFINITY;
        }
        // The float counts are ≤ cap (small), so the conversions are exact.
        let nx = cells_along(x1 - x0, c) as usize;
        let ny = cells_along(y1 - y0, c) as usize;
        let ncells = nx * ny;
        self.cell = c;
        self.x0 = x0;
        self.y0 = y0;
        self.nx = nx;
        self.ny = ny;

        // counting sort: histogram → prefix sums → stable placement
        self.start.resize(ncells + 1, 0);
        for (&x, &y) in xs.iter().zip(ys) {
            let ix = Self::axis_cell(x, x0, c, nx);
            let iy = Self::axis_cell(y, y0, c, ny);
            let id = iy * nx + ix;
            self.cell_of.push(id);
            if let Some(count) = self.start.get_mut(id + 1) {
                *count += 1;
            }
        }
        for k in 1..self.start.len() {
            let prev = self.start.get(k - 1).copied().unwrap_or(0);
            if let Some(s) = self.start.get_mut(k) {
                *s += prev;
            }
        }
        // start[c] = first slot of cell c, start[ncells] = n. Place points in
        // index order, advancing start[c] as a write cursor.
        self.items.resize(n, 0);
        for (i, &id) in self.cell_of.iter().enumerate() {
            if let Some(pos) = self.start.get_mut(id) {
                if let Some(slot) = self.items.get_mut(*pos) {
                    *slot = i;
                }
                *pos += 1;
            }
        }
        // Now start[c] = end of cell c = first slot of cell c + 1: shift back by one.
        for k in (1..self.start.len()).rev() {
            let prev = self.start.get(k - 1).copied().unwrap_or(0);
            if let Some(s) = self.start.get_mut(k) {
                *s = prev;
            }
        }
        if let Some(s) = self.start.first_mut() {
            *s = 0;
        }
    }

    /// Cell range `[lo, hi]` along one axis overlapped by `[a, b]`, if any.
    fn axis_range(a: f64, b: f64, origin: f64, cell: f64, n: usize) -> Option<(usize, usize)> {
        if n == 0 || a.is_nan() || b.is_nan() || a > b {
            return None;
        }
        let last = (n - 1) as f64;
        let lo = ((a - origin) / cell).floor();
        let hi = ((b - origin) / cell).floor();
        // NaN here only from ∞/∞ (a one-cell grid and an infinite box edge).
        let lo = if lo.is_nan() { 0.0 } else { lo };
        let hi = if hi.is_nan() { last } else { hi };
        if hi < 0.0 || lo > last {
            return None;
        }
        Some((lo.max(0.0) as usize, hi.min(last) as usize))
    }

    /// Call `f(i)` for every point index `i` whose cell overlaps the box
    /// `[x0, x1] × [y0, y1]` (pixels, inclusive). The box may be huge or extend
    /// outside the grid (it is clamped); an inverted or NaN box visits nothing.
    /// Order: cells row by row (y outer, x inner), indices increasing within a
    /// cell. Every point inside the box is visited exactly once; points near it
    /// may be visited too.
    pub fn for_each_in_box(&self, x0: f64, y0: f64, x1: f64, y1: f64, mut f: impl FnMut(usize)) {
        let Some((ixa, ixb)) = Self::axis_range(x0, x1, self.x0, self.cell, self.nx) else {
            return;
        };
        let Some((iya, iyb)) = Self::axis_range(y0, y1, self.y0, self.cell, self.ny) else {
            return;
        };
        for iy in iya..=iyb {
            let row = iy * self.nx;
            let a = self.start.get(row + ixa).copied().unwrap_or(0);
            let b = self.start.get(row + ixb + 1).copied().unwrap_or(a);
            if let Some(ids) = self.items.get(a..b) {
                // Cells ixa..=ixb of one row are contiguous in `items`.
                ids.iter().copied().for_each(&mut f);
            }
        }
    }

    /// The `k` nearest of the grid's points (`xs`, `ys`: the coordinates it was built
    /// from) within `r` px of (x, y), but `skip`, into `out` as (d², index), nearest
    /// first, ties: lower index. d² = (xs − x)² + (ys − y)² (each square as a product).
    #[allow(clippy::too_many_arguments)]
    pub fn nearest_within(
        &self,
        xs: &[f64],
        ys: &[f64],
        x: f64,
        y: f64,
        r: f64,
        skip: Option<usize>,
        k: usize,
        out: &mut Vec<(f64, usize)>,
    ) {
        out.clear();
        let r2 = r * r;
        self.for_each_in_box(x - r, y - r, x + r, y + r, |b| {
            let d2 = (xs[b] - x) * (xs[b] - x) + (ys[b] - y) * (ys[b] - y);
            if Some(b) != skip && d2 <= r2 {
                out.push((d2, b));
            }
        });
        out.sort_unstable_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)));
        out.truncate(k);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn visited(g: &Grid, b: (f64, f64, f64, f64)) -> Vec<usize> {
        let mut v = Vec::new();
        g.for_each_in_box(b.0, b.1, b.2, b.3, |i| v.push(i));
        v
    }

    fn inside(xs: &[f64], ys: &[f64], b: (f64, f64, f64, f64)) -> Vec<usize> {
        (0..xs.len())
            .filter(|&i| xs[i] >= b.0 && xs[i] <= b.2 && ys[i] >= b.1 && ys[i] <= b.3)
            .collect()
    }

    #[test]
    fn empty_grid_visits_nothing() {
        let mut g = Grid::new();
        g.rebuild(&[], &[], 10.0);
        assert!(g.is_empty());
        assert!(visited(&g, (-1e300, -1e300, 1e300, 1e300)).is_empty());
    }

    #[test]
    fn huge_and_odd_boxes() {
        let xs = [0.0, 5.0, 10.0, 10.0];
        let ys = [0.0, 5.0, 10.0, 0.0];
        let mut g = Grid::new();
        g.rebuild(&xs, &ys, 3.0);
        let mut all = visited(
            &g,
            (
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::INFINITY,
            ),
        );
        all.sort_unstable();
        assert_eq!(all, vec![0, 1, 2, 3]);
        assert!(visited(&g, (5.0, 5.0, 4.0, 6.0)).is_empty());
        assert!(visited(&g, (f64::NAN, 0.0, 1.0, 1.0)).is_empty());
        assert!(visited(&g, (12.5, 0.0, 20.0, 20.0)).is_empty());
        // Degenerate cell sizes: one cell.
        for c in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-300] {
            g.rebuild(&xs, &ys, c);
            let mut v = visited(&g, (f64::NEG_INFINITY, 9.0, f64::INFINITY, 1e300));
            v.sort_unstable();
            assert!(v.contains(&2));
            assert_eq!(inside(&xs, &ys, (f64::MIN, 9.0, f64::MAX, 1e300)), vec![2]);
        }
    }

    #[test]
    fn order_within_cell_is_increasing() {
        let xs = [1.0, 1.1, 1.2, 50.0, 1.3];
        let ys = [1.0, 1.1, 1.2, 50.0, 1.3];
        let mut g = Grid::new();
        g.rebuild(&xs, &ys, 10.0);
        assert_eq!(visited(&g, (0.0, 0.0, 2.0, 2.0)), vec![0, 1, 2, 4]);
    }

    #[test]
    fn no_allocation_after_warm_up() {
        let xs: Vec<f64> = (0..300).map(|i| (i * 37 % 640) as f64).collect();
        let ys: Vec<f64> = (0..300).map(|i| (i * 91 % 480) as f64).collect();
        let mut g = Grid::new();
        g.rebuild(&xs, &ys, 16.0);
        let caps = (g.start.capacity(), g.items.capacity(), g.cell_of.capacity());
        for _ in 0..5 {
            g.rebuild(&xs, &ys, 16.0);
        }
        assert_eq!(
            caps,
            (g.start.capacity(), g.items.capacity(), g.cell_of.capacity())
        );
    }

    proptest! {
        #[test]
        fn equals_brute_force(
            pts in prop::collection::vec((-1000.0f64..1000.0, -1000.0f64..1000.0), 0..200),
            cell in prop_oneof![0.01f64..5.0, 5.0f64..500.0],
            boxes in prop::collection::vec(
                (-1200.0f64..1200.0, -1200.0f64..1200.0, 0.0f64..600.0, 0.0f64..600.0), 1..20),
        ) {
            let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
            let mut g = Grid::new();
            g.rebuild(&xs, &ys, cell);
            prop_assert!(g.nx * g.ny <= 4 * xs.len() + 64);
            for (bx, by, w, h) in boxes {
                let b = (bx, by, bx + w, by + h);
                let v = visited(&g, b);
                let mut sorted = v.clone();
                sorted.sort_unstable();
                sorted.dedup();
                prop_assert_eq!(sorted.len(), v.len(), "duplicates");
                let exact: Vec<usize> = sorted.iter().copied()
                    .filter(|&i| xs[i] >= b.0 && xs[i] <= b.2 && ys[i] >= b.1 && ys[i] <= b.3)
                    .collect();
                prop_assert_eq!(exact, inside(&xs, &ys, b));
            }
        }
    }
}
