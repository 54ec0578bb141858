//! A 3DGS capture of Spot for the renderer check (the repository has no real capture): splats
//! sampled on Spot's surface, area-weighted, with the texture colour, flattened along the
//! surface normal, written in the Inria PLY layout (REFERENCE §4). Render it with
//! `pienerf-runtime render MODEL --scene spot_3dgs.ply --orbit 4 -o DIR`.

use std::path::PathBuf;

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use pienerf_runtime::field::RadianceField;
use pienerf_runtime::field::gaussians::{GaussianField, SH_C0};
use pienerf_runtime::io::ply::write::write_ply;
use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};
use pienerf_tests::spot_obj;

/// Number of splats.
const SPLATS: usize = 40_000;
/// Tangential standard deviation as a multiple of the mean splat spacing √(area / n).
const TANGENT_SIGMAS_PER_SPACING: f64 = 0.8;
/// Normal standard deviation as a fraction of the tangential one (flat disks).
const FLATNESS: f64 = 0.3;
/// Splat opacity.
const OPACITY: f64 = 0.95;

/// The generator's random numbers, uniform in [0, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Writes 40,000 splats on Spot's surface to `$SPOT_3DGS` (default `spot_3dgs.ply` in the
/// temporary folder) and reads them back.
pub fn spot_gaussians() {
    let mesh = pienerf_precompute::import::mesh::obj::read_obj(&spot_obj()).expect("read Spot");
    let out = std::env::var_os("SPOT_3DGS")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("spot_3dgs.ply"));
    let areas: Vec<f64> = (0..mesh.triangles.len())
        .map(|t| {
            let [a, b, c] = mesh.triangle_points(t).map(Vector3::from);
            0.5 * (b - a).cross(&(c - a)).norm()
        })
        .collect();
    let total: f64 = areas.iter().sum();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut acc = 0.0;
    for a in &areas {
        acc += a / total;
        cumulative.push(acc);
    }
    let sigma = TANGENT_SIGMAS_PER_SPACING * (total / SPLATS as f64).sqrt();
    let mut rng = Lcg(7);
    let mut cols: Vec<Vec<f64>> = (0..17).map(|_| Vec::with_capacity(SPLATS)).collect();
    for _ in 0..SPLATS {
        let t = cumulative
            .partition_point(|&c| c < rng.next())
            .min(areas.len() - 1);
        let (mut u, mut v) = (rng.next(), rng.next());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        let bary = [1.0 - u - v, u, v];
        let [a, b, c] = mesh.triangle_points(t).map(Vector3::from);
        let p = a * bary[0] + b * bary[1] + c * bary[2];
        let n = (b - a).cross(&(c - a)).normalize();
        // Rotation taking +z to the normal: the splat's third axis is the flat one.
        let rot = Rotation3::rotation_between(&Vector3::z(), &n).unwrap_or_else(|| {
            Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        let colour = mesh.colour_at(t, bary);
        let row = [
            p.x,
            p.y,
            p.z,
            n.x,
            n.y,
            n.z,
            (colour[0] as f64 - 0.5) / SH_C0,
            (colour[1] as f64 - 0.5) / SH_C0,
            (colour[2] as f64 - 0.5) / SH_C0,
            (OPACITY / (1.0 - OPACITY)).ln(),
            sigma.ln(),
            sigma.ln(),
            (FLATNESS * sigma).ln(),
            q.w,
            q.i,
            q.j,
            q.k,
        ];
        for (col, v) in cols.iter_mut().zip(row) {
            col.push(v);
        }
    }
    let names = [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0",
        "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
    ];
    let mut vertex = Element::new("vertex", SPLATS);
    for (name, col) in names.iter().zip(cols) {
        vertex = vertex.with_scalar(name, ScalarType::F32, col);
    }
    write_ply(
        &out,
        PlyFormat::BinaryLittleEndian,
        &["Spot surface splats (pienerf test generator)"],
        &[vertex],
    )
    .expect("write PLY");
    let field = GaussianField::from_ply(&out).expect("read back");
    assert_eq!(field.len(), SPLATS);
    let b = field.bbox();
    assert!(b.extent().x > 0.9 && b.extent().y > 1.6, "{b:?}");
    println!("wrote {} ({SPLATS} splats, σ = {sigma:.4})", out.display());
}
