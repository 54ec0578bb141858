//! Connected components of an occupancy grid (6-connectivity: cells sharing a face).
//!
//! The grid is a flat array of `nx·ny·nz` flags, cell `(i, j, k)` at `(k·ny + j)·nx + i`
//! (x fastest), as in [`pienerf_runtime::model::VoxelMask`]. One implementation serves the
//! capture selection ([`crate::capture`]) and the speck removal of [`crate::sampling`].

/// Label of a cell outside every component.
pub const NONE: u32 = u32::MAX;

/// The linear index of cell `c` in a grid of `dims`.
pub fn index(dims: [usize; 3], c: [usize; 3]) -> usize {
    (c[2] * dims[1] + c[1]) * dims[0] + c[0]
}

/// The cell coordinates of linear index `i` in a grid of `dims`.
pub fn coords(dims: [usize; 3], i: usize) -> [usize; 3] {
    [
        i % dims[0],
        (i / dims[0]) % dims[1],
        i / (dims[0] * dims[1]),
    ]
}

/// The face neighbours of cell `c` inside the grid, as linear indices.
pub fn face_neighbours(dims: [usize; 3], c: [usize; 3]) -> impl Iterator<Item = usize> {
    [(0, -1), (0, 1), (1, -1), (1, 1), (2, -1), (2, 1)]
        .into_iter()
        .filter_map(move |(a, d): (usize, i64)| {
            let v = c[a] as i64 + d;
            (v >= 0 && v < dims[a] as i64).then(|| {
                let mut n = c;
                n[a] = v as usize;
                index(dims, n)
            })
        })
}

/// Labels the 6-connected components of the flagged cells: one label per cell (`0..count`,
/// [`NONE`] for unflagged cells) and the number of components. Labels follow the order of
/// each component's lowest cell index.
pub fn label(dims: [usize; 3], inside: &[bool]) -> (Vec<u32>, usize) {
    let mut labels = vec![NONE; inside.len()];
    let mut count = 0u32;
    let mut stack = Vec::new();
    for seed in 0..inside.len() {
        if !inside[seed] || labels[seed] != NONE {
            continue;
        }
        labels[seed] = count;
        stack.push(seed);
        while let Some(i) = stack.pop() {
            for j in face_neighbours(dims, coords(dims, i)) {
                if inside[j] && labels[j] == NONE {
                    labels[j] = count;
                    stack.push(j);
                }
            }
        }
        count += 1;
    }
    (labels, count as usize)
}

/// One connected piece of a grid of cubic cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Piece {
    /// Its label in [`label`]'s output.
    pub label: u32,
    /// Cells in the piece.
    pub cells: usize,
    /// Sum of the cells' weights × cell volume, scene units³.
    pub volume: f64,
    /// Weighted centroid, scene units.
    pub centre: [f64; 3],
    /// Bounding box of the piece's cells, scene units.
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// The pieces of a labelled grid (origin and cell edge in scene units, one weight per cell in
/// \[0, 1\]), largest volume first.
pub fn pieces(
    dims: [usize; 3],
    origin: [f64; 3],
    cell: f64,
    labels: &[u32],
    count: usize,
    weight: &[f64],
) -> Vec<Piece> {
    let mut out: Vec<Piece> = (0..count)
        .map(|l| Piece {
            label: l as u32,
            cells: 0,
            volume: 0.0,
            centre: [0.0; 3],
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        })
        .collect();
    for (i, &l) in labels.iter().enumerate() {
        if l == NONE {
            continue;
        }
        let p = &mut out[l as usize];
        let c = coords(dims, i);
        let w = weight[i];
        p.cells += 1;
        p.volume += w;
        for a in 0..3 {
            let lo = origin[a] + c[a] as f64 * cell;
            p.centre[a] += w * (lo + 0.5 * cell);
            p.min[a] = p.min[a].min(lo);
            p.max[a] = p.max[a].max(lo + cell);
        }
    }
    for p in &mut out {
        p.centre = p.centre.map(|v| v / p.volume.max(f64::MIN_POSITIVE));
        p.volume *= cell.powi(3);
    }
    out.sort_by(|a, b| b.volume.total_cmp(&a.volume).then(a.label.cmp(&b.label)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn face_contact_joins_and_edge_contact_does_not() {
        let dims = [4, 3, 2];
        let mut inside = vec![false; 24];
        for c in [[0, 0, 0], [1, 0, 0], [1, 1, 0], [3, 2, 1], [2, 1, 1]] {
            inside[index(dims, c)] = true;
        }
        let (labels, n) = label(dims, &inside);
        assert_eq!(n, 3, "{labels:?}");
        assert_eq!(
            labels[index(dims, [0, 0, 0])],
            labels[index(dims, [1, 1, 0])]
        );
        assert_ne!(
            labels[index(dims, [3, 2, 1])],
            labels[index(dims, [2, 1, 1])]
        );
        let weight = vec![1.0; 24];
        let p = pieces(dims, [0.0; 3], 0.5, &labels, n, &weight);
        assert_eq!(p[0].cells, 3);
        assert!((p[0].volume - 3.0 * 0.125).abs() < 1e-12);
        assert_eq!(p[0].min, [0.0, 0.0, 0.0]);
        assert_eq!(p[0].max, [1.0, 1.0, 0.5]);
        assert!((p[0].centre[0] - (0.25 + 0.75 + 0.75) / 3.0).abs() < 1e-12);
    }
}
