//! Linear statics in kernel-DOF space: external loads at IPs and the solve `K u = f`.
//!
//! Used by tests and benchmarks (the cantilever against beam theory, the reduced-vs-full sag
//! comparison) and as the linear predictor of the nonlinear reference.

use faer::Mat;
use pienerf_runtime::math::sparse::CsrMatrix;

use crate::error::Result;
use crate::linalg::cholesky::{ShiftedCholesky, SparseCholesky};
use crate::meshless::qgmls::ShapeFunctions;

/// The generalised force of point forces applied at IPs: `f = Σ_k J_kᵀ F_k`, i.e. slot a of
/// kernel i receives `N_i^a(X_k) F_k`. `loads` are (IP index, force in N); `dofs` the length.
pub fn ip_load_vector(sf: &ShapeFunctions, dofs: usize, loads: &[(usize, [f64; 3])]) -> Vec<f64> {
    let s = sf.basis.slots();
    let mut f = vec![0.0; dofs];
    for &(k, force) in loads {
        for e in sf.entries(k) {
            let kernel = sf.kernel_index[e] as usize;
            for a in 0..s {
                let n = sf.value[e * s + a];
                let dof = (kernel * s + a) * 3;
                for c in 0..3 {
                    f[dof + c] += n * force[c];
                }
            }
        }
    }
    f
}

/// Solves `K u = f` for symmetric positive definite K (pinned bodies) by sparse Cholesky.
pub fn solve(k: &CsrMatrix, f: &[f64]) -> Result<Vec<f64>> {
    let mut factor = SparseCholesky::analyse(k)?;
    factor.factorize(&k.data)?;
    Ok(factor.solve(f))
}

/// Solves `(K − σM) u = f` by sparse Cholesky (K − σM must be positive definite). With σ < 0
/// small this solves a free body under a self-equilibrated load: the rigid part of u is zero.
pub fn solve_shifted(k: &CsrMatrix, m: &CsrMatrix, sigma: f64, f: &[f64]) -> Result<Vec<f64>> {
    let mut factor = ShiftedCholesky::analyse(k, m)?;
    factor.factorize(sigma)?;
    let mut x = Mat::<f64>::from_fn(f.len(), 1, |i, _| f[i]);
    factor.solve_in_place(x.as_mut());
    Ok((0..f.len()).map(|i| x[(i, 0)]).collect())
}
