//! Connected kernel supports ("visibility" of kernels through the material).
//!
//! A Euclidean support ball can reach across a gap into another part of the object — from one
//! leg into the next, from an ear into the head. Letting such a kernel act on both parts glues
//! them together and stiffens the model. Here a kernel covers an IP only when the IP lies in
//! the same connected piece of (support ball ∩ material) as the kernel centre, connectivity
//! being taken over the IP cloud (IPs closer than [`ADJACENCY_SPACINGS`] local spacings are
//! neighbours). Inside one connected piece nothing changes, so the shape functions stay smooth
//! within the material; the weight only drops where empty space separates two pieces.

use rayon::prelude::*;

use crate::meshless::kernels::Kernels;
use crate::meshless::point_grid::PointGrid;

/// Two IPs are adjacent when closer than this multiple of the mean IP spacing (ΣV/N)^⅓:
/// √3 ≈ 1.73 takes the 26 grid neighbours of a regular lattice, with margin for the boundary
/// IPs that sit at the centroid of a partly filled cell.
pub const ADJACENCY_SPACINGS: f64 = 1.9;

/// Per IP, the kernels whose support reaches it through the material (ascending), plus the
/// number of (IP, kernel) pairs the connectivity test removed.
pub fn connected_supports(
    points: &[[f64; 3]],
    volumes: &[f64],
    kernels: &Kernels,
) -> (Vec<Vec<u32>>, usize) {
    let n = points.len();
    let spacing = (volumes.iter().sum::<f64>() / n.max(1) as f64).cbrt();
    let link = ADJACENCY_SPACINGS * spacing;
    let grid = PointGrid::new(points, link);
    let per_kernel: Vec<(Vec<u32>, usize)> = (0..kernels.len())
        .into_par_iter()
        .map(|i| reachable_in_ball(&grid, points, kernels.position[i], kernels.radius[i], link))
        .collect();
    let mut lists = vec![Vec::new(); n];
    let mut removed = 0;
    for (i, (ips, cut)) in per_kernel.into_iter().enumerate() {
        removed += cut;
        for k in ips {
            lists[k as usize].push(i as u32);
        }
    }
    (lists, removed)
}

/// Breadth-first search from the IP nearest the kernel centre over IPs inside the support ball
/// (strictly inside, as the weight vanishes on the sphere). Returns the reached IPs and how many
/// IPs of the ball were not reached.
fn reachable_in_ball(
    grid: &PointGrid,
    points: &[[f64; 3]],
    centre: [f64; 3],
    radius: f64,
    link: f64,
) -> (Vec<u32>, usize) {
    let mut inside = Vec::new();
    grid.for_each_within(centre, radius, |p, d2| {
        if d2 < radius * radius {
            inside.push((p as u32, d2));
        }
    });
    if inside.is_empty() {
        return (Vec::new(), 0);
    }
    inside.sort_unstable_by_key(|&(p, _)| p);
    let start = inside
        .iter()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|&(p, _)| p)
        .expect("non-empty");
    let slot = |p: u32| inside.binary_search_by_key(&p, |&(q, _)| q).ok();
    let mut seen = vec![false; inside.len()];
    let mut queue = vec![start];
    seen[slot(start).expect("inside")] = true;
    let mut reached = Vec::with_capacity(inside.len());
    while let Some(p) = queue.pop() {
        reached.push(p);
        grid.for_each_within(points[p as usize], link, |q, _| {
            if let Some(s) = slot(q as u32)
                && !seen[s]
            {
                seen[s] = true;
                queue.push(q as u32);
            }
        });
    }
    reached.sort_unstable();
    let cut = inside.len() - reached.len();
    (reached, cut)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Cell centres of a regular grid of spacing h filling [lo, hi].
    fn grid(lo: [f64; 3], hi: [f64; 3], h: f64) -> Vec<[f64; 3]> {
        let n: [usize; 3] = std::array::from_fn(|a| ((hi[a] - lo[a]) / h).round() as usize);
        let mut out = Vec::new();
        for i in 0..n[0] {
            for j in 0..n[1] {
                for k in 0..n[2] {
                    let idx = [i, j, k];
                    out.push(std::array::from_fn(|a| lo[a] + (idx[a] as f64 + 0.5) * h));
                }
            }
        }
        out
    }

    #[test]
    fn supports_do_not_reach_across_a_gap_but_cover_their_own_piece() {
        let h = 0.1;
        // Two slabs 0.3 apart along x: a radius-0.8 ball around a kernel in one reaches the other.
        let mut points = grid([0.0; 3], [1.0, 1.0, 0.4], h);
        let first = points.len();
        points.extend(grid([1.3, 0.0, 0.0], [2.3, 1.0, 0.4], h));
        let volumes = vec![h * h * h; points.len()];
        let kernels = Kernels {
            position: vec![[0.85, 0.5, 0.2], [1.45, 0.5, 0.2]],
            radius: vec![0.8, 0.8],
        };
        let (lists, cut) = connected_supports(&points, &volumes, &kernels);
        assert!(cut > 0, "nothing was cut");
        for (k, list) in lists.iter().enumerate() {
            let own = if k < first { 0 } else { 1 };
            assert!(
                list.iter().all(|&i| i == own),
                "IP {k} uses kernel across the gap: {list:?}"
            );
        }
        // Every IP of a piece inside its kernel's ball is kept.
        let inside = |k: usize, i: usize| {
            let c = kernels.position[i];
            let d2: f64 = (0..3).map(|a| (points[k][a] - c[a]).powi(2)).sum();
            d2 < kernels.radius[i].powi(2)
        };
        for (k, list) in lists.iter().enumerate() {
            let own = if k < first { 0 } else { 1 };
            assert_eq!(list.contains(&(own as u32)), inside(k, own), "IP {k}");
        }
    }
}
