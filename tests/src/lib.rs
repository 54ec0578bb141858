//! Shared fixtures for the end-to-end tests and the `studies` bench.

pub mod beams;
pub mod capture_scene;
pub mod captures;
pub mod cubature_fixtures;
pub mod fuzz;
pub mod spot_splats;
pub mod validation;

use std::path::PathBuf;

use pienerf_precompute::meshless::kernels::{self, KernelOptions, Kernels};
use pienerf_precompute::meshless::qgmls::{self, Basis, ShapeFunctions};
use pienerf_precompute::sampling::{IntegrationPoints, Material};

/// Steel, as in the FEM references (REFERENCE §3): E = 210 GPa, ν = 0.3, ρ = 7850 kg/m³.
pub const STEEL: Material = Material {
    young: 210.0e9,
    poisson: 0.3,
    density: 7850.0,
};

/// The bundled Spot mesh (`data/spot/spot_triangulated.obj`).
pub fn spot_obj() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/spot/spot_triangulated.obj")
}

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

/// `n_kernels` kernels placed on the IPs and the shape functions of `basis` at the IPs.
pub fn discretise(
    ips: &IntegrationPoints,
    n_kernels: usize,
    basis: Basis,
) -> (Kernels, ShapeFunctions) {
    let opts = KernelOptions {
        target_count: n_kernels,
        ..KernelOptions::default()
    };
    let k = kernels::place_kernels(&ips.position, &ips.volume, &opts).unwrap();
    let (sf, _) = qgmls::shape_functions(&k, &ips.position, basis).unwrap();
    (k, sf)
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
    pub kernels: Kernels,
    pub shapes: ShapeFunctions,
    pub stiffness: pienerf_runtime::math::sparse::CsrMatrix,
    pub mass: pienerf_runtime::math::sparse::CsrMatrix,
    pub model: pienerf_runtime::ReducedModel,
}

/// A free 0.2 m rubber cube at the origin corner (IP spacing 0.04 m, 16 kernels, 10 modes of
/// which 6 rigid): the small body of the contact and scene tests.
pub fn free_rubber_cube() -> pienerf_runtime::ReducedModel {
    box_model(
        [0.0, 0.0, 0.0],
        [0.2, 0.2, 0.2],
        0.04,
        cubature_fixtures::RUBBER,
        |_| false,
        16,
        10,
    )
    .model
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
    use pienerf_precompute::reduction::modal;
    let ips = box_ips(min, max, spacing, material, pinned);
    let (kernels, shapes) = discretise(&ips, kernels, Basis::Quadratic);
    let stiffness = assembly::assemble(assembly::Operator::Stiffness, &ips, &kernels, &shapes);
    let mass = assembly::assemble(assembly::Operator::Mass, &ips, &kernels, &shapes);
    let free = !ips.pinned.iter().any(|&p| p);
    let dofs = stiffness.nrows;
    let rigid = free.then(|| {
        let (_, com, _) = export::rigid_properties(&ips);
        let flat = assembly::rigid_modes(&kernels, Basis::Quadratic.slots(), com);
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
    let model = model_of_basis(
        &ips,
        &shapes,
        &result.vectors,
        &result.eigenvalues,
        result.rigid_modes,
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

/// The reduced model of the IPs `ips` with shape functions `shapes` on a basis in kernel-DOF
/// space: `vectors` n × (rigid + r), column j for `eigenvalues[j]`, the first `rigid` of them
/// rigid modes.
pub fn model_of_basis(
    ips: &IntegrationPoints,
    shapes: &ShapeFunctions,
    vectors: &faer::Mat<f64>,
    eigenvalues: &[f64],
    rigid: usize,
) -> pienerf_runtime::ReducedModel {
    use pienerf_precompute::export;
    let dofs = vectors.nrows();
    let flat: Vec<f64> = (0..vectors.ncols())
        .flat_map(|j| (0..dofs).map(move |i| (i, j)))
        .map(|(i, j)| vectors[(i, j)])
        .collect();
    let data = export::mode_data(
        shapes,
        &export::Modes {
            eigenvalues,
            rigid_modes: rigid,
            vectors: &flat,
            dofs,
        },
    );
    export::reduced_model(
        ips,
        data,
        1.0,
        pienerf_runtime::model::Provenance::default(),
        pienerf_runtime::model::Cubature::default(),
    )
}

/// Builds a free Spot model (default material) into `dir/spot.h5` with `modes` modes (6 rigid),
/// `kernels` kernels and IP spacing `ip_spacing` (scene units; `None`: the defaults, about
/// 30 s); returns its path.
pub fn build_spot_model(
    dir: &std::path::Path,
    modes: usize,
    kernels: Option<usize>,
    ip_spacing: Option<f64>,
) -> PathBuf {
    build_spot_model_with_pins(dir, modes, kernels, ip_spacing, Vec::new())
}

/// [`build_spot_model`] with the IPs inside `pins` pinned.
pub fn build_spot_model_with_pins(
    dir: &std::path::Path,
    modes: usize,
    kernels: Option<usize>,
    ip_spacing: Option<f64>,
    pins: Vec<pienerf_precompute::sampling::PinBox>,
) -> PathBuf {
    use pienerf_precompute::pipeline::{self, BuildOptions};
    let out = dir.join("spot.h5");
    let opts = BuildOptions {
        scene: spot_obj(),
        output: out.clone(),
        modes,
        kernels: KernelOptions::default(),
        kernel_count: kernels,
        ip_spacing,
        material: Material::default(),
        pins,
        basis: Basis::Quadratic,
        scale: 1.0,
        command_line: "pienerf-tests".into(),
        progress: pienerf_precompute::progress::Reporter::none(),
        modal_derivatives: false,
        gravity_snapshots: None,
        cubature: None,
        max_memory: None,
        error_estimate: false,
        capture: Default::default(),
        preview: None,
    };
    pipeline::build(&opts).expect("build Spot");
    out
}
