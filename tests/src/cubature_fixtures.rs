//! The rubber cantilever of the cubature tests and studies: the full-space nonlinear and the
//! reduced static tip displacements under tip and body loads.

use pienerf_precompute::mechanics::fullspace::{self, NonlinearModel};
use pienerf_precompute::mechanics::statics;
use pienerf_precompute::meshless::qgmls;
use pienerf_precompute::sampling::{IntegrationPoints, Material};
use pienerf_runtime::ReducedModel;
use pienerf_runtime::model::Cubature;
use pienerf_runtime::sim::dynamics::statics::static_solve;
use pienerf_runtime::sim::forces::{Quadrature, ReducedForces};
use pienerf_runtime::sim::material::MaterialModel;

use crate::beams::tip_ips;
use crate::{BoxModel, box_model};

/// Soft rubber, as `build` defaults to.
pub const RUBBER: Material = Material {
    young: 1.0e6,
    poisson: 0.45,
    density: 1100.0,
};

/// Gravity, m/s² (y up).
pub const G: [f64; 3] = [0.0, -9.81, 0.0];

/// The quadrature of a fitted cubature.
pub fn quadrature(c: &Cubature) -> Quadrature {
    Quadrature::Weighted {
        ips: c.ip_index.clone(),
        weights: c.weight.clone(),
    }
}

/// Euclidean distance.
pub fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The cantilever's length (x), m.
pub const LENGTH: f64 = 0.4;

/// A cantilever 0.4 × 0.05 × 0.05 m along x, clamped on a 0.02 m stub: 1050 IPs, 100 kernels,
/// `modes` linear modes.
pub fn cantilever(material: Material, modes: usize) -> BoxModel {
    box_model(
        [-0.02, 0.0, 0.0],
        [LENGTH, 0.05, 0.05],
        0.01,
        material,
        |p| p[0] < 0.0,
        100,
        modes,
    )
}

/// A downward (−y) load of `total` N spread evenly over the tip IPs (the last layer).
pub fn tip_load(ips: &IntegrationPoints, total: f64) -> Vec<(usize, [f64; 3])> {
    let tip = tip_ips(ips, LENGTH);
    let each = total / tip.len() as f64;
    tip.into_iter().map(|k| (k, [0.0, -each, 0.0])).collect()
}

/// Mean displacement (m) of the tip IPs in the full-space solution q.
fn full_tip(b: &BoxModel, q: &[f64]) -> [f64; 3] {
    let tip = tip_ips(&b.ips, LENGTH);
    let mut s = [0.0; 3];
    for &k in &tip {
        let u = qgmls::interpolate(&b.shapes, k, q).0;
        (0..3).for_each(|i| s[i] += u[i] / tip.len() as f64);
    }
    s
}

/// The full-space nonlinear static tip displacement under `loads`.
pub fn full_space_tip(b: &BoxModel, loads: &[(usize, [f64; 3])], load_steps: usize) -> [f64; 3] {
    let nl = NonlinearModel::new(&b.ips, &b.kernels, &b.shapes, MaterialModel::NeoHookean).unwrap();
    let f = statics::ip_load_vector(&b.shapes, b.stiffness.nrows, loads);
    let opts = fullspace::StaticOptions {
        load_steps,
        ..Default::default()
    };
    let sol = nl.solve_static(&f, &opts).unwrap();
    full_tip(b, &sol.q)
}

/// The reduced static tip displacement on the first `r` elastic coordinates of `model` (whose
/// IPs are those of `ips`).
pub fn reduced_tip(
    ips: &IntegrationPoints,
    model: &ReducedModel,
    r: usize,
    loads: &[(usize, [f64; 3])],
    load_steps: usize,
) -> [f64; 3] {
    let forces = ReducedForces::new(
        model,
        MaterialModel::NeoHookean,
        Some(r),
        Quadrature::AllIps,
    )
    .unwrap();
    let first = model.modes.rigid_modes;
    let u = |k: usize, m: usize| model.modes.displacement(k, first + m);
    let f: Vec<f64> = (0..r)
        .map(|m| {
            loads
                .iter()
                .map(|&(k, p)| (0..3).map(|i| u(k, m)[i] as f64 * p[i]).sum::<f64>())
                .sum()
        })
        .collect();
    let z = static_solve(&forces, &f, load_steps, 1e-9).unwrap();
    let tip = tip_ips(ips, LENGTH);
    let mut s = [0.0; 3];
    for &k in &tip {
        for (m, zm) in z.iter().enumerate() {
            (0..3).for_each(|i| s[i] += u(k, m)[i] as f64 * zm / tip.len() as f64);
        }
    }
    s
}

/// `|a − reference| / |reference|`.
pub fn relative(a: &[f64; 3], reference: &[f64; 3]) -> f64 {
    distance(a, reference) / distance(reference, &[0.0; 3])
}

/// A thousandth of gravity on every IP of the cantilever (rubber: tip sag 0.04% of the length,
/// 0.3% of the thickness; at ten times that the linear modes' geometric locking already costs
/// about 1%).
pub fn light_body_load(ips: &IntegrationPoints) -> Vec<(usize, [f64; 3])> {
    (0..ips.len())
        .map(|k| (k, G.map(|g| 1e-3 * g * ips.density[k] * ips.volume[k])))
        .collect()
}
