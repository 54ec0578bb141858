//! A radiance grid: density and colour on a regular grid over a bounding box (DESIGN §7).
//!
//! Convention: the box is divided into `dims = [nx, ny, nz]` equal cells and values sit at the
//! cell centres. Arrays are z-major like the HDF5 file: `density[(z·ny + y)·nx + x]`,
//! `rgb[((z·ny + y)·nx + x)·3 + c]`.
//!
//! As a [`RadianceField`] the grid interpolates trilinearly between cell centres, holds the
//! outermost centre values constant out to the box faces, and is empty (σ = 0, black) outside
//! the box.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::{Aabb, RadianceField};
use crate::error::{Error, Result};

/// Trilinear stencil: the 8 surrounding cell indices (into `density`) and their weights.
type Stencil = ([usize; 8], [f64; 8]);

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
    /// The density level of the object's surface, when known (a grid voxelized from a surface
    /// stores `INSIDE_DENSITY / 2`, the level that trilinear interpolation puts on the surface).
    /// Samplers use it as their occupancy threshold instead of the α rule.
    pub surface_density: Option<f64>,
}

impl RadianceGrid {
    /// A validated grid (see [`RadianceGrid::validate`]); errors are [`Error::Other`] naming
    /// the problem. Arrays are z-major, as described in the module documentation.
    pub fn new(dims: [usize; 3], bbox: Aabb, density: Vec<f32>, rgb: Vec<f32>) -> Result<Self> {
        let grid = Self {
            dims,
            bbox,
            density,
            rgb,
            surface_density: None,
        };
        grid.validate()
            .map_err(|r| Error::Other(format!("radiance grid: {r}")))?;
        Ok(grid)
    }

    /// Checks dims ≥ 1, array lengths, a finite non-degenerate box, finite densities ≥ 0 and
    /// finite colours (colours outside [0, 1] are clamped when queried).
    pub fn validate(&self) -> std::result::Result<(), String> {
        let [nx, ny, nz] = self.dims;
        if nx == 0 || ny == 0 || nz == 0 {
            return Err(format!("dims {:?} must all be ≥ 1", self.dims));
        }
        let n = nx
            .checked_mul(ny)
            .and_then(|v| v.checked_mul(nz))
            .ok_or_else(|| format!("dims {:?} overflow", self.dims))?;
        if self.density.len() != n {
            return Err(format!(
                "density has {} values, dims {:?} need {n}",
                self.density.len(),
                self.dims
            ));
        }
        if self.rgb.len() != 3 * n {
            return Err(format!(
                "rgb has {} values, dims {:?} need {}",
                self.rgb.len(),
                self.dims,
                3 * n
            ));
        }
        let (lo, hi) = (self.bbox.min, self.bbox.max);
        if !(0..3).all(|i| lo[i].is_finite() && hi[i].is_finite() && hi[i] > lo[i]) {
            return Err(format!(
                "bounding box {lo:?}..{hi:?} is not finite and non-degenerate"
            ));
        }
        if let Some(i) = self
            .density
            .iter()
            .position(|d| !(d.is_finite() && *d >= 0.0))
        {
            return Err(format!(
                "density[{i}] = {} must be finite and ≥ 0",
                self.density[i]
            ));
        }
        if let Some(i) = self.rgb.iter().position(|c| !c.is_finite()) {
            return Err(format!("rgb[{i}] = {} must be finite", self.rgb[i]));
        }
        Ok(())
    }

    /// Number of cells, nx·ny·nz.
    pub fn cell_count(&self) -> usize {
        self.dims.iter().product()
    }

    /// Cell edge lengths along x, y, z, scene units.
    pub fn cell_size(&self) -> Vector3<f64> {
        let e = self.bbox.extent();
        Vector3::new(
            e.x / self.dims[0] as f64,
            e.y / self.dims[1] as f64,
            e.z / self.dims[2] as f64,
        )
    }

    /// Index into `density` of cell (x, y, z); `rgb` starts at 3× this.
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// Centre of cell (x, y, z), scene units.
    pub fn cell_center(&self, x: usize, y: usize, z: usize) -> Point3<f64> {
        let h = self.cell_size();
        let ijk = [x, y, z];
        Point3::from(Vector3::from_fn(|a, _| {
            self.bbox.min[a] + (ijk[a] as f64 + 0.5) * h[a]
        }))
    }

    /// Samples `field` at the cell centres of a `dims` grid over `bbox` (in parallel).
    pub fn from_field(field: &dyn RadianceField, dims: [usize; 3], bbox: Aabb) -> Result<Self> {
        let shell = Self {
            dims,
            bbox,
            density: Vec::new(),
            rgb: Vec::new(),
            surface_density: None,
        };
        let n: usize = dims.iter().product();
        let values: Vec<(f32, [f32; 3])> = (0..n)
            .into_par_iter()
            .map(|i| {
                let (x, y, z) = (
                    i % dims[0],
                    (i / dims[0]) % dims[1],
                    i / (dims[0] * dims[1]),
                );
                let p = shell.cell_center(x, y, z);
                let c = field.rgb(&p);
                (field.density(&p) as f32, c.map(|v| v as f32))
            })
            .collect();
        let density = values.iter().map(|v| v.0).collect();
        let rgb = values.iter().flat_map(|v| v.1).collect();
        Self::new(dims, bbox, density, rgb)
    }

    /// Trilinear stencil between cell centres at `p`, clamped at the outermost centres;
    /// `None` outside the box.
    fn stencil(&self, p: &Point3<f64>) -> Option<Stencil> {
        if !self.bbox.contains(p) {
            return None;
        }
        let h = self.cell_size();
        let axis = |a: usize| {
            let n = self.dims[a];
            if n == 1 {
                return (0, 0, 0.0);
            }
            let u = ((p[a] - self.bbox.min[a]) / h[a] - 0.5).clamp(0.0, (n - 1) as f64);
            // u ≥ 0 (or NaN, giving 0 either way): truncation is the floor, without libm.
            let i0 = (u as usize).min(n - 2);
            (i0, i0 + 1, u - i0 as f64)
        };
        let (ax, ay, az) = (axis(0), axis(1), axis(2));
        let mut idx = [0; 8];
        let mut w = [0.0; 8];
        for c in 0..8 {
            let pick = |(i0, i1, t): (usize, usize, f64), bit: usize| {
                if c >> bit & 1 == 1 {
                    (i1, t)
                } else {
                    (i0, 1.0 - t)
                }
            };
            let ((x, wx), (y, wy), (z, wz)) = (pick(ax, 0), pick(ay, 1), pick(az, 2));
            idx[c] = self.index(x, y, z);
            w[c] = wx * wy * wz;
        }
        Some((idx, w))
    }

    fn density_at(&self, (idx, w): &Stencil) -> f64 {
        idx.iter()
            .zip(w)
            .map(|(&i, &w)| w * self.density[i] as f64)
            .sum()
    }

    fn rgb_at(&self, (idx, w): &Stencil) -> [f64; 3] {
        let mut c = [0.0; 3];
        for (&i, &w) in idx.iter().zip(w) {
            for (k, ck) in c.iter_mut().enumerate() {
                *ck += w * self.rgb[3 * i + k] as f64;
            }
        }
        c.map(|v| v.clamp(0.0, 1.0))
    }
}

/// Where a grid's trilinear density can be non-zero: a summed-area table of the cell centres
/// holding σ > 0, so that [`GridOccupancy::is_zero_in`] tells in 8 loads whether the density is
/// zero at every point of an axis-aligned box. Built once per grid
/// ([`RadianceField::occupancy`]); the warp asks it to skip samples of zero density.
#[derive(Clone, Debug)]
pub struct GridOccupancy {
    dims: [usize; 3],
    bbox: Aabb,
    cell: [f64; 3],
    inv_cell: [f64; 3],
    /// `[nz + 1][ny + 1][nx + 1]`: the number of centres with σ > 0 and all three indices
    /// below the entry's (x fastest).
    table: Vec<u32>,
}

impl GridOccupancy {
    /// Whether σ = 0 at every point of the box `[lo, hi]` (scene units): no centre of the
    /// trilinear stencils of its points holds density (outside the grid's box σ is 0). `false`
    /// when a bound is NaN.
    pub fn is_zero_in(&self, lo: [f64; 3], hi: [f64; 3]) -> bool {
        let (min, max) = (self.bbox.min, self.bbox.max);
        if (0..3).any(|a| lo[a].is_nan() || hi[a].is_nan()) {
            return false;
        }
        if (0..3).any(|a| hi[a] < min[a] || lo[a] > max[a]) {
            return true;
        }
        // Per axis the stencil's lower index is monotone in the coordinate, so the centres of
        // the box's points lie between those of its (clipped) corners.
        let range = |a: usize| {
            let n = self.dims[a];
            if n == 1 {
                return (0, 1);
            }
            // Multiplying by the inverse edge instead of dividing moves u by a few ulps: the
            // corners are widened by far more (1e-9 edges), so no stencil index is missed.
            let slack = 1e-9 * self.cell[a];
            let lower = |p: f64| {
                let u = ((p - min[a]) * self.inv_cell[a] - 0.5).clamp(0.0, (n - 1) as f64);
                (u as usize).min(n - 2)
            };
            let (l, h) = (lo[a] - slack, hi[a] + slack);
            (lower(l.max(min[a])), lower(h.min(max[a])) + 2)
        };
        let ((x0, x1), (y0, y1), (z0, z1)) = (range(0), range(1), range(2));
        let [nx, ny, _] = self.dims;
        let at = |x: usize, y: usize, z: usize| self.table[(z * (ny + 1) + y) * (nx + 1) + x];
        // Inclusion–exclusion; wrapping arithmetic is exact since the count fits in u32.
        let count = at(x1, y1, z1)
            .wrapping_sub(at(x0, y1, z1))
            .wrapping_sub(at(x1, y0, z1))
            .wrapping_sub(at(x1, y1, z0))
            .wrapping_add(at(x0, y0, z1))
            .wrapping_add(at(x0, y1, z0))
            .wrapping_add(at(x1, y0, z0))
            .wrapping_sub(at(x0, y0, z0));
        count == 0
    }
}

impl RadianceGrid {
    /// The grid's [`GridOccupancy`] (one pass over the densities; ≈ 4 bytes per cell).
    fn build_occupancy(&self) -> GridOccupancy {
        let [nx, ny, nz] = self.dims;
        let (sx, sy) = (nx + 1, (nx + 1) * (ny + 1));
        let mut table = vec![0u32; sy * (nz + 1)];
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    let v = (self.density[self.index(x, y, z)] > 0.0) as u32;
                    table[(z + 1) * sy + (y + 1) * sx + x + 1] = v;
                }
            }
        }
        // Prefix sums along x, then y, then z (index 0 of each axis is the zero border).
        for (stride, n) in [(1, nx + 1), (sx, ny + 1), (sy, nz + 1)] {
            for i in 0..table.len() {
                if (i / stride) % n != 0 {
                    table[i] += table[i - stride];
                }
            }
        }
        let h = self.cell_size();
        GridOccupancy {
            dims: self.dims,
            bbox: self.bbox,
            cell: [h.x, h.y, h.z],
            inv_cell: [1.0 / h.x, 1.0 / h.y, 1.0 / h.z],
            table,
        }
    }
}

impl RadianceField for RadianceGrid {
    fn surface_density(&self) -> Option<f64> {
        self.surface_density
    }

    /// Trilinear density; 0 outside the box.
    fn density(&self, x: &Point3<f64>) -> f64 {
        self.stencil(x).map_or(0.0, |s| self.density_at(&s))
    }

    /// Trilinear colour clamped to [0, 1]; black outside the box.
    fn rgb(&self, x: &Point3<f64>) -> [f64; 3] {
        self.stencil(x).map_or([0.0; 3], |s| self.rgb_at(&s))
    }

    /// One trilinear stencil for both (the same values as [`Self::density`], [`Self::rgb`]).
    fn density_then_rgb(&self, x: &Point3<f64>) -> (f64, Option<[f64; 3]>) {
        self.stencil(x).map_or((0.0, None), |s| {
            let sigma = self.density_at(&s);
            (sigma, (sigma > 0.0).then(|| self.rgb_at(&s)))
        })
    }

    fn bbox(&self) -> Aabb {
        self.bbox
    }

    fn occupancy(&self) -> Option<GridOccupancy> {
        Some(self.build_occupancy())
    }

    fn query_batch(&self, xs: &[Point3<f64>], out: &mut [(f64, [f64; 3])]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = self
                .stencil(x)
                .map_or((0.0, [0.0; 3]), |s| (self.density_at(&s), self.rgb_at(&s)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> Aabb {
        Aabb::new(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 2.0, 4.0))
    }

    /// A grid holding the affine field d(p) = 1 + x + 2y + 3z at its cell centres.
    fn affine_grid(dims: [usize; 3]) -> RadianceGrid {
        let f = |p: &Point3<f64>| 1.0 + p.x + 2.0 * p.y + 3.0 * p.z;
        let mut g = RadianceGrid {
            dims,
            bbox: unit_box(),
            density: vec![0.0; dims.iter().product()],
            rgb: vec![0.5; 3 * dims.iter().product::<usize>()],
            surface_density: None,
        };
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let i = g.index(x, y, z);
                    g.density[i] = f(&g.cell_center(x, y, z)) as f32;
                    g.rgb[3 * i] = (x as f32) / dims[0] as f32;
                }
            }
        }
        g.validate().unwrap();
        g
    }

    #[test]
    fn trilinear_reproduces_affine_fields_between_centres() {
        let g = affine_grid([4, 5, 6]);
        let h = g.cell_size();
        for p in [
            Point3::new(0.3, 0.7, 1.9),
            Point3::new(0.5, 1.0, 2.0),
            g.cell_center(1, 2, 3),
        ] {
            let expect = 1.0 + p.x + 2.0 * p.y + 3.0 * p.z;
            assert!((g.density(&p) - expect).abs() < 1e-5, "{p:?}");
        }
        // Beyond the outermost centres the value is clamped to the centre's.
        let corner = Point3::new(0.01, 0.01, 0.01);
        let c0 = g.cell_center(0, 0, 0);
        let expect = 1.0 + c0.x + 2.0 * c0.y + 3.0 * c0.z;
        assert!((g.density(&corner) - expect).abs() < 1e-5);
        assert!(h.x > 0.0);
        // Outside the box: empty.
        assert_eq!(g.density(&Point3::new(-0.01, 1.0, 1.0)), 0.0);
        assert_eq!(g.rgb(&Point3::new(0.5, 2.01, 1.0)), [0.0; 3]);
        assert_eq!(g.density(&Point3::new(f64::NAN, 1.0, 1.0)), 0.0);
    }

    #[test]
    fn colour_interpolates_and_batch_agrees() {
        let g = affine_grid([4, 1, 1]);
        let p = Point3::new(0.5, 1.0, 2.0); // halfway between x-centres 1 and 2
        assert!((g.rgb(&p)[0] - 0.375).abs() < 1e-6);
        assert!((g.rgb(&p)[1] - 0.5).abs() < 1e-6);
        let xs = [p, Point3::new(0.9, 0.1, 3.9), Point3::new(5.0, 0.0, 0.0)];
        let mut out = [(0.0, [0.0; 3]); 3];
        g.query_batch(&xs, &mut out);
        for (x, o) in xs.iter().zip(out) {
            assert_eq!(o, (g.density(x), g.rgb(x)));
        }
    }

    #[test]
    fn new_rejects_invalid_grids() {
        let ok = |d: Vec<f32>, c: Vec<f32>, dims, bbox| RadianceGrid::new(dims, bbox, d, c);
        let b = unit_box();
        assert!(ok(vec![1.0; 8], vec![0.0; 24], [2, 2, 2], b).is_ok());
        let cases = [
            ok(vec![], vec![], [0, 2, 2], b),
            ok(vec![1.0; 7], vec![0.0; 24], [2, 2, 2], b),
            ok(vec![1.0; 8], vec![0.0; 23], [2, 2, 2], b),
            ok(vec![-1.0; 8], vec![0.0; 24], [2, 2, 2], b),
            ok(vec![f32::NAN; 8], vec![0.0; 24], [2, 2, 2], b),
            ok(vec![1.0; 8], vec![f32::INFINITY; 24], [2, 2, 2], b),
            ok(
                vec![1.0; 8],
                vec![0.0; 24],
                [2, 2, 2],
                Aabb::new(b.min, Point3::new(1.0, 0.0, 1.0)),
            ),
            ok(vec![1.0; 8], vec![0.0; 24], [usize::MAX, 2, 2], b),
        ];
        for c in cases {
            let msg = c.unwrap_err().to_string();
            assert!(
                msg.starts_with("radiance grid:") && !msg.contains('\n'),
                "{msg}"
            );
        }
    }

    #[test]
    fn occupancy_reports_zero_only_where_every_point_has_zero_density() {
        let mut g = affine_grid([7, 6, 5]);
        // A sparse pattern of occupied centres.
        for (i, d) in g.density.iter_mut().enumerate() {
            *d = if (i * 7919) % 13 == 0 { 2.0 } else { 0.0 };
        }
        let occupancy = g.occupancy().unwrap();
        let (lo, e) = (g.bbox.min, g.bbox.extent());
        let (mut zero, mut nonzero) = (0, 0);
        for n in 0..3000 {
            let t = n as f64;
            let corner = |s: f64| {
                std::array::from_fn(|a| {
                    let u = (t * [0.618_034, 0.414_214, 0.732_051][a] + s).fract();
                    lo[a] + e[a] * (1.4 * u - 0.2)
                })
            };
            let (a, b): ([f64; 3], [f64; 3]) =
                (corner(0.0), corner(0.05 + 0.1 * (t * 0.3).fract()));
            let (bl, bh) = (
                std::array::from_fn(|k| a[k].min(b[k])),
                std::array::from_fn(|k| a[k].max(b[k])),
            );
            // The largest density on a 6³ lattice of the box, corners included.
            let most = (0..216)
                .map(|m| {
                    let f = [m % 6, (m / 6) % 6, m / 36].map(|v| v as f64 / 5.0);
                    let p: [f64; 3] = std::array::from_fn(|k| bl[k] + f[k] * (bh[k] - bl[k]));
                    g.density(&Point3::from(p))
                })
                .fold(0.0, f64::max);
            if occupancy.is_zero_in(bl, bh) {
                assert_eq!(most, 0.0, "box {bl:?}..{bh:?}");
                zero += 1;
            } else {
                nonzero += 1;
            }
        }
        assert!(zero > 100 && nonzero > 100, "{zero} zero, {nonzero} not");
        // A point box at an occupied centre is not zero; NaN bounds never are.
        let i = g.density.iter().position(|&d| d > 0.0).unwrap();
        let [nx, ny, _] = g.dims;
        let c = g.cell_center(i % nx, (i / nx) % ny, i / (nx * ny));
        assert!(!occupancy.is_zero_in([c.x, c.y, c.z], [c.x, c.y, c.z]));
        assert!(!occupancy.is_zero_in([f64::NAN; 3], [0.0; 3]));
    }

    #[test]
    fn from_field_samples_cell_centres() {
        let g = affine_grid([3, 4, 5]);
        let resampled = RadianceGrid::from_field(&g, [3, 4, 5], g.bbox).unwrap();
        assert_eq!(resampled.density, g.density);
        assert_eq!(resampled.rgb, g.rgb);
    }
}
