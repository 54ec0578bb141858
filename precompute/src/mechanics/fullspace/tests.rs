//! Tests of the full-space model: derivatives against finite differences, the tangent at rest
//! against K, statics against the linear solve. The heavy studies (a large load, the energy of
//! the implicit integrators) are in the `studies` bench of `pienerf-tests`.

use super::*;
use crate::mechanics::assembly::Operator;
use crate::mechanics::statics;
use crate::meshless::kernels::{self, KernelOptions};
use crate::meshless::qgmls::{self, Basis};
use crate::sampling::Material;
use pienerf_runtime::math::fd::{approximate_gradient, approximate_jacobian, relative_error};

/// Steel: E = 210 GPa, ν = 0.3, ρ = 7850 kg/m³.
pub(crate) const STEEL: Material = Material {
    young: 210.0e9,
    poisson: 0.3,
    density: 7850.0,
};
/// Bar length (x), m.
pub(crate) const LENGTH: f64 = 0.2;
/// Bar thickness (y and z), m.
pub(crate) const THICKNESS: f64 = 0.04;

/// A discretised bar: IPs on a 1 cm grid of `[0, LENGTH] × [0, THICKNESS]²`, the IPs with
/// x < `pin_below` pinned, `n_kernels` kernels.
pub(crate) fn bar(
    pin_below: f64,
    n_kernels: usize,
) -> (IntegrationPoints, Kernels, ShapeFunctions) {
    let h = 0.01;
    let counts = [
        (LENGTH / h).round() as usize,
        (THICKNESS / h).round() as usize,
        (THICKNESS / h).round() as usize,
    ];
    let (mu, lambda) = STEEL.lame();
    let mut ips = IntegrationPoints::default();
    for z in 0..counts[2] {
        for y in 0..counts[1] {
            for x in 0..counts[0] {
                let p = [x, y, z].map(|i| (i as f64 + 0.5) * h);
                ips.position.push(p);
                ips.volume.push(h * h * h);
                ips.extent.push([h; 3]);
                ips.mu.push(mu);
                ips.lambda.push(lambda);
                ips.density.push(STEEL.density);
                ips.pinned.push(p[0] < pin_below);
            }
        }
    }
    let opts = KernelOptions {
        target_count: n_kernels,
        ..KernelOptions::default()
    };
    let kernels = kernels::place_kernels(&ips.position, &ips.volume, &opts).unwrap();
    let (sf, _) = qgmls::shape_functions(&kernels, &ips.position, Basis::Quadratic).unwrap();
    (ips, kernels, sf)
}

/// Deterministic pseudo-random numbers in [-1, 1).
pub(crate) fn noise(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

/// Stride of the DOFs whose force is checked by finite differences.
const FD_DOF_STRIDE: usize = 7;

/// Tip IPs (last layer) of the bar.
fn tip(ips: &IntegrationPoints) -> Vec<usize> {
    (0..ips.len())
        .filter(|&k| ips.position[k][0] > LENGTH - 0.01)
        .collect()
}

/// A transverse (−z) load of `total` N spread over the tip IPs.
fn tip_load(ips: &IntegrationPoints, sf: &ShapeFunctions, dofs: usize, total: f64) -> Vec<f64> {
    let tip = tip(ips);
    let loads: Vec<(usize, [f64; 3])> = tip
        .iter()
        .map(|&k| (k, [0.0, 0.0, -total / tip.len() as f64]))
        .collect();
    statics::ip_load_vector(sf, dofs, &loads)
}

fn tip_deflection(ips: &IntegrationPoints, sf: &ShapeFunctions, q: &[f64]) -> f64 {
    let tip = tip(ips);
    -tip.iter()
        .map(|&k| qgmls::interpolate(sf, k, q).0[2])
        .sum::<f64>()
        / tip.len() as f64
}

#[test]
fn force_is_the_gradient_of_the_energy_and_tangent_the_jacobian_of_the_force() {
    let (ips, kernels, sf) = bar(0.02, 32);
    for model in [MaterialModel::NeoHookean, MaterialModel::Arap] {
        let nl = NonlinearModel::new(&ips, &kernels, &sf, model).unwrap();
        // DOFs of a few mm on a 20 cm bar: strains of a few percent.
        let q: Vec<f64> = noise(nl.dofs(), 1).iter().map(|x| 2e-3 * x).collect();
        let f = nl.force(&q);
        // Every 7th DOF (all kernels, slots and components are hit): x ↦ U(q + Σ x_i e_i).
        let picked: Vec<usize> = (0..nl.dofs()).step_by(FD_DOF_STRIDE).collect();
        let f_fd = approximate_gradient(
            |x| {
                let mut p = q.clone();
                for (&i, &xi) in picked.iter().zip(x) {
                    p[i] += xi;
                }
                nl.energy(&p)
            },
            &vec![0.0; picked.len()],
            1e-8,
        );
        let f: Vec<f64> = picked.iter().map(|&i| f[i]).collect();
        let err = relative_error(&f, &f_fd, 1e-9);
        eprintln!("{model:?}: force vs FD of energy {err:.2e}");
        assert!(err < 1e-6, "{model:?} force error {err}");
        let t = nl.tangent(&q);
        for seed in 2..5 {
            let d = noise(nl.dofs(), seed);
            let col = approximate_jacobian(
                |s| {
                    let x: Vec<f64> = q.iter().zip(&d).map(|(a, b)| a + s[0] * b).collect();
                    nl.force(&x)
                },
                &[0.0],
                1e-7,
            );
            let td = t.mul_vec(&d);
            let err = relative_error(&td, &col, 1e-9);
            eprintln!("{model:?}: tangent·d vs FD of force {err:.2e}");
            assert!(err < 1e-6, "{model:?} tangent error {err}");
        }
        let mut asym = 0.0_f64;
        for i in 0..t.nrows {
            for p in t.indptr[i]..t.indptr[i + 1] {
                let j = t.indices[p];
                let row = &t.indices[t.indptr[j]..t.indptr[j + 1]];
                let pt = t.indptr[j] + row.binary_search(&i).unwrap();
                asym = asym.max((t.data[p] - t.data[pt]).abs());
            }
        }
        let max = t.data.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        assert!(asym <= 1e-12 * max, "{model:?} asymmetry {asym:e}");
    }
}

#[test]
fn tangent_at_rest_is_the_assembled_stiffness() {
    for pin in [0.0, 0.02] {
        let (ips, kernels, sf) = bar(pin, 32);
        let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
        let t = nl.tangent(&vec![0.0; nl.dofs()]);
        let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
        assert_eq!(t.indptr, k.indptr);
        assert_eq!(t.indices, k.indices);
        let diff: f64 = t
            .data
            .iter()
            .zip(&k.data)
            .map(|(a, b)| (a - b).powi(2))
            .sum();
        let rel = (diff / k.data.iter().map(|b| b * b).sum::<f64>()).sqrt();
        eprintln!("pin {pin}: ‖T(0) − K‖_F / ‖K‖_F = {rel:.2e}");
        assert!(rel <= 1e-10, "relative Frobenius {rel:e}");
        assert!(norm(&nl.force(&vec![0.0; nl.dofs()])) == 0.0);
    }
}

#[test]
fn small_load_matches_the_linear_solve() {
    let (ips, kernels, sf) = bar(0.02, 32);
    let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
    let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
    let f = tip_load(&ips, &sf, nl.dofs(), 100.0);
    let linear = statics::solve(&k, &f).unwrap();
    let opts = StaticOptions::default();
    let sol = nl.solve_static(&f, &opts).unwrap();
    let diff: Vec<f64> = sol.q.iter().zip(&linear).map(|(a, b)| a - b).collect();
    let rel = norm(&diff) / norm(&linear);
    let tip = tip_deflection(&ips, &sf, &linear);
    eprintln!(
        "small load: tip {tip:.3e} m, ‖q − q_lin‖/‖q_lin‖ = {rel:.2e}, {} iterations, \
         residual {:.2e}",
        sol.iterations(),
        sol.relative_residual
    );
    assert!(rel <= 1e-3, "nonlinear vs linear {rel:e}");
    assert!(sol.relative_residual <= opts.newton.tolerance);
}

#[test]
fn tangent_derivative_is_the_derivative_of_the_tangent() {
    let (ips, kernels, sf) = bar(0.0, 32);
    let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
    let n = nl.dofs();
    let x: Vec<f64> = noise(n, 7).iter().map(|v| 1e-3 * v).collect();
    let y = noise(n, 8);
    for q in [vec![0.0; n], noise(n, 9).iter().map(|v| 1e-3 * v).collect()] {
        let t = nl.tangent_derivative(&q, &x, &y, DERIVATIVE_STRAIN_STEP);
        let t2 = nl.tangent_derivative(&q, &x, &y, 2.0 * DERIVATIVE_STRAIN_STEP);
        let fd = approximate_jacobian(
            |s| {
                let p: Vec<f64> = q.iter().zip(&x).map(|(a, b)| a + s[0] * b).collect();
                nl.tangent(&p).mul_vec(&y)
            },
            &[0.0],
            1e-3,
        );
        let e_step = relative_error(&t, &t2, 1e-9);
        let e_fd = relative_error(&t, &fd, 1e-9);
        let sym = relative_error(
            &t,
            &nl.tangent_derivative(&q, &y, &x, DERIVATIVE_STRAIN_STEP),
            1e-9,
        );
        eprintln!(
            "third derivative: step vs 2·step {e_step:.2e}, vs FD of tangent {e_fd:.2e}, x↔y {sym:.2e}"
        );
        assert!(e_step < 1e-7 && e_fd < 1e-6 && sym < 1e-7);
    }
}

#[test]
fn bad_input_is_a_typed_error() {
    let (ips, kernels, sf) = bar(0.0, 32);
    let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
    let f = vec![1.0; nl.dofs()];
    assert!(matches!(
        nl.solve_static(&f, &StaticOptions::default()),
        Err(Error::Invalid(_))
    ));
    assert!(matches!(
        nl.solve_static(&f[1..], &StaticOptions::default()),
        Err(Error::Invalid(_))
    ));
}
