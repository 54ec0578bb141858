//! Steel beams on Q-GMLS discretisations against Timoshenko beam theory: a clamped cantilever,
//! a free beam in three-point bending, and the locking errors of the two bases.

use pienerf_precompute::mechanics::assembly::{self, Operator};
use pienerf_precompute::mechanics::statics;
use pienerf_precompute::meshless::qgmls::{self, Basis, ShapeFunctions};
use pienerf_precompute::sampling::IntegrationPoints;

use crate::{STEEL, box_ips, discretise};

/// The IPs of the last layer of a beam along x ending at `length`: those within one IP spacing
/// of the end.
pub fn tip_ips(ips: &IntegrationPoints, length: f64) -> Vec<usize> {
    let dx = ips.extent[0][0];
    (0..ips.len())
        .filter(|&i| ips.position[i][0] > length - dx)
        .collect()
}

/// The kernel-DOF load vector (`dofs` long) of a transverse (−z) load of `total` N spread evenly
/// over the IPs `tip`.
pub fn tip_load(sf: &ShapeFunctions, dofs: usize, tip: &[usize], total: f64) -> Vec<f64> {
    let loads: Vec<(usize, [f64; 3])> = tip
        .iter()
        .map(|&i| (i, [0.0, 0.0, -total / tip.len() as f64]))
        .collect();
    statics::ip_load_vector(sf, dofs, &loads)
}

/// The mean transverse deflection −u_z (m) of the IPs `set` in the kernel-DOF solution `q`.
pub fn mean_deflection(sf: &ShapeFunctions, set: &[usize], q: &[f64]) -> f64 {
    -set.iter()
        .map(|&i| qgmls::interpolate(sf, i, q).0[2])
        .sum::<f64>()
        / set.len() as f64
}

/// Cantilever of `length` × h × h m steel along x, clamped by pinning a 0.02 m stub at x < 0,
/// a transverse tip load P spread over the IPs of the last layer. Returns the tip deflection
/// (mean over the loaded IPs) and the Timoshenko prediction.
pub fn cantilever_tip(
    spacing: f64,
    n_kernels: usize,
    basis: Basis,
    length: f64,
    h: f64,
) -> (f64, f64) {
    let stub = 0.02;
    let ips = box_ips([-stub, 0.0, 0.0], [length, h, h], spacing, STEEL, |p| {
        p[0] < 0.0
    });
    let (kernels, sf) = discretise(&ips, n_kernels, basis);
    let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
    let tip = tip_ips(&ips, length);
    let p_total = 1000.0;
    let f = tip_load(&sf, k.nrows, &tip, p_total);
    let u = statics::solve(&k, &f).unwrap();
    let deflection = mean_deflection(&sf, &tip, &u);
    let (mu, _) = STEEL.lame();
    let inertia = h.powi(4) / 12.0;
    let area = h * h;
    let timoshenko = p_total * length.powi(3) / (3.0 * STEEL.young * inertia)
        + p_total * length / (5.0 / 6.0 * mu * area);
    (deflection, timoshenko)
}

/// Free beam `length` × h × h along x in three-point bending by self-equilibrated loads: −P
/// spread over the IPs of the two mid-span layers, +P/2 over each end layer. No pins, so no
/// clamp: the beam bends exactly like a simply supported one, and the mid-span deflection
/// relative to the ends, `PL³/48EI + PL/(4κGA)` over the span L between the end layers, measures
/// the discretisation alone. Returns (computed, Timoshenko) deflections.
pub fn free_beam_deflection(
    spacing: f64,
    n_kernels: usize,
    basis: Basis,
    length: f64,
    h: f64,
) -> (f64, f64) {
    let ips = box_ips([0.0; 3], [length, h, h], spacing, STEEL, |_| false);
    let (kernels, sf) = discretise(&ips, n_kernels, basis);
    let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
    let m = assembly::assemble(Operator::Mass, &ips, &kernels, &sf);
    let dx = ips.extent[0][0];
    let layer = |keep: &dyn Fn(f64) -> bool| -> Vec<usize> {
        (0..ips.len())
            .filter(|&i| keep(ips.position[i][0]))
            .collect()
    };
    let centre = layer(&|x| (x - 0.5 * length).abs() < dx);
    let ends = [layer(&|x| x < dx), layer(&|x| x > length - dx)];
    let p = 1000.0;
    let mut loads: Vec<(usize, [f64; 3])> = centre
        .iter()
        .map(|&i| (i, [0.0, 0.0, -p / centre.len() as f64]))
        .collect();
    for end in &ends {
        loads.extend(
            end.iter()
                .map(|&i| (i, [0.0, 0.0, 0.5 * p / end.len() as f64])),
        );
    }
    let f = statics::ip_load_vector(&sf, k.nrows, &loads);
    // K is singular (free body) but f is self-equilibrated: K + εM has no rigid component in
    // its solution (Rᵀ(K + εM)u = εRᵀMu = Rᵀf = 0) and differs from K's by O(ε/λ₁) elsewhere.
    let u = statics::solve_shifted(&k, &m, -1e-2, &f).unwrap();
    let mean_x =
        |set: &[usize]| set.iter().map(|&i| ips.position[i][0]).sum::<f64>() / set.len() as f64;
    let deflection = mean_deflection(&sf, &centre, &u)
        - 0.5 * (mean_deflection(&sf, &ends[0], &u) + mean_deflection(&sf, &ends[1], &u));
    let span = mean_x(&ends[1]) - mean_x(&ends[0]);
    let (mu, _) = STEEL.lame();
    let inertia = h.powi(4) / 12.0;
    let timoshenko = p * span.powi(3) / (48.0 * STEEL.young * inertia)
        + p * span / (4.0 * 5.0 / 6.0 * mu * h * h);
    (deflection, timoshenko)
}

/// Relative errors (quadratic, linear) of the free-beam deflection at equal DOFs: linear gets
/// 2.5× the kernels (30 vs 12 DOFs per kernel).
pub fn locking_errors(h: f64, spacing: f64, quadratic_kernels: usize) -> (f64, f64) {
    let (quad, reference) =
        free_beam_deflection(spacing, quadratic_kernels, Basis::Quadratic, 1.0, h);
    let (lin, _) = free_beam_deflection(spacing, quadratic_kernels * 5 / 2, Basis::Linear, 1.0, h);
    (
        (quad - reference) / reference,
        (lin - reference) / reference,
    )
}
