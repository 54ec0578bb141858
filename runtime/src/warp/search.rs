//! The warp's candidate search: per cell of a uniform grid over the deformed IPs, a short
//! list of the IPs that can be among a sample's nearest, rebuilt per frame; the selection of
//! the nearest IPs that explain a sample; and the coarse occupancy of the grid that lets a
//! ray skip empty space.
//!
//! # Sorted cell lists with early exit
//! A query at p needs the (up to) k IPs nearest to p among those with `|p − x_j| < r_j`, ties
//! going to the lower IP index: the k smallest `(d², j)` pairs, whatever order they are met
//! in. Cell c lists every IP whose ball reaches the cell (as [`CellGrid::from_balls`] lists
//! them), sorted by `b_j = max(|x_j − centre_c| − e − m, 0)²`, a lower bound on `|p − x_j|²`
//! for every p in the cell (e the cell's half-diagonal, m a margin of [`BOUND_MARGIN`] cell
//! edges, far above the f32 rounding of the scan). Once k IPs are found the scan stops at the
//! first `b_j` above the k-th squared distance: every later IP is farther. The result is
//! exactly that of a scan of the whole list, and a query reads about half of it (13.6 of 30.4
//! entries in the `warp_throughput` study with cells of R/2).
//!
//! # Occupancy and empty runs
//! Blocks of [`BLOCK_CELLS`]³ cells, aligned with the grid: a block is empty when every cell
//! in it has an empty list, so every sample in it is empty (no IP explains it). An empty run
//! ([`SpatialHash::empty_run`]) crosses empty blocks and empty cells whole and, in a cell with
//! candidates, runs to the first entry of the ray into one of the listed balls: a sample
//! outside every ball of its cell's list is outside every ball, so none of its IPs is
//! selected and the warp leaves it unexplained.
//!
//! [`CellGrid::from_balls`]: crate::math::cell_grid::CellGrid::from_balls

use rayon::prelude::*;

use super::deformer::DeformedIp;
use super::local_map::WarpIp;
use super::{MAX_HASH_CELLS, MAX_NEIGHBOURS};
use crate::error::{Error, Result};
use crate::math::cell_grid::{CellLayout, bounding_box};

/// Cells per search radius along each axis: smaller cells give shorter lists but list each IP
/// in more cells (≈ (2n + 1)³ at most), which the per-frame build pays.
const CELLS_PER_RADIUS: f64 = 1.5;
/// Cells per occupancy block along each axis.
pub(super) const BLOCK_CELLS: usize = 4;
/// Margin of the distance bounds, in cell edges (see the module documentation).
const BOUND_MARGIN: f64 = 1e-4;
/// Most steps of one empty-run walk (blocks or cells crossed).
const MAX_RUN_STEPS: usize = 64;
/// Grid z-layers per parallel build task.
const LAYERS_PER_TASK: usize = 2;

/// One entry of a cell's candidate list: an IP's deformed position and radius (copied, so
/// that a query streams one contiguous list), its index into the IP array and its distance
/// bound in this cell.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C)]
struct Candidate {
    position: [f32; 3],
    index: u32,
    /// The IP's own squared search radius `r_k²`.
    radius2: f32,
    /// Lower bound on the squared distance from any point of the cell to the IP.
    bound: f32,
}

/// The per-frame search structure (see the module documentation).
#[derive(Clone, Debug)]
pub(super) struct SpatialHash {
    pub(super) layout: CellLayout,
    /// Candidates of cell c: `candidates[start[c]..start[c + 1]]`. `[cells + 1]`.
    start: Vec<u32>,
    candidates: Vec<Candidate>,
    /// Block counts along x, y, z (`⌈dims / BLOCK_CELLS⌉`).
    block_dims: [usize; 3],
    /// `[bz][by][bx]`: whether any cell of the block has candidates.
    occupied: Vec<bool>,
    /// Wall-clock seconds of the occupancy pass.
    pub(super) occupancy_seconds: f64,
    /// Per-IP deformed-space radii `r_k`, scene units.
    pub(super) radius: Vec<f64>,
    pub(super) ips: Vec<WarpIp>,
}

/// The cells (per axis, inclusive) that IP k's ball may reach.
type CellBox = [[usize; 2]; 3];

impl SpatialHash {
    /// `radius[k]` is IP k's deformed-space radius; the cells are sized by the largest
    /// ([`CELLS_PER_RADIUS`] per radius, at most [`MAX_HASH_CELLS`]) over the IPs' box grown
    /// by it.
    pub(super) fn build(ips: &[DeformedIp], radii: Vec<f64>) -> Result<Self> {
        let radius = radii.iter().copied().fold(f64::MIN_POSITIVE, f64::max);
        let centres: Vec<[f64; 3]> = ips.iter().map(|ip| ip.position.map(f64::from)).collect();
        let balls = centres
            .iter()
            .map(|p| (p.map(|v| v - radius), p.map(|v| v + radius)));
        let (lo, hi) = bounding_box(balls).unwrap_or_default();
        let layout = CellLayout::new(lo, hi, radius / CELLS_PER_RADIUS, MAX_HASH_CELLS);
        let boxes: Vec<Option<CellBox>> = centres
            .iter()
            .zip(&radii)
            .map(|(p, &r)| {
                let range = layout.overlapping(p.map(|v| v - r), p.map(|v| v + r))?;
                Some(range.map(|r| [*r.start(), *r.end()]))
            })
            .collect();
        let builder = ListBuilder {
            layout: &layout,
            centres: &centres,
            radii: &radii,
            boxes: &boxes,
        };
        let [nx, ny, nz] = layout.dims();
        let tasks: Vec<std::ops::Range<usize>> = (0..nz.div_ceil(LAYERS_PER_TASK))
            .map(|t| t * LAYERS_PER_TASK..((t + 1) * LAYERS_PER_TASK).min(nz))
            .collect();
        // Counting pass, then one prefix sum over every cell.
        let counts: Vec<Vec<u32>> = tasks.par_iter().map(|zs| builder.count(zs)).collect();
        let mut start = Vec::with_capacity(nx * ny * nz + 1);
        let mut total = 0u64;
        start.push(0u32);
        for &c in counts.iter().flatten() {
            total += c as u64;
            start.push(total.min(u32::MAX as u64) as u32);
        }
        if total > u32::MAX as u64 || ips.len() > u32::MAX as usize {
            return Err(Error::Other(format!(
                "warp: {} IPs with {total} candidate entries exceed u32 ids",
                ips.len()
            )));
        }
        // Filling pass: each task writes its own slice of the one array.
        let mut candidates = vec![Candidate::default(); total as usize];
        let mut slices = Vec::with_capacity(tasks.len());
        let mut rest = candidates.as_mut_slice();
        for zs in &tasks {
            let len = (start[zs.end * nx * ny] - start[zs.start * nx * ny]) as usize;
            let (head, tail) = rest.split_at_mut(len);
            slices.push(head);
            rest = tail;
        }
        tasks
            .par_iter()
            .zip(slices)
            .for_each(|(zs, out)| builder.fill(zs, &start[zs.start * nx * ny..], out));
        let clock = std::time::Instant::now();
        let (block_dims, occupied) = occupancy(&layout, &start);
        let occupancy_seconds = clock.elapsed().as_secs_f64();
        Ok(SpatialHash {
            layout,
            start,
            candidates,
            block_dims,
            occupied,
            occupancy_seconds,
            radius: radii,
            ips: ips.par_iter().map(WarpIp::new).collect(),
        })
    }

    /// The candidate list of cell `flat`.
    #[inline]
    fn list(&self, flat: usize) -> &[Candidate] {
        &self.candidates[self.start[flat] as usize..self.start[flat + 1] as usize]
    }

    /// How many list entries a query at `p` for `k` IPs reads, and the length of the list
    /// (0 and 0 outside the grid).
    pub(super) fn candidate_count(&self, p: [f64; 3], k: usize) -> (usize, usize) {
        let mut out = [(0, 0.0); MAX_NEIGHBOURS];
        let read = self.scan(p, k, &mut out).1;
        (
            read,
            self.layout.flat_of(p).map_or(0, |c| self.list(c).len()),
        )
    }

    /// The (up to) `k` IPs nearest to `p` strictly within their own radius, nearest first, as
    /// (index into `ips`, squared distance); returns how many were found.
    #[inline]
    pub(super) fn nearest(&self, p: [f64; 3], k: usize, out: &mut [(u32, f64); 3]) -> usize {
        self.scan(p, k, out).0
    }

    /// [`Self::nearest`], also returning how many list entries were read.
    #[inline]
    fn scan(&self, p: [f64; 3], k: usize, out: &mut [(u32, f64); 3]) -> (usize, usize) {
        let Some(c) = self.layout.flat_of(p) else {
            return (0, 0);
        };
        let list = self.list(c);
        // Select in f32 (the candidates' precision), then report exact f64 distances.
        let mut found = 0;
        let mut best = [(0u32, 0.0f32); MAX_NEIGHBOURS];
        // The selected IPs' deformed positions, from their list entries (already in cache;
        // the IPs' own f32 values).
        let mut at = [[0.0f32; 3]; MAX_NEIGHBOURS];
        let (mut worst, mut worst_index) = (f32::INFINITY, u32::MAX);
        let pf = p.map(|v| v as f32);
        let mut read = list.len();
        for (n, cand) in list.iter().enumerate() {
            if cand.bound > worst {
                read = n;
                break;
            }
            let q = cand.position;
            let (dx, dy, dz) = (pf[0] - q[0], pf[1] - q[1], pf[2] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            let better = d2 < worst || (d2 == worst && cand.index < worst_index);
            if better && d2 < cand.radius2 {
                insert_sorted(&mut best, &mut at, &mut found, k, (cand.index, d2), q);
                if found == k {
                    (worst_index, worst) = best[k - 1];
                }
            }
        }
        for ((o, &(i, _)), q) in out.iter_mut().zip(&best[..found]).zip(at) {
            *o = (i, (0..3).map(|a| (p[a] - q[a] as f64).powi(2)).sum());
        }
        (found, read)
    }

    /// A distance s ≥ 0 along the unit direction `d` from `p` such that no IP explains any
    /// point `p + u·d`, `0 ≤ u < s` (0 when p is outside the grid; infinite when the run
    /// leaves the grid). The walk crosses empty occupancy blocks and cells with empty lists
    /// whole, and in a cell with candidates goes on to where the ray first enters one of
    /// their balls ([`ray_entry`]) or leaves the cell; at most [`MAX_RUN_STEPS`] steps.
    pub(super) fn empty_run(&self, p: [f64; 3], d: [f64; 3]) -> f64 {
        let cell = self.layout.cell();
        let margin = 1e-6 * cell;
        let block_edge = BLOCK_CELLS as f64 * cell;
        // Reciprocals once per walk, not divisions per step (an axis with d = 0 is never
        // used). They move a cell coordinate or an exit distance by an ulp or so, far below
        // the steps' margin past each face.
        let inv_cell = 1.0 / cell;
        let inv_d = d.map(|v| 1.0 / v);
        let (mut s, mut safe) = (0.0, 0.0);
        for _ in 0..MAX_RUN_STEPS {
            let y: [f64; 3] = std::array::from_fn(|a| p[a] + s * d[a]);
            let Some(c) = self.cell_of(y, inv_cell) else {
                // Outside the (convex) grid: beyond the start nothing is explained.
                return if s == 0.0 { 0.0 } else { f64::INFINITY };
            };
            let b = c.map(|v| v / BLOCK_CELLS);
            let (lo, edge, entry) =
                if !self.occupied[(b[2] * self.block_dims[1] + b[1]) * self.block_dims[0] + b[0]] {
                    (b.map(|v| v * BLOCK_CELLS), block_edge, f64::INFINITY)
                } else {
                    let list = self.list(self.layout.flat(c));
                    (c, cell, ray_entry(y, d, list, BOUND_MARGIN * cell))
                };
            if entry <= 0.0 {
                return safe;
            }
            let exit = self.exit_distance(y, d, inv_d, lo, edge);
            if entry < exit {
                // The ray enters a ball inside this cell: every point before is outside all.
                return (s + entry).max(safe);
            }
            safe = (s + exit - margin).max(safe);
            s += exit + margin;
        }
        safe
    }

    /// Distance from `y` along `d` (`inv_d` its reciprocals) to the far faces of the box of
    /// edge `edge` whose lowest cell is `lo` (cell coordinates), ≥ 0.
    #[inline]
    fn exit_distance(
        &self,
        y: [f64; 3],
        d: [f64; 3],
        inv_d: [f64; 3],
        lo: [usize; 3],
        edge: f64,
    ) -> f64 {
        let (origin, cell) = (self.layout.origin(), self.layout.cell());
        (0..3)
            .filter(|&a| d[a] != 0.0)
            .map(|a| {
                let low = origin[a] + lo[a] as f64 * cell;
                let face = if d[a] > 0.0 { low + edge } else { low };
                (face - y[a]) * inv_d[a]
            })
            .fold(f64::INFINITY, f64::min)
            .max(0.0)
    }

    /// Cell coordinates of p (as [`CellLayout::flat_of`] finds its cell, but multiplying by
    /// `inv_cell`, the reciprocal cell edge: a point within an ulp or so of a face may get the
    /// cell across it), `None` outside.
    #[inline]
    fn cell_of(&self, p: [f64; 3], inv_cell: f64) -> Option<[usize; 3]> {
        let (origin, dims) = (self.layout.origin(), self.layout.dims());
        let mut c = [0; 3];
        for a in 0..3 {
            let u = (p[a] - origin[a]) * inv_cell;
            if !(u >= 0.0 && u < dims[a] as f64) {
                return None;
            }
            c[a] = u as usize;
        }
        Some(c)
    }
}

/// Builds the sorted lists of a range of grid z-layers.
struct ListBuilder<'a> {
    layout: &'a CellLayout,
    centres: &'a [[f64; 3]],
    radii: &'a [f64],
    boxes: &'a [Option<CellBox>],
}

impl ListBuilder<'_> {
    /// Calls `visit(local cell, [x, y, z], k)` for every cell of layers `zs` that IP k's ball
    /// reaches (strictly: distance² from the centre to the cell's box below r²), IPs
    /// ascending; `[x, y, z]` are the cell's global coordinates.
    fn cover(&self, zs: &std::ops::Range<usize>, mut visit: impl FnMut(usize, [usize; 3], u32)) {
        let [nx, ny, _] = self.layout.dims();
        let (origin, size) = (self.layout.origin(), self.layout.cell());
        let gap2 = |a: usize, p: f64, i: usize| {
            let lo = origin[a] + i as f64 * size;
            let gap = (lo - p).max(p - lo - size).max(0.0);
            gap * gap
        };
        for (k, b) in self.boxes.iter().enumerate() {
            let Some(b) = b else { continue };
            let (z0, z1) = (b[2][0].max(zs.start), b[2][1].min(zs.end - 1));
            if z0 > z1 {
                continue;
            }
            let r2 = self.radii[k] * self.radii[k];
            let p = self.centres[k];
            for z in z0..=z1 {
                let gz = gap2(2, p[2], z);
                for y in b[1][0]..=b[1][1] {
                    let gyz = gap2(1, p[1], y) + gz;
                    if gyz >= r2 {
                        continue;
                    }
                    let row = ((z - zs.start) * ny + y) * nx;
                    for x in b[0][0]..=b[0][1] {
                        if gap2(0, p[0], x) + gyz < r2 {
                            visit(row + x, [x, y, z], k as u32);
                        }
                    }
                }
            }
        }
    }

    /// List lengths of the cells of layers `zs` (x fastest).
    fn count(&self, zs: &std::ops::Range<usize>) -> Vec<u32> {
        let [nx, ny, _] = self.layout.dims();
        let mut count = vec![0u32; nx * ny * zs.len()];
        self.cover(zs, |c, _, _| count[c] += 1);
        count
    }

    /// Fills the lists of layers `zs` into `out`, given `start` from their first cell on
    /// (global offsets), and sorts each by its bound.
    fn fill(&self, zs: &std::ops::Range<usize>, start: &[u32], out: &mut [Candidate]) {
        let [nx, ny, _] = self.layout.dims();
        let base = start[0];
        let mut next: Vec<u32> = start[..nx * ny * zs.len()]
            .iter()
            .map(|&s| s - base)
            .collect();
        self.cover(zs, |c, cell, k| {
            out[next[c] as usize] = self.candidate(cell, k);
            next[c] += 1;
        });
        for c in 0..nx * ny * zs.len() {
            let list = &mut out[(start[c] - base) as usize..(start[c + 1] - base) as usize];
            // Bounds are ≥ 0, so their bit patterns order as the values do.
            list.sort_unstable_by_key(|a| a.bound.to_bits());
        }
    }

    /// IP k's entry in cell `cell`'s list.
    fn candidate(&self, cell: [usize; 3], k: u32) -> Candidate {
        let size = self.layout.cell();
        let origin = self.layout.origin();
        let p = self.centres[k as usize];
        let centre: [f64; 3] = std::array::from_fn(|a| origin[a] + (cell[a] as f64 + 0.5) * size);
        let dc = (0..3)
            .map(|a| (p[a] - centre[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        let gap = (dc - 0.5 * 3f64.sqrt() * size - BOUND_MARGIN * size).max(0.0);
        let r = self.radii[k as usize];
        Candidate {
            position: p.map(|v| v as f32),
            index: k,
            radius2: (r * r) as f32,
            bound: (gap * gap) as f32,
        }
    }
}

/// Block counts and per-block occupancy of the lists `start` (CSR over `layout`'s cells).
fn occupancy(layout: &CellLayout, start: &[u32]) -> ([usize; 3], Vec<bool>) {
    let dims = layout.dims();
    let block_dims = dims.map(|n| n.div_ceil(BLOCK_CELLS));
    let mut occupied = vec![false; block_dims.iter().product()];
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            let row = (z * dims[1] + y) * dims[0];
            let b_row = ((z / BLOCK_CELLS) * block_dims[1] + y / BLOCK_CELLS) * block_dims[0];
            for x in 0..dims[0] {
                if start[row + x + 1] > start[row + x] {
                    occupied[b_row + x / BLOCK_CELLS] = true;
                }
            }
        }
    }
    (block_dims, occupied)
}

/// How far the ray `y + u·d` (unit d) runs before it enters the ball of an IP of `list`: 0
/// when y is inside one, infinite when it meets none. The balls are grown by `margin` plus
/// a relative 1e-5, far above the f32 rounding of the scan's test `|x − x_j|² < r_j²`, so
/// that no point before the entry is ever selected (even on a ray that grazes a ball).
fn ray_entry(y: [f64; 3], d: [f64; 3], list: &[Candidate], margin: f64) -> f64 {
    let mut first = f64::INFINITY;
    for cand in list {
        let e: [f64; 3] = std::array::from_fn(|a| y[a] - cand.position[a] as f64);
        let r = (cand.radius2 as f64).sqrt() * (1.0 + 1e-5) + margin;
        let c = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] - r * r;
        if c <= 0.0 {
            return 0.0;
        }
        let b = e[0] * d[0] + e[1] * d[1] + e[2] * d[2];
        let disc = b * b - c;
        if b < 0.0 && disc >= 0.0 {
            // The nearer root of u² + 2bu + c, in the form without cancellation.
            first = first.min(c / (-b + disc.sqrt()));
        }
    }
    first
}

/// Inserts `item` into the first `found` entries of `out`, sorted by (distance, index),
/// keeping at most `k`, and its payload `extra` at the same place of `extras`.
fn insert_sorted<T: PartialOrd + Copy, E: Copy>(
    out: &mut [(u32, T); MAX_NEIGHBOURS],
    extras: &mut [E; MAX_NEIGHBOURS],
    found: &mut usize,
    k: usize,
    item: (u32, T),
    extra: E,
) {
    let mut i = (*found).min(k - 1);
    if *found < k {
        *found += 1;
    }
    while i > 0 && (out[i - 1].1 > item.1 || (out[i - 1].1 == item.1 && out[i - 1].0 > item.0)) {
        out[i] = out[i - 1];
        extras[i] = extras[i - 1];
        i -= 1;
    }
    out[i] = item;
    extras[i] = extra;
}
