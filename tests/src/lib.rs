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
    pienerf_precompute::import::mesh::TriangleMesh::cuboid(min, max)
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

/// A box discretised end to end in memory: IPs, kernels, shape functions, K, M and the reduced
/// model of its lowest modes (what `build` would write, without files).
pub struct BoxModel {
    pub ips: IntegrationPoints,
    pub kernels: pienerf_precompute::meshless::kernels::Kernels,
    pub shapes: pienerf_precompute::meshless::qgmls::ShapeFunctions,
    pub stiffness: pienerf_runtime::math::sparse::CsrMatrix,
    pub mass: pienerf_runtime::math::sparse::CsrMatrix,
    pub model: pienerf_runtime::ReducedModel,
}

/// Builds a [`BoxModel`] of the box `[min, max]` (metres) with IP `spacing`, `kernels` Q-GMLS
/// kernels and `modes` modes (6 of them rigid when nothing is pinned).
pub fn box_model(
    min: [f64; 3],
    max: [f64; 3],
    spacing: f64,
    material: Material,
    pinned: impl Fn([f64; 3]) -> bool,
    kernels: usize,
    modes: usize,
) -> BoxModel {
    use pienerf_precompute::export;
    use pienerf_precompute::mechanics::assembly;
    use pienerf_precompute::meshless::{kernels as kern, qgmls};
    use pienerf_precompute::reduction::modal;
    let ips = box_ips(min, max, spacing, material, pinned);
    let opts = kern::KernelOptions {
        target_count: kernels,
        ..kern::KernelOptions::default()
    };
    let kernels = kern::place_kernels(&ips.position, &ips.volume, &opts).expect("kernels");
    let (shapes, _) = qgmls::shape_functions(&kernels, &ips.position, qgmls::Basis::Quadratic)
        .expect("shape functions");
    let stiffness = assembly::assemble(assembly::Operator::Stiffness, &ips, &kernels, &shapes);
    let mass = assembly::assemble(assembly::Operator::Mass, &ips, &kernels, &shapes);
    let free = !ips.pinned.iter().any(|&p| p);
    let dofs = stiffness.nrows;
    let rigid = free.then(|| {
        let (_, com, _) = export::rigid_properties(&ips);
        let flat = assembly::rigid_modes(&kernels, qgmls::Basis::Quadratic.slots(), com);
        faer::Mat::<f64>::from_fn(dofs, 6, |i, j| flat[j * dofs + i])
    });
    let modal_opts = modal::ModalOptions {
        modes,
        ..modal::ModalOptions::default()
    };
    let result = modal::solve(
        &stiffness,
        &mass,
        rigid.as_ref().map(|r| r.as_ref()),
        &modal_opts,
        None,
    )
    .expect("modal analysis");
    let r = result.eigenvalues.len();
    let vectors: Vec<f64> = (0..r)
        .flat_map(|j| (0..dofs).map(move |i| (i, j)))
        .map(|(i, j)| result.vectors[(i, j)])
        .collect();
    let data = export::mode_data(
        &shapes,
        &export::Modes {
            eigenvalues: &result.eigenvalues,
            rigid_modes: result.rigid_modes,
            vectors: &vectors,
            dofs,
        },
    );
    let model = export::reduced_model(
        &ips,
        data,
        1.0,
        pienerf_runtime::model::Provenance::default(),
        pienerf_runtime::model::Cubature::default(),
    );
    BoxModel {
        ips,
        kernels,
        shapes,
        stiffness,
        mass,
        model,
    }
}
