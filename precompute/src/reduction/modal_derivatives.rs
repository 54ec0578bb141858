//! Modal derivatives (Barbič & James 2005) and the mass-PCA basis built from them (as Vega FEM
//! does), an alternative to the plain linear modes for large deformations.
//!
//! # Derivatives
//! For elastic modes φ_i, φ_j (i ≤ j) the modal derivative solves
//! `K Ψ_ij = −(∂K/∂q · φ_i) φ_j`, the second-order response of the static equilibrium to modal
//! amplitudes. The right-hand side is the third derivative of the full-space energy at rest,
//! [`NonlinearModel::tangent_derivative`] (per-IP central difference of the exact 36×36
//! material Hessian, FD-checked against the global tangent and a second step size).
//!
//! Pinned body: K is positive definite; the solve is a Cholesky of K (σ = 0) plus iterative
//! refinement. Free body: K is singular with the rigid modes R (M-orthonormal) as null space.
//! The right-hand side is projected to `(I − M R Rᵀ) rhs`, which is orthogonal to R (the range
//! of K); then `K Ψ = rhs` is solved with the factor of `K − σM`,
//! `σ = −FREE_SHIFT_FRACTION · λ_1` (λ_1 the lowest elastic eigenvalue), by the refinement
//! `Ψ ← Ψ + P (K − σM)⁻¹ (rhs − K Ψ)` with `P = I − R Rᵀ M` (M-orthogonal to the rigid modes).
//! On the elastic subspace this contracts by `|σ|/(λ_1 + |σ|)` per step. The result is the
//! unique solution M-orthogonal to R. Reported residual: `‖K Ψ − rhs‖₂ / ‖rhs‖₂`.
//!
//! # Mass-PCA
//! The candidate set is the linear modes scaled by `ω_1/ω_i` and the derivatives, each
//! normalised to unit M-norm, scaled by `ω_1²/(ω_i ω_j)` (ω = √λ). With `S` the n × p candidate
//! matrix (projected M-orthogonal to the rigid modes), the Gram matrix `G = Sᵀ M S = U Λ Uᵀ` gives
//! the `r` dominant directions `B = S U_r Λ_r^{-½}`, M-orthonormal. A Rayleigh–Ritz rotation
//! within span B (eigenvectors of `Bᵀ K B`) then orders them by their Rayleigh quotients
//! `bᵀ K b`, which are the exported eigenvalues. The rigid modes come first for a free body.

use faer::{Mat, MatRef};
use nalgebra::{DMatrix, SymmetricEigen};
use pienerf_runtime::math::sparse::CsrMatrix;
use rayon::prelude::*;

use crate::linalg::cholesky::ShiftedCholesky;
use crate::linalg::csr::csr_mul_mat;
use crate::mechanics::fullspace::{DERIVATIVE_STRAIN_STEP, NonlinearModel};
use crate::reduction::modal::ModalResult;
use crate::{Error, Result};

pub use pienerf_runtime::io::model_h5::{BASIS_KIND_LINEAR_MODES, BASIS_KIND_MODAL_DERIVATIVES};

/// Free bodies: shift of the factorised `K − σM` as a fraction of the lowest elastic
/// eigenvalue, negated (refinement contracts by about this factor per step).
pub const FREE_SHIFT_FRACTION: f64 = 1e-3;
/// Target relative residual `‖KΨ − rhs‖ / ‖rhs‖` of every derivative.
pub const SOLVE_TOLERANCE: f64 = 1e-10;
/// Refinement steps allowed before the solve counts as failed.
pub const MAX_REFINEMENTS: usize = 20;
/// A refinement that lowers the worst residual by less than this factor has reached the
/// rounding floor: the solve stops there (and fails if above [`STALLED_LIMIT`]).
pub const STALL_IMPROVEMENT: f64 = 0.5;
/// Largest accepted residual when the refinement stalls.
pub const STALLED_LIMIT: f64 = 1e-7;
/// Gram eigenvalues below this fraction of the largest are numerically dependent directions.
pub const RANK_TOLERANCE: f64 = 1e-12;
/// Right-hand sides per block solve (bounds the dense workspace, n × this).
const SOLVE_BLOCK: usize = 64;

/// The modal derivatives of a set of elastic modes.
#[derive(Clone, Debug)]
pub struct ModalDerivatives {
    /// `(i, j)`, i ≤ j, indices into the elastic modes given, one per column of `vectors`.
    pub pairs: Vec<(usize, usize)>,
    /// `n × p` derivatives Ψ_ij in DOF space (`u ≈ Σ φ_i z_i + ½ Σ Ψ_ij z_i z_j`).
    pub vectors: Mat<f64>,
    /// `[p]` relative residuals `‖KΨ − rhs‖₂ / ‖rhs‖₂`.
    pub residuals: Vec<f64>,
    /// Refinement steps used.
    pub refinements: usize,
}

/// A reduced basis from [`derivative_basis`].
#[derive(Clone, Debug)]
pub struct DerivativeBasis {
    /// `n × (rigid + r)`, M-orthonormal; rigid modes first.
    pub vectors: Mat<f64>,
    /// `[rigid + r]` Rayleigh quotients `bᵀKb` (s⁻²), ascending after the rigid zeros.
    pub eigenvalues: Vec<f64>,
    pub rigid_modes: usize,
    /// Linear elastic modes whose derivatives were taken.
    pub linear_modes: usize,
    /// Number of derivatives.
    pub derivatives: usize,
    /// Worst derivative solve residual.
    pub worst_solve_residual: f64,
}

/// Modal derivatives of the elastic modes `phi` (n × m, M-orthonormal, eigenvalues `lambda`,
/// all > 0) at rest. `rigid`: the M-orthonormal rigid modes of a free body (n × q), or `None`
/// for a pinned body. `progress(done, total)` counts right-hand sides.
pub fn modal_derivatives(
    nl: &NonlinearModel<'_>,
    k: &CsrMatrix,
    m: &CsrMatrix,
    phi: MatRef<'_, f64>,
    lambda: &[f64],
    rigid: Option<MatRef<'_, f64>>,
    progress: Option<&dyn Fn(usize, usize)>,
) -> Result<ModalDerivatives> {
    let n = nl.dofs();
    validate(n, k, m, phi, lambda, rigid)?;
    let count = phi.ncols();
    let pairs: Vec<(usize, usize)> = (0..count)
        .flat_map(|i| (i..count).map(move |j| (i, j)))
        .collect();
    let columns: Vec<Vec<f64>> = (0..count)
        .map(|i| (0..n).map(|r| phi[(r, i)]).collect())
        .collect();
    let zero = vec![0.0; n];
    let mut rhs = Mat::<f64>::zeros(n, pairs.len());
    for (p, &(i, j)) in pairs.iter().enumerate() {
        let t = nl.tangent_derivative(&zero, &columns[i], &columns[j], DERIVATIVE_STRAIN_STEP);
        for (r, v) in t.into_iter().enumerate() {
            rhs[(r, p)] = -v;
        }
        if let Some(cb) = progress {
            cb(p + 1, pairs.len());
        }
    }
    let rigid = rigid.map(|r| (r.to_owned(), csr_mul_mat(m, r)));
    if let Some((r, mr)) = &rigid {
        // rhs ← (I − M R Rᵀ) rhs: orthogonal to the null space of K.
        let c = r.transpose() * &rhs;
        rhs -= mr * &c;
    }
    let sigma = if rigid.is_some() {
        -FREE_SHIFT_FRACTION * lambda.iter().cloned().fold(f64::INFINITY, f64::min)
    } else {
        0.0
    };
    let mut factor = ShiftedCholesky::analyse(k, m)?;
    factor.factorize(sigma)?;
    let mut vectors = Mat::<f64>::zeros(n, pairs.len());
    let mut residuals = vec![0.0; pairs.len()];
    let mut refinements = 0;
    for start in (0..pairs.len()).step_by(SOLVE_BLOCK) {
        let end = (start + SOLVE_BLOCK).min(pairs.len());
        let b = rhs.subcols(start, end - start).to_owned();
        let (x, res, steps) = refine(k, &factor, &b, rigid.as_ref())?;
        vectors.subcols_mut(start, end - start).copy_from(&x);
        residuals[start..end].copy_from_slice(&res);
        refinements = refinements.max(steps);
    }
    Ok(ModalDerivatives {
        pairs,
        vectors,
        residuals,
        refinements,
    })
}

/// Iterative refinement of `K X = B` with the factor of `K − σM`, projected M-orthogonal to the
/// rigid modes when given (module docs). Returns X, the relative residuals and the steps.
fn refine(
    k: &CsrMatrix,
    factor: &ShiftedCholesky<'_>,
    b: &Mat<f64>,
    rigid: Option<&(Mat<f64>, Mat<f64>)>,
) -> Result<(Mat<f64>, Vec<f64>, usize)> {
    let (n, p) = (b.nrows(), b.ncols());
    let b_norm: Vec<f64> = (0..p).map(|j| b.col(j).norm_l2()).collect();
    let mut x = Mat::<f64>::zeros(n, p);
    let mut residual = b.clone();
    let mut worst_before = f64::INFINITY;
    for step in 0..=MAX_REFINEMENTS {
        let rel: Vec<f64> = (0..p)
            .map(|j| {
                if b_norm[j] == 0.0 {
                    0.0
                } else {
                    residual.col(j).norm_l2() / b_norm[j]
                }
            })
            .collect();
        let worst = rel.iter().cloned().fold(0.0, f64::max);
        if worst <= SOLVE_TOLERANCE {
            return Ok((x, rel, step));
        }
        if worst > STALL_IMPROVEMENT * worst_before || step == MAX_REFINEMENTS {
            if worst <= STALLED_LIMIT {
                return Ok((x, rel, step));
            }
            return Err(Error::Numerical(format!(
                "modal derivatives: solve stalled at relative residual {worst:.2e} after {step} \
                 refinements"
            )));
        }
        worst_before = worst;
        let mut d = residual.clone();
        factor.solve_in_place(d.as_mut());
        if let Some((r, mr)) = rigid {
            let c = mr.transpose() * &d;
            d -= r * &c;
        }
        x += &d;
        residual = b - csr_mul_mat(k, x.as_ref());
    }
    unreachable!("the loop returns at step MAX_REFINEMENTS")
}

fn validate(
    n: usize,
    k: &CsrMatrix,
    m: &CsrMatrix,
    phi: MatRef<'_, f64>,
    lambda: &[f64],
    rigid: Option<MatRef<'_, f64>>,
) -> Result<()> {
    if k.nrows != n || m.nrows != n || phi.nrows() != n || rigid.is_some_and(|r| r.nrows() != n) {
        return Err(Error::Invalid(format!(
            "modal derivatives: K, M, modes and rigid modes must all have {n} rows"
        )));
    }
    if phi.ncols() == 0 || lambda.len() != phi.ncols() {
        return Err(Error::Invalid(format!(
            "modal derivatives: {} modes with {} eigenvalues (need at least one, equal counts)",
            phi.ncols(),
            lambda.len()
        )));
    }
    if let Some(l) = lambda.iter().find(|l| !(l.is_finite() && **l > 0.0)) {
        return Err(Error::Invalid(format!(
            "modal derivatives: elastic eigenvalue {l} must be positive (rigid modes excluded)"
        )));
    }
    Ok(())
}

/// Mass-PCA (module docs): the `r` dominant M-orthonormal directions of the scaled linear modes
/// `phi` (n × m, eigenvalues `lambda`), their derivatives and the static `snapshots` (n × s,
/// possibly no columns; each weighted as the first mode), M-orthogonal to `rigid` (n × q,
/// M-orthonormal) when given, Ritz-rotated; returns (n × r vectors, their Rayleigh quotients
/// ascending). The last snapshot (the full load's static solution) is kept exactly: it is one
/// of the r directions and the PCA picks the other r − 1 M-orthogonal to it. Fails when r
/// exceeds the numerical rank of the set.
#[allow(clippy::too_many_arguments)]
pub fn mass_pca(
    k: &CsrMatrix,
    m: &CsrMatrix,
    phi: MatRef<'_, f64>,
    lambda: &[f64],
    derivatives: &ModalDerivatives,
    snapshots: MatRef<'_, f64>,
    rigid: Option<MatRef<'_, f64>>,
    r: usize,
) -> Result<(Mat<f64>, Vec<f64>)> {
    let n = phi.nrows();
    let count = phi.ncols();
    let with_derivatives = count + derivatives.pairs.len();
    let total = with_derivatives + snapshots.ncols();
    if r == 0 || r > total {
        return Err(Error::Invalid(format!(
            "modal derivatives: basis size {r} must be in 1..={total} (modes + derivatives + \
             snapshots)"
        )));
    }
    let omega: Vec<f64> = lambda.iter().map(|l| l.sqrt()).collect();
    let mut s = Mat::<f64>::zeros(n, total);
    s.subcols_mut(0, count).copy_from(phi);
    s.subcols_mut(count, derivatives.pairs.len())
        .copy_from(&derivatives.vectors);
    s.subcols_mut(with_derivatives, snapshots.ncols())
        .copy_from(snapshots);
    let ms = csr_mul_mat(m, s.as_ref());
    let weights: Vec<f64> = (0..total)
        .into_par_iter()
        .map(|c| {
            let m_norm = s.col(c).transpose() * ms.col(c);
            let w = if c < count {
                omega[0] / omega[c]
            } else if c < with_derivatives {
                let (i, j) = derivatives.pairs[c - count];
                omega[0] * omega[0] / (omega[i] * omega[j])
            } else {
                1.0
            };
            if m_norm > 0.0 { w / m_norm.sqrt() } else { 0.0 }
        })
        .collect();
    for (c, w) in weights.iter().enumerate() {
        s.col_mut(c).iter_mut().for_each(|v| *v *= w);
    }
    let kept = kept_snapshot(m, snapshots, rigid);
    let fixed = match (&kept, rigid) {
        (Some(u), Some(rigid)) => {
            let mut f = Mat::<f64>::zeros(n, rigid.ncols() + 1);
            f.subcols_mut(0, rigid.ncols()).copy_from(rigid);
            f.col_mut(rigid.ncols()).copy_from(u.col(0));
            Some(f)
        }
        (Some(u), None) => Some(u.clone()),
        (None, rigid) => rigid.map(|r| r.to_owned()),
    };
    let fixed = fixed.as_ref().map(|f| f.as_ref());
    let free = r - usize::from(kept.is_some());
    let mut basis = Mat::<f64>::zeros(n, 0);
    if free > 0 {
        basis = dominant_directions(m, &project_out(m, s, fixed), free)?;
        basis = project_out(m, basis, fixed);
        // Second pass: M-orthonormal to rounding after the projection.
        basis = dominant_directions(m, &basis, free)?;
    }
    if let Some(u) = kept {
        let mut with = Mat::<f64>::zeros(n, r);
        with.col_mut(0).copy_from(u.col(0));
        with.subcols_mut(1, free).copy_from(&basis);
        basis = with;
    }
    ritz_rotate(k, basis)
}

/// The direction the basis keeps exactly: the last snapshot (the full load's solution),
/// M-orthogonal to `rigid` and of unit M-norm, n × 1; `None` without snapshots or when it is
/// zero after the projection.
fn kept_snapshot(
    m: &CsrMatrix,
    snapshots: MatRef<'_, f64>,
    rigid: Option<MatRef<'_, f64>>,
) -> Option<Mat<f64>> {
    let last = snapshots.ncols().checked_sub(1)?;
    let u = project_out(m, snapshots.subcols(last, 1).to_owned(), rigid);
    let m_norm = (u.transpose() * csr_mul_mat(m, u.as_ref()))[(0, 0)];
    (m_norm > 0.0).then(|| u * faer::Scale(1.0 / m_norm.sqrt()))
}

/// `‖u − B Bᵀ M u‖_M / ‖u‖_M`: how far `u` (n × 1) is from the span of the M-orthonormal
/// `basis` (n × r); 0 for u = 0.
pub fn m_projection_error(m: &CsrMatrix, basis: MatRef<'_, f64>, u: MatRef<'_, f64>) -> f64 {
    let m_norm = |v: MatRef<'_, f64>| (v.transpose() * csr_mul_mat(m, v))[(0, 0)].max(0.0).sqrt();
    let total = m_norm(u);
    if total == 0.0 {
        return 0.0;
    }
    let residual = u - basis * (basis.transpose() * csr_mul_mat(m, u));
    m_norm(residual.as_ref()) / total
}

/// `S ← S − R Rᵀ M S` (no-op without rigid modes).
fn project_out(m: &CsrMatrix, s: Mat<f64>, rigid: Option<MatRef<'_, f64>>) -> Mat<f64> {
    let Some(r) = rigid else { return s };
    let ms = csr_mul_mat(m, s.as_ref());
    let c = r.transpose() * &ms;
    s - r * &c
}

/// `S U_r Λ_r^{-½}` for the r largest eigenpairs of `SᵀMS`.
fn dominant_directions(m: &CsrMatrix, s: &Mat<f64>, r: usize) -> Result<Mat<f64>> {
    let ms = csr_mul_mat(m, s.as_ref());
    let g = s.transpose() * &ms;
    let p = g.ncols();
    let gram = DMatrix::from_fn(p, p, |i, j| 0.5 * (g[(i, j)] + g[(j, i)]));
    let eig = SymmetricEigen::new(gram);
    let mut order: Vec<usize> = (0..p).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let largest = eig.eigenvalues[order[0]].max(0.0);
    let rank = order
        .iter()
        .filter(|&&i| eig.eigenvalues[i] > RANK_TOLERANCE * largest)
        .count();
    if r > rank {
        return Err(Error::Invalid(format!(
            "modal derivatives: basis size {r} exceeds the {rank} independent directions of the \
             modes and their derivatives"
        )));
    }
    let mut coef = Mat::<f64>::zeros(p, r);
    for (c, &i) in order.iter().take(r).enumerate() {
        let scale = 1.0 / eig.eigenvalues[i].sqrt();
        for row in 0..p {
            coef[(row, c)] = eig.eigenvectors[(row, i)] * scale;
        }
    }
    Ok(s * &coef)
}

/// Rotates the M-orthonormal `b` to the eigenvectors of `bᵀKb`; returns them and the
/// eigenvalues, ascending.
fn ritz_rotate(k: &CsrMatrix, b: Mat<f64>) -> Result<(Mat<f64>, Vec<f64>)> {
    let kb = csr_mul_mat(k, b.as_ref());
    let kr = b.transpose() * &kb;
    let r = kr.ncols();
    let eig = SymmetricEigen::new(DMatrix::from_fn(r, r, |i, j| {
        0.5 * (kr[(i, j)] + kr[(j, i)])
    }));
    let mut order: Vec<usize> = (0..r).collect();
    order.sort_by(|&a, &c| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[c]));
    let u = Mat::<f64>::from_fn(r, r, |i, j| eig.eigenvectors[(i, order[j])]);
    let values: Vec<f64> = order.iter().map(|&i| eig.eigenvalues[i]).collect();
    if values.iter().any(|v| !v.is_finite()) {
        return Err(Error::Numerical(
            "modal derivatives: non-finite reduced stiffness".into(),
        ));
    }
    Ok((b * &u, values))
}

/// The derivative basis of a linear modal result: derivatives of its first `linear` elastic
/// modes, mass-PCA with the static `snapshots` (n × s, possibly none) to `r` elastic vectors,
/// the rigid modes of `modal` first.
#[allow(clippy::too_many_arguments)]
pub fn derivative_basis(
    nl: &NonlinearModel<'_>,
    k: &CsrMatrix,
    m: &CsrMatrix,
    modal: &ModalResult,
    linear: usize,
    r: usize,
    snapshots: MatRef<'_, f64>,
    progress: Option<&dyn Fn(usize, usize)>,
) -> Result<DerivativeBasis> {
    let q = modal.rigid_modes;
    let elastic = modal.eigenvalues.len() - q;
    if linear == 0 || linear > elastic {
        return Err(Error::Invalid(format!(
            "modal derivatives: {linear} linear modes requested, {elastic} elastic modes computed"
        )));
    }
    let phi = modal.vectors.subcols(q, linear);
    let lambda = &modal.eigenvalues[q..q + linear];
    let rigid = (q > 0).then(|| modal.vectors.subcols(0, q));
    let derivatives = modal_derivatives(nl, k, m, phi, lambda, rigid, progress)?;
    let (elastic_basis, values) = mass_pca(k, m, phi, lambda, &derivatives, snapshots, rigid, r)?;
    let n = k.nrows;
    let mut vectors = Mat::<f64>::zeros(n, q + r);
    if let Some(rigid) = rigid {
        vectors.subcols_mut(0, q).copy_from(rigid);
    }
    vectors.subcols_mut(q, r).copy_from(&elastic_basis);
    let mut eigenvalues = vec![0.0; q];
    eigenvalues.extend(values);
    Ok(DerivativeBasis {
        vectors,
        eigenvalues,
        rigid_modes: q,
        linear_modes: linear,
        derivatives: derivatives.pairs.len(),
        worst_solve_residual: derivatives.residuals.iter().cloned().fold(0.0, f64::max),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mechanics::assembly::{self, Operator};
    use crate::mechanics::fullspace::tests::bar;
    use crate::reduction::modal::{self, ModalOptions, m_orthonormality_error};
    use pienerf_runtime::math::fd::{approximate_jacobian, relative_error};
    use pienerf_runtime::sim::material::MaterialModel;

    /// No snapshots: an n × 0 matrix for `k`'s n DOFs.
    fn none(k: &CsrMatrix) -> Mat<f64> {
        Mat::zeros(k.nrows, 0)
    }

    /// Linear modes of the bar: `elastic` elastic ones (plus 6 rigid when free).
    fn setup(
        pin_below: f64,
        elastic: usize,
    ) -> (
        crate::sampling::IntegrationPoints,
        crate::meshless::kernels::Kernels,
        crate::meshless::qgmls::ShapeFunctions,
        CsrMatrix,
        CsrMatrix,
        ModalResult,
    ) {
        let (ips, kernels, sf) = bar(pin_below, 32);
        let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
        let m = assembly::assemble(Operator::Mass, &ips, &kernels, &sf);
        let free = pin_below <= 0.0;
        let rigid = free.then(|| {
            let (_, com, _) = crate::export::rigid_properties(&ips);
            let flat = assembly::rigid_modes(&kernels, 10, com);
            Mat::<f64>::from_fn(k.nrows, 6, |i, j| flat[j * k.nrows + i])
        });
        let opts = ModalOptions {
            modes: elastic + if free { 6 } else { 0 },
            ..ModalOptions::default()
        };
        let modal = modal::solve(&k, &m, rigid.as_ref().map(|r| r.as_ref()), &opts, None).unwrap();
        (ips, kernels, sf, k, m, modal)
    }

    #[test]
    fn derivatives_solve_the_defining_equation() {
        for pin in [0.02, 0.0] {
            let (ips, kernels, sf, k, m, modal) = setup(pin, 4);
            let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
            let q = modal.rigid_modes;
            let phi = modal.vectors.subcols(q, 4);
            let lambda = &modal.eigenvalues[q..];
            let rigid = (q > 0).then(|| modal.vectors.subcols(0, q));
            let d = modal_derivatives(&nl, &k, &m, phi, lambda, rigid, None).unwrap();
            assert_eq!(d.pairs.len(), 10);
            let worst = d.residuals.iter().cloned().fold(0.0, f64::max);
            eprintln!(
                "pin {pin}: worst solve residual {worst:.2e}, {} refinements",
                d.refinements
            );
            assert!(worst <= SOLVE_TOLERANCE);
            // Independent check of one pair against a finite difference of the global tangent:
            // K Ψ_ij = −P (dK/dε φ_j) along φ_i.
            let n = k.nrows;
            let (i, j) = (0, 1);
            let p = d.pairs.iter().position(|&pr| pr == (i, j)).unwrap();
            let col = |c: usize| (0..n).map(|r| phi[(r, c)]).collect::<Vec<f64>>();
            let (pi, pj) = (col(i), col(j));
            // φ is M-normalised (≈ 1/√kg): scale the FD parameter to a strain-sized motion.
            let scale = 1e-3 / pi.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
            let fd = approximate_jacobian(
                |s| {
                    let x: Vec<f64> = pi.iter().map(|v| s[0] * scale * v).collect();
                    nl.tangent(&x)
                        .mul_vec(&pj)
                        .iter()
                        .map(|v| -v / scale)
                        .collect()
                },
                &[0.0],
                1e-3,
            );
            let mut want = Mat::<f64>::from_fn(n, 1, |r, _| fd[r]);
            if let Some(r) = rigid {
                let mr = csr_mul_mat(&m, r);
                let c = r.transpose() * &want;
                want -= &mr * &c;
            }
            let psi = d.vectors.subcols(p, 1);
            let kpsi = csr_mul_mat(&k, psi);
            let got: Vec<f64> = (0..n).map(|r| kpsi[(r, 0)]).collect();
            let want: Vec<f64> = (0..n).map(|r| want[(r, 0)]).collect();
            let err = relative_error(&got, &want, 1e-30);
            eprintln!("pin {pin}: K Ψ_01 vs FD of the tangent {err:.2e}");
            assert!(err < 1e-5, "K Ψ vs FD {err:e}");
            if let Some(r) = rigid {
                let mpsi = csr_mul_mat(&m, d.vectors.as_ref());
                let c = r.transpose() * &mpsi;
                let max = (0..c.nrows())
                    .flat_map(|a| (0..c.ncols()).map(move |b| (a, b)))
                    .map(|(a, b)| c[(a, b)].abs())
                    .fold(0.0, f64::max);
                assert!(max < 1e-10 * d.vectors.norm_l2(), "rigid component {max:e}");
            }
        }
    }

    #[test]
    fn pca_basis_is_m_orthonormal_and_spans_the_linear_modes() {
        for pin in [0.02, 0.0] {
            let (ips, kernels, sf, k, m, modal) = setup(pin, 4);
            let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
            let q = modal.rigid_modes;
            let full =
                derivative_basis(&nl, &k, &m, &modal, 4, 14, none(&k).as_ref(), None).unwrap();
            let err = m_orthonormality_error(&m, full.vectors.as_ref());
            let rayleigh: Vec<f64> = (q..q + 14)
                .map(|c| {
                    let b = full.vectors.subcols(c, 1);
                    (b.transpose() * csr_mul_mat(&k, b))[(0, 0)]
                })
                .collect();
            let r_err = relative_error(&rayleigh, &full.eigenvalues[q..], 1e-30);
            // Projection of the linear modes onto the span (M inner product).
            let phi = modal.vectors.subcols(q, 4);
            let mb = csr_mul_mat(&m, full.vectors.as_ref());
            let proj = &full.vectors * (mb.transpose() * phi);
            let span_err = (&proj - phi).norm_l2() / phi.norm_l2();
            eprintln!(
                "pin {pin}: M-orthonormality {err:.2e}, Rayleigh {r_err:.2e}, span error of \
                 linear modes {span_err:.2e}, eigenvalues {:?}",
                &full.eigenvalues[q..q + 4]
            );
            assert!(err <= 1e-10, "M-orthonormality {err:e}");
            assert!(r_err <= 1e-8);
            assert!(span_err <= 1e-8, "span error {span_err:e}");
            assert!(full.eigenvalues[q..].windows(2).all(|w| w[0] <= w[1]));
            // The lowest Ritz value cannot be below the lowest eigenvalue.
            assert!(full.eigenvalues[q] >= modal.eigenvalues[q] * (1.0 - 1e-8));
            // A truncated basis is M-orthonormal too.
            let small =
                derivative_basis(&nl, &k, &m, &modal, 4, 6, none(&k).as_ref(), None).unwrap();
            assert_eq!(small.vectors.ncols(), q + 6);
            assert!(m_orthonormality_error(&m, small.vectors.as_ref()) <= 1e-10);
            assert!(matches!(
                derivative_basis(&nl, &k, &m, &modal, 4, 15, none(&k).as_ref(), None),
                Err(Error::Invalid(_))
            ));
        }
    }

    /// A cantilever sagging a fifth of its length under a strong gravity: the nonlinear static
    /// solution is far from the span of 4 modes and their derivatives, and held by the basis
    /// once the load path's snapshots join the PCA candidates.
    #[test]
    fn gravity_snapshots_put_the_large_sag_in_the_basis() {
        use crate::mechanics::fullspace::StaticOptions;
        let (ips, kernels, sf, k, m, modal) = setup(0.02, 4);
        let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
        let opts = StaticOptions {
            load_steps: 8,
            ..StaticOptions::default()
        };
        let sol = nl
            .solve_static(&nl.gravity_load([0.0, -7e5, 0.0]), &opts)
            .unwrap();
        assert_eq!(sol.path.len(), sol.solved_increments());
        assert_eq!(sol.path.last().map(|p| p.0), Some(1.0));
        let n = k.nrows;
        let snaps = Mat::<f64>::from_fn(n, sol.path.len(), |i, j| sol.path[j].1[i]);
        let u = Mat::<f64>::from_fn(n, 1, |i, _| sol.q[i]);
        let plain = derivative_basis(&nl, &k, &m, &modal, 4, 6, none(&k).as_ref(), None).unwrap();
        let rich = derivative_basis(&nl, &k, &m, &modal, 4, 6, snaps.as_ref(), None).unwrap();
        let without = m_projection_error(&m, plain.vectors.as_ref(), u.as_ref());
        let with = m_projection_error(&m, rich.vectors.as_ref(), u.as_ref());
        let sag = sol.q.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        eprintln!(
            "sag coefficient {sag:.3e} m: basis error without {without:.2e}, with {with:.2e}"
        );
        assert!(m_orthonormality_error(&m, rich.vectors.as_ref()) <= 1e-10);
        assert!(with <= 1e-8, "with snapshots {with:e}");
        assert!(with <= 0.1 * without, "without {without:e}, with {with:e}");
    }
}
