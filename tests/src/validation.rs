//! The accuracy validation set (issue 17): six closed meshes with thin and narrow parts in
//! `tests/data/validation/` (made by `tests/scripts/validation_shapes.py`, longest bounding-box
//! edge 1 m) and their free-free tetgen + CalculiX C3D10 references (`<shape>.json`, made by
//! `tests/scripts/fem_reference.py`; E = 1 MPa, ν = 0.3, ρ = 1000 kg/m³).
//!
//! Modes are matched by sorting: the i-th sorted elastic frequency of a build against the i-th
//! of the reference (near-degenerate pairs, such as the ring's, compare as sorted pairs).

use std::path::PathBuf;

use pienerf_precompute::meshless::kernels::KernelOptions;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::pipeline::{self, BuildOptions, BuildReport};
use pienerf_precompute::sampling::Material;

/// The shapes, in the order of the study's table.
pub const SHAPES: [&str; 6] = ["quadruped", "dumbbell", "mug", "plate", "ring", "eared"];

/// Elastic modes compared (the first six).
pub const ELASTIC_MODES: usize = 6;

/// The references' material: E = 1 MPa, ν = 0.3, ρ = 1000 kg/m³.
pub const MATERIAL: Material = Material {
    young: 1.0e6,
    poisson: 0.3,
    density: 1000.0,
};

/// `tests/data/validation/`.
pub fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/validation")
}

/// A shape's mesh, `tests/data/validation/<shape>.obj`.
pub fn mesh(shape: &str) -> PathBuf {
    dir().join(format!("{shape}.obj"))
}

/// A shape's reference as stored (the whole JSON document).
pub fn reference_json(shape: &str) -> serde_json::Value {
    let path = dir().join(format!("{shape}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

/// The reference's first [`ELASTIC_MODES`] elastic frequencies, Hz, ascending.
pub fn reference_hz(shape: &str) -> Vec<f64> {
    let v = reference_json(shape);
    let mut hz: Vec<f64> = v["elastic_frequencies_hz"]
        .as_array()
        .expect("elastic_frequencies_hz")
        .iter()
        .map(|f| f.as_f64().expect("a number"))
        .collect();
    hz.sort_by(f64::total_cmp);
    hz.truncate(ELASTIC_MODES);
    hz
}

/// Builds `shape` (12 modes, free) with `kernels` kernels and IP spacing `ip_spacing` (`None`:
/// the defaults), with the error estimate; the model goes to a temporary folder.
pub fn build(shape: &str, kernels: Option<usize>, ip_spacing: Option<f64>) -> BuildReport {
    let out = tempfile::tempdir().unwrap();
    let opts = BuildOptions {
        scene: mesh(shape),
        output: out.path().join("model.h5"),
        modes: 12,
        kernels: KernelOptions::default(),
        kernel_count: kernels,
        ip_spacing,
        material: MATERIAL,
        pins: Vec::new(),
        basis: Basis::Quadratic,
        scale: 1.0,
        command_line: "validation".into(),
        progress: pienerf_precompute::progress::Reporter::none(),
        modal_derivatives: false,
        gravity_snapshots: None,
        cubature: None,
        max_memory: None,
        error_estimate: true,
        capture: Default::default(),
        preview: None,
    };
    pipeline::build(&opts).unwrap_or_else(|e| panic!("{shape}: {e}"))
}

/// Signed relative errors (f − f_ref) / f_ref of the first [`ELASTIC_MODES`] sorted elastic
/// frequencies of `report`, and the matching sorted estimates.
pub fn errors_and_estimates(shape: &str, report: &BuildReport) -> (Vec<f64>, Vec<f64>) {
    let reference = reference_hz(shape);
    let hz = report.frequencies_hz();
    let estimate = report
        .error_estimate
        .as_ref()
        .map(|e| e.relative_error.clone())
        .unwrap_or_else(|| vec![f64::NAN; hz.len()]);
    let mut order: Vec<usize> = (0..hz.len()).collect();
    order.sort_by(|&a, &b| hz[a].total_cmp(&hz[b]));
    let elastic = &order[report.rigid_modes..];
    let errors = elastic
        .iter()
        .zip(&reference)
        .map(|(&i, r)| (hz[i] - r) / r)
        .collect();
    let estimates = elastic
        .iter()
        .take(reference.len())
        .map(|&i| estimate[i])
        .collect();
    (errors, estimates)
}

/// Worst true error over the modes and the estimate of that same mode, and the worst estimate.
pub struct Honesty {
    pub worst_error: f64,
    pub worst_estimate: f64,
}

impl Honesty {
    pub fn new(errors: &[f64], estimates: &[f64]) -> Self {
        Self {
            worst_error: errors.iter().map(|e| e.abs()).fold(0.0, f64::max),
            worst_estimate: estimates.iter().copied().fold(0.0, f64::max),
        }
    }

    /// Estimate / truth of the worst mode: honest within a factor of 2 when in [0.5, 2].
    pub fn ratio(&self) -> f64 {
        self.worst_estimate / self.worst_error
    }
}
