//! A fixed point set in a uniform cell grid ([`pienerf_runtime::math::cell_grid`]): ball
//! queries and k-nearest search, as kernel placement and the connected supports need them.

use pienerf_runtime::math::cell_grid::{CellGrid, CellLayout, bounding_box, distance_squared};

/// The grid has at most this many cells per point (bounds memory for sparse sets).
pub const CELLS_PER_POINT: usize = 8;

/// Points (metres) listed in the cells of a uniform grid over their bounding box.
pub struct PointGrid {
    grid: CellGrid,
    points: Vec<[f64; 3]>,
}

impl PointGrid {
    /// Grid with cell edge at least `cell` (enlarged so there are at most
    /// [`CELLS_PER_POINT`] cells per point). Points must be finite.
    pub fn new(points: &[[f64; 3]], cell: f64) -> Self {
        let (lo, hi) = bounding_box(points.iter().map(|&p| (p, p))).unwrap_or_default();
        let layout = CellLayout::new(lo, hi, cell, CELLS_PER_POINT * points.len());
        Self {
            grid: CellGrid::from_points(layout, points),
            points: points.to_vec(),
        }
    }

    /// Calls `f(index, distance²)` for every point within distance r of x (inclusive), cell
    /// by cell (x fastest) and ascending within a cell.
    pub fn for_each_within(&self, x: [f64; 3], r: f64, mut f: impl FnMut(usize, f64)) {
        let lo = x.map(|v| v - r);
        let hi = x.map(|v| v + r);
        self.grid.for_each_in_box(lo, hi, |p| {
            let d2 = distance_squared(self.points[p as usize], x);
            if d2 <= r * r {
                f(p as usize, d2);
            }
        });
    }

    /// Whether any point lies within distance r of x (inclusive).
    pub(crate) fn any_within(&self, x: [f64; 3], r: f64) -> bool {
        let mut found = false;
        self.for_each_within(x, r, |_, _| found = true);
        found
    }

    /// The k nearest points to x as (distance², index), ascending (ties by index), in `out`:
    /// Chebyshev shells of cells around x's cell, until the k-th distance is below the
    /// nearest a further shell can hold.
    pub(crate) fn k_nearest(&self, x: [f64; 3], k: usize, out: &mut Vec<(f64, u32)>) {
        out.clear();
        let k = k.min(self.points.len());
        let home = self.grid.layout().coords(x);
        let cell = self.grid.layout().cell();
        for s in 0..=self.grid.shell_reach(home) {
            self.grid.for_each_in_shell(home, s, |p| {
                let key = (distance_squared(self.points[p as usize], x), p);
                if out.len() < k || key < out[k - 1] {
                    let at = out.partition_point(|e| *e < key);
                    out.insert(at, key);
                    out.truncate(k);
                }
            });
            let bound = s as f64 * cell;
            if out.len() == k && out[k - 1].0 <= bound * bound {
                return;
            }
        }
    }
}

/// Point sets for tests: regular grids of cell centres inside boxes.
#[cfg(test)]
pub(crate) mod test_shapes {
    /// Centres `(i + ½)·h` of the lattice cells of edge h whose centre lies inside at least one
    /// of the boxes `(min, max)`, each with volume h³.
    pub(crate) fn grid_in_boxes(
        boxes: &[([f64; 3], [f64; 3])],
        h: f64,
    ) -> (Vec<[f64; 3]>, Vec<f64>) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for (a, b) in boxes {
            for d in 0..3 {
                lo[d] = lo[d].min(a[d]);
                hi[d] = hi[d].max(b[d]);
            }
        }
        let range = |d: usize| (lo[d] / h).floor() as i64..(hi[d] / h).ceil() as i64;
        let mut points = Vec::new();
        for k in range(2) {
            for j in range(1) {
                for i in range(0) {
                    let c = [i, j, k].map(|v| (v as f64 + 0.5) * h);
                    if boxes
                        .iter()
                        .any(|(a, b)| (0..3).all(|d| c[d] > a[d] && c[d] < b[d]))
                    {
                        points.push(c);
                    }
                }
            }
        }
        let volumes = vec![h * h * h; points.len()];
        (points, volumes)
    }
}

#[cfg(test)]
mod tests {
    use super::test_shapes::grid_in_boxes;
    use super::*;
    use pienerf_runtime::math::rng::SplitMix64;

    fn brute_nearest(points: &[[f64; 3]], x: [f64; 3], k: usize) -> Vec<(f64, u32)> {
        let mut want: Vec<(f64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| (distance_squared(p, x), i as u32))
            .collect();
        want.sort_by(|a, b| a.partial_cmp(b).unwrap());
        want.truncate(k);
        want
    }

    #[test]
    fn k_nearest_matches_brute_force() {
        let (points, _) = grid_in_boxes(
            &[
                ([0.0; 3], [0.5, 0.3, 0.2]),
                ([0.4, 0.0, 0.0], [0.9, 0.05, 0.05]),
            ],
            0.05,
        );
        let grid = PointGrid::new(&points, 0.07);
        let mut got = Vec::new();
        for x in [[0.1, 0.1, 0.1], [0.85, 0.02, 0.3], [-1.0, 2.0, 0.0]] {
            grid.k_nearest(x, 5, &mut got);
            assert_eq!(got, brute_nearest(&points, x, 5), "at {x:?}");
        }
    }

    #[test]
    fn random_ball_and_nearest_queries_match_brute_force() {
        let mut rng = SplitMix64::new(31);
        let points: Vec<[f64; 3]> = (0..500)
            .map(|_| [rng.uniform(), 0.5 * rng.uniform(), 0.1 * rng.uniform()])
            .collect();
        for cell in [0.02, 0.1, 1.0] {
            let grid = PointGrid::new(&points, cell);
            let mut got = Vec::new();
            for _ in 0..100 {
                let x = [
                    1.4 * rng.uniform() - 0.2,
                    rng.uniform() - 0.25,
                    rng.uniform(),
                ];
                let r = 0.25 * rng.uniform();
                let mut within = Vec::new();
                grid.for_each_within(x, r, |p, d2| {
                    assert_eq!(d2, distance_squared(points[p], x));
                    within.push(p);
                });
                within.sort_unstable();
                let want: Vec<usize> = (0..points.len())
                    .filter(|&p| distance_squared(points[p], x) <= r * r)
                    .collect();
                assert_eq!(within, want, "ball {x:?} r {r}, cell {cell}");
                assert_eq!(grid.any_within(x, r), !want.is_empty());
                grid.k_nearest(x, 7, &mut got);
                assert_eq!(got, brute_nearest(&points, x, 7), "at {x:?}, cell {cell}");
            }
        }
    }
}
