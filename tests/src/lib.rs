//! Shared fixtures for the end-to-end tests and benchmarks.

use pienerf_precompute::sampling::{IntegrationPoints, Material};

/// Steel, as in the FEM references (REFERENCE §3): E = 210 GPa, ν = 0.3, ρ = 7850 kg/m³.
pub const STEEL: Material = Material {
    young: 210.0e9,
    poisson: 0.3,
    density: 7850.0,
};

/// IPs at the cell centres of a regular grid filling the box `[min, max]` (metres) with cells of
/// edge ≈ `spacing` (the count per axis is rounded so cells tile the box exactly). IPs whose
/// centre satisfies `pinned` are pinned.
pub fn box_ips(
    min: [f64; 3],
    max: [f64; 3],
    spacing: f64,
    material: Material,
    pinned: impl Fn([f64; 3]) -> bool,
) -> IntegrationPoints {
    let counts: [usize; 3] =
        std::array::from_fn(|i| (((max[i] - min[i]) / spacing).round() as usize).max(1));
    let h: [f64; 3] = std::array::from_fn(|i| (max[i] - min[i]) / counts[i] as f64);
    let (mu, lambda) = material.lame();
    let mut ips = IntegrationPoints::default();
    for z in 0..counts[2] {
        for y in 0..counts[1] {
            for x in 0..counts[0] {
                let idx = [x, y, z];
                let p: [f64; 3] = std::array::from_fn(|i| min[i] + (idx[i] as f64 + 0.5) * h[i]);
                ips.position.push(p);
                ips.volume.push(h[0] * h[1] * h[2]);
                ips.extent.push(h);
                ips.mu.push(mu);
                ips.lambda.push(lambda);
                ips.density.push(material.density);
                ips.pinned.push(pinned(p));
            }
        }
    }
    ips
}

/// Writes an axis-aligned box `[min, max]` as an OBJ triangle mesh (outward normals).
pub fn write_box_obj(path: &std::path::Path, min: [f64; 3], max: [f64; 3]) {
    use std::fmt::Write;
    let mut s = String::new();
    for ix in 0..2 {
        for iy in 0..2 {
            for iz in 0..2 {
                let p = [
                    [min[0], max[0]][ix],
                    [min[1], max[1]][iy],
                    [min[2], max[2]][iz],
                ];
                let _ = writeln!(s, "v {} {} {}", p[0], p[1], p[2]);
            }
        }
    }
    // Vertex index = 4·ix + 2·iy + iz (+1 in OBJ); each quad counter-clockwise from outside.
    for q in [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ] {
        let [a, b, c, d] = q.map(|i| i + 1);
        let _ = writeln!(s, "f {a} {b} {c}\nf {a} {c} {d}");
    }
    std::fs::write(path, s).expect("write box OBJ");
}

/// Largest relative deviation of `computed` from `reference`, element by element.
pub fn max_relative_error(computed: &[f64], reference: &[f64]) -> f64 {
    computed
        .iter()
        .zip(reference)
        .map(|(c, r)| ((c - r) / r).abs())
        .fold(0.0, f64::max)
}
