//! K and M on real Q-GMLS discretisations: symmetry, the rigid null space, total mass, and a
//! static cantilever against Timoshenko beam theory; the locking study (quadratic vs linear).

use nalgebra::{DMatrix, SymmetricEigen};
use pienerf_precompute::mechanics::assembly::{self, Operator};
use pienerf_precompute::mechanics::statics;
use pienerf_precompute::meshless::kernels::{self, KernelOptions, Kernels};
use pienerf_precompute::meshless::qgmls::{self, Basis, ShapeFunctions};
use pienerf_precompute::sampling::IntegrationPoints;
use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_tests::{STEEL, box_ips};

fn discretise(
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

fn dense(a: &CsrMatrix) -> DMatrix<f64> {
    let mut d = DMatrix::zeros(a.nrows, a.ncols);
    for i in 0..a.nrows {
        for p in a.indptr[i]..a.indptr[i + 1] {
            d[(i, a.indices[p])] += a.data[p];
        }
    }
    d
}

#[test]
fn free_body_stiffness_has_exactly_the_six_rigid_motions_as_null_space() {
    let ips = box_ips([0.0; 3], [1.0, 0.6, 0.4], 0.1, STEEL, |_| false);
    let (kernels, sf) = discretise(&ips, 24, Basis::Quadratic);
    let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
    let m = assembly::assemble(Operator::Mass, &ips, &kernels, &sf);
    k.validate().unwrap();
    let (kd, md) = (dense(&k), dense(&m));
    let scale_k = kd.amax();
    assert!(
        (&kd - kd.transpose()).amax() <= 1e-12 * scale_k,
        "K not symmetric"
    );
    assert!(
        (&md - md.transpose()).amax() <= 1e-12 * md.amax(),
        "M not symmetric"
    );

    let dofs = k.nrows;
    let rigid = assembly::rigid_modes(&kernels, 10, [0.5, 0.3, 0.2]);
    for c in 0..6 {
        let r = nalgebra::DVector::from_column_slice(&rigid[c * dofs..(c + 1) * dofs]);
        let kr = &kd * &r;
        let rel = kr.norm() / (kd.norm() * r.norm());
        assert!(rel < 1e-9, "rigid motion {c}: |K r| / (|K||r|) = {rel:e}");
    }
    // Total mass: a unit translation has kinetic "mass" tᵀ M t = ρ Σ V.
    let total = STEEL.density * ips.volume.iter().sum::<f64>();
    for axis in 0..3 {
        let t = nalgebra::DVector::from_column_slice(&rigid[axis * dofs..(axis + 1) * dofs]);
        let mt = (t.transpose() * &md * &t)[(0, 0)];
        assert!(
            (mt - total).abs() < 1e-9 * total,
            "translation mass {mt} vs {total}"
        );
    }
    // Spectrum of M^-1/2 K M^-1/2: exactly six (numerically) zero eigenvalues, M SPD.
    let chol = md.clone().cholesky().expect("M positive definite");
    let l_inv = chol.l().try_inverse().unwrap();
    let a = &l_inv * &kd * l_inv.transpose();
    let mut eig = SymmetricEigen::new((&a + a.transpose()) * 0.5)
        .eigenvalues
        .as_slice()
        .to_vec();
    eig.sort_by(f64::total_cmp);
    let top = *eig.last().unwrap();
    assert!(eig[0] > -1e-9 * top, "K not PSD: {}", eig[0]);
    assert!(
        eig[5].abs() < 1e-9 * top,
        "sixth eigenvalue {} not zero",
        eig[5]
    );
    assert!(
        eig[6] > 1e-7 * top,
        "seventh eigenvalue {} too small (extra null mode)",
        eig[6]
    );
}

/// Cantilever of `length` × h × h m steel along x, clamped by pinning a 0.02 m stub at x < 0,
/// a transverse tip load P spread over the IPs of the last layer. Returns the tip deflection
/// (mean over the loaded IPs) and the Timoshenko prediction.
fn cantilever_tip(spacing: f64, n_kernels: usize, basis: Basis, length: f64, h: f64) -> (f64, f64) {
    let stub = 0.02;
    let ips = box_ips([-stub, 0.0, 0.0], [length, h, h], spacing, STEEL, |p| {
        p[0] < 0.0
    });
    let (kernels, sf) = discretise(&ips, n_kernels, basis);
    let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
    let dx = ips.extent[0][0];
    let tip: Vec<usize> = (0..ips.len())
        .filter(|&i| ips.position[i][0] > length - dx)
        .collect();
    let p_total = 1000.0;
    let loads: Vec<(usize, [f64; 3])> = tip
        .iter()
        .map(|&i| (i, [0.0, 0.0, -p_total / tip.len() as f64]))
        .collect();
    let f = statics::ip_load_vector(&sf, k.nrows, &loads);
    let u = statics::solve(&k, &f).unwrap();
    let deflection = -tip
        .iter()
        .map(|&i| qgmls::interpolate(&sf, i, &u).0[2])
        .sum::<f64>()
        / tip.len() as f64;
    let (mu, _) = STEEL.lame();
    let inertia = h.powi(4) / 12.0;
    let area = h * h;
    let timoshenko = p_total * length.powi(3) / (3.0 * STEEL.young * inertia)
        + p_total * length / (5.0 / 6.0 * mu * area);
    (deflection, timoshenko)
}

#[test]
fn static_cantilever_matches_timoshenko_within_3_percent() {
    let (tip, reference) = cantilever_tip(0.01, 300, Basis::Quadratic, 1.0, 0.1);
    let err = (tip - reference).abs() / reference;
    eprintln!(
        "cantilever tip {tip:.6e} m, Timoshenko {reference:.6e} m, error {:.2}%",
        100.0 * err
    );
    assert!(err < 0.03, "tip deflection error {:.2}%", 100.0 * err);
}

/// Free beam `length` × h × h along x in three-point bending by self-equilibrated loads: −P
/// spread over the IPs of the two mid-span layers, +P/2 over each end layer. No pins, so no
/// clamp: the beam bends exactly like a simply supported one, and the mid-span deflection
/// relative to the ends, `PL³/48EI + PL/(4κGA)` over the span L between the end layers, measures
/// the discretisation alone. Returns (computed, Timoshenko) deflections.
fn free_beam_deflection(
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
    let mean_z = |set: &[usize]| {
        set.iter()
            .map(|&i| qgmls::interpolate(&sf, i, &u).0[2])
            .sum::<f64>()
            / set.len() as f64
    };
    let mean_x =
        |set: &[usize]| set.iter().map(|&i| ips.position[i][0]).sum::<f64>() / set.len() as f64;
    let deflection = 0.5 * (mean_z(&ends[0]) + mean_z(&ends[1])) - mean_z(&centre);
    let span = mean_x(&ends[1]) - mean_x(&ends[0]);
    let (mu, _) = STEEL.lame();
    let inertia = h.powi(4) / 12.0;
    let timoshenko = p * span.powi(3) / (48.0 * STEEL.young * inertia)
        + p * span / (4.0 * 5.0 / 6.0 * mu * h * h);
    (deflection, timoshenko)
}

/// Relative errors (quadratic, linear) of the free-beam deflection at equal DOFs: linear gets
/// 2.5× the kernels (30 vs 12 DOFs per kernel).
fn locking_errors(h: f64, spacing: f64, quadratic_kernels: usize) -> (f64, f64) {
    let (quad, reference) =
        free_beam_deflection(spacing, quadratic_kernels, Basis::Quadratic, 1.0, h);
    let (lin, _) = free_beam_deflection(spacing, quadratic_kernels * 5 / 2, Basis::Linear, 1.0, h);
    (
        (quad - reference) / reference,
        (lin - reference) / reference,
    )
}

#[test]
fn thin_beams_lock_with_the_linear_basis_and_not_with_the_quadratic_one() {
    // Seed Fig. 2: L/h = 25 and 100, the same DOF count for both bases.
    for (h, spacing, kernels) in [(0.04, 0.01, 40), (0.01, 0.005, 30)] {
        let (quad, lin) = locking_errors(h, spacing, kernels);
        eprintln!(
            "L/h {:.0}, {} DOFs: quadratic {:+.3}%, linear {:+.3}%",
            1.0 / h,
            30 * kernels,
            100.0 * quad,
            100.0 * lin
        );
        assert!(quad.abs() < 0.005, "quadratic error {:.3}%", 100.0 * quad);
        assert!(
            lin < 0.0,
            "linear MLS should be stiff (locking), got {:+.3}%",
            100.0 * lin
        );
        assert!(
            quad.abs() <= 0.2 * lin.abs(),
            "quadratic {:.3}% vs linear {:.3}%",
            100.0 * quad,
            100.0 * lin
        );
    }
}

#[test]
fn pure_bending_energy_is_exact_with_two_ips_across_the_beam() {
    // u_x = −κxz, u_y = νκyz, u_z = κ/2 (x² + ν(z² − y²)) is quadratic, so Q-GMLS reproduces
    // it and the cuboid rule must integrate its energy ½ EI κ² L exactly, however few IPs span
    // the thickness (the seed's expansion gives 1 + 0.385/n² with n IPs across).
    for (h, spacing) in [(0.04, 0.02), (0.04, 0.01)] {
        let ips = box_ips([0.0; 3], [1.0, h, h], spacing, STEEL, |_| false);
        let (kernels, sf) = discretise(&ips, 40, Basis::Quadratic);
        let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
        let (nu, kappa, c) = (STEEL.poisson, 0.01, 0.5 * h);
        let q = qgmls::dofs_from_field(&kernels, Basis::Quadratic, |p| {
            let (x, y, z) = (p[0], p[1] - c, p[2] - c);
            let u = [
                -kappa * x * z,
                nu * kappa * y * z,
                0.5 * kappa * (x * x + nu * (z * z - y * y)),
            ];
            let grad = [
                [-kappa * z, 0.0, -kappa * x],
                [0.0, nu * kappa * z, nu * kappa * y],
                [kappa * x, -nu * kappa * y, nu * kappa * z],
            ];
            let mut hess = [[[0.0; 3]; 3]; 3];
            (hess[0][0][2], hess[0][2][0]) = (-kappa, -kappa);
            (hess[1][1][2], hess[1][2][1]) = (nu * kappa, nu * kappa);
            (hess[2][0][0], hess[2][1][1], hess[2][2][2]) = (kappa, -nu * kappa, nu * kappa);
            (u, grad, hess)
        });
        let energy = 0.5 * q.iter().zip(k.mul_vec(&q)).map(|(a, b)| a * b).sum::<f64>();
        let exact = 0.5 * STEEL.young * h.powi(4) / 12.0 * kappa * kappa;
        let ratio = energy / exact;
        assert!(
            (ratio - 1.0).abs() < 1e-8,
            "h/spacing {}: ratio {ratio}",
            h / spacing
        );
    }
}

/// Locking study (seed Fig. 2) for docs/BENCHMARKS.md §3: quadratic vs linear basis on thin
/// free beams (three-point bending) and on clamped cantilevers with the same DOF count; run
/// with `cargo test --release -p pienerf-tests --test assembly locking_study -- --ignored
/// --nocapture`.
#[test]
#[ignore]
fn locking_study() {
    let cases = [
        (0.04, 0.01, 20),
        (0.04, 0.01, 40),
        (0.04, 0.01, 80),
        (0.04, 0.005, 40),
        (0.01, 0.005, 30),
        (0.01, 0.005, 60),
    ];
    for (h, spacing, kernels) in cases {
        let (quad, lin) = locking_errors(h, spacing, kernels);
        eprintln!(
            "free, L/h {:.0}, IP spacing {spacing}, {} DOFs: quadratic {:+.3}%, linear {:+.3}%",
            1.0 / h,
            30 * kernels,
            100.0 * quad,
            100.0 * lin
        );
    }
    for (h, spacing, kernels) in cases {
        let (quad, reference) = cantilever_tip(spacing, kernels, Basis::Quadratic, 1.0, h);
        let (lin, _) = cantilever_tip(spacing, kernels * 5 / 2, Basis::Linear, 1.0, h);
        eprintln!(
            "cantilever, L/h {:.0}, IP spacing {spacing}, {} DOFs: quadratic {:+.2}%, linear {:+.2}%",
            1.0 / h,
            30 * kernels,
            100.0 * (quad - reference) / reference,
            100.0 * (lin - reference) / reference
        );
    }
}
