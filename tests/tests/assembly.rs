//! K and M on real Q-GMLS discretisations: symmetry, the rigid null space, total mass, and a
//! static cantilever against Timoshenko beam theory; the locking study (quadratic vs linear).

use nalgebra::{DMatrix, SymmetricEigen};
use pienerf_precompute::assembly::{self, Operator};
use pienerf_precompute::kernels::{self, KernelOptions, Kernels};
use pienerf_precompute::qgmls::{self, Basis, ShapeFunctions};
use pienerf_precompute::sampling::IntegrationPoints;
use pienerf_precompute::statics;
use pienerf_runtime::sparse::CsrMatrix;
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

/// Locking study (seed Fig. 2): quadratic vs linear basis on thin cantilevers with the same
/// DOF count (linear gets 2.5× the kernels). Printed for docs/BENCHMARKS.md; run with
/// `cargo test --release -p pienerf-tests --test assembly locking_study -- --ignored --nocapture`.
#[test]
#[ignore]
fn locking_study() {
    for (h, spacing, quadratic_kernels) in [
        (0.04, 0.01, 20),
        (0.04, 0.01, 40),
        (0.04, 0.005, 200),
        (0.01, 0.005, 30),
        (0.01, 0.005, 60),
    ] {
        let (quad, reference) =
            cantilever_tip(spacing, quadratic_kernels, Basis::Quadratic, 1.0, h);
        let linear_kernels = quadratic_kernels * 5 / 2;
        let (lin, _) = cantilever_tip(spacing, linear_kernels, Basis::Linear, 1.0, h);
        eprintln!(
            "L/h {:.0} IP spacing {spacing} DOFs {}: quadratic {:+.2}%, linear {:+.2}% (Timoshenko {reference:.4e} m)",
            1.0 / h,
            30 * quadratic_kernels,
            100.0 * (quad - reference) / reference,
            100.0 * (lin - reference) / reference
        );
    }
}
