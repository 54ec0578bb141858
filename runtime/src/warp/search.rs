//! The warp's candidate search: the deformed IPs' search balls in a [`CellGrid`], rebuilt
//! per frame, and the selection of the nearest IPs that explain a sample.

use rayon::prelude::*;

use super::deformer::DeformedIp;
use super::local_map::WarpIp;
use super::{MAX_HASH_CELLS, MAX_NEIGHBOURS};
use crate::error::Result;
use crate::math::cell_grid::{CellGrid, CellLayout, bounding_box};

/// Cells per search radius along each axis: smaller cells give shorter candidate lists (a
/// query scans the IPs within R of its cell, ≈ (1/n + 2)³·(π/6)… of the R-ball's volume) but
/// list each IP in more cells (≈ (2n + 1)³ at most).
const CELLS_PER_RADIUS: f64 = 2.0;

/// One entry of a cell's candidate list: an IP's deformed position and radius (copied, so
/// that a query streams one contiguous list) and its index into the IP array.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C)]
struct Candidate {
    position: [f32; 3],
    index: u32,
    /// The IP's own squared search radius `r_k²`.
    radius2: f32,
}

/// Uniform grid over the deformed IPs ([`CellGrid`] from their search balls). Cell c lists
/// every IP k whose own radius `r_k` reaches some point of the cell; `candidates` holds, per
/// grid entry, that IP's position and radius, so a query scans one contiguous list.
#[derive(Clone, Debug)]
pub(super) struct SpatialHash {
    pub(super) grid: CellGrid,
    /// One per entry of `grid.items()`, in the same order.
    candidates: Vec<Candidate>,
    /// Deformed positions, the same order as `ips` (compact, for the candidate scan).
    pub(super) position: Vec<[f32; 3]>,
    /// Per-IP deformed-space radii `r_k`, scene units.
    pub(super) radius: Vec<f64>,
    pub(super) ips: Vec<WarpIp>,
}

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
        let grid = CellGrid::from_balls(layout, &centres, &radii)?;
        let candidates = grid
            .items()
            .iter()
            .map(|&k| Candidate {
                position: ips[k as usize].position,
                index: k,
                radius2: (radii[k as usize] * radii[k as usize]) as f32,
            })
            .collect();
        Ok(SpatialHash {
            grid,
            candidates,
            position: ips.iter().map(|ip| ip.position).collect(),
            radius: radii,
            ips: ips.par_iter().map(WarpIp::new).collect(),
        })
    }

    /// The length of the candidate list that a query at `p` scans (0 outside the grid).
    pub(super) fn candidate_count(&self, p: [f64; 3]) -> usize {
        self.grid
            .layout()
            .flat_of(p)
            .map_or(0, |c| self.grid.entries(c).len())
    }

    /// The (up to) `k` IPs nearest to `p` strictly within their own radius, nearest first, as
    /// (index into `ips`, squared distance); returns how many were found.
    pub(super) fn nearest(&self, p: [f64; 3], k: usize, out: &mut [(u32, f64); 3]) -> usize {
        let Some(c) = self.grid.layout().flat_of(p) else {
            return 0;
        };
        let list = &self.candidates[self.grid.entries(c)];
        // Select in f32 (the candidates' precision), then report exact f64 distances.
        let mut found = 0;
        let mut best = [(0u32, 0.0f32); MAX_NEIGHBOURS];
        let mut worst = f32::INFINITY;
        let pf = p.map(|v| v as f32);
        for cand in list {
            let q = cand.position;
            let (dx, dy, dz) = (pf[0] - q[0], pf[1] - q[1], pf[2] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            if d2 < worst && d2 < cand.radius2 {
                insert_sorted(&mut best, &mut found, k, (cand.index, d2));
                if found == k {
                    worst = best[k - 1].1;
                }
            }
        }
        for (o, &(i, _)) in out.iter_mut().zip(&best[..found]) {
            let q = self.position[i as usize];
            *o = (i, (0..3).map(|a| (p[a] - q[a] as f64).powi(2)).sum());
        }
        found
    }
}

/// Inserts `item` into the first `found` sorted entries of `out`, keeping at most `k`.
fn insert_sorted<T: PartialOrd + Copy>(
    out: &mut [(u32, T); MAX_NEIGHBOURS],
    found: &mut usize,
    k: usize,
    item: (u32, T),
) {
    let mut i = (*found).min(k - 1);
    if *found < k {
        *found += 1;
    }
    while i > 0 && out[i - 1].1 > item.1 {
        out[i] = out[i - 1];
        i -= 1;
    }
    out[i] = item;
}
