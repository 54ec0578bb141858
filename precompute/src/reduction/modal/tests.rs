//! Tests of modal analysis against exact and dense spectra.

use super::testing::{
    csr, dense_eigenvalues, kronecker_pencil, laplacian_pencil, laplacian_spectrum,
};
use super::*;
use crate::Error;
use pienerf_runtime::math::rng::SplitMix64;

fn relative_error(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(f64::MIN_POSITIVE)
}

fn assert_spectrum(result: &ModalResult, exact: &[f64], tol: f64) {
    let q = result.rigid_modes;
    for (j, (&got, &want)) in result.eigenvalues[q..].iter().zip(exact).enumerate() {
        let e = relative_error(got, want);
        assert!(e < tol, "mode {j}: {got} vs exact {want} (rel {e:.2e})");
    }
}

fn options(modes: usize) -> ModalOptions {
    ModalOptions {
        modes,
        ..Default::default()
    }
}

#[test]
fn cube_laplacian_with_multiplicities() {
    let dims = [8, 8, 8];
    let (k, m) = laplacian_pencil(dims, |_| 2.5);
    let exact = laplacian_spectrum(dims);
    let r = 40;
    let res = solve(&k, &m, None, &options(r), None).unwrap();
    assert_eq!(res.eigenvalues.len(), r);
    assert_eq!(res.rigid_modes, 0);
    // The cube has 1-, 3- and 6-fold eigenvalues among the lowest 40.
    let six_fold = exact[..r]
        .windows(6)
        .any(|w| relative_error(w[0], w[5]) < 1e-12);
    assert!(six_fold, "test spectrum lacks a 6-fold eigenvalue");
    assert_spectrum(&res, &exact, 1e-9);
    assert!(
        res.residuals.iter().all(|&x| x < 1e-8),
        "{:?}",
        res.residuals
    );
    let ortho = m_orthonormality_error(&m, res.vectors.as_ref());
    assert!(ortho < 1e-10, "M-orthonormality {ortho:e}");
    let recomputed = relative_residuals(&k, &m, &res.eigenvalues, res.vectors.as_ref());
    assert!(recomputed.iter().all(|&x| x < 1e-8));
    eprintln!(
        "cube: {} block iterations, {} restarts, worst residual {:.1e}, ortho {ortho:.1e}",
        res.iterations,
        res.restarts,
        res.residuals.iter().cloned().fold(0.0, f64::max)
    );
}

#[test]
fn box_laplacian_with_variable_diagonal_mass() {
    let dims = [7, 9, 11];
    let (k, m) = laplacian_pencil(dims, |i| 1.0 + 0.7 * ((i * 37 % 101) as f64 / 101.0));
    let exact = laplacian_spectrum(dims);
    let res = solve(&k, &m, None, &options(25), None).unwrap();
    assert_spectrum(&res, &exact, 1e-9);
    assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
    assert!(res.residuals.iter().all(|&x| x < 1e-8));
}

/// A free 3D spring network: nodes on an `nx × ny × nz` grid, axial springs to all 26
/// neighbours (random stiffness), diagonal plus consistent edge mass. Returns (K, M, rigid)
/// with the six rigid modes (translations, rotations about the origin, not orthonormal).
fn spring_network(dims: [usize; 3]) -> (CsrMatrix, CsrMatrix, Mat<f64>) {
    let [nx, ny, nz] = dims;
    let nodes = nx * ny * nz;
    let id = |x: usize, y: usize, z: usize| x + nx * (y + ny * z);
    let pos = |i: usize| {
        [
            (i % nx) as f64,
            ((i / nx) % ny) as f64,
            (i / (nx * ny)) as f64,
        ]
    };
    let mut rng = SplitMix64::new(7);
    let (mut kt, mut mt) = (vec![], vec![]);
    for i in 0..nodes {
        let mass = 1.0 + 0.5 * rng.symmetric();
        for c in 0..3 {
            mt.push((3 * i + c, 3 * i + c, mass));
        }
    }
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let i = id(x, y, z);
                for (dx, dy, dz) in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1)]
                    .into_iter()
                    .chain([(0, 1, 1), (1, 1, 1), (1, -1, 0), (1, 0, -1), (0, 1, -1)])
                    .chain([(1, -1, -1), (1, 1, -1), (1, -1, 1)])
                {
                    let (x2, y2, z2) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                    if x2 < 0 || y2 < 0 || z2 < 0 {
                        continue;
                    }
                    let (x2, y2, z2) = (x2 as usize, y2 as usize, z2 as usize);
                    if x2 >= nx || y2 >= ny || z2 >= nz {
                        continue;
                    }
                    let j = id(x2, y2, z2);
                    let (pi, pj) = (pos(i), pos(j));
                    let d: Vec<f64> = (0..3).map(|c| pj[c] - pi[c]).collect();
                    let len = d.iter().map(|v| v * v).sum::<f64>().sqrt();
                    let stiffness = 1.5 + rng.symmetric();
                    let edge_mass = 0.2 * (1.0 + 0.5 * rng.symmetric());
                    for a in 0..3 {
                        for c in 0..3 {
                            let kv = stiffness * d[a] * d[c] / (len * len);
                            kt.push((3 * i + a, 3 * i + c, kv));
                            kt.push((3 * j + a, 3 * j + c, kv));
                            kt.push((3 * i + a, 3 * j + c, -kv));
                            kt.push((3 * j + a, 3 * i + c, -kv));
                            let (md, mo) = if a == c {
                                (edge_mass / 3.0, edge_mass / 6.0)
                            } else {
                                (0.0, 0.0)
                            };
                            mt.push((3 * i + a, 3 * i + c, md));
                            mt.push((3 * j + a, 3 * j + c, md));
                            mt.push((3 * i + a, 3 * j + c, mo));
                            mt.push((3 * j + a, 3 * i + c, mo));
                        }
                    }
                }
            }
        }
    }
    let n = 3 * nodes;
    let rigid = Mat::from_fn(n, 6, |row, mode| {
        let (node, c) = (row / 3, row % 3);
        let p = pos(node);
        match mode {
            0..=2 => f64::from(u8::from(c == mode)),
            _ => {
                // Rotation about axis (mode − 3): ω × p.
                let w = [0, 1, 2].map(|a| f64::from(u8::from(a == mode - 3)));
                let cross = [
                    w[1] * p[2] - w[2] * p[1],
                    w[2] * p[0] - w[0] * p[2],
                    w[0] * p[1] - w[1] * p[0],
                ];
                cross[c]
            }
        }
    });
    (csr(n, &kt), csr(n, &mt), rigid)
}

#[test]
fn free_spring_network_deflates_rigid_modes() {
    let (k, m, rigid) = spring_network([4, 5, 5]);
    assert_eq!(k.nrows, 300);
    let reference = dense_eigenvalues(&k, &m);
    let top = reference[reference.len() - 1];
    let null = reference.iter().filter(|l| l.abs() < 1e-10 * top).count();
    assert_eq!(null, 6, "test network must have exactly 6 zero modes");
    let r = 26;
    let res = solve(&k, &m, Some(rigid.as_ref()), &options(r), None).unwrap();
    assert_eq!(res.rigid_modes, 6);
    assert_eq!(&res.eigenvalues[..6], &[0.0; 6]);
    assert!(
        res.residuals[..6].iter().all(|&x| x < 1e-12),
        "{:?}",
        &res.residuals[..6]
    );
    assert_spectrum(&res, &reference[6..], 1e-9);
    assert!(res.residuals[6..].iter().all(|&x| x < 1e-8));
    let ortho = m_orthonormality_error(&m, res.vectors.as_ref());
    assert!(ortho < 1e-10, "M-orthonormality {ortho:e}");
    let worst = (6..r)
        .map(|j| relative_error(res.eigenvalues[j], reference[j]))
        .fold(0.0, f64::max);
    eprintln!(
        "springs: worst eigenvalue error {worst:.1e}, ortho {ortho:.1e}, {} iterations",
        res.iterations
    );
}

#[test]
fn free_body_without_rigid_modes_still_converges() {
    let (k, m, _) = spring_network([4, 4, 5]);
    let reference = dense_eigenvalues(&k, &m);
    let res = solve(&k, &m, None, &options(16), None).unwrap();
    let top = reference[reference.len() - 1];
    assert!(res.eigenvalues[..6].iter().all(|l| l.abs() < 1e-9 * top));
    for (got, want) in res.eigenvalues[6..].iter().zip(&reference[6..16]) {
        assert!(relative_error(*got, *want) < 1e-9, "{got} vs {want}");
    }
    assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
}

/// A random sparse diagonally dominant SPD pencil with a non-diagonal M on K's pattern.
fn random_pencil(n: usize, per_row: usize, seed: u64) -> (CsrMatrix, CsrMatrix) {
    let mut rng = SplitMix64::new(seed);
    let (mut kt, mut mt) = (vec![], vec![]);
    let (mut kd, mut md) = (vec![0.0; n], vec![0.0; n]);
    for i in 0..n {
        for _ in 0..per_row {
            let j = ((rng.symmetric() + 1.0) * 0.5 * n as f64) as usize % n;
            if j == i {
                continue;
            }
            let (kv, mv) = (rng.symmetric(), 0.1 * rng.symmetric());
            for (t, d, v) in [(&mut kt, &mut kd, kv), (&mut mt, &mut md, mv)] {
                t.push((i, j, v));
                t.push((j, i, v));
                d[i] += v.abs();
                d[j] += v.abs();
            }
        }
    }
    for i in 0..n {
        kt.push((i, i, kd[i] + 0.55 + 0.45 * rng.symmetric()));
        mt.push((i, i, md[i] + 1.0 + 0.5 * rng.symmetric()));
    }
    (csr(n, &kt), csr(n, &mt))
}

#[test]
fn random_spd_pencil_matches_dense() {
    let (k, m) = random_pencil(300, 4, 11);
    let reference = dense_eigenvalues(&k, &m);
    let res = solve(&k, &m, None, &options(20), None).unwrap();
    assert_spectrum(&res, &reference, 1e-9);
    assert!(res.residuals.iter().all(|&x| x < 1e-8));
    assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
    assert!(res.shift < 0.0 && -res.shift < 0.1 * res.eigenvalues[0]);
}

#[test]
fn progress_reports_until_all_converged() {
    let (k, m, rigid) = spring_network([3, 4, 5]);
    let calls = std::cell::RefCell::new(vec![]);
    let record = |c: usize, w: usize| calls.borrow_mut().push((c, w));
    let res = solve(&k, &m, Some(rigid.as_ref()), &options(14), Some(&record)).unwrap();
    let calls = calls.into_inner();
    assert!(!calls.is_empty());
    assert!(calls.iter().all(|&(c, w)| w == 14 && (6..=14).contains(&c)));
    assert_eq!(calls.last(), Some(&(14, 14)));
    assert_eq!(res.restarts + 1, calls.len());
}

#[test]
fn fixed_shift_and_block_size_are_honoured() {
    let dims = [6, 6, 7];
    let (k, m) = laplacian_pencil(dims, |_| 1.0);
    let exact = laplacian_spectrum(dims);
    let opts = ModalOptions {
        modes: 12,
        block_size: Some(4),
        shift: Some(-0.05),
        ..Default::default()
    };
    let res = solve(&k, &m, None, &opts, None).unwrap();
    assert_eq!(res.shift, -0.05);
    assert_eq!(res.block_size, 4);
    assert_spectrum(&res, &exact, 1e-9);
}

#[test]
fn bad_input_is_rejected() {
    let (k, m) = laplacian_pencil([4, 4, 4], |_| 1.0);
    let invalid = |r: Result<ModalResult>| matches!(r, Err(Error::Invalid(_)));
    let (k5, _) = laplacian_pencil([5, 4, 4], |_| 1.0);
    assert!(invalid(solve(&k5, &m, None, &options(4), None)));
    let mut nan = k.clone();
    nan.data[3] = f64::NAN;
    assert!(invalid(solve(&nan, &m, None, &options(4), None)));
    let mut asym = k.clone();
    asym.data[1] *= 2.0;
    assert!(invalid(solve(&asym, &m, None, &options(4), None)));
    assert!(invalid(solve(&k, &m, None, &options(0), None)));
    assert!(invalid(solve(&k, &m, None, &options(65), None)));
    let mut opts = options(4);
    opts.tolerance = f64::NAN;
    assert!(invalid(solve(&k, &m, None, &opts, None)));
    // Rigid modes: wrong shape, more than the modes asked for, not in the null space of K.
    let ones = Mat::from_fn(64, 1, |_, _| 1.0);
    assert!(invalid(solve(
        &k,
        &m,
        Some(Mat::<f64>::zeros(63, 1).as_ref()),
        &options(4),
        None
    )));
    assert!(invalid(solve(
        &k,
        &m,
        Some(ones.as_ref()),
        &options(4),
        None
    )));
    let twice = Mat::from_fn(64, 2, |_, _| 1.0);
    let (kf, mf, rigid) = spring_network([3, 3, 3]);
    assert!(invalid(solve(
        &kf,
        &mf,
        Some(rigid.as_ref()),
        &options(4),
        None
    )));
    let dependent = Mat::from_fn(81, 2, |i, _| rigid[(i, 0)]);
    assert!(invalid(solve(
        &kf,
        &mf,
        Some(dependent.as_ref()),
        &options(8),
        None
    )));
    let _ = twice;
    // Too small a problem for the requested modes and block size.
    assert!(invalid(solve(&k, &m, None, &options(60), None)));
}

#[test]
fn indefinite_stiffness_is_a_numerical_error() {
    let (mut k, m) = laplacian_pencil([5, 5, 5], |_| 1.0);
    for i in 0..k.nrows {
        let p = k.indptr[i]
            + k.indices[k.indptr[i]..k.indptr[i + 1]]
                .binary_search(&i)
                .unwrap();
        k.data[p] -= 3.0;
    }
    let err = solve(&k, &m, None, &options(6), None).unwrap_err();
    assert!(matches!(err, Error::Numerical(_)), "{err}");
    let mut m_bad = m.clone();
    m_bad.data.iter_mut().for_each(|v| *v = -*v);
    assert!(solve(&k, &m_bad, None, &options(6), None).is_err());
}

#[test]
fn non_convergence_is_reported() {
    let (k, m) = laplacian_pencil([8, 8, 8], |_| 1.0);
    let opts = ModalOptions {
        modes: 40,
        max_iterations: 3,
        ..Default::default()
    };
    let err = solve(&k, &m, None, &opts, None).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(err, Error::Numerical(_)) && text.contains("/40"),
        "{text}"
    );
}

#[test]
fn dense_blocks_with_different_mass_pattern() {
    let (k, m, exact) = kronecker_pencil([4, 4, 5], 6);
    let res = solve(&k, &m, None, &options(24), None).unwrap();
    assert_spectrum(&res, &exact, 1e-9);
    assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
}

#[test]
fn badly_scaled_initial_shift_is_corrected() {
    // One nearly pinned DOF makes max K_ii/M_ii ≈ 1e9, so σ₀ ≈ −1e3 ≫ the wanted λ ≲ 3.
    let (mut k, m) = laplacian_pencil([6, 6, 6], |_| 1.0);
    k.data[0] += 1e9;
    let reference = dense_eigenvalues(&k, &m);
    let res = solve(&k, &m, None, &options(12), None).unwrap();
    // Re-chosen from the Ritz estimate of λ_12 (an upper bound): small against the spectrum.
    assert!(res.shift < 0.0 && -res.shift < SHIFT_MAX_FRACTION * reference[0]);
    assert_spectrum(&res, &reference, 1e-9);
    assert!(res.residuals.iter().all(|&x| x < 1e-8));
}
