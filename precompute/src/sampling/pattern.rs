//! The sample pattern inside a lattice cell: a rank-1 (Korobov) lattice of n³ points.
//!
//! Point i of N = n³ is `((i·g_a mod N) + ½) / N` along axis a, with the generator
//! g = (1, c, c² mod N) and c coprime to N, so that every axis projection is a permutation of
//! the N midpoints `(m + ½)/N`. A face parallel to a lattice plane therefore cuts the pattern
//! at a resolution of 1/N of the cell rather than the 1/n of an n × n × n grid of sub-cell
//! centres, whose quantisation error does not average out over a flat face lying at the same
//! offset in every cell (a 3-cell-thick plate lost 4% of its volume that way). Among the
//! candidates, c maximises the smallest (periodic) distance between points, so the pattern
//! stays as evenly spread as the grid (for n = 4: 0.218 of the cell edge against the grid's
//! 0.25; n = 8: 0.127 against 0.125). The centroid of all N points is the cell centre.

/// Largest multiplier c tried for the generator (the search costs N per candidate).
const MAX_CANDIDATES: usize = 1024;

/// The n³-point rank-1 lattice of a unit cell.
#[derive(Clone, Debug, PartialEq)]
pub struct CellPattern {
    /// Points per axis n (N = n³ points in all).
    pub per_axis: usize,
    /// Generator g (axis multipliers), each coprime to N.
    generator: [usize; 3],
}

impl CellPattern {
    /// The pattern of `per_axis`³ points (`per_axis` ≥ 1).
    pub fn new(per_axis: usize) -> Self {
        let n = per_axis.max(1).pow(3);
        let mut best = (f64::NEG_INFINITY, [1, 1, 1]);
        for c in 1..n.clamp(2, MAX_CANDIDATES) {
            if gcd(c, n) != 1 {
                continue;
            }
            let g = [1, c, c * c % n];
            let spread = smallest_distance2(n, g);
            if spread > best.0 {
                best = (spread, g);
            }
        }
        Self {
            per_axis: per_axis.max(1),
            generator: best.1,
        }
    }

    /// Number of points N = n³.
    pub fn len(&self) -> usize {
        self.per_axis.pow(3)
    }

    /// Point `i` (< N) in the unit cell [0, 1)³.
    pub fn point(&self, i: usize) -> [f64; 3] {
        let n = self.len();
        self.generator
            .map(|g| ((i * g % n) as f64 + 0.5) / n as f64)
    }
}

/// Greatest common divisor.
fn gcd(mut a: usize, mut b: usize) -> usize {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// Smallest squared periodic distance between two points of the lattice of `n` points with
/// generator `g` (a lattice: the smallest distance of a point to point 0).
fn smallest_distance2(n: usize, g: [usize; 3]) -> f64 {
    (1..n)
        .map(|i| {
            g.iter()
                .map(|&ga| {
                    let f = (i * ga % n) as f64 / n as f64;
                    f.min(1.0 - f).powi(2)
                })
                .sum::<f64>()
        })
        .fold(if n > 1 { f64::INFINITY } else { 0.0 }, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projections_are_permutations_and_the_centroid_is_the_centre() {
        for per_axis in [1, 2, 3, 4, 5, 8] {
            let p = CellPattern::new(per_axis);
            let n = p.len();
            let mut centroid = [0.0; 3];
            for (a, c) in centroid.iter_mut().enumerate() {
                let mut seen = vec![false; n];
                for i in 0..n {
                    let x = p.point(i)[a];
                    let m = (x * n as f64 - 0.5).round() as usize;
                    assert!(!seen[m], "n = {per_axis}, axis {a}: {m} twice");
                    seen[m] = true;
                    *c += x / n as f64;
                }
            }
            assert!(
                centroid.iter().all(|c| (c - 0.5).abs() < 1e-12),
                "{centroid:?}"
            );
        }
    }

    #[test]
    fn points_are_about_as_spread_as_the_grid() {
        for per_axis in [2, 4, 8] {
            let p = CellPattern::new(per_axis);
            let spread = smallest_distance2(p.len(), p.generator).sqrt();
            assert!(spread > 0.8 / per_axis as f64, "n = {per_axis}: {spread}");
        }
    }
}
