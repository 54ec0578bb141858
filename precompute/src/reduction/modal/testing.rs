//! Pencils with known spectra, for the modal solver's tests and benchmarks (as
//! `pienerf_runtime::model::testing` is for models): Dirichlet Laplacians on grids and Kronecker
//! pencils with dense blocks, with their exact eigenvalues, and a dense reference solver.

use std::collections::BTreeMap;

use faer::{Mat, Par, Side};
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::math::sparse::CsrMatrix;

/// Assembles a CSR matrix from (row, col, value) triplets, summing duplicates.
pub fn csr(n: usize, triplets: &[(usize, usize, f64)]) -> CsrMatrix {
    let mut rows = vec![BTreeMap::new(); n];
    for &(i, j, v) in triplets {
        *rows[i].entry(j).or_insert(0.0) += v;
    }
    let mut a = CsrMatrix {
        nrows: n,
        ncols: n,
        indptr: vec![0],
        ..Default::default()
    };
    for row in rows {
        for (j, v) in row {
            a.indices.push(j);
            a.data.push(v);
        }
        a.indptr.push(a.indices.len());
    }
    a
}

/// The dense copy of a CSR matrix.
pub fn dense(a: &CsrMatrix) -> Mat<f64> {
    let mut d = Mat::zeros(a.nrows, a.ncols);
    for i in 0..a.nrows {
        for p in a.indptr[i]..a.indptr[i + 1] {
            d[(i, a.indices[p])] = a.data[p];
        }
    }
    d
}

/// All eigenvalues of the dense pencil, ascending, via `L⁻¹ K L⁻ᵀ` with `M = L Lᵀ`.
pub fn dense_eigenvalues(k: &CsrMatrix, m: &CsrMatrix) -> Vec<f64> {
    let l = dense(m).llt(Side::Lower).unwrap().L().to_owned();
    let mut x = dense(k);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(
        l.as_ref(),
        x.as_mut(),
        Par::Seq,
    );
    let mut c = x.transpose().to_owned();
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(
        l.as_ref(),
        c.as_mut(),
        Par::Seq,
    );
    let s = c.self_adjoint_eigenvalues(Side::Lower).unwrap();
    s.to_vec()
}

/// Dirichlet 7-point Laplacian on an `nx × ny × nz` grid, scaled `K = D½ L D½`, `M = D`:
/// the pencil has the spectrum of L for any positive diagonal D.
pub fn laplacian_pencil(dims: [usize; 3], d: impl Fn(usize) -> f64) -> (CsrMatrix, CsrMatrix) {
    let [nx, ny, nz] = dims;
    let n = nx * ny * nz;
    let id = |x: usize, y: usize, z: usize| x + nx * (y + ny * z);
    let mut t = vec![];
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let i = id(x, y, z);
                t.push((i, i, 6.0 * d(i)));
                let mut link = |j: usize| t.push((i, j, -(d(i) * d(j)).sqrt()));
                if x > 0 {
                    link(id(x - 1, y, z));
                }
                if x + 1 < nx {
                    link(id(x + 1, y, z));
                }
                if y > 0 {
                    link(id(x, y - 1, z));
                }
                if y + 1 < ny {
                    link(id(x, y + 1, z));
                }
                if z > 0 {
                    link(id(x, y, z - 1));
                }
                if z + 1 < nz {
                    link(id(x, y, z + 1));
                }
            }
        }
    }
    let k = csr(n, &t);
    let m = csr(n, &(0..n).map(|i| (i, i, d(i))).collect::<Vec<_>>());
    (k, m)
}

/// Exact eigenvalues `Σ_d 4 sin²(π i_d / 2(N_d + 1))` of the Dirichlet Laplacian, ascending.
pub fn laplacian_spectrum(dims: [usize; 3]) -> Vec<f64> {
    let f = |i: usize, nd: usize| {
        4.0 * (std::f64::consts::PI * i as f64 / (2.0 * (nd + 1) as f64))
            .sin()
            .powi(2)
    };
    let mut all = vec![];
    for i in 1..=dims[0] {
        for j in 1..=dims[1] {
            for k in 1..=dims[2] {
                all.push(f(i, dims[0]) + f(j, dims[1]) + f(k, dims[2]));
            }
        }
    }
    all.sort_by(f64::total_cmp);
    all
}

/// Kronecker pencil `K = L ⊗ S`, `M = I ⊗ T` (L: Dirichlet Laplacian on a grid, S, T dense
/// SPD `dofs × dofs`): dense blocks like Q-GMLS kernels, spectrum `{λ_L μ_(S,T)}` known.
pub fn kronecker_pencil(dims: [usize; 3], dofs: usize) -> (CsrMatrix, CsrMatrix, Vec<f64>) {
    let (l, _) = laplacian_pencil(dims, |_| 1.0);
    let mut rng = SplitMix64::new(3);
    let spd = |rng: &mut SplitMix64, shift: f64| {
        let a = Mat::from_fn(dofs, dofs, |_, _| rng.symmetric());
        let mut s = a.transpose() * &a * faer::Scale(1.0 / dofs as f64);
        for i in 0..dofs {
            s[(i, i)] += shift;
        }
        s
    };
    let (s, t) = (spd(&mut rng, 0.5), spd(&mut rng, 1.0));
    let nodes = l.nrows;
    let n = nodes * dofs;
    let mut k = CsrMatrix {
        nrows: n,
        ncols: n,
        indptr: vec![0],
        ..Default::default()
    };
    let mut mm = k.clone();
    for i in 0..nodes {
        for a in 0..dofs {
            for p in l.indptr[i]..l.indptr[i + 1] {
                for c in 0..dofs {
                    k.indices.push(l.indices[p] * dofs + c);
                    k.data.push(l.data[p] * s[(a, c)]);
                }
            }
            k.indptr.push(k.indices.len());
            for c in 0..dofs {
                mm.indices.push(i * dofs + c);
                mm.data.push(t[(a, c)]);
            }
            mm.indptr.push(mm.indices.len());
        }
    }
    let st = |x: &Mat<f64>| {
        let mut c = CsrMatrix {
            nrows: dofs,
            ncols: dofs,
            indptr: vec![0],
            ..Default::default()
        };
        for i in 0..dofs {
            for j in 0..dofs {
                c.indices.push(j);
                c.data.push(x[(i, j)]);
            }
            c.indptr.push(c.indices.len());
        }
        c
    };
    let mu = dense_eigenvalues(&st(&s), &st(&t));
    let lam = laplacian_spectrum(dims);
    let mut exact: Vec<f64> = lam
        .iter()
        .flat_map(|a| mu.iter().map(move |b| a * b))
        .collect();
    exact.sort_by(f64::total_cmp);
    (k, mm, exact)
}
