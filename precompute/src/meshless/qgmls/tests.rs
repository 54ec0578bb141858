use super::*;
use crate::meshless::kernels::{KernelOptions, place_kernels};
use crate::meshless::point_grid::test_shapes::grid_in_boxes;
use pienerf_runtime::math::cell_grid::distance_squared;
use pienerf_runtime::math::fd::{approximate_jacobian, relative_error};
use pienerf_runtime::math::rng::SplitMix64;

type Jet = ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]);

/// Deterministic uniform numbers in [-1, 1).
fn rng(seed: u64) -> impl FnMut() -> f64 {
    let mut g = SplitMix64::new(seed);
    move || g.symmetric()
}

/// A box of 3000 IPs (spacing 2 cm) with 60 placed kernels.
fn fixture() -> (Vec<[f64; 3]>, Kernels) {
    let (points, volumes) = grid_in_boxes(&[([0.0; 3], [0.4, 0.3, 0.2])], 0.02);
    let opts = KernelOptions {
        target_count: 60,
        ..KernelOptions::default()
    };
    let kernels = place_kernels(&points, &volumes, &opts).unwrap();
    (points, kernels)
}

/// A random field u_c = α_c + β_c·x + ½ xᵀΓ_c x (Γ = 0 unless `quadratic`).
fn random_field(seed: u64, quadratic: bool) -> impl Fn([f64; 3]) -> Jet {
    let mut r = rng(seed);
    let alpha = [r(), r(), r()];
    let beta = [[r(), r(), r()], [r(), r(), r()], [r(), r(), r()]];
    let mut gamma = [[[0.0; 3]; 3]; 3];
    if quadratic {
        for g in &mut gamma {
            for (j, l) in PAIRS {
                g[j][l] = 10.0 * r();
                g[l][j] = g[j][l];
            }
        }
    }
    move |x| {
        let mut u = alpha;
        let mut grad = beta;
        for c in 0..3 {
            for j in 0..3 {
                u[c] += beta[c][j] * x[j];
                for l in 0..3 {
                    u[c] += 0.5 * gamma[c][j][l] * x[j] * x[l];
                    grad[c][j] += gamma[c][j][l] * x[l];
                }
            }
        }
        (u, grad, gamma)
    }
}

fn flatten(jet: &Jet) -> [Vec<f64>; 3] {
    [
        jet.0.to_vec(),
        jet.1.iter().flatten().copied().collect(),
        jet.2.iter().flatten().flatten().copied().collect(),
    ]
}

/// Largest relative errors (value, gradient, Hessian) of the interpolated field at IPs.
fn reproduction_error(
    sf: &ShapeFunctions,
    points: &[[f64; 3]],
    kernels: &Kernels,
    field: &impl Fn([f64; 3]) -> Jet,
) -> [f64; 3] {
    let q = dofs_from_field(kernels, sf.basis, field);
    let mut err = [0.0f64; 3];
    for k in (0..points.len()).step_by(7) {
        let got = flatten(&interpolate(sf, k, &q));
        let want = flatten(&field(points[k]));
        for d in 0..3 {
            err[d] = err[d].max(relative_error(&got[d], &want[d], 1.0));
        }
    }
    err
}

#[test]
fn quadratic_fields_are_reproduced_with_derivatives() {
    let (points, kernels) = fixture();
    let (sf, report) = shape_functions(&kernels, &points, Basis::Quadratic).unwrap();
    assert!(report.min >= 8, "{report:?}");
    for seed in 1..4 {
        let err = reproduction_error(&sf, &points, &kernels, &random_field(seed, true));
        assert!(
            err.iter().all(|&e| e < 1e-10),
            "quadratic seed {seed}: {err:?}"
        );
    }
}

#[test]
fn linear_basis_reproduces_linear_but_not_quadratic_fields() {
    let (points, kernels) = fixture();
    let (sf, _) = shape_functions(&kernels, &points, Basis::Linear).unwrap();
    let err = reproduction_error(&sf, &points, &kernels, &random_field(5, false));
    assert!(err[0] < 1e-10 && err[1] < 1e-10, "linear: {err:?}");
    assert!(err[2] == 0.0 || err[2] < 1e-10, "linear Hessian: {err:?}");
    let err = reproduction_error(&sf, &points, &kernels, &random_field(6, true));
    assert!(
        err[0] > 1e-3 && err[1] > 1e-2,
        "linear basis fits a quadratic: {err:?}"
    );
}

#[test]
fn shape_functions_sum_to_one() {
    let (points, kernels) = fixture();
    for basis in [Basis::Quadratic, Basis::Linear] {
        let (sf, _) = shape_functions(&kernels, &points, basis).unwrap();
        let s = basis.slots();
        for k in 0..points.len() {
            let sum: f64 = sf.entries(k).map(|e| sf.value[e * s]).sum();
            assert!((sum - 1.0).abs() < 1e-12, "{basis:?} IP {k}: Σ N⁰ = {sum}");
        }
    }
}

/// All shape functions of the listed kernels at x, zero where a kernel does not cover x,
/// as (values, gradients, Hessians) in kernel-major, slot, derivative order.
fn dense_shape(index: &KernelIndex, basis: Basis, x: [f64; 3]) -> [Vec<f64>; 3] {
    let s = basis.slots();
    let n = index.len();
    let mut out = [vec![0.0; n * s], vec![0.0; n * s * 3], vec![0.0; n * s * 9]];
    let shape = evaluate_at(index, basis, x).unwrap();
    for (e, &i) in shape.kernels.iter().enumerate() {
        let i = i as usize;
        out[0][i * s..(i + 1) * s].copy_from_slice(&shape.value[e * s..(e + 1) * s]);
        out[1][i * s * 3..(i + 1) * s * 3]
            .copy_from_slice(&shape.gradient[e * s * 3..(e + 1) * s * 3]);
        out[2][i * s * 9..(i + 1) * s * 9]
            .copy_from_slice(&shape.hessian[e * s * 9..(e + 1) * s * 9]);
    }
    out
}

fn check_against_fd(index: &KernelIndex, basis: Basis, x: [f64; 3]) {
    let exact = dense_shape(index, basis, x);
    let at = |y: &[f64]| [y[0], y[1], y[2]];
    let grad_fd = approximate_jacobian(|y| dense_shape(index, basis, at(y))[0].clone(), &x, 1e-6);
    let hess_fd = approximate_jacobian(|y| dense_shape(index, basis, at(y))[1].clone(), &x, 1e-6);
    // Floors of 1 /m and 1 /m² (shape-function derivatives here are ~1/r, 1/r² with r < 1 m),
    // so an exactly zero Hessian (one kernel, linear basis) is compared with FD noise sanely.
    let eg = relative_error(&exact[1], &grad_fd, 1.0);
    let eh = relative_error(&exact[2], &hess_fd, 1.0);
    assert!(
        eg < 1e-6 && eh < 1e-6,
        "{basis:?} at {x:?}: gradient {eg:.2e}, Hessian {eh:.2e}"
    );
}

#[test]
fn derivatives_match_finite_differences() {
    let (points, kernels) = fixture();
    let index = kernels.index().unwrap();
    let mut r = rng(11);
    for _ in 0..4 {
        let x = points[((r() + 1.0) * 0.5 * points.len() as f64) as usize];
        let x = x.map(|v| v + 0.003 * r());
        for basis in [Basis::Quadratic, Basis::Linear] {
            check_against_fd(&index, basis, x);
        }
    }
}

#[test]
fn derivatives_match_finite_differences_with_few_kernels() {
    let kernels = Kernels {
        position: vec![[0.0, 0.0, 0.0], [0.5, 0.1, 0.0], [0.2, 0.35, 0.1]],
        radius: vec![0.4, 0.45, 0.3],
    };
    let index = kernels.index().unwrap();
    let cases = [
        ([-0.2, 0.05, 0.1], 1),
        ([0.3, 0.0, 0.05], 2),
        ([0.25, 0.15, 0.05], 3),
    ];
    for (x, coverage) in cases {
        assert_eq!(index.coverage(x), coverage, "at {x:?}");
        for basis in [Basis::Quadratic, Basis::Linear] {
            check_against_fd(&index, basis, x);
        }
    }
}

#[test]
fn translation_and_scaling_invariance() {
    let (points, kernels) = fixture();
    let points: Vec<_> = points.into_iter().step_by(13).collect();
    let (base, _) = shape_functions(&kernels, &points, Basis::Quadratic).unwrap();
    let (t, s) = ([3.7, -12.1, 55.0], 0.013);
    let map = |p: [f64; 3]| [0, 1, 2].map(|a| s * p[a] + t[a]);
    let moved = Kernels {
        position: kernels.position.iter().map(|&p| map(p)).collect(),
        radius: kernels.radius.iter().map(|&r| s * r).collect(),
    };
    let points: Vec<_> = points.iter().map(|&p| map(p)).collect();
    let (sf, _) = shape_functions(&moved, &points, Basis::Quadratic).unwrap();
    assert_eq!(sf.kernel_index, base.kernel_index);
    let scaled = |v: &[f64], f: f64| v.iter().map(|x| x * f).collect::<Vec<_>>();
    assert!(relative_error(&sf.value, &base.value, 1e-12) < 1e-9);
    assert!(relative_error(&scaled(&sf.gradient, s), &base.gradient, 1e-12) < 1e-9);
    assert!(relative_error(&scaled(&sf.hessian, s * s), &base.hessian, 1e-12) < 1e-9);
}

#[test]
fn uncovered_point_is_an_error() {
    let (mut points, kernels) = fixture();
    points.push([2.0, 0.1, 0.1]);
    let err = shape_functions(&kernels, &points, Basis::Quadratic).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, Error::Invalid(_)), "{msg}");
    assert!(
        msg.contains("2.000000") && msg.contains("no kernel"),
        "{msg}"
    );
    let index = kernels.index().unwrap();
    assert!(evaluate_at(&index, Basis::Quadratic, [2.0, 0.1, 0.1]).is_none());
}

#[test]
fn ill_conditioned_fit_is_an_error() {
    // A tiny kernel at x plus a huge one whose support barely reaches x: G ≈ P_AᵀP_A with
    // singular values 1, ρ, ρ² for ρ ≈ 2e-4, i.e. a condition number near 1e15.
    let kernels = Kernels {
        position: vec![[0.0; 3], [1.0, 0.0, 0.0]],
        radius: vec![1e-4, 1.0 + 1e-6],
    };
    let err = shape_functions(&kernels, &[[0.0; 3]], Basis::Quadratic).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("ill-conditioned") && msg.contains("2 covering"),
        "{msg}"
    );
    let index = kernels.index().unwrap();
    assert!(evaluate_at(&index, Basis::Quadratic, [0.0; 3]).is_none());
}

#[test]
fn evaluate_at_agrees_with_shape_functions() {
    let (points, kernels) = fixture();
    let (sf, _) = shape_functions(&kernels, &points, Basis::Quadratic).unwrap();
    let index = kernels.index().unwrap();
    for k in [0, 17, 1234, points.len() - 1] {
        let shape = evaluate_at(&index, Basis::Quadratic, points[k]).unwrap();
        let e = sf.entries(k);
        assert_eq!(shape.kernels, sf.kernel_index[e.clone()]);
        assert_eq!(shape.value, sf.value[e.start * 10..e.end * 10]);
        assert_eq!(shape.hessian, sf.hessian[e.start * 90..e.end * 90]);
    }
}

#[test]
fn bad_kernels_are_errors() {
    let bad = Kernels {
        position: vec![[0.0; 3]],
        radius: vec![-1.0],
    };
    assert!(matches!(bad.index(), Err(Error::Invalid(_))));
    assert!(matches!(Kernels::default().index(), Err(Error::Invalid(_))));
    let good = Kernels {
        position: vec![[0.0; 3]],
        radius: vec![1.0],
    };
    let nan = [[f64::NAN, 0.0, 0.0]];
    assert!(matches!(
        shape_functions(&good, &nan, Basis::Quadratic),
        Err(Error::Invalid(_))
    ));
}

#[test]
fn index_matches_brute_force() {
    let (points, kernels) = fixture();
    let index = kernels.index().unwrap();
    let mut got = Vec::new();
    for x in points.iter().step_by(5) {
        index.covering(*x, &mut got);
        let want: Vec<u32> = (0..kernels.len() as u32)
            .filter(|&i| {
                let r = kernels.radius[i as usize];
                distance_squared(kernels.position[i as usize], *x) < r * r
            })
            .collect();
        assert_eq!(got, want);
    }
}

#[test]
fn jacobi_condition_matches_nalgebra() {
    let mut r = rng(3);
    let a = SMatrix::<f64, 10, 10>::from_fn(|_, _| r());
    let g = a.tr_mul(&a) + SMatrix::<f64, 10, 10>::identity() * 1e-3;
    let eig = g.symmetric_eigenvalues();
    let want = eig.max() / eig.min();
    let got = condition_number(&g);
    assert!((got - want).abs() < 1e-8 * want, "{got} vs {want}");
    let singular = SMatrix::<f64, 4, 4>::from_fn(|i, j| (i + j) as f64);
    assert!(condition_number(&singular).is_infinite());
}
