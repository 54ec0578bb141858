//! Meshes as radiance fields: [`MeshField`] answers density/colour queries on a mesh exactly,
//! and [`voxelize`] bakes a mesh into a [`RadianceGrid`].
//!
//! Density is a hard indicator of the inside (generalized winding number ≥ ½, see
//! [`crate::winding`]) scaled by [`INSIDE_DENSITY`]; colour is the mesh colour
//! ([`TriangleMesh::colour_at`]: texture at the interpolated UV, …) at the closest surface point.

use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::Point3;
use pienerf_runtime::field::{Aabb, RadianceField, RadianceGrid};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::mesh::TriangleMesh;
use crate::winding::{INSIDE_THRESHOLD, TriangleBvh};

/// Density σ inside a mesh, per scene unit of length. Over one ray-marching step δ the opacity
/// is α = 1 − exp(−σδ); for an object about one scene unit across marched in 128 steps,
/// σδ ≈ 7.8 and α ≈ 0.9996, i.e. the surface is opaque within one step. (Scenes much smaller
/// than a unit should be rescaled; Spot is ~1 unit = 1 m.)
pub const INSIDE_DENSITY: f64 = 1000.0;

/// Empty cells added on every side of the mesh bbox by [`voxelize`].
pub const MARGIN_CELLS: usize = 2;

/// Subsamples per axis in a cell crossed by the surface (2 → 2³ = 8 winding-number queries),
/// so that the density of boundary cells is the inside fraction (anti-aliased edges).
pub const SUBSAMPLES_PER_AXIS: usize = 2;

/// Smallest accepted `resolution` of [`voxelize`] (cells along the longest bbox edge).
pub const MIN_RESOLUTION: usize = 2;

/// Largest accepted `resolution` of [`voxelize`]; 2048³ f32 cells would already be 32 GiB.
pub const MAX_RESOLUTION: usize = 2048;

/// Progress callback `(done, total)`; see [`voxelize_with_progress`] for the units.
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// A triangle mesh seen as a radiance field, exact at every point (no grid).
///
/// σ(x) = [`INSIDE_DENSITY`] where the winding number w(x) ≥ ½ and x lies in the mesh bbox,
/// else 0; rgb(x) = mesh colour at the surface point closest to x.
#[derive(Clone, Debug)]
pub struct MeshField {
    mesh: TriangleMesh,
    bvh: TriangleBvh,
    bbox: Aabb,
}

impl MeshField {
    /// Validates the mesh ([`TriangleMesh::validate`]) and builds its BVH.
    pub fn new(mesh: TriangleMesh) -> Result<Self> {
        mesh.validate()?;
        let bvh = TriangleBvh::new(&mesh);
        let bbox = mesh.bbox();
        Ok(Self { mesh, bvh, bbox })
    }

    pub fn mesh(&self) -> &TriangleMesh {
        &self.mesh
    }

    pub fn bvh(&self) -> &TriangleBvh {
        &self.bvh
    }

    /// Whether `x` is inside: in the bbox and w(x) ≥ [`INSIDE_THRESHOLD`].
    pub fn is_inside(&self, x: [f64; 3]) -> bool {
        self.bbox.contains(&x.into()) && self.bvh.winding_number(x) >= INSIDE_THRESHOLD
    }

    /// Mesh colour at the surface point closest to `x`, in [0, 1].
    pub fn surface_colour(&self, x: [f64; 3]) -> [f32; 3] {
        match self.bvh.closest_point(x) {
            Some(c) => self.mesh.colour_at(c.triangle, c.barycentric),
            None => crate::mesh::DEFAULT_GREY,
        }
    }
}

impl RadianceField for MeshField {
    fn density(&self, x: &Point3<f64>) -> f64 {
        if self.is_inside(x.coords.into()) { INSIDE_DENSITY } else { 0.0 }
    }

    fn rgb(&self, x: &Point3<f64>) -> [f64; 3] {
        self.surface_colour(x.coords.into()).map(f64::from)
    }

    fn bbox(&self) -> Aabb {
        self.bbox
    }

    fn density_batch(&self, xs: &[Point3<f64>], out: &mut [f64]) {
        out.par_iter_mut().zip(xs.par_iter()).for_each(|(o, x)| *o = self.density(x));
    }

    fn query_batch(&self, xs: &[Point3<f64>], out: &mut [(f64, [f64; 3])]) {
        out.par_iter_mut()
            .zip(xs.par_iter())
            .for_each(|(o, x)| *o = (self.density(x), self.rgb(x)));
    }
}

/// The cubic-cell grid [`voxelize`] fills: `dims` cells of edge `h` from corner `min`.
#[derive(Clone, Copy, Debug)]
struct Frame {
    dims: [usize; 3],
    min: [f64; 3],
    h: f64,
}

impl Frame {
    /// `resolution` cells along the longest bbox edge, [`MARGIN_CELLS`] more on each side,
    /// centred on the bbox.
    fn new(bbox: &Aabb, resolution: usize) -> Self {
        let ext = bbox.extent();
        let h = ext.max() / resolution as f64;
        let centre = bbox.center();
        let dims: [usize; 3] =
            std::array::from_fn(|k| ((ext[k] / h).ceil() as usize).clamp(1, resolution) + 2 * MARGIN_CELLS);
        let min = std::array::from_fn(|k| centre[k] - 0.5 * h * dims[k] as f64);
        Self { dims, min, h }
    }

    fn cell_count(&self) -> usize {
        self.dims.iter().product()
    }

    /// Linear index of cell (x, y, z), z-major like [`RadianceGrid`].
    fn index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    /// Cell (x, y, z) of linear index `i`.
    fn cell(&self, i: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [i % nx, (i / nx) % ny, i / (nx * ny)]
    }

    /// Point at fractional position `f` ∈ [0, 1]³ within cell `c` (½ = centre).
    fn point(&self, c: [usize; 3], f: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| self.min[k] + (c[k] as f64 + f[k]) * self.h)
    }

    /// Cell containing `p` along axis `k`, clamped to the grid.
    fn cell_along(&self, p: f64, k: usize) -> usize {
        (((p - self.min[k]) / self.h).floor().max(0.0) as usize).min(self.dims[k] - 1)
    }

    fn bbox(&self) -> Aabb {
        let max = std::array::from_fn(|k| self.min[k] + self.h * self.dims[k] as f64);
        Aabb::new(self.min.into(), max.into())
    }
}

/// Voxelizes `mesh` (see [`voxelize_with_progress`]) without progress reports.
pub fn voxelize(mesh: &TriangleMesh, resolution: usize) -> Result<RadianceGrid> {
    voxelize_with_progress(mesh, resolution, None)
}

/// Bakes `mesh` into a radiance grid of cubic cells.
///
/// `resolution` cells span the longest edge of the mesh bbox (cell edge h = longest / resolution);
/// the grid is centred on the bbox with [`MARGIN_CELLS`] empty cells on every side. Density per
/// cell = [`INSIDE_DENSITY`] × inside fraction: cells touched by a triangle's bounding box take
/// [`SUBSAMPLES_PER_AXIS`]³ winding-number samples, all others one at the centre (so only a
/// w = ½ boundary across a large opening of an open mesh, away from any triangle, is not
/// anti-aliased). rgb per cell = mesh colour at the surface point closest to the cell centre,
/// computed for cells with density > 0 and their 26 neighbours (what trilinear lookups near the
/// surface touch); other cells are black (0, 0, 0).
///
/// `progress(done, total)` is called from worker threads after each z-slice of each of the two
/// passes (density, colour): total = 2·nz.
pub fn voxelize_with_progress(
    mesh: &TriangleMesh,
    resolution: usize,
    progress: Option<Progress>,
) -> Result<RadianceGrid> {
    if !(MIN_RESOLUTION..=MAX_RESOLUTION).contains(&resolution) {
        return Err(Error::Invalid(format!(
            "voxelize: resolution {resolution} outside {MIN_RESOLUTION}..={MAX_RESOLUTION}"
        )));
    }
    mesh.validate()?;
    let bvh = TriangleBvh::new(mesh);
    let frame = Frame::new(&mesh.bbox(), resolution);
    let counter = SliceCounter { done: AtomicUsize::new(0), total: 2 * frame.dims[2], progress };
    let surface = surface_cells(mesh, &frame);
    let density = densities(&bvh, &frame, &surface, &counter);
    let rgb = colours(mesh, &bvh, &frame, &density, &counter);
    Ok(RadianceGrid { dims: frame.dims, bbox: frame.bbox(), density, rgb })
}

/// Counts finished z-slices and forwards them to the progress callback.
struct SliceCounter<'a> {
    done: AtomicUsize,
    total: usize,
    progress: Option<Progress<'a>>,
}

impl SliceCounter<'_> {
    fn tick(&self) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(p) = self.progress {
            p(done, self.total);
        }
    }
}

/// Marks every cell overlapped by the bounding box of some triangle.
fn surface_cells(mesh: &TriangleMesh, frame: &Frame) -> Vec<bool> {
    let mut mark = vec![false; frame.cell_count()];
    for t in 0..mesh.triangles.len() {
        let p = mesh.triangle_points(t);
        let range = |k: usize| {
            let (lo, hi) = (p[0][k].min(p[1][k]).min(p[2][k]), p[0][k].max(p[1][k]).max(p[2][k]));
            frame.cell_along(lo, k)..=frame.cell_along(hi, k)
        };
        for z in range(2) {
            for y in range(1) {
                for x in range(0) {
                    mark[frame.index([x, y, z])] = true;
                }
            }
        }
    }
    mark
}

/// Density of every cell (z-slices in parallel).
fn densities(bvh: &TriangleBvh, frame: &Frame, surface: &[bool], counter: &SliceCounter) -> Vec<f32> {
    let slice = frame.dims[0] * frame.dims[1];
    let mut density = vec![0f32; frame.cell_count()];
    density.par_chunks_mut(slice).enumerate().for_each(|(z, out)| {
        for (j, o) in out.iter_mut().enumerate() {
            let i = z * slice + j;
            let fraction = inside_fraction(bvh, frame, frame.cell(i), surface[i]);
            *o = (INSIDE_DENSITY * fraction) as f32;
        }
        counter.tick();
    });
    density
}

/// Inside fraction of cell `c`: [`SUBSAMPLES_PER_AXIS`]³ samples at the centres of its
/// sub-cells if `subsample`, else the centre alone.
fn inside_fraction(bvh: &TriangleBvh, frame: &Frame, c: [usize; 3], subsample: bool) -> f64 {
    if !subsample {
        return f64::from(u8::from(bvh.is_inside(frame.point(c, [0.5; 3]))));
    }
    let n = SUBSAMPLES_PER_AXIS;
    let offset = |i: usize| (i as f64 + 0.5) / n as f64;
    let mut inside = 0usize;
    for i in 0..n * n * n {
        let f = [offset(i % n), offset((i / n) % n), offset(i / (n * n))];
        inside += usize::from(bvh.is_inside(frame.point(c, f)));
    }
    inside as f64 / (n * n * n) as f64
}

/// Cell colours `[cells][3]`: the closest-surface-point colour where needed (see
/// [`voxelize_with_progress`]), else 0.
fn colours(mesh: &TriangleMesh, bvh: &TriangleBvh, frame: &Frame, density: &[f32], counter: &SliceCounter) -> Vec<f32> {
    let slice = frame.dims[0] * frame.dims[1];
    let mut rgb = vec![0f32; 3 * frame.cell_count()];
    rgb.par_chunks_mut(3 * slice).enumerate().for_each(|(z, out)| {
        for (j, o) in out.chunks_exact_mut(3).enumerate() {
            let c = frame.cell(z * slice + j);
            if near_occupied(frame, density, c) {
                let colour = bvh.closest_point(frame.point(c, [0.5; 3])).map(|cp| mesh.colour_at(cp.triangle, cp.barycentric));
                o.copy_from_slice(&colour.unwrap_or(crate::mesh::DEFAULT_GREY));
            }
        }
        counter.tick();
    });
    rgb
}

/// Whether cell `c` or one of its 26 neighbours has non-zero density.
fn near_occupied(frame: &Frame, density: &[f32], c: [usize; 3]) -> bool {
    let span = |k: usize| c[k].saturating_sub(1)..=(c[k] + 1).min(frame.dims[k] - 1);
    span(2).any(|z| span(1).any(|y| span(0).any(|x| density[frame.index([x, y, z])] > 0.0)))
}
