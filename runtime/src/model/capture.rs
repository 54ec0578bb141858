//! How a body was picked out of a captured scene: the up axis, the ground plane, the body's
//! rest-space region and, for 3DGS captures, which splats of the source file belong to it.
//!
//! A model built from a clean object (a mesh, a point cloud) has no capture record. With one,
//! the runtime keeps the whole scene: what the record selects moves with the model, the rest
//! is a static background (`render`, `view`), and the ground plane is the floor (`simulate`).
//!
//! All positions and lengths here are in **scene units** (the model's [`scale`] converts them
//! to metres), in the scene file's own frame.
//!
//! [`scale`]: crate::model::ReducedModel::scale

use serde::{Deserialize, Serialize};

/// The capture record of a model (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Capture {
    /// Unit up vector of the scene, scene frame.
    pub up: [f64; 3],
    /// The ground plane under the body, if one was given or found.
    pub ground: Option<GroundPlane>,
    /// The selected body's rest-space occupancy (interior filled).
    pub region: VoxelMask,
    /// For a 3DGS capture: one flag per splat of the source file, in file order, `true` for
    /// the splats that belong to the body (they move with it; the others stay put). `None`
    /// for other inputs (a radiance grid uses [`Capture::region`]).
    pub selected_splats: Option<Vec<bool>>,
    /// Named figures of the selection, for `inspect` (e.g. `kept_splats`,
    /// `dropped_volume_m3`); units are in the names.
    pub summary: Vec<(String, f64)>,
}

/// A plane `{x : normal · x = height}` with a unit normal pointing up, away from the ground.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundPlane {
    /// Offset along `normal`, scene units.
    pub height: f64,
    /// Unit normal, scene frame.
    pub normal: [f64; 3],
}

impl GroundPlane {
    /// Signed distance of `p` above the plane, scene units.
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        let n = self.normal;
        n[0] * p[0] + n[1] * p[1] + n[2] * p[2] - self.height
    }
}

/// An occupancy mask on a regular grid of cubic cells.
///
/// Cell `(i, j, k)` spans `origin + cell·[i, j, k]` to `origin + cell·[i+1, j+1, k+1]` and is
/// flag `(k·ny + j)·nx + i` of [`VoxelMask::inside`] (x fastest).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VoxelMask {
    /// Lower corner of cell (0, 0, 0), scene units.
    pub origin: [f64; 3],
    /// Cell edge, scene units.
    pub cell: f64,
    /// Cells along x, y, z: `[nx, ny, nz]`.
    pub dims: [usize; 3],
    /// One flag per cell, `nx·ny·nz` of them, x fastest.
    pub inside: Vec<bool>,
}

impl VoxelMask {
    /// The cell holding `p`, or `None` outside the grid.
    pub fn cell_of(&self, p: [f64; 3]) -> Option<[usize; 3]> {
        let mut ijk = [0usize; 3];
        for a in 0..3 {
            let t = ((p[a] - self.origin[a]) / self.cell).floor();
            if !(t >= 0.0 && t < self.dims[a] as f64) {
                return None;
            }
            ijk[a] = t as usize;
        }
        Some(ijk)
    }

    /// Whether `p` lies in a cell flagged inside (false outside the grid).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        self.cell_of(p).is_some_and(|[i, j, k]| {
            let [nx, ny, _] = self.dims;
            self.inside[(k * ny + j) * nx + i]
        })
    }

    /// The box of the cells flagged inside, `(min, max)` in scene units (`None`: no cell).
    pub fn inside_bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let [nx, ny, _] = self.dims;
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        for (f, _) in self.inside.iter().enumerate().filter(|(_, b)| **b) {
            let ijk = [f % nx, (f / nx) % ny, f / (nx * ny)];
            for a in 0..3 {
                lo[a] = lo[a].min(ijk[a]);
                hi[a] = hi[a].max(ijk[a] + 1);
            }
        }
        (lo[0] != usize::MAX).then(|| {
            let at =
                |c: [usize; 3]| std::array::from_fn(|a| self.origin[a] + self.cell * c[a] as f64);
            (at(lo), at(hi))
        })
    }

    /// Cells flagged inside.
    pub fn count(&self) -> usize {
        self.inside.iter().filter(|&&b| b).count()
    }
}

impl Capture {
    /// The reason the record is inconsistent, if it is (lengths, finiteness, unit vectors).
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        let unit = |v: [f64; 3]| {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            v.iter().all(|x| x.is_finite()) && (n - 1.0).abs() < 1e-6
        };
        if !unit(self.up) {
            return Err(format!("capture/up {:?} is not a unit vector", self.up));
        }
        if let Some(g) = &self.ground
            && !(unit(g.normal) && g.height.is_finite())
        {
            return Err(format!(
                "capture/ground {g:?} is not a plane with a unit normal"
            ));
        }
        let m = &self.region;
        let cells = m.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        if cells != Some(m.inside.len()) {
            return Err(format!(
                "capture/region has {} flags for {:?} cells",
                m.inside.len(),
                m.dims
            ));
        }
        if !(m.cell.is_finite() && m.cell > 0.0 && m.origin.iter().all(|x| x.is_finite())) {
            return Err("capture/region origin or cell is not finite and positive".into());
        }
        if !self.summary.iter().all(|(_, v)| v.is_finite()) {
            return Err("capture/summary has a non-finite figure".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask() -> VoxelMask {
        let mut inside = vec![false; 2 * 3 * 4];
        inside[(3 * 3 + 2) * 2 + 1] = true;
        VoxelMask {
            origin: [-1.0, 0.0, 1.0],
            cell: 0.5,
            dims: [2, 3, 4],
            inside,
        }
    }

    #[test]
    fn a_point_is_inside_only_in_its_flagged_cell() {
        let m = mask();
        assert!(m.contains([-0.25, 1.25, 2.75]));
        assert!(!m.contains([-0.75, 1.25, 2.75]));
        assert!(!m.contains([0.25, 1.25, 2.75]), "outside the grid");
        assert_eq!(m.count(), 1);
        assert_eq!(m.inside_bounds(), Some(([-0.5, 1.0, 2.5], [0.0, 1.5, 3.0])));
        let empty = VoxelMask {
            inside: vec![false; 24],
            ..mask()
        };
        assert_eq!(empty.inside_bounds(), None);
    }

    #[test]
    fn inconsistent_records_are_refused() {
        let good = Capture {
            up: [0.0, 1.0, 0.0],
            ground: Some(GroundPlane {
                height: -0.5,
                normal: [0.0, 1.0, 0.0],
            }),
            region: mask(),
            selected_splats: None,
            summary: vec![("kept_splats".into(), 10.0)],
        };
        assert!(good.check().is_ok());
        let mut bad = good.clone();
        bad.up = [0.0, 2.0, 0.0];
        assert!(bad.check().is_err());
        let mut bad = good.clone();
        bad.region.inside.pop();
        assert!(bad.check().is_err());
        assert!((good.ground.unwrap().distance([3.0, 0.5, 9.0]) - 1.0).abs() < 1e-12);
    }
}
