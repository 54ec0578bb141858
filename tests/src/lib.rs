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
    pienerf_precompute::mesh::TriangleMesh::cuboid(min, max)
        .write_obj(path)
        .expect("write box OBJ");
}

/// Largest relative deviation of `computed` from `reference`, element by element.
pub fn max_relative_error(computed: &[f64], reference: &[f64]) -> f64 {
    computed
        .iter()
        .zip(reference)
        .map(|(c, r)| ((c - r) / r).abs())
        .fold(0.0, f64::max)
}
