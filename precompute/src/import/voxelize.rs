//! Meshes as radiance fields: [`MeshField`] answers density/colour queries on a mesh exactly,
//! and [`voxelize`] bakes a mesh into a [`RadianceGrid`].
//!
//! Density is a hard indicator of the inside (generalized winding number ≥ ½, see
//! [`crate::import::winding`]) scaled by [`INSIDE_DENSITY`]; colour is the mesh colour
//! ([`TriangleMesh::colour_at`]: texture at the interpolated UV, …) at the closest surface point.

use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::Point3;
use pienerf_runtime::field::{Aabb, RadianceField, RadianceGrid};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::import::mesh::TriangleMesh;
use crate::import::winding::{INSIDE_THRESHOLD, TriangleBvh};

/// Density σ inside a mesh, per scene unit of length. Over one ray-marching step δ the opacity
/// is α = 1 − exp(−σδ); for an object about one scene unit across marched in 128 steps,
/// σδ ≈ 7.8 and α ≈ 0.9996, i.e. the surface is opaque within one step. (Scenes much smaller
/// than a unit should be rescaled; Spot is ~1 unit = 1 m.)
pub const INSIDE_DENSITY: f64 = 1000.0;

/// A box counts as clear of the surface when its centre's squared distance to it exceeds the
/// squared half-diagonal by this factor (a margin against rounding in the distance).
const UNIFORM_MARGIN: f64 = 1.0 + 1e-6;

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
    /// [`TriangleMesh::is_closed`]: the inside is then constant away from the surface.
    closed: bool,
}

impl MeshField {
    /// Validates the mesh ([`TriangleMesh::validate`]) and builds its BVH.
    pub fn new(mesh: TriangleMesh) -> Result<Self> {
        mesh.validate()?;
        let bvh = TriangleBvh::new(&mesh);
        let bbox = mesh.bbox();
        let closed = mesh.is_closed();
        Ok(Self {
            mesh,
            bvh,
            bbox,
            closed,
        })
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
            None => crate::import::mesh::DEFAULT_GREY,
        }
    }
}

impl RadianceField for MeshField {
    fn density(&self, x: &Point3<f64>) -> f64 {
        if self.is_inside(x.coords.into()) {
            INSIDE_DENSITY
        } else {
            0.0
        }
    }

    fn rgb(&self, x: &Point3<f64>) -> [f64; 3] {
        self.surface_colour(x.coords.into()).map(f64::from)
    }

    fn bbox(&self) -> Aabb {
        self.bbox
    }

    /// Zero on boxes outside the mesh bbox. For a closed mesh, a box whose centre is farther
    /// from the surface than its half-diagonal does not meet the surface, so it is wholly inside
    /// or wholly outside: one closest-point and one winding-number query instead of a grid of
    /// them. Open meshes (whose generalised winding number varies smoothly) answer `None`.
    fn uniform_density(&self, lo: [f64; 3], hi: [f64; 3]) -> Option<f64> {
        if (0..3).any(|a| hi[a] < self.bbox.min[a] || lo[a] > self.bbox.max[a]) {
            return Some(0.0);
        }
        if !self.closed {
            return None;
        }
        let centre: [f64; 3] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
        let half_diagonal2: f64 = (0..3).map(|a| (0.5 * (hi[a] - lo[a])).powi(2)).sum();
        let d2 = self.bvh.closest_point(centre)?.distance_squared;
        (d2 > half_diagonal2 * UNIFORM_MARGIN).then(|| self.density(&centre.into()))
    }

    fn density_batch(&self, xs: &[Point3<f64>], out: &mut [f64]) {
        out.par_iter_mut()
            .zip(xs.par_iter())
            .for_each(|(o, x)| *o = self.density(x));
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
    /// The mesh bbox (outside it the density is 0, as in [`MeshField`]).
    mesh_bbox: Aabb,
}

impl Frame {
    /// `resolution` cells along the longest bbox edge, [`MARGIN_CELLS`] more on each side,
    /// centred on the bbox.
    fn new(bbox: &Aabb, resolution: usize) -> Self {
        let ext = bbox.extent();
        let h = ext.max() / resolution as f64;
        let centre = bbox.center();
        let dims: [usize; 3] = std::array::from_fn(|k| {
            ((ext[k] / h).ceil() as usize).clamp(1, resolution) + 2 * MARGIN_CELLS
        });
        let min = std::array::from_fn(|k| centre[k] - 0.5 * h * dims[k] as f64);
        Self {
            dims,
            min,
            h,
            mesh_bbox: *bbox,
        }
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

/// Bytes per grid cell [`voxelize`] holds at its peak: density and rgb (16), the surface-cell
/// marks and region labels (8), ×1.25 for the allocator.
pub const BYTES_PER_CELL: f64 = 30.0;

/// Cells and estimated peak memory (bytes, [`BYTES_PER_CELL`]) of voxelizing a mesh with
/// bounding box `bbox` at `resolution`, without doing it.
pub fn estimate(bbox: &Aabb, resolution: usize) -> (usize, f64) {
    let cells = Frame::new(bbox, resolution.max(1)).cell_count();
    (cells, cells as f64 * BYTES_PER_CELL)
}

/// Voxelizes `mesh` (see [`voxelize_with_progress`]) without progress reports.
pub fn voxelize(mesh: &TriangleMesh, resolution: usize) -> Result<RadianceGrid> {
    voxelize_with_progress(mesh, resolution, None)
}

/// Bakes `mesh` into a radiance grid of cubic cells.
///
/// `resolution` cells span the longest edge of the mesh bbox (cell edge h = longest / resolution);
/// the grid is centred on the bbox with [`MARGIN_CELLS`] empty cells on every side. Density per
/// cell = [`INSIDE_DENSITY`] × inside fraction (inside as for [`MeshField`]): cells the surface
/// may cross (overlapped by a triangle's bbox, centre within half a cell diagonal of the
/// surface) take [`SUBSAMPLES_PER_AXIS`]³ winding-number samples; the others are wholly inside
/// or outside, decided by one query per connected region of them for a closed
/// mesh ([`TriangleMesh::is_closed`]) and by a query at each cell centre otherwise (so only a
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
    let counter = SliceCounter {
        done: AtomicUsize::new(0),
        total: 2 * frame.dims[2],
        progress,
    };
    let surface = surface_cells(mesh, &bvh, &frame);
    let density = densities(&bvh, &frame, &surface, mesh.is_closed(), &counter);
    let rgb = colours(mesh, &bvh, &frame, &density, &counter);
    Ok(RadianceGrid {
        dims: frame.dims,
        bbox: frame.bbox(),
        density,
        rgb,
        surface_density: Some(INSIDE_DENSITY / 2.0),
    })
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

/// Marks the cells the surface may cross: cells overlapped by some triangle's bounding box
/// whose centre is within half a cell diagonal (h·√3/2) of the surface. Every cell the surface
/// actually crosses is marked.
fn surface_cells(mesh: &TriangleMesh, bvh: &TriangleBvh, frame: &Frame) -> Vec<bool> {
    let mut mark = vec![false; frame.cell_count()];
    for t in 0..mesh.triangles.len() {
        let p = mesh.triangle_points(t);
        let range = |k: usize| {
            let (lo, hi) = (
                p[0][k].min(p[1][k]).min(p[2][k]),
                p[0][k].max(p[1][k]).max(p[2][k]),
            );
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
    let reach2 = 0.75 * frame.h * frame.h;
    mark.par_iter_mut()
        .enumerate()
        .filter(|(_, m)| **m)
        .for_each(|(i, m)| {
            let centre = frame.point(frame.cell(i), [0.5; 3]);
            *m = bvh
                .closest_point(centre)
                .is_some_and(|c| c.distance_squared <= reach2);
        });
    mark
}

/// Density of every cell (z-slices in parallel).
fn densities(
    bvh: &TriangleBvh,
    frame: &Frame,
    surface: &[bool],
    closed: bool,
    counter: &SliceCounter,
) -> Vec<f32> {
    let slice = frame.dims[0] * frame.dims[1];
    let regions = closed.then(|| region_inside(bvh, frame, surface));
    let mut density = vec![0f32; frame.cell_count()];
    density
        .par_chunks_mut(slice)
        .enumerate()
        .for_each(|(z, out)| {
            for (j, o) in out.iter_mut().enumerate() {
                let i = z * slice + j;
                let fraction = match &regions {
                    _ if surface[i] => inside_fraction(bvh, frame, frame.cell(i)),
                    Some(inside) => f64::from(u8::from(inside[i])),
                    None => f64::from(u8::from(is_inside(
                        bvh,
                        frame,
                        frame.point(frame.cell(i), [0.5; 3]),
                    ))),
                };
                *o = (INSIDE_DENSITY * fraction) as f32;
            }
            counter.tick();
        });
    density
}

/// Inside test of [`MeshField`]: within the mesh bbox and w ≥ ½.
fn is_inside(bvh: &TriangleBvh, frame: &Frame, x: [f64; 3]) -> bool {
    frame.mesh_bbox.contains(&x.into()) && bvh.is_inside(x)
}

/// Inside fraction of cell `c` from [`SUBSAMPLES_PER_AXIS`]³ samples at its sub-cell centres.
fn inside_fraction(bvh: &TriangleBvh, frame: &Frame, c: [usize; 3]) -> f64 {
    let n = SUBSAMPLES_PER_AXIS;
    let offset = |i: usize| (i as f64 + 0.5) / n as f64;
    let mut inside = 0usize;
    for i in 0..n * n * n {
        let f = [offset(i % n), offset((i / n) % n), offset(i / (n * n))];
        inside += usize::from(is_inside(bvh, frame, frame.point(c, f)));
    }
    inside as f64 / (n * n * n) as f64
}

/// For a closed mesh: whether each cell untouched by triangles is inside, with one winding
/// query per connected (6-neighbour) region of such cells. Two face-adjacent untouched cells
/// cannot be separated by the surface, and a closed mesh's winding number only changes across
/// the surface, so the answer is constant per region. Surface cells read `false`.
fn region_inside(bvh: &TriangleBvh, frame: &Frame, surface: &[bool]) -> Vec<bool> {
    const UNSEEN: u32 = u32::MAX;
    let mut label = vec![UNSEEN; frame.cell_count()];
    let mut region_inside = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..label.len() {
        if surface[seed] || label[seed] != UNSEEN {
            continue;
        }
        let region = region_inside.len() as u32;
        region_inside.push(is_inside(
            bvh,
            frame,
            frame.point(frame.cell(seed), [0.5; 3]),
        ));
        label[seed] = region;
        stack.push(seed);
        while let Some(i) = stack.pop() {
            for j in face_neighbours(frame, i) {
                if !surface[j] && label[j] == UNSEEN {
                    label[j] = region;
                    stack.push(j);
                }
            }
        }
    }
    label
        .iter()
        .map(|&l| l != UNSEEN && region_inside[l as usize])
        .collect()
}

/// Linear indices of the (up to 6) face neighbours of cell `i`.
fn face_neighbours(frame: &Frame, i: usize) -> impl Iterator<Item = usize> + '_ {
    let c = frame.cell(i);
    (0..6).filter_map(move |m| {
        let (k, up) = (m / 2, m % 2 == 1);
        let mut n = c;
        if up {
            n[k] = (c[k] + 1 < frame.dims[k]).then_some(c[k] + 1)?;
        } else {
            n[k] = c[k].checked_sub(1)?;
        }
        Some(frame.index(n))
    })
}

/// Cell colours `[cells][3]`: the closest-surface-point colour where needed (see
/// [`voxelize_with_progress`]), else 0.
fn colours(
    mesh: &TriangleMesh,
    bvh: &TriangleBvh,
    frame: &Frame,
    density: &[f32],
    counter: &SliceCounter,
) -> Vec<f32> {
    let slice = frame.dims[0] * frame.dims[1];
    let mut rgb = vec![0f32; 3 * frame.cell_count()];
    rgb.par_chunks_mut(3 * slice)
        .enumerate()
        .for_each(|(z, out)| {
            for (j, o) in out.chunks_exact_mut(3).enumerate() {
                let c = frame.cell(z * slice + j);
                if near_occupied(frame, density, c) {
                    let colour = bvh
                        .closest_point(frame.point(c, [0.5; 3]))
                        .map(|cp| mesh.colour_at(cp.triangle, cp.barycentric));
                    o.copy_from_slice(&colour.unwrap_or(crate::import::mesh::DEFAULT_GREY));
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::mesh::obj::read_obj;
    use crate::import::mesh::tests::{barycentric, box_mesh, spot_path};
    use crate::import::mesh::{cross, sub};
    use pienerf_runtime::math::rng::SplitMix64;

    /// Σ density · cell volume / INSIDE_DENSITY: the volume the grid encloses.
    fn grid_volume(grid: &RadianceGrid) -> f64 {
        let e = grid.bbox.extent();
        let cell = e[0] * e[1] * e[2] / (grid.dims.iter().product::<usize>() as f64);
        grid.density.iter().map(|&d| f64::from(d)).sum::<f64>() * cell / INSIDE_DENSITY
    }

    #[test]
    fn uniform_density_only_for_boxes_clear_of_a_closed_surface() {
        let field = MeshField::new(box_mesh([0.0; 3], [1.0, 0.8, 0.6])).unwrap();
        let inside = field.uniform_density([0.4, 0.3, 0.2], [0.5, 0.4, 0.3]);
        assert_eq!(inside, Some(INSIDE_DENSITY));
        assert_eq!(
            field.uniform_density([1.2, 0.3, 0.2], [1.3, 0.4, 0.3]),
            Some(0.0)
        );
        // Clear of the surface: centre 0.1 from the face x = 1, half-diagonal 0.087.
        let near = field.uniform_density([0.85, 0.3, 0.2], [0.95, 0.4, 0.3]);
        assert_eq!(near, Some(INSIDE_DENSITY));
        // Centre 0.07 from it: the sphere test cannot rule out contact, so unknown.
        assert_eq!(
            field.uniform_density([0.88, 0.3, 0.2], [0.98, 0.4, 0.3]),
            None
        );
        assert_eq!(
            field.uniform_density([0.95, 0.3, 0.2], [1.05, 0.4, 0.3]),
            None
        );
        // An open mesh (one triangle missing) never claims uniformity inside its bbox.
        let mut open = box_mesh([0.0; 3], [1.0, 0.8, 0.6]);
        open.triangles.pop();
        let open = MeshField::new(open).unwrap();
        assert_eq!(open.uniform_density([0.4, 0.3, 0.2], [0.5, 0.4, 0.3]), None);
    }

    /// The mesh field seen only through `density`, without the uniform-box shortcut.
    struct Plain<'a>(&'a MeshField);

    impl RadianceField for Plain<'_> {
        fn density(&self, x: &Point3<f64>) -> f64 {
            self.0.density(x)
        }
        fn rgb(&self, x: &Point3<f64>) -> [f64; 3] {
            self.0.rgb(x)
        }
        fn bbox(&self) -> Aabb {
            self.0.bbox()
        }
    }

    #[test]
    fn sampling_with_the_uniform_shortcut_matches_full_sub_sampling() {
        let field = MeshField::new(read_obj(&spot_path()).unwrap()).unwrap();
        let opts = crate::sampling::SamplingOptions {
            spacing: Some(0.08),
            ..Default::default()
        };
        let (fast, _) = crate::sampling::sample_field(&field, &opts).unwrap();
        let (slow, _) = crate::sampling::sample_field(&Plain(&field), &opts).unwrap();
        assert_eq!(fast.len(), slow.len());
        for k in 0..fast.len() {
            assert_eq!(fast.volume[k], slow.volume[k], "IP {k} volume");
            for a in 0..3 {
                assert!((fast.position[k][a] - slow.position[k][a]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn cube_volume_and_layout() {
        // A box not aligned with the cells: 1 × 0.8 × 0.6 at an odd offset.
        let mesh = box_mesh([0.13, -0.41, 0.07], [1.13, 0.39, 0.67]);
        let calls = AtomicUsize::new(0);
        let last = AtomicUsize::new(0);
        let report = |done: usize, total: usize| {
            calls.fetch_add(1, Ordering::Relaxed);
            last.fetch_max(done * 1000 + total, Ordering::Relaxed);
        };
        let grid = voxelize_with_progress(&mesh, 32, Some(&report)).unwrap();
        let nz = grid.dims[2];
        assert_eq!(
            grid.dims,
            [
                32 + 2 * MARGIN_CELLS,
                26 + 2 * MARGIN_CELLS,
                20 + 2 * MARGIN_CELLS
            ]
        );
        assert_eq!(
            (calls.into_inner(), last.into_inner()),
            (2 * nz, 2 * nz * 1000 + 2 * nz)
        );
        let e = grid.bbox.extent();
        assert!(
            (0..3).all(|k| (e[k] / grid.dims[k] as f64 - 1.0 / 32.0).abs() < 1e-12),
            "cubic cells"
        );
        let v = grid_volume(&grid);
        println!(
            "box 0.48 voxelized at 32: volume {v:.5} ({:+.3}%)",
            (v / 0.48 - 1.0) * 100.0
        );
        assert!((v - 0.48).abs() < 0.02 * 0.48);
        // Border cells are empty and black; a central cell is full and grey.
        assert_eq!(grid.density[0], 0.0);
        let [nx, ny, _] = grid.dims;
        let centre = (nz / 2 * ny + ny / 2) * nx + nx / 2;
        assert_eq!(f64::from(grid.density[centre]), INSIDE_DENSITY);
        assert_eq!(
            &grid.rgb[3 * centre..3 * centre + 3],
            &crate::import::mesh::DEFAULT_GREY
        );
        assert_eq!(&grid.rgb[..3], &[0.0; 3]);
    }

    #[test]
    fn region_shortcut_matches_per_cell_queries() {
        let mesh = read_obj(&spot_path()).unwrap();
        let bvh = TriangleBvh::new(&mesh);
        let frame = Frame::new(&mesh.bbox(), 40);
        let counter = SliceCounter {
            done: AtomicUsize::new(0),
            total: 0,
            progress: None,
        };
        let surface = surface_cells(&mesh, &bvh, &frame);
        let by_region = densities(&bvh, &frame, &surface, true, &counter);
        let by_cell = densities(&bvh, &frame, &surface, false, &counter);
        let full = by_cell
            .iter()
            .filter(|&&d| f64::from(d) == INSIDE_DENSITY)
            .count();
        assert!(full > 1000);
        assert_eq!(by_region, by_cell);
    }

    #[test]
    fn open_box_voxelizes_to_about_the_box() {
        let mut mesh = box_mesh([0.0; 3], [1.0; 3]);
        mesh.triangles
            .retain(|t| !t.iter().all(|&i| mesh.vertices[i as usize][2] == 1.0));
        assert!(!mesh.is_closed());
        let grid = voxelize(&mesh, 24).unwrap();
        let v = grid_volume(&grid);
        println!("open box (top face missing) at 24: volume {v:.4}");
        assert!((v - 1.0).abs() < 0.05, "{v}");
    }

    #[test]
    fn rejects_bad_settings() {
        let mesh = box_mesh([0.0; 3], [1.0; 3]);
        assert!(matches!(voxelize(&mesh, 1), Err(Error::Invalid(_))));
        assert!(matches!(
            voxelize(&mesh, MAX_RESOLUTION + 1),
            Err(Error::Invalid(_))
        ));
        let mut flat = mesh.clone();
        flat.vertices.iter_mut().for_each(|v| v[2] = 0.0);
        assert!(matches!(voxelize(&flat, 8), Err(Error::Invalid(_))));
        assert!(MeshField::new(flat).is_err());
    }

    #[test]
    fn mesh_field_density_and_batches() {
        let field = MeshField::new(box_mesh([0.0; 3], [1.0; 3])).unwrap();
        let xs = [
            Point3::new(0.5, 0.5, 0.5),
            Point3::new(0.99, 0.01, 0.5),
            Point3::new(1.01, 0.5, 0.5),
            Point3::new(-3.0, 0.0, 0.0),
        ];
        let mut d = [0.0; 4];
        field.density_batch(&xs, &mut d);
        assert_eq!(d, [INSIDE_DENSITY, INSIDE_DENSITY, 0.0, 0.0]);
        let mut q = [(0.0, [0.0; 3]); 4];
        field.query_batch(&xs, &mut q);
        assert!(
            q.iter()
                .zip(&d)
                .all(|(a, b)| a.0 == *b && a.1 == [0.8f32 as f64; 3])
        );
    }

    /// Spot: the grid's colours just inside the surface match the texture.
    #[test]
    fn spot_colours_match_texture() {
        let mesh = read_obj(&spot_path()).unwrap();
        let field = MeshField::new(mesh.clone()).unwrap();
        let resolution = 96;
        let grid = voxelize(&mesh, resolution).unwrap();
        let v = grid_volume(&grid);
        let exact = mesh.signed_volume();
        println!(
            "Spot at {resolution}: grid volume {v:.4} vs mesh {exact:.4} ({:+.2}%)",
            (v / exact - 1.0) * 100.0
        );
        assert!((v / exact - 1.0).abs() < 0.01);
        let h = grid.bbox.extent()[0] / grid.dims[0] as f64;
        let mut rng = SplitMix64::new(5);
        let (mut grid_err, mut field_err, n) = (0.0f64, 0.0f64, 500);
        for _ in 0..n {
            let t = (rng.uniform() * mesh.triangles.len() as f64) as usize;
            let bary = barycentric(&mut rng, 0.05);
            let p = mesh.triangle_points(t);
            let x: [f64; 3] =
                std::array::from_fn(|k| bary[0] * p[0][k] + bary[1] * p[1][k] + bary[2] * p[2][k]);
            let texture = mesh.colour_at(t, bary);
            let exact = field.rgb(&x.into());
            field_err = field_err.max(
                (0..3)
                    .map(|k| (exact[k] - f64::from(texture[k])).abs())
                    .fold(0.0, f64::max),
            );
            // Cell containing the point half a cell inside along the normal.
            let nrm = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let len = nrm.iter().map(|c| c * c).sum::<f64>().sqrt();
            let cell: [usize; 3] = std::array::from_fn(|k| {
                let y = x[k] - 0.5 * h * nrm[k] / len;
                ((y - grid.bbox.min[k]) / h).floor() as usize
            });
            let i = (cell[2] * grid.dims[1] + cell[1]) * grid.dims[0] + cell[0];
            grid_err += (0..3)
                .map(|k| f64::from((grid.rgb[3 * i + k] - texture[k]).abs()))
                .sum::<f64>()
                / 3.0;
        }
        let mae = grid_err / f64::from(n);
        println!(
            "Spot at {resolution}: grid colour mean abs error {mae:.4} per channel; MeshField max error {field_err:.1e}"
        );
        assert!(field_err < 1e-6, "exact field colour off by {field_err}");
        assert!(mae < 0.08, "grid colour error {mae}");
    }
}
