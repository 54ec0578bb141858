//! A synthetic captured scene (the repository has no real capture): an object's splats (Spot's,
//! from [`crate::spot_splats`]) standing on a ground square, in front of a back wall, with a
//! few floaters, as one 3DGS scene; and the same scene as a radiance grid (Spot voxelized on a
//! floor slab). Each comes with the capture record a `build` of the object would write: the
//! object's splats selected, its rest region, the ground plane.
//!
//! Scene units throughout; +y is up; the wall faces the first orbit camera of
//! [`pienerf_runtime::render::camera::orbit`] (azimuth 210°), so it stands behind the object.

use std::path::Path;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use pienerf_runtime::field::gaussians::{SH_C0, SH_REST, Splat};
use pienerf_runtime::field::{Aabb, RadianceField, RadianceGrid};
use pienerf_runtime::io::ply::write::write_ply;
use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::model::capture::{Capture, GroundPlane, VoxelMask};

/// Ground and wall splats per object size along each edge.
const SHEET_SPLATS_PER_SIZE: f64 = 40.0;
/// Half the ground square's edge and the wall's width, in object sizes.
const SHEET_HALF: f64 = 1.2;
/// Floater splats.
pub const FLOATERS: usize = 24;

/// A scene's splats and which of them are the object's (file order).
pub struct SplatScene {
    pub splats: Vec<Splat>,
    pub selected: Vec<bool>,
    /// The ground plane's height (y), scene units.
    pub ground: f64,
}

/// The box of the splat centres.
fn centre_box(splats: &[Splat]) -> ([f64; 3], [f64; 3]) {
    splats.iter().fold(
        ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
        |(lo, hi), s| {
            (
                std::array::from_fn(|a| lo[a].min(s.position[a])),
                std::array::from_fn(|a| hi[a].max(s.position[a])),
            )
        },
    )
}

/// A flat disk splat at `p` with normal `n`, tangential standard deviation `sigma`.
fn disk(p: Vector3<f64>, n: Vector3<f64>, sigma: f64, rgb: [f64; 3], opacity: f64) -> Splat {
    let q = UnitQuaternion::rotation_between(&Vector3::z(), &n).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    Splat {
        position: p.into(),
        log_scale: [sigma.ln(), sigma.ln(), (0.1 * sigma).ln()],
        rotation: [q.w, q.i, q.j, q.k],
        opacity_logit: (opacity / (1.0 - opacity)).ln(),
        f_dc: rgb.map(|c| (c - 0.5) / SH_C0),
        sh_degree: 0,
        sh_rest: [[0.0; 3]; SH_REST],
    }
}

/// A square sheet of disks centred at `c` spanned by unit `u`, `v` (half edge `half`).
fn sheet(c: Vector3<f64>, u: Vector3<f64>, v: Vector3<f64>, half: f64, step: f64) -> Vec<Splat> {
    let n = u.cross(&v).normalize();
    let count = (2.0 * half / step).round() as i64;
    let mut out = Vec::new();
    for i in 0..=count {
        for j in 0..=count {
            let (a, b) = (i as f64 * step - half, j as f64 * step - half);
            let checker = ((a / (8.0 * step)).floor() + (b / (8.0 * step)).floor()) as i64 % 2;
            let shade = if checker == 0 { 0.55 } else { 0.75 };
            let rgb = [shade * 0.9, shade, shade * (0.8 + 0.2 * n.z.abs())];
            out.push(disk(c + a * u + b * v, n, 0.8 * step, rgb, 0.95));
        }
    }
    out
}

/// The object's splats on a ground square just under them, a wall behind them and
/// [`FLOATERS`] floaters, object first (random stream `seed`).
pub fn splat_scene(object: &[Splat], seed: u64) -> SplatScene {
    let (lo, hi) = centre_box(object);
    let size = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let c = Vector3::from(std::array::from_fn(|a| 0.5 * (lo[a] + hi[a])));
    let step = size / SHEET_SPLATS_PER_SIZE;
    let ground = lo[1] - 0.25 * step;
    let half = SHEET_HALF * size;
    let mut splats = object.to_vec();
    let floor_c = Vector3::new(c.x, ground, c.z);
    splats.extend(sheet(floor_c, Vector3::z(), Vector3::x(), half, step));
    // Behind the object as the first orbit camera (azimuth 210°) sees it.
    let az = 210f64.to_radians();
    let back = -Vector3::new(az.sin(), 0.0, az.cos());
    let side = Vector3::y().cross(&back).normalize();
    let wall_c = c + 0.9 * size * back + Vector3::new(0.0, ground + half - c.y, 0.0);
    splats.extend(sheet(wall_c, side, Vector3::y(), half, step));
    let mut rng = SplitMix64::new(seed);
    for _ in 0..FLOATERS {
        let dir = Vector3::new(rng.symmetric(), 0.6 * rng.uniform() + 0.2, rng.symmetric());
        let p = c + 0.75 * size * dir.normalize() + Vector3::new(0.0, 0.3 * size, 0.0);
        let rgb = [rng.uniform(), rng.uniform(), rng.uniform()];
        splats.push(disk(p, Vector3::y(), 2.0 * step, rgb, 0.6));
    }
    let mut selected = vec![false; splats.len()];
    selected[..object.len()].fill(true);
    SplatScene {
        splats,
        selected,
        ground,
    }
}

/// The cells (edge `cell`, scene units) holding an object splat's centre, dilated by one cell.
pub fn splat_region(object: &[Splat], cell: f64) -> VoxelMask {
    let (lo, hi) = centre_box(object);
    let origin = lo.map(|v| v - 2.0 * cell);
    let dims: [usize; 3] = std::array::from_fn(|a| ((hi[a] - lo[a]) / cell).ceil() as usize + 4);
    let mut mask = VoxelMask {
        origin,
        cell,
        dims,
        inside: vec![false; dims.iter().product()],
    };
    let mut seeds = vec![false; mask.inside.len()];
    for s in object {
        if let Some([i, j, k]) = mask.cell_of(s.position) {
            seeds[(k * dims[1] + j) * dims[0] + i] = true;
        }
    }
    dilate(&mut mask, &seeds);
    mask
}

/// Flags every cell of `mask` within one cell (26-neighbourhood) of a `seeds` cell.
fn dilate(mask: &mut VoxelMask, seeds: &[bool]) {
    let [nx, ny, nz] = mask.dims;
    let at = |i: usize, j: usize, k: usize| (k * ny + j) * nx + i;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if !seeds[at(i, j, k)] {
                    continue;
                }
                for kk in k.saturating_sub(1)..(k + 2).min(nz) {
                    for jj in j.saturating_sub(1)..(j + 2).min(ny) {
                        for ii in i.saturating_sub(1)..(i + 2).min(nx) {
                            mask.inside[at(ii, jj, kk)] = true;
                        }
                    }
                }
            }
        }
    }
}

/// A grid scene: `object` (a voxelized object) standing on a floor slab, in a box with room
/// around it, cubic cells of `object`'s size; the region is the object's occupied cells
/// dilated by one, above the floor. Returns the grid, the region and the floor's top (y).
pub fn grid_scene(object: &RadianceGrid) -> (RadianceGrid, VoxelMask, f64) {
    let h = object.cell_size().x;
    let e = object.bbox.extent();
    let pad = [0.4 * e.x, 0.0, 0.4 * e.z].map(|v: f64| (v / h).ceil() as usize);
    let below = (0.15 * e.y / h).ceil() as usize;
    let dims = [
        object.dims[0] + 2 * pad[0],
        object.dims[1] + below + 2,
        object.dims[2] + 2 * pad[2],
    ];
    let min = object.bbox.min - Vector3::new(pad[0] as f64, below as f64, pad[2] as f64) * h;
    let max = min + Vector3::new(dims[0] as f64, dims[1] as f64, dims[2] as f64) * h;
    // The floor's top: at the object's lowest occupied cell.
    let lowest = (0..object.dims[1])
        .find(|&y| {
            (0..object.dims[2])
                .any(|z| (0..object.dims[0]).any(|x| object.density[object.index(x, y, z)] > 0.0))
        })
        .unwrap_or(0);
    let floor = object.bbox.min.y + lowest as f64 * h;
    let n = dims.iter().product();
    let mut grid =
        RadianceGrid::new(dims, Aabb::new(min, max), vec![0.0; n], vec![0.0; 3 * n]).expect("grid");
    let mut seeds = vec![false; n];
    let slab = 0.08 * e.y;
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let p = grid.cell_center(x, y, z);
                let i = grid.index(x, y, z);
                let (mut sigma, mut rgb) = (0.0, [0.0; 3]);
                if object.bbox.contains(&p) {
                    sigma = object.density(&p);
                    rgb = object.rgb(&p);
                    seeds[i] = sigma > 0.0 && p.y > floor;
                }
                if p.y < floor && p.y > floor - slab {
                    let checker = ((p.x / (6.0 * h)).floor() + (p.z / (6.0 * h)).floor()) as i64;
                    let shade = if checker.rem_euclid(2) == 0 { 0.5 } else { 0.7 };
                    sigma = sigma.max(object.surface_density.unwrap_or(50.0) * 2.0);
                    rgb = [shade * 0.9, shade, shade * 0.8];
                }
                grid.density[i] = sigma as f32;
                grid.rgb[3 * i..3 * i + 3].copy_from_slice(&rgb.map(|v| v as f32));
            }
        }
    }
    grid.surface_density = object.surface_density;
    let mut region = VoxelMask {
        origin: min.into(),
        cell: h,
        dims,
        inside: vec![false; n],
    };
    dilate(&mut region, &seeds);
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                if grid.cell_center(x, y, z).y < floor {
                    region.inside[grid.index(x, y, z)] = false;
                }
            }
        }
    }
    (grid, region, floor)
}

/// The capture record of a body with rest region `region` standing on the plane y = `ground`,
/// with `selected` splats for a 3DGS scene.
pub fn capture(region: VoxelMask, selected: Option<Vec<bool>>, ground: f64) -> Capture {
    let kept = selected
        .as_ref()
        .map_or(0, |s| s.iter().filter(|&&b| b).count());
    Capture {
        up: [0.0, 1.0, 0.0],
        ground: Some(GroundPlane {
            height: ground,
            normal: [0.0, 1.0, 0.0],
        }),
        region,
        selected_splats: selected,
        summary: vec![("kept_splats".into(), kept as f64)],
    }
}

/// Writes `splats` as an Inria 3DGS PLY (binary little-endian, f32, 45 `f_rest_*`).
pub fn write_splats(path: &Path, splats: &[Splat]) {
    let mut names: Vec<String> = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"]
        .map(String::from)
        .to_vec();
    names.extend((0..3 * SH_REST).map(|i| format!("f_rest_{i}")));
    names.extend(
        [
            "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
        ]
        .map(String::from),
    );
    let mut cols: Vec<Vec<f64>> = names.iter().map(|_| Vec::new()).collect();
    for s in splats {
        let mut row: Vec<f64> = s.position.to_vec();
        row.extend(s.f_dc);
        row.extend(
            (0..3)
                .flat_map(|c| (0..SH_REST).map(move |k| (c, k)))
                .map(|(c, k)| s.sh_rest[k][c]),
        );
        row.push(s.opacity_logit);
        row.extend(s.log_scale);
        row.extend(s.rotation);
        for (col, v) in cols.iter_mut().zip(row) {
            col.push(v);
        }
    }
    let mut vertex = Element::new("vertex", splats.len());
    for (name, col) in names.iter().zip(cols) {
        vertex = vertex.with_scalar(name, ScalarType::F32, col);
    }
    write_ply(
        path,
        PlyFormat::BinaryLittleEndian,
        &["captured scene (pienerf test generator)"],
        &[vertex],
    )
    .expect("write PLY");
}

/// A point just above the object's top, for cameras and pokes.
pub fn top(object: &[Splat]) -> Point3<f64> {
    let (lo, hi) = centre_box(object);
    Point3::new(0.5 * (lo[0] + hi[0]), hi[1], 0.5 * (lo[2] + hi[2]))
}
