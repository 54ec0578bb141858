//! A radiance grid: density and colour on a regular grid over a bounding box (DESIGN §7).
//!
//! Convention: the box is divided into `dims = [nx, ny, nz]` equal cells and values sit at the
//! cell centres. Arrays are z-major like the HDF5 file: `density[(z·ny + y)·nx + x]`,
//! `rgb[((z·ny + y)·nx + x)·3 + c]`.

use super::Aabb;

/// Density σ (1/scene unit) and RGB in [0, 1] (as captured) at the cell centres of a regular grid.
#[derive(Clone, Debug)]
pub struct RadianceGrid {
    /// Cell counts along x, y, z.
    pub dims: [usize; 3],
    /// The box the grid covers, scene units.
    pub bbox: Aabb,
    /// `[nz][ny][nx]` densities.
    pub density: Vec<f32>,
    /// `[nz][ny][nx][3]` colours.
    pub rgb: Vec<f32>,
}
