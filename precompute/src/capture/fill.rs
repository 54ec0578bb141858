//! Interior filling of a surface-only occupancy: a capture's splats (or a grid's density) sit
//! on the object's surface, so the occupied cells form a shell; the body is the shell and
//! everything it encloses.
//!
//! Method (morphological closing, then a flood fill from outside): the shell is dilated by one
//! cell (3×3×3 cube), which seals holes up to two cells wide; the cells reachable from the
//! grid's faces through undilated cells are *outside*; the outside is dilated back by one cell
//! (undoing the thickening) and the body is every cell not outside, plus the original shell.
//! The grid must have a margin of empty cells on every face (the flood starts there).
//!
//! Grids are flat flag arrays indexed as in [`super::components`].

use super::components::{coords, face_neighbours};

/// Dilation by the 3×3×3 cube: a cell is set when it or one of its 26 neighbours is.
pub fn dilate(dims: [usize; 3], inside: &[bool]) -> Vec<bool> {
    let mut out = inside.to_vec();
    for axis in 0..3 {
        let stride = [1, dims[0], dims[0] * dims[1]][axis];
        let src = out.clone();
        for (i, o) in out.iter_mut().enumerate() {
            let c = coords(dims, i)[axis];
            *o = src[i] || (c > 0 && src[i - stride]) || (c + 1 < dims[axis] && src[i + stride]);
        }
    }
    out
}

/// The cells reachable from the grid's faces through cells not `blocked` (6-connected).
pub fn flood_outside(dims: [usize; 3], blocked: &[bool]) -> Vec<bool> {
    let mut outside = vec![false; blocked.len()];
    let mut stack: Vec<usize> = (0..blocked.len())
        .filter(|&i| {
            let c = coords(dims, i);
            !blocked[i] && (0..3).any(|a| c[a] == 0 || c[a] + 1 == dims[a])
        })
        .collect();
    for &i in &stack {
        outside[i] = true;
    }
    while let Some(i) = stack.pop() {
        for j in face_neighbours(dims, coords(dims, i)) {
            if !blocked[j] && !outside[j] {
                outside[j] = true;
                stack.push(j);
            }
        }
    }
    outside
}

/// The shell `occupied` and everything it encloses (see the module documentation).
pub fn fill(dims: [usize; 3], occupied: &[bool]) -> Vec<bool> {
    let sealed = dilate(dims, occupied);
    let outside = dilate(dims, &flood_outside(dims, &sealed));
    occupied
        .iter()
        .zip(&outside)
        .map(|(&o, &out)| o || !out)
        .collect()
}

/// Weight of each body cell for its volume: 1 inside, `boundary` for a cell on the body's
/// boundary (a face neighbour outside the body, or the grid's face), 0 outside the body.
/// Cells marked by splat footprints reach past the surface, which crosses them on average
/// halfway (weight ½); cells marked by their centre's density are unbiased (weight 1).
pub fn boundary_weights(dims: [usize; 3], body: &[bool], boundary: f64) -> Vec<f64> {
    body.iter()
        .enumerate()
        .map(|(i, &b)| {
            if !b {
                return 0.0;
            }
            let c = coords(dims, i);
            let on_face = (0..3).any(|a| c[a] == 0 || c[a] + 1 == dims[a]);
            if on_face || face_neighbours(dims, c).any(|j| !body[j]) {
                boundary
            } else {
                1.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::components::index;
    use super::*;

    /// The cells of a cube shell `[lo, hi]³` (inclusive) in a grid of `n³`.
    fn shell(n: usize, lo: usize, hi: usize) -> Vec<bool> {
        (0..n * n * n)
            .map(|i| {
                let c = coords([n; 3], i);
                c.iter().all(|&v| (lo..=hi).contains(&v)) && c.iter().any(|&v| v == lo || v == hi)
            })
            .collect()
    }

    #[test]
    fn a_closed_shell_fills_and_the_outside_stays_empty() {
        let n = 16;
        let s = shell(n, 3, 12);
        let body = fill([n; 3], &s);
        assert_eq!(body.iter().filter(|&&b| b).count(), 10 * 10 * 10);
        assert!(!body[index([n; 3], [1, 1, 1])]);
    }

    #[test]
    fn a_shell_with_a_small_hole_still_fills() {
        let n = 16;
        let mut s = shell(n, 3, 12);
        // A 2×2 hole in the top face.
        for (x, y) in [(7, 7), (7, 8), (8, 7), (8, 8)] {
            s[index([n; 3], [x, y, 12])] = false;
        }
        let body = fill([n; 3], &s);
        assert_eq!(body.iter().filter(|&&b| b).count(), 10 * 10 * 10);
    }

    #[test]
    fn an_open_cup_does_not_fill() {
        let n = 16;
        let mut s = shell(n, 3, 12);
        // Remove the whole top face (but its rim): an open box, a cup.
        for x in 4..12 {
            for y in 4..12 {
                s[index([n; 3], [x, y, 12])] = false;
            }
        }
        let shell_cells = s.iter().filter(|&&b| b).count();
        let body = fill([n; 3], &s);
        let filled = body.iter().filter(|&&b| b).count();
        // The closing may add the rim's corners, never the cup's inside.
        assert!(
            filled < shell_cells + 4 * 8 + 4,
            "{filled} vs {shell_cells}"
        );
        assert!(!body[index([n; 3], [7, 7, 7])]);
    }

    #[test]
    fn boundary_cells_weigh_a_half() {
        let n = 5;
        let body: Vec<bool> = (0..n * n * n)
            .map(|i| coords([n; 3], i).iter().all(|&v| (1..=3).contains(&v)))
            .collect();
        let w = boundary_weights([n; 3], &body, 0.5);
        assert_eq!(w[index([n; 3], [2, 2, 2])], 1.0);
        assert_eq!(w[index([n; 3], [1, 2, 2])], 0.5);
        assert_eq!(w[index([n; 3], [0, 2, 2])], 0.0);
        assert!((w.iter().sum::<f64>() - (1.0 + 26.0 * 0.5)).abs() < 1e-12);
    }
}
