//! A uniform grid of cubic cells listing item ids per cell: the one spatial index behind the
//! precompute's point and kernel grids and the splat field; the warp's candidate search uses
//! its [`CellLayout`] with lists of its own (distance-sorted, built in parallel).
//!
//! # Layout ([`CellLayout`])
//! Cell `(i, j, k)` is the box `origin + [i, i+1]×[j, j+1]×[k, k+1] · cell`; there are
//! `dims[a] = ⌊(hi_a − lo_a)/cell⌋ + 1` cells along axis a, so the closed box `[lo, hi]` the
//! layout was made for is covered, a point on `hi` included. Cells are numbered x fastest:
//! `flat = (k·dims[1] + j)·dims[0] + i`. The cell edge is the one asked for, enlarged by
//! factors of [`CELL_GROWTH`] until there are at most `max_cells` cells.
//!
//! # Items ([`CellGrid`])
//! Items are `u32` ids (`0..n`, one per input). Each is listed in the cells it overlaps: a
//! point in the cell containing it, a box in every cell it overlaps (clamped to the grid), a
//! ball in every cell whose box comes strictly within its radius of its centre. The lists are
//! stored CSR: the entries of cell `c` are `items()[entries(c)]`, ids ascending, so a caller
//! may keep per-entry data in a parallel array indexed like [`CellGrid::items`].

use std::ops::{Range, RangeInclusive};

use crate::error::{Error, Result};

/// Factor by which the cell edge grows while the grid has too many cells.
pub const CELL_GROWTH: f64 = 1.25;

/// Cell edge used when the one asked for is not a positive finite number.
const FALLBACK_CELL: f64 = 1.0;

/// Squared Euclidean distance `|a − b|²`.
#[inline]
pub fn distance_squared(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|j| (a[j] - b[j]) * (a[j] - b[j])).sum()
}

/// The smallest box `(lo, hi)` containing every box of `boxes` (a point p is the box
/// `(p, p)`); `None` when there are none.
pub fn bounding_box(
    boxes: impl IntoIterator<Item = ([f64; 3], [f64; 3])>,
) -> Option<([f64; 3], [f64; 3])> {
    boxes.into_iter().fold(None, |acc, (lo, hi)| {
        let (a, b) = acc.unwrap_or((lo, hi));
        Some((
            std::array::from_fn(|d| a[d].min(lo[d])),
            std::array::from_fn(|d| b[d].max(hi[d])),
        ))
    })
}

/// Origin, cell edge and cell counts of a uniform grid (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellLayout {
    origin: [f64; 3],
    cell: f64,
    dims: [usize; 3],
}

impl CellLayout {
    /// Cells of edge at least `cell` (same unit as the coordinates) covering the closed box
    /// `[lo, hi]` from `lo`, at most `max_cells` of them (at least one cell is always made).
    /// An axis with `hi < lo` or a non-finite extent gets one cell.
    pub fn new(lo: [f64; 3], hi: [f64; 3], cell: f64, max_cells: usize) -> Self {
        let extent: [f64; 3] = std::array::from_fn(|a| {
            let e = hi[a] - lo[a];
            if e.is_finite() { e.max(0.0) } else { 0.0 }
        });
        let dims_of = |cell: f64| extent.map(|e| ((e / cell).floor() as usize).saturating_add(1));
        let count = |dims: [usize; 3]| {
            dims.iter()
                .fold(1usize, |acc, &d| acc.saturating_mul(d.max(1)))
        };
        let mut cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            FALLBACK_CELL
        };
        while count(dims_of(cell)) > max_cells.max(1) {
            cell *= CELL_GROWTH;
        }
        Self {
            origin: lo,
            cell,
            dims: dims_of(cell),
        }
    }

    /// The lower corner of cell (0, 0, 0).
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    /// The upper corner of the last cell, `origin + dims · cell`.
    pub fn upper(&self) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + self.dims[a] as f64 * self.cell)
    }

    /// Cell edge length.
    pub fn cell(&self) -> f64 {
        self.cell
    }

    /// Cells along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Total number of cells.
    pub fn cell_count(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Integer cell coordinates of x, possibly outside the grid (saturating for far or
    /// non-finite points).
    pub fn coords(&self, x: [f64; 3]) -> [isize; 3] {
        std::array::from_fn(|a| ((x[a] - self.origin[a]) / self.cell).floor() as isize)
    }

    /// Whether cell coordinates `c` lie inside the grid.
    pub fn contains(&self, c: [isize; 3]) -> bool {
        (0..3).all(|a| c[a] >= 0 && (c[a] as usize) < self.dims[a])
    }

    /// Flat index of the in-grid cell `c` (x fastest).
    pub fn flat(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    /// Flat index of the cell containing x, `None` outside the grid (or for a non-finite x).
    #[inline]
    pub fn flat_of(&self, x: [f64; 3]) -> Option<usize> {
        let mut flat = 0;
        for a in (0..3).rev() {
            // For u ≥ 0 truncation is ⌊u⌋, and `u < dims` is `⌊u⌋ < dims`: no libm call.
            let u = (x[a] - self.origin[a]) / self.cell;
            if !(u >= 0.0 && u < self.dims[a] as f64) {
                return None;
            }
            flat = flat * self.dims[a] + u as usize;
        }
        Some(flat)
    }

    /// Per axis, the in-grid cells overlapping the closed box `[lo, hi]`; `None` when the box
    /// misses the grid.
    pub fn overlapping(&self, lo: [f64; 3], hi: [f64; 3]) -> Option<[RangeInclusive<usize>; 3]> {
        let (a, b) = (self.coords(lo), self.coords(hi));
        if (0..3).any(|d| b[d] < 0 || a[d] >= self.dims[d] as isize || a[d] > b[d]) {
            return None;
        }
        let clamp = |v: isize, d: usize| v.clamp(0, self.dims[d] as isize - 1) as usize;
        Some(std::array::from_fn(|d| clamp(a[d], d)..=clamp(b[d], d)))
    }

    /// Number of in-grid cells overlapping the closed box `[lo, hi]`.
    pub fn overlap_count(&self, lo: [f64; 3], hi: [f64; 3]) -> usize {
        self.overlapping(lo, hi)
            .map_or(0, |r| r.iter().map(|r| r.end() - r.start() + 1).product())
    }

    /// Squared distance from x to the box of in-grid cell `c` (0 inside it).
    pub fn distance_squared_to_cell(&self, x: [f64; 3], c: [usize; 3]) -> f64 {
        (0..3)
            .map(|a| {
                let lo = self.origin[a] + c[a] as f64 * self.cell;
                let gap = (lo - x[a]).max(x[a] - lo - self.cell).max(0.0);
                gap * gap
            })
            .sum()
    }

    /// Calls `f(coords, flat)` for every cell in the per-axis ranges `r`, x fastest.
    fn for_each_cell(&self, r: &[RangeInclusive<usize>; 3], mut f: impl FnMut([usize; 3], usize)) {
        for k in r[2].clone() {
            for j in r[1].clone() {
                for i in r[0].clone() {
                    let c = [i, j, k];
                    f(c, self.flat(c));
                }
            }
        }
    }
}

/// Item ids listed per cell of a [`CellLayout`], CSR (see the module documentation).
#[derive(Clone, Debug)]
pub struct CellGrid {
    layout: CellLayout,
    /// Entries of cell c: `items[start[c]..start[c + 1]]`. `[cells + 1]`.
    start: Vec<u32>,
    /// Item ids, cell by cell, ascending within a cell. `[entries]`.
    items: Vec<u32>,
}

impl CellGrid {
    /// Lists point k in the cell containing it (a point is a zero-size box; one outside the
    /// layout is not listed). Panics with more than `u32::MAX` points, whose ids would not fit.
    pub fn from_points(layout: CellLayout, points: &[[f64; 3]]) -> Self {
        assert!(
            u32::try_from(points.len()).is_ok(),
            "cell grid: {} points exceed u32 ids",
            points.len()
        );
        Self::from_boxes(layout, points.len(), |k| Some((points[k], points[k])))
            .expect("one entry per point fits in u32")
    }

    /// Lists item k in every in-grid cell overlapping the closed, finite box
    /// `box_of(k) = Some((lo, hi))`; an item whose box is `None` is not listed. Fails when the
    /// item-cell entries do not fit in `u32`.
    pub fn from_boxes(
        layout: CellLayout,
        n: usize,
        box_of: impl Fn(usize) -> Option<([f64; 3], [f64; 3])>,
    ) -> Result<Self> {
        Self::build(layout, n, &Boxes(box_of))
    }

    /// Lists item k in every cell whose box comes strictly within `radius[k]` of
    /// `centre[k]` (distance² < radius²). Fails when the entries do not fit in `u32`.
    pub fn from_balls(layout: CellLayout, centre: &[[f64; 3]], radius: &[f64]) -> Result<Self> {
        if centre.len() != radius.len() {
            return Err(Error::Other(format!(
                "cell grid: {} ball centres but {} radii",
                centre.len(),
                radius.len()
            )));
        }
        Self::build(layout, centre.len(), &Balls { centre, radius })
    }

    /// Counting pass, prefix sum, filling pass over the cells `cover` lists each item in.
    fn build(layout: CellLayout, n: usize, cover: &impl Cover) -> Result<Self> {
        let cells = layout.cell_count();
        let mut count = vec![0u64; cells + 1];
        for k in 0..n {
            cover.cells(&layout, k, |c| count[c + 1] += 1);
        }
        for c in 0..cells {
            count[c + 1] += count[c];
        }
        let total = count[cells];
        if total > u32::MAX as u64 || n > u32::MAX as usize {
            return Err(Error::Other(format!(
                "cell grid: {n} items with {total} item-cell entries exceed u32 ids"
            )));
        }
        let start: Vec<u32> = count.iter().map(|&c| c as u32).collect();
        let mut next = start.clone();
        let mut items = vec![0u32; total as usize];
        for k in 0..n {
            cover.cells(&layout, k, |c| {
                items[next[c] as usize] = k as u32;
                next[c] += 1;
            });
        }
        Ok(Self {
            layout,
            start,
            items,
        })
    }

    /// The grid's layout.
    pub fn layout(&self) -> &CellLayout {
        &self.layout
    }

    /// Every entry, cell by cell (index a parallel per-entry array with [`CellGrid::entries`]).
    pub fn items(&self) -> &[u32] {
        &self.items
    }

    /// Entry range of cell `flat` in [`CellGrid::items`].
    #[inline]
    pub fn entries(&self, flat: usize) -> Range<usize> {
        self.start[flat] as usize..self.start[flat + 1] as usize
    }

    /// The items listed in cell `flat`, ascending.
    #[inline]
    pub fn cell_items(&self, flat: usize) -> &[u32] {
        &self.items[self.entries(flat)]
    }

    /// The items listed in the cell containing x, ascending; empty outside the grid.
    #[inline]
    pub fn items_at(&self, x: [f64; 3]) -> &[u32] {
        self.layout.flat_of(x).map_or(&[], |c| self.cell_items(c))
    }

    /// Calls `f(id)` for the items of every cell overlapping the closed box `[lo, hi]`, cell
    /// by cell (x fastest), ascending within a cell; an item listed in several of these cells
    /// is visited once per cell.
    pub fn for_each_in_box(&self, lo: [f64; 3], hi: [f64; 3], mut f: impl FnMut(u32)) {
        if let Some(r) = self.layout.overlapping(lo, hi) {
            self.layout.for_each_cell(&r, |_, c| {
                self.cell_items(c).iter().for_each(|&k| f(k));
            });
        }
    }

    /// Calls `f(id)` for the items of the in-grid cells at Chebyshev distance exactly `s` from
    /// the cell coordinates `home` (which may lie outside the grid).
    pub fn for_each_in_shell(&self, home: [isize; 3], s: usize, mut f: impl FnMut(u32)) {
        let s = s as isize;
        for dk in -s..=s {
            for dj in -s..=s {
                let edge = dk.abs() == s || dj.abs() == s;
                let step = if edge || s == 0 { 1 } else { 2 * s as usize };
                for di in (-s..=s).step_by(step) {
                    let c = [home[0] + di, home[1] + dj, home[2] + dk];
                    if self.layout.contains(c) {
                        let flat = self.layout.flat(c.map(|v| v as usize));
                        self.cell_items(flat).iter().for_each(|&k| f(k));
                    }
                }
            }
        }
    }

    /// The largest Chebyshev distance from `home` to a cell of the grid: shells beyond it
    /// are empty.
    pub fn shell_reach(&self, home: [isize; 3]) -> usize {
        (0..3)
            .map(|a| {
                let last = self.layout.dims[a] as isize - 1;
                home[a].abs().max((home[a] - last).abs()) as usize
            })
            .max()
            .unwrap_or(0)
    }
}

/// Which cells list an item: `cells(layout, k, visit)` calls `visit(flat)` once per cell of
/// item k.
trait Cover {
    fn cells(&self, layout: &CellLayout, k: usize, visit: impl FnMut(usize));
}

/// Items as closed boxes (`None`: not listed).
struct Boxes<F>(F);

impl<F: Fn(usize) -> Option<([f64; 3], [f64; 3])>> Cover for Boxes<F> {
    fn cells(&self, layout: &CellLayout, k: usize, mut visit: impl FnMut(usize)) {
        if let Some((lo, hi)) = (self.0)(k)
            && let Some(r) = layout.overlapping(lo, hi)
        {
            layout.for_each_cell(&r, |_, c| visit(c));
        }
    }
}

/// Items as open balls.
struct Balls<'a> {
    centre: &'a [[f64; 3]],
    radius: &'a [f64],
}

impl Cover for Balls<'_> {
    fn cells(&self, layout: &CellLayout, k: usize, mut visit: impl FnMut(usize)) {
        let (p, r) = (self.centre[k], self.radius[k]);
        if let Some(range) = layout.overlapping(p.map(|v| v - r), p.map(|v| v + r)) {
            layout.for_each_cell(&range, |c, flat| {
                if layout.distance_squared_to_cell(p, c) < r * r {
                    visit(flat);
                }
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::rng::SplitMix64;

    fn random_points(rng: &mut SplitMix64, n: usize, scale: [f64; 3]) -> Vec<[f64; 3]> {
        (0..n)
            .map(|_| std::array::from_fn(|a| scale[a] * rng.uniform()))
            .collect()
    }

    fn bounds(points: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
        bounding_box(points.iter().map(|&p| (p, p))).unwrap()
    }

    #[test]
    fn layout_covers_its_box_and_respects_the_cell_cap() {
        let l = CellLayout::new([0.0; 3], [1.0, 0.5, 0.0], 0.25, 1000);
        assert_eq!(l.dims(), [5, 3, 1]);
        assert_eq!(l.flat_of([1.0, 0.5, 0.0]), Some(l.flat([4, 2, 0])));
        assert_eq!(l.flat_of([-1e-12, 0.0, 0.0]), None);
        assert_eq!(l.flat_of([f64::NAN, 0.0, 0.0]), None);
        let capped = CellLayout::new([0.0; 3], [1.0; 3], 1e-3, 64);
        assert!(capped.cell_count() <= 64, "{capped:?}");
        assert!(CellLayout::new([0.0; 3], [1.0; 3], 1e-3, 0).cell_count() == 1);
        assert_eq!(CellLayout::new([0.0; 3], [1.0; 3], 0.0, 8).cell(), 1.0);
        let unbounded = CellLayout::new([0.0; 3], [f64::INFINITY, 1.0, 1.0], 0.5, 100);
        assert_eq!(unbounded.dims(), [1, 3, 3]);
    }

    #[test]
    fn ball_queries_over_points_equal_brute_force() {
        let mut rng = SplitMix64::new(17);
        let points = random_points(&mut rng, 800, [2.0, 1.0, 0.5]);
        let (lo, hi) = bounds(&points);
        for (cell, cap) in [(0.1, 1 << 20), (0.03, 500), (5.0, 8)] {
            let grid = CellGrid::from_points(CellLayout::new(lo, hi, cell, cap), &points);
            assert_eq!(grid.items().len(), points.len());
            for _ in 0..100 {
                let x = [
                    3.0 * rng.uniform() - 0.5,
                    1.6 * rng.uniform() - 0.3,
                    rng.uniform(),
                ];
                let r = 0.3 * rng.uniform();
                let mut got = Vec::new();
                grid.for_each_in_box(x.map(|v| v - r), x.map(|v| v + r), |k| {
                    if distance_squared(points[k as usize], x) <= r * r {
                        got.push(k);
                    }
                });
                got.sort_unstable();
                let want: Vec<u32> = (0..points.len() as u32)
                    .filter(|&k| distance_squared(points[k as usize], x) <= r * r)
                    .collect();
                assert_eq!(got, want, "ball {x:?} r {r} cell {cell}");
            }
        }
    }

    #[test]
    fn shells_visit_every_point_once_in_order_of_chebyshev_distance() {
        let mut rng = SplitMix64::new(5);
        let points = random_points(&mut rng, 300, [1.0, 1.0, 1.0]);
        let (lo, hi) = bounds(&points);
        let grid = CellGrid::from_points(CellLayout::new(lo, hi, 0.15, 1 << 20), &points);
        let l = *grid.layout();
        for home in [[0, 0, 0], [3, 2, 5], [-4, 9, 1]] {
            let mut seen = vec![0usize; points.len()];
            for s in 0..=grid.shell_reach(home) {
                grid.for_each_in_shell(home, s, |k| {
                    let c = l.coords(points[k as usize]);
                    let dist = (0..3).map(|a| (c[a] - home[a]).unsigned_abs()).max();
                    assert_eq!(dist, Some(s), "point {k} in shell {s} of {home:?}");
                    seen[k as usize] += 1;
                });
            }
            assert!(seen.iter().all(|&n| n == 1), "{home:?}");
        }
    }

    #[test]
    fn box_and_ball_items_are_found_from_every_covered_point() {
        let mut rng = SplitMix64::new(23);
        let centre = random_points(&mut rng, 200, [1.0, 1.0, 1.0]);
        let radius: Vec<f64> = (0..200).map(|_| 0.02 + 0.15 * rng.uniform()).collect();
        let lo = [-0.2; 3];
        let hi = [1.2; 3];
        let layout = CellLayout::new(lo, hi, 0.07, 1 << 20);
        let boxes = CellGrid::from_boxes(layout, centre.len(), |k| {
            (k % 5 != 0).then(|| {
                (
                    centre[k].map(|v| v - radius[k]),
                    centre[k].map(|v| v + radius[k]),
                )
            })
        })
        .unwrap();
        let balls = CellGrid::from_balls(layout, &centre, &radius).unwrap();
        assert!(balls.items().len() < boxes.items().len() * 5 / 4);
        for _ in 0..2000 {
            let x = random_points(&mut rng, 1, [1.4; 3])[0].map(|v| v - 0.2);
            let inside = |k: usize| distance_squared(centre[k], x) < radius[k] * radius[k];
            let want: Vec<u32> = (0..centre.len())
                .filter(|&k| inside(k))
                .map(|k| k as u32)
                .collect();
            let from_balls: Vec<u32> = balls
                .items_at(x)
                .iter()
                .copied()
                .filter(|&k| inside(k as usize))
                .collect();
            assert_eq!(from_balls, want, "at {x:?}");
            let from_boxes: Vec<u32> = boxes
                .items_at(x)
                .iter()
                .copied()
                .filter(|&k| inside(k as usize))
                .collect();
            let want_boxes: Vec<u32> = want.iter().copied().filter(|k| k % 5 != 0).collect();
            assert_eq!(from_boxes, want_boxes, "at {x:?}");
        }
        assert!(CellGrid::from_balls(layout, &centre, &radius[1..]).is_err());
    }
}
