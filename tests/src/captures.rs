//! Synthetic captured scenes, built like real ones: an object's surface as flat splats (Spot,
//! or a torus), a textured ground square under it, a far background sphere, floaters around
//! the object and low-opacity noise — written as an Inria 3DGS `.ply` ([`write_capture`]), or
//! the same scene as a radiance grid whose density sits on the surfaces
//! ([`write_grid_capture`]). Deterministic for a given seed. Scene units; up is +y and the
//! object stands on the ground plane `y = ground_height`.
//!
//! `cargo bench -p pienerf-tests --bench studies -- make_capture` writes both shapes to
//! `target/captures/`.

use std::ops::Range;
use std::path::{Path, PathBuf};

use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_precompute::import::voxelize::MeshField;
use pienerf_runtime::field::gaussians::{SH_C0, SH_REST};
use pienerf_runtime::field::grid::RadianceGrid;
use pienerf_runtime::field::{Aabb, RadianceField};
use pienerf_runtime::io::ply::write::write_ply;
use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};
use pienerf_runtime::math::rng::SplitMix64;

use crate::spot_obj;
use crate::spot_splats::{SplatColour, cumulative_areas, property_names, splat_row};

/// The captured object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    /// The bundled Spot mesh, as it is.
    Spot,
    /// A torus lying flat (major radius [`TORUS_MAJOR`], minor [`TORUS_MINOR`]), its hole
    /// along +y.
    Torus,
}

/// Major radius of the torus, scene units.
pub const TORUS_MAJOR: f64 = 0.35;
/// Minor (tube) radius of the torus, scene units.
pub const TORUS_MINOR: f64 = 0.15;

/// What a synthetic capture holds.
#[derive(Clone, Copy, Debug)]
pub struct CaptureSpec {
    pub shape: Shape,
    /// Splats on the object's surface.
    pub object_splats: usize,
    /// Small semi-transparent splats around the object (outside its box grown by
    /// [`FLOATER_GAP`] of its size).
    pub floaters: usize,
    /// Splats too transparent to occupy anything (opacity < 0.05).
    pub noise: usize,
    /// Splats on the background sphere of radius [`BACKGROUND_RADIUS`] × the object's size.
    pub background: usize,
    pub seed: u64,
}

impl CaptureSpec {
    /// The capture of the issue: 40k object splats, 500 floaters, 2000 noise splats, 6000
    /// background splats.
    pub fn issue(shape: Shape) -> Self {
        Self {
            shape,
            object_splats: 40_000,
            floaters: 500,
            noise: 2_000,
            background: 6_000,
            seed: 16,
        }
    }
}

/// Floaters stay this fraction of the object's size outside its box.
pub const FLOATER_GAP: f64 = 0.06;
/// The background sphere's radius, in object sizes.
pub const BACKGROUND_RADIUS: f64 = 8.0;
/// The ground square's side, in object sizes.
pub const GROUND_SIDE: f64 = 2.5;

/// A part of a capture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    Object,
    Ground,
    Background,
    Floaters,
    Noise,
}

/// A written capture.
#[derive(Clone, Debug)]
pub struct CaptureFixture {
    /// The capture (`.ply` or `.h5`).
    pub path: PathBuf,
    /// The object's closed mesh, placed as in the capture (the solid-mesh reference).
    pub mesh: PathBuf,
    /// The object's box, scene units.
    pub object_min: [f64; 3],
    pub object_max: [f64; 3],
    /// The ground plane's height along +y.
    pub ground_height: f64,
    /// Splat index ranges of each part in file order (empty for a grid).
    pub parts: Vec<(Part, Range<usize>)>,
}

impl CaptureFixture {
    /// The object's largest box edge, scene units.
    pub fn size(&self) -> f64 {
        (0..3)
            .map(|a| self.object_max[a] - self.object_min[a])
            .fold(0.0, f64::max)
    }

    /// The crop a user would draw: the object's box grown by 15% of its size, reaching 10%
    /// below the ground (so it holds the ground patch under the object and a few floaters).
    pub fn crop(&self) -> [f64; 6] {
        let m = 0.15 * self.size();
        [
            self.object_min[0] - m,
            self.ground_height - 0.1 * self.size(),
            self.object_min[2] - m,
            self.object_max[0] + m,
            self.object_max[1] + m,
            self.object_max[2] + m,
        ]
    }

    /// The index range of `part`.
    pub fn range(&self, part: Part) -> Range<usize> {
        self.parts
            .iter()
            .find(|(p, _)| *p == part)
            .map_or(0..0, |(_, r)| r.clone())
    }
}

/// A closed, outward-oriented torus mesh lying on `y = 0` (`nu` × `nv` quads).
pub fn torus_mesh(nu: usize, nv: usize) -> TriangleMesh {
    let (big, small) = (TORUS_MAJOR, TORUS_MINOR);
    let tau = std::f64::consts::TAU;
    let mut vertices = Vec::with_capacity(nu * nv);
    for i in 0..nu {
        for j in 0..nv {
            let (u, v) = (tau * i as f64 / nu as f64, tau * j as f64 / nv as f64);
            let r = big + small * v.cos();
            vertices.push([r * u.cos(), small + small * v.sin(), r * u.sin()]);
        }
    }
    let id = |i: usize, j: usize| ((i % nu) * nv + j % nv) as u32;
    let mut triangles = Vec::with_capacity(2 * nu * nv);
    for i in 0..nu {
        for j in 0..nv {
            triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    let mut mesh = TriangleMesh {
        vertices,
        triangles,
        vertex_colors: None,
        corner_uvs: None,
        texture: None,
        diffuse: Some([0.85, 0.45, 0.2]),
    };
    mesh.orient_outward();
    mesh
}

/// The object's mesh and where it is written (Spot's own file, or `dir/torus.obj`).
fn object_mesh(dir: &Path, shape: Shape) -> (TriangleMesh, PathBuf) {
    match shape {
        Shape::Spot => {
            let path = spot_obj();
            let mesh = pienerf_precompute::import::mesh::obj::read_obj(&path).expect("read Spot");
            (mesh, path)
        }
        Shape::Torus => {
            let mesh = torus_mesh(96, 48);
            let path = dir.join("torus.obj");
            mesh.write_obj(&path).expect("write the torus");
            (mesh, path)
        }
    }
}

/// A flat splat's row: centre `p`, unit `normal`, tangential σ, flatness (normal σ / σ),
/// opacity, colour in [0, 1]; SH bands beyond DC zero.
fn flat_row(
    p: [f64; 3],
    normal: [f64; 3],
    sigma: f64,
    flatness: f64,
    opacity: f64,
    colour: [f64; 3],
) -> Vec<f64> {
    use nalgebra::{Rotation3, UnitQuaternion, Vector3};
    let n = Vector3::from(normal).normalize();
    let rot = Rotation3::rotation_between(&Vector3::z(), &n)
        .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
    let q = UnitQuaternion::from_rotation_matrix(&rot);
    let mut row = vec![p[0], p[1], p[2], n.x, n.y, n.z];
    row.extend(colour.iter().map(|&c| (c - 0.5) / SH_C0));
    row.extend(std::iter::repeat_n(0.0, 3 * SH_REST));
    row.extend([
        (opacity / (1.0 - opacity)).ln(),
        sigma.ln(),
        sigma.ln(),
        (flatness * sigma).ln(),
        q.w,
        q.i,
        q.j,
        q.k,
    ]);
    row
}

/// A point uniform in the box `[lo, hi]`.
fn in_box(rng: &mut SplitMix64, lo: [f64; 3], hi: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|a| lo[a] + (hi[a] - lo[a]) * rng.uniform())
}

/// Whether `p` lies in the box `[lo, hi]` grown by `m`.
fn near_box(p: [f64; 3], lo: [f64; 3], hi: [f64; 3], m: f64) -> bool {
    (0..3).all(|a| p[a] >= lo[a] - m && p[a] <= hi[a] + m)
}

/// Splat rows in [`property_names`] order, each part's index range, and the object's box.
type Rows = (Vec<Vec<f64>>, Vec<(Part, Range<usize>)>, [f64; 3], [f64; 3]);

/// The splat rows of every part, in file order.
fn capture_rows(mesh: &TriangleMesh, spec: &CaptureSpec) -> Rows {
    let b = mesh.bbox();
    let (lo, hi): ([f64; 3], [f64; 3]) = (b.min.into(), b.max.into());
    let size = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let ground = lo[1];
    let mut rng = SplitMix64::new(spec.seed);
    let mut rows = Vec::new();
    let mut parts = Vec::new();
    let mut push = |part: Part, new: Vec<Vec<f64>>, rows: &mut Vec<Vec<f64>>| {
        let start = rows.len();
        rows.extend(new);
        parts.push((part, start..rows.len()));
    };
    let (cumulative, area) = cumulative_areas(mesh);
    let sigma =
        crate::spot_splats::TANGENT_SIGMAS_PER_SPACING * (area / spec.object_splats as f64).sqrt();
    let object = (0..spec.object_splats)
        .map(|_| splat_row(mesh, &cumulative, (sigma, SplatColour::Mesh), &mut rng))
        .collect();
    push(Part::Object, object, &mut rows);
    // The ground: a jittered square lattice of flat splats 1.5× the object's spacing.
    let spacing = 1.5 * (area / spec.object_splats as f64).sqrt();
    let side = GROUND_SIDE * size;
    let n = (side / spacing).ceil() as usize;
    let mut ground_rows = Vec::with_capacity(n * n);
    for i in 0..n {
        for k in 0..n {
            let x = centre[0] - 0.5 * side + (i as f64 + 0.5 + 0.3 * rng.symmetric()) * spacing;
            let z = centre[2] - 0.5 * side + (k as f64 + 0.5 + 0.3 * rng.symmetric()) * spacing;
            let checker = ((x / (0.1 * size)).floor() + (z / (0.1 * size)).floor()) as i64 % 2;
            let colour = if checker == 0 {
                [0.55, 0.5, 0.4]
            } else {
                [0.35, 0.3, 0.25]
            };
            let sig = crate::spot_splats::TANGENT_SIGMAS_PER_SPACING * spacing;
            ground_rows.push(flat_row(
                [x, ground, z],
                [0.0, 1.0, 0.0],
                sig,
                0.1,
                0.95,
                colour,
            ));
        }
    }
    push(Part::Ground, ground_rows, &mut rows);
    let radius = BACKGROUND_RADIUS * size;
    let bg_sigma =
        0.8 * (4.0 * std::f64::consts::PI * radius * radius / spec.background as f64).sqrt();
    let background = (0..spec.background)
        .map(|_| {
            let mut d = [0; 3].map(|_| rng.normal());
            let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            d = d.map(|v| v / norm);
            let p = [0, 1, 2].map(|a| centre[a] + radius * d[a]);
            let colour = if d[1] > 0.0 {
                [0.5, 0.7, 0.95]
            } else {
                [0.4, 0.35, 0.3]
            };
            flat_row(p, d.map(|v| -v), bg_sigma, 0.3, 0.95, colour)
        })
        .collect();
    push(Part::Background, background, &mut rows);
    let gap = FLOATER_GAP * size;
    let (flo, fhi) = (
        [lo[0] - size, ground + 0.1 * size, lo[2] - size],
        [hi[0] + size, hi[1] + size, hi[2] + size],
    );
    let mut floaters = Vec::with_capacity(spec.floaters);
    while floaters.len() < spec.floaters {
        let p = in_box(&mut rng, flo, fhi);
        if near_box(p, lo, hi, gap) {
            continue;
        }
        let s = size * (0.004 + 0.008 * rng.uniform());
        let opacity = 0.3 + 0.4 * rng.uniform();
        let normal = [0; 3].map(|_| rng.symmetric());
        floaters.push(flat_row(p, normal, s, 1.0, opacity, [0.9, 0.9, 0.9]));
    }
    push(Part::Floaters, floaters, &mut rows);
    let noise = (0..spec.noise)
        .map(|_| {
            let p = in_box(&mut rng, flo, fhi);
            let s = size * (0.01 + 0.03 * rng.uniform());
            let normal = [0; 3].map(|_| rng.symmetric());
            flat_row(p, normal, s, 1.0, 0.01 + 0.03 * rng.uniform(), [0.5; 3])
        })
        .collect();
    push(Part::Noise, noise, &mut rows);
    (rows, parts, lo, hi)
}

/// Writes the 3DGS capture of `spec` to `dir/<shape>_capture.ply` (binary little-endian f32,
/// Inria layout with degree-3 SH); the torus mesh, when needed, to `dir/torus.obj`.
pub fn write_capture(dir: &Path, spec: &CaptureSpec) -> CaptureFixture {
    let (mesh, mesh_path) = object_mesh(dir, spec.shape);
    let (rows, parts, lo, hi) = capture_rows(&mesh, spec);
    let names = property_names();
    let mut vertex = Element::new("vertex", rows.len());
    for (c, name) in names.iter().enumerate() {
        vertex = vertex.with_scalar(name, ScalarType::F32, rows.iter().map(|r| r[c]).collect());
    }
    let path = dir.join(format!("{:?}_capture.ply", spec.shape).to_lowercase());
    write_ply(
        &path,
        PlyFormat::BinaryLittleEndian,
        &["synthetic capture (pienerf test generator)"],
        &[vertex],
    )
    .expect("write the capture");
    CaptureFixture {
        path,
        mesh: mesh_path,
        object_min: lo,
        object_max: hi,
        ground_height: lo[1],
        parts,
    }
}

/// Density of the grid capture's surface cells, 1/scene unit (its surface level is half).
pub const GRID_SURFACE_DENSITY: f64 = 100.0;

/// Writes the radiance-grid version of `spec`'s scene to `dir/<shape>_capture.h5`: cells of
/// edge `size / cells_per_size` over the object's box grown by 0.3 × its size (reaching 0.1
/// below the ground), density [`GRID_SURFACE_DENSITY`] on the object's surface cells (the
/// inside cells with an outside neighbour: the interior is empty), on the ground layer, on
/// two far walls (the faces x = min and z = max of the grid) and in `spec.floaters / 10`
/// small balls around the object; surface level [`GRID_SURFACE_DENSITY`] / 2.
pub fn write_grid_capture(dir: &Path, spec: &CaptureSpec, cells_per_size: usize) -> CaptureFixture {
    let (mesh, mesh_path) = object_mesh(dir, spec.shape);
    let b = mesh.bbox();
    let (lo, hi): ([f64; 3], [f64; 3]) = (b.min.into(), b.max.into());
    let size = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let h = size / cells_per_size as f64;
    let m = 0.3 * size;
    let gmin = [lo[0] - m, lo[1] - 0.1 * size, lo[2] - m];
    let gmax = [hi[0] + m, hi[1] + m, hi[2] + m];
    let dims = [0, 1, 2].map(|a| ((gmax[a] - gmin[a]) / h).ceil() as usize);
    let bbox = Aabb::new(
        gmin.into(),
        [0, 1, 2].map(|a| gmin[a] + dims[a] as f64 * h).into(),
    );
    let field = MeshField::new(mesh).expect("object mesh");
    let [nx, ny, nz] = dims;
    let centre = |i: usize, j: usize, k: usize| {
        [
            gmin[0] + (i as f64 + 0.5) * h,
            gmin[1] + (j as f64 + 0.5) * h,
            gmin[2] + (k as f64 + 0.5) * h,
        ]
    };
    let idx = |i: usize, j: usize, k: usize| (k * ny + j) * nx + i;
    let inside: Vec<bool> = (0..nx * ny * nz)
        .map(|n| {
            let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
            field.density(&centre(i, j, k).into()) > 0.0
        })
        .collect();
    let mut density = vec![0.0f32; nx * ny * nz];
    let d = GRID_SURFACE_DENSITY as f32;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let n = idx(i, j, k);
                let c = centre(i, j, k);
                let surface = inside[n]
                    && [
                        (1i64, 0i64, 0i64),
                        (-1, 0, 0),
                        (0, 1, 0),
                        (0, -1, 0),
                        (0, 0, 1),
                        (0, 0, -1),
                    ]
                    .iter()
                    .any(|&(a, bb, cc)| {
                        let (x, y, z) = (i as i64 + a, j as i64 + bb, k as i64 + cc);
                        x < 0
                            || y < 0
                            || z < 0
                            || x >= nx as i64
                            || y >= ny as i64
                            || z >= nz as i64
                            || !inside[idx(x as usize, y as usize, z as usize)]
                    });
                let ground = (c[1] - lo[1]).abs() < 0.5 * h && !inside[n];
                let wall = i == 0 || k + 1 == nz;
                if surface || ground || wall {
                    density[n] = d;
                }
            }
        }
    }
    let mut rng = SplitMix64::new(spec.seed);
    let gap = FLOATER_GAP * size;
    let mut placed = 0;
    while placed < spec.floaters / 10 {
        let p = in_box(
            &mut rng,
            [gmin[0] + 3.0 * h, lo[1] + 0.1 * size, gmin[2] + 3.0 * h],
            [gmax[0] - 3.0 * h, gmax[1] - 3.0 * h, gmax[2] - 3.0 * h],
        );
        if near_box(p, lo, hi, gap) {
            continue;
        }
        placed += 1;
        let c = [0, 1, 2].map(|a| ((p[a] - gmin[a]) / h) as usize);
        for (di, dj, dk) in [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)] {
            density[idx(c[0] + di, c[1] + dj, c[2] + dk)] = d;
        }
    }
    let rgb = vec![0.5f32; 3 * nx * ny * nz];
    let mut grid = RadianceGrid::new(dims, bbox, density, rgb).expect("grid");
    grid.surface_density = Some(0.5 * GRID_SURFACE_DENSITY);
    let path = dir.join(format!("{:?}_capture.h5", spec.shape).to_lowercase());
    pienerf_runtime::io::grid_h5::write_grid(&path, &grid).expect("write the grid");
    CaptureFixture {
        path,
        mesh: mesh_path,
        object_min: lo,
        object_max: hi,
        ground_height: lo[1],
        parts: Vec::new(),
    }
}
