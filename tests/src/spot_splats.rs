//! A 3DGS capture of Spot (the repository has no real capture): splats sampled on Spot's
//! textured surface, area-weighted, with the texture colour as the DC term, flattened along the
//! surface normal, with small deterministic SH coefficients of degrees 1–3 so the
//! view-dependent path is exercised, written in the Inria PLY layout (REFERENCE §4).
//!
//! [`write_mesh_splats`] does the same on any closed mesh, coloured by the mesh (texture,
//! vertex colours or diffuse colour) or by a procedural checker pattern (the demo scenes'
//! objects, `data/scenes/build.sh`).

use std::path::Path;

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_runtime::field::gaussians::{SH_C0, SH_REST};
use pienerf_runtime::io::ply::write::write_ply;
use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};
use pienerf_runtime::math::rng::SplitMix64;

use crate::spot_obj;

/// Tangential standard deviation as a multiple of the mean splat spacing √(area / n).
pub const TANGENT_SIGMAS_PER_SPACING: f64 = 0.8;
/// Normal standard deviation as a fraction of the tangential one (flat disks).
pub const FLATNESS: f64 = 0.3;
/// Splat opacity.
pub const OPACITY: f64 = 0.95;
/// Largest |coefficient| of the degree 1–3 SH bands (the DC term spans [−1.8, 1.8]).
pub const SH_AMPLITUDE: f64 = 0.15;

/// The Inria property names with 45 `f_rest_*` (SH degree 3).
pub(crate) fn property_names() -> Vec<String> {
    let mut names: Vec<String> = [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
    ]
    .map(String::from)
    .to_vec();
    names.extend((0..3 * SH_REST).map(|i| format!("f_rest_{i}")));
    names.extend(
        [
            "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
        ]
        .map(String::from),
    );
    names
}

/// Cumulative area fractions of the mesh's triangles.
pub(crate) fn cumulative_areas(mesh: &TriangleMesh) -> (Vec<f64>, f64) {
    let areas: Vec<f64> = (0..mesh.triangles.len())
        .map(|t| {
            let [a, b, c] = mesh.triangle_points(t).map(Vector3::from);
            0.5 * (b - a).cross(&(c - a)).norm()
        })
        .collect();
    let total: f64 = areas.iter().sum();
    let mut acc = 0.0;
    let cumulative = areas
        .iter()
        .map(|a| {
            acc += a / total;
            acc
        })
        .collect();
    (cumulative, total)
}

/// How splats on a mesh are coloured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SplatColour {
    /// The mesh's own colour: texture, vertex colours or diffuse colour.
    Mesh,
    /// A 3D checker of cubes of edge `cell` (scene units) alternating `a` and `b` (RGB in
    /// [0, 1]), for meshes without colour.
    Checker { a: [f32; 3], b: [f32; 3], cell: f64 },
}

impl SplatColour {
    fn at(&self, mesh: &TriangleMesh, t: usize, bary: [f64; 3], p: &Vector3<f64>) -> [f32; 3] {
        match *self {
            SplatColour::Mesh => mesh.colour_at(t, bary),
            SplatColour::Checker { a, b, cell } => {
                let parity: i64 = p.iter().map(|x| (x / cell).floor() as i64).sum();
                if parity.rem_euclid(2) == 0 { a } else { b }
            }
        }
    }
}

/// One splat's row in [`property_names`] order.
pub(crate) fn splat_row(
    mesh: &TriangleMesh,
    cumulative: &[f64],
    (sigma, colour): (f64, SplatColour),
    rng: &mut SplitMix64,
) -> Vec<f64> {
    // One draw per splat (a draw inside the search's predicate skews the triangle choice and
    // leaves parts of the surface bare).
    let r = rng.uniform();
    let t = cumulative
        .partition_point(|&c| c < r)
        .min(cumulative.len() - 1);
    let (mut u, mut v) = (rng.uniform(), rng.uniform());
    if u + v > 1.0 {
        (u, v) = (1.0 - u, 1.0 - v);
    }
    let bary = [1.0 - u - v, u, v];
    let [a, b, c] = mesh.triangle_points(t).map(Vector3::from);
    let p = a * bary[0] + b * bary[1] + c * bary[2];
    let n = (b - a).cross(&(c - a)).normalize();
    // Rotation taking +z to the normal: the splat's third axis is the flat one.
    let rot = Rotation3::rotation_between(&Vector3::z(), &n)
        .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
    let q = UnitQuaternion::from_rotation_matrix(&rot);
    let colour = colour.at(mesh, t, bary, &p);
    let mut row = vec![p.x, p.y, p.z, n.x, n.y, n.z];
    row.extend(colour.iter().map(|&c| (c as f64 - 0.5) / SH_C0));
    // Channel-major f_rest, higher bands smaller.
    for _channel in 0..3 {
        for k in 0..SH_REST {
            let band = if k < 3 {
                1.0
            } else if k < 8 {
                0.6
            } else {
                0.35
            };
            row.push(SH_AMPLITUDE * band * rng.symmetric());
        }
    }
    row.extend([
        (OPACITY / (1.0 - OPACITY)).ln(),
        sigma.ln(),
        sigma.ln(),
        (FLATNESS * sigma).ln(),
        q.w,
        q.i,
        q.j,
        q.k,
    ]);
    row
}

/// Writes `count` splats on Spot's surface to `path` (binary little-endian, f32), random
/// stream `seed`; returns the tangential standard deviation σ (scene units).
pub fn write_spot_splats(path: &Path, count: usize, seed: u64) -> f64 {
    let mesh = pienerf_precompute::import::mesh::obj::read_obj(&spot_obj()).expect("read Spot");
    write_mesh_splats(&mesh, SplatColour::Mesh, path, count, seed)
}

/// Writes `count` splats on the surface of `mesh` coloured by `colour` to `path` (binary
/// little-endian, f32), random stream `seed`; returns the tangential standard deviation σ
/// (scene units).
pub fn write_mesh_splats(
    mesh: &TriangleMesh,
    colour: SplatColour,
    path: &Path,
    count: usize,
    seed: u64,
) -> f64 {
    let (cumulative, total) = cumulative_areas(mesh);
    let sigma = TANGENT_SIGMAS_PER_SPACING * (total / count as f64).sqrt();
    let names = property_names();
    let mut cols: Vec<Vec<f64>> = names.iter().map(|_| Vec::with_capacity(count)).collect();
    let mut rng = SplitMix64::new(seed);
    for _ in 0..count {
        for (col, v) in cols
            .iter_mut()
            .zip(splat_row(mesh, &cumulative, (sigma, colour), &mut rng))
        {
            col.push(v);
        }
    }
    let mut vertex = Element::new("vertex", count);
    for (name, col) in names.iter().zip(cols) {
        vertex = vertex.with_scalar(name, ScalarType::F32, col);
    }
    write_ply(
        path,
        PlyFormat::BinaryLittleEndian,
        &["mesh surface splats (pienerf test generator)"],
        &[vertex],
    )
    .expect("write PLY");
    sigma
}
