//! "Which kernels cover x": the kernels' support balls in a uniform cell grid
//! ([`pienerf_runtime::math::cell_grid`]).

use pienerf_runtime::math::cell_grid::{CellGrid, CellLayout, bounding_box, distance_squared};

use crate::{Error, Result};

/// Index cells per kernel: the cell edge of [`KernelIndex`] is at least the median kernel
/// radius, and the grid has at most this many cells per kernel (bounds memory for tiny radii).
pub const INDEX_CELLS_PER_KERNEL: usize = 8;

/// Spatial grid over kernel supports for "which kernels cover x" queries.
///
/// Each kernel is listed in every cell its open support ball `|x − x_i| < r_i` reaches, so a
/// query reads one cell. Holds its own copy of the kernel positions and radii (metres).
#[derive(Clone, Debug)]
pub struct KernelIndex {
    grid: CellGrid,
    position: Vec<[f64; 3]>,
    radius: Vec<f64>,
}

impl KernelIndex {
    /// Builds the index of kernels with centres `position` and support radii `radius`
    /// (metres). Fails on an empty kernel set, mismatched lengths, non-finite positions or radii
    /// that are not positive and finite.
    pub fn new(position: &[[f64; 3]], radius: &[f64]) -> Result<Self> {
        validate(position, radius)?;
        let n = position.len();
        let supports = position.iter().zip(radius);
        let (lo, hi) = bounding_box(supports.map(|(p, &r)| (p.map(|v| v - r), p.map(|v| v + r))))
            .unwrap_or_default();
        let mut sorted = radius.to_vec();
        sorted.sort_by(f64::total_cmp);
        let layout = CellLayout::new(lo, hi, sorted[n / 2], INDEX_CELLS_PER_KERNEL * n);
        Ok(Self {
            grid: CellGrid::from_balls(layout, position, radius)?,
            position: position.to_vec(),
            radius: radius.to_vec(),
        })
    }

    /// Number of kernels indexed.
    pub fn len(&self) -> usize {
        self.position.len()
    }

    /// Whether no kernels are indexed (never true for an index built by [`KernelIndex::new`]).
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// Kernel centres, metres. `[n][3]`.
    pub fn position(&self) -> &[[f64; 3]] {
        &self.position
    }

    /// Kernel support radii, metres. `[n]`.
    pub fn radius(&self) -> &[f64] {
        &self.radius
    }

    /// Kernels whose open support ball `|x − x_i| < r_i` contains x, ascending, written to `out`
    /// (cleared first).
    pub fn covering(&self, x: [f64; 3], out: &mut Vec<u32>) {
        out.clear();
        self.for_each_covering(x, |i| out.push(i));
    }

    /// Number of kernels covering x.
    pub fn coverage(&self, x: [f64; 3]) -> usize {
        let mut n = 0;
        self.for_each_covering(x, |_| n += 1);
        n
    }

    fn for_each_covering(&self, x: [f64; 3], mut f: impl FnMut(u32)) {
        for &i in self.grid.items_at(x) {
            let r = self.radius[i as usize];
            if distance_squared(self.position[i as usize], x) < r * r {
                f(i);
            }
        }
    }
}

fn validate(position: &[[f64; 3]], radius: &[f64]) -> Result<()> {
    if position.is_empty() {
        return Err(Error::Invalid("Q-GMLS: no kernels".into()));
    }
    if position.len() != radius.len() {
        return Err(Error::Invalid(format!(
            "Q-GMLS: {} kernel positions but {} radii",
            position.len(),
            radius.len()
        )));
    }
    for (i, (p, &r)) in position.iter().zip(radius).enumerate() {
        if !(p.iter().all(|v| v.is_finite()) && r.is_finite() && r > 0.0) {
            return Err(Error::Invalid(format!(
                "Q-GMLS: kernel {i} at {p:?} has radius {r} (need finite position, radius > 0)"
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::math::rng::SplitMix64;

    #[test]
    fn covering_equals_brute_force_on_random_balls() {
        let mut rng = SplitMix64::new(13);
        let position: Vec<[f64; 3]> = (0..150)
            .map(|_| [rng.uniform(), 0.6 * rng.uniform(), 0.3 * rng.uniform()])
            .collect();
        let radius: Vec<f64> = (0..150).map(|_| 0.02 + 0.2 * rng.uniform()).collect();
        let index = KernelIndex::new(&position, &radius).unwrap();
        let mut got = Vec::new();
        for _ in 0..3000 {
            let x = [
                1.4 * rng.uniform() - 0.2,
                rng.uniform() - 0.2,
                0.7 * rng.uniform() - 0.2,
            ];
            index.covering(x, &mut got);
            let want: Vec<u32> = (0..150u32)
                .filter(|&i| {
                    let r = radius[i as usize];
                    distance_squared(position[i as usize], x) < r * r
                })
                .collect();
            assert_eq!(got, want, "at {x:?}");
            assert_eq!(index.coverage(x), want.len());
        }
    }
}
