//! K and M on real Q-GMLS discretisations: symmetry, the rigid null space, total mass, and a
//! static cantilever against Timoshenko beam theory; quadratic vs linear basis on thin beams.

use nalgebra::{DMatrix, SymmetricEigen};
use pienerf_precompute::mechanics::assembly::{self, Operator};
use pienerf_precompute::meshless::qgmls::{self, Basis};
use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_tests::beams::{cantilever_tip, locking_errors};
use pienerf_tests::{STEEL, box_ips, discretise};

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
