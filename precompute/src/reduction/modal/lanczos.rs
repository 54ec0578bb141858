//! The thick-restart block Lanczos (block Krylov–Schur) iteration on `T = (K − σM)⁻¹ M`, with
//! the one-time reshift and the polishing of stalled modes (module docs of [`super`]).

use std::time::Instant;

use faer::{Mat, MatRef, Side};
use pienerf_runtime::math::sparse::CsrMatrix;

use super::deflation::{Deflation, Orthogonalizer, max_norm2, svqb};
use super::pencil::factorize_pencil;
use super::{
    DROP_TOLERANCE, EXPANSION_FACTOR, INNER_TOLERANCE_FLOOR, INNER_TOLERANCE_INITIAL,
    INNER_TOLERANCE_REDUCTION, MIN_EXPANSION_BLOCKS, ModalOptions, POLISH_STEPS, SHIFT_FRACTION,
    SHIFT_MAX_FRACTION, STALL_IMPROVEMENT, STALLED_RESIDUAL_LIMIT, residual_of,
};
use crate::linalg::cholesky::ShiftedCholesky;
use crate::linalg::csr::csr_mul_mat;
use crate::{Error, Result};
use pienerf_runtime::math::rng::SplitMix64;

/// Basis sizes of the block Krylov–Schur iteration.
#[derive(Clone, Copy, Debug)]
pub(super) struct LanczosSizes {
    /// Wanted elastic eigenpairs.
    nev: usize,
    /// Block size.
    b: usize,
    /// Ritz vectors kept at a restart.
    keep: usize,
    /// Basis size at which Rayleigh–Ritz and a restart happen.
    max_basis: usize,
}

impl LanczosSizes {
    /// Sizes for `nev` wanted pairs, block `b`, in a space of `free` dimensions.
    pub(super) fn new(free: usize, nev: usize, b: usize) -> Result<Self> {
        // Multiples of b, so that block expansion from b or from keep + b lands on max_basis.
        let mut keep = b * (nev.div_ceil(b) + 1);
        let mut max_basis = keep + b * MIN_EXPANSION_BLOCKS.max(EXPANSION_FACTOR * nev.div_ceil(b));
        if max_basis + b > free {
            max_basis = (free.saturating_sub(b) / b) * b;
            keep = keep.min(max_basis.saturating_sub(b));
        }
        if keep < nev || max_basis < keep + b {
            return Err(Error::Invalid(format!(
                "modal: {free} non-rigid DOFs are too few for {nev} elastic modes with block size \
                 {b} (need at least {})",
                nev + 3 * b
            )));
        }
        Ok(Self {
            nev,
            b,
            keep,
            max_basis,
        })
    }
}

/// Converged (or final) elastic eigenpairs, ascending.
pub(super) struct ElasticModes {
    pub(super) eigenvalues: Vec<f64>,
    pub(super) vectors: Mat<f64>,
    pub(super) residuals: Vec<f64>,
    pub(super) iterations: usize,
    pub(super) restarts: usize,
    pub(super) seconds_factor: f64,
}

impl ElasticModes {
    pub(super) fn empty(n: usize) -> Self {
        Self {
            eigenvalues: vec![],
            vectors: Mat::zeros(n, 0),
            residuals: vec![],
            iterations: 0,
            restarts: 0,
            seconds_factor: 0.0,
        }
    }
}

/// State of the block Krylov–Schur iteration: `T V = V H + V_next E` with `V` = the first
/// `filled − b` columns of `v`, `V_next` the last block, `H` the leading part of `h`.
pub(super) struct Lanczos<'a> {
    k: &'a CsrMatrix,
    ortho: Orthogonalizer<'a>,
    sizes: LanczosSizes,
    k_norm: f64,
    tolerance: f64,
    max_iterations: usize,
    /// n × (max_basis + b): basis columns.
    v: Mat<f64>,
    /// `M v`.
    mv: Mat<f64>,
    /// (max_basis + b) × (max_basis + b): projected operator (block Arnoldi coefficients).
    h: Mat<f64>,
    filled: usize,
    iterations: usize,
    restarts: usize,
}

/// Result of one Rayleigh–Ritz step: θ descending, Ritz coordinates, residual estimates.
struct RitzStep {
    theta: Vec<f64>,
    y: Mat<f64>,
    estimates: Vec<f64>,
}

impl<'a> Lanczos<'a> {
    pub(super) fn new(
        k: &'a CsrMatrix,
        m: &'a CsrMatrix,
        deflation: &'a Deflation,
        sizes: LanczosSizes,
        k_norm: f64,
        opts: &ModalOptions,
    ) -> Self {
        let n = k.nrows;
        let cols = sizes.max_basis + sizes.b;
        Self {
            k,
            ortho: Orthogonalizer {
                m,
                deflation,
                rng: SplitMix64::new(opts.seed),
            },
            sizes,
            k_norm,
            tolerance: opts.tolerance,
            max_iterations: opts.max_iterations,
            v: Mat::zeros(n, cols),
            mv: Mat::zeros(n, cols),
            h: Mat::zeros(cols, cols),
            filled: 0,
            iterations: 0,
            restarts: 0,
        }
    }

    /// Sets the basis to the single block `w` (n × b, any), M-orthonormalised.
    fn start(&mut self, mut w: Mat<f64>) -> Result<()> {
        let b = self.sizes.b;
        let (_, _, mw) =
            self.ortho
                .orthonormalize(self.v.subcols(0, 0), self.mv.subcols(0, 0), &mut w)?;
        self.v.as_mut().subcols_mut(0, b).copy_from(&w);
        self.mv.as_mut().subcols_mut(0, b).copy_from(&mw);
        self.h.fill(0.0);
        self.filled = b;
        Ok(())
    }

    /// Expands the basis by blocks `T v_last` until it holds `max_basis + b` columns.
    fn expand(&mut self, factor: &ShiftedCholesky<'_>) -> Result<()> {
        let b = self.sizes.b;
        while self.filled < self.sizes.max_basis + b {
            let j0 = self.filled - b;
            let mut w = self.mv.subcols(j0, b).to_owned();
            factor.solve_in_place(w.as_mut());
            let (c, bm, mw) = self.ortho.orthonormalize(
                self.v.subcols(0, self.filled),
                self.mv.subcols(0, self.filled),
                &mut w,
            )?;
            let f = self.filled;
            self.h.as_mut().submatrix_mut(0, j0, f, b).copy_from(&c);
            self.h.as_mut().submatrix_mut(f, j0, b, b).copy_from(&bm);
            self.v.as_mut().subcols_mut(f, b).copy_from(&w);
            self.mv.as_mut().subcols_mut(f, b).copy_from(&mw);
            self.filled += b;
            self.iterations += 1;
        }
        Ok(())
    }

    /// Rayleigh–Ritz on the current basis (without the last block).
    fn rayleigh_ritz(&self) -> Result<RitzStep> {
        let (b, size) = (self.sizes.b, self.filled - self.sizes.b);
        let hh = self.h.submatrix(0, 0, size, size);
        let hs = Mat::from_fn(size, size, |i, j| 0.5 * (hh[(i, j)] + hh[(j, i)]));
        let eig = hs
            .self_adjoint_eigen(Side::Lower)
            .map_err(|e| Error::Numerical(format!("modal: Rayleigh–Ritz eigen: {e:?}")))?;
        let s = eig.S().column_vector();
        let order: Vec<usize> = (0..size).rev().collect();
        let theta: Vec<f64> = order.iter().map(|&i| s[i]).collect();
        let y = Mat::from_fn(size, size, |i, c| eig.U()[(i, order[c])]);
        let coupling = self.h.submatrix(size, 0, b, size) * &y;
        let estimates = (0..size).map(|c| coupling.col(c).norm_l2()).collect();
        Ok(RitzStep {
            theta,
            y,
            estimates,
        })
    }

    /// Thick restart: keeps the `keep` leading Ritz vectors and the residual block.
    fn restart(&mut self, ritz: &RitzStep) {
        let (b, size, keep) = (self.sizes.b, self.filled - self.sizes.b, self.sizes.keep);
        let yk = ritz.y.subcols(0, keep);
        let v_new = self.v.subcols(0, size) * yk;
        let mv_new = self.mv.subcols(0, size) * yk;
        let coupling = self.h.submatrix(size, 0, b, size) * yk;
        let last = self.v.subcols(size, b).to_owned();
        let mlast = self.mv.subcols(size, b).to_owned();
        self.v.as_mut().subcols_mut(0, keep).copy_from(&v_new);
        self.mv.as_mut().subcols_mut(0, keep).copy_from(&mv_new);
        self.v.as_mut().subcols_mut(keep, b).copy_from(&last);
        self.mv.as_mut().subcols_mut(keep, b).copy_from(&mlast);
        self.h.fill(0.0);
        for (i, &t) in ritz.theta.iter().take(keep).enumerate() {
            self.h[(i, i)] = t;
        }
        self.h
            .as_mut()
            .submatrix_mut(keep, 0, b, keep)
            .copy_from(&coupling);
        self.filled = keep + b;
        self.restarts += 1;
    }

    /// The Ritz vectors `V Y` of the leading `count` pairs (n × count) and `M V Y`.
    fn ritz_vectors(&self, ritz: &RitzStep, count: usize) -> (Mat<f64>, Mat<f64>) {
        let size = self.filled - self.sizes.b;
        let yk = ritz.y.subcols(0, count);
        (self.v.subcols(0, size) * yk, self.mv.subcols(0, size) * yk)
    }

    /// Rayleigh quotients and true residuals of the Ritz vectors `phi` (with `mphi = M phi`).
    fn true_residuals(&self, phi: MatRef<'_, f64>, mphi: MatRef<'_, f64>) -> (Vec<f64>, Vec<f64>) {
        let kphi = csr_mul_mat(self.k, phi);
        (0..phi.ncols())
            .map(|j| {
                let lambda =
                    (phi.col(j).transpose() * kphi.col(j)) / (phi.col(j).transpose() * mphi.col(j));
                let res = residual_of(kphi.col(j), mphi.col(j), phi.col(j), lambda, self.k_norm);
                (lambda, res)
            })
            .unzip()
    }

    /// Runs to convergence; may refactorise once at a better shift when `reshift_allowed`.
    pub(super) fn iterate(
        &mut self,
        factor: &mut ShiftedCholesky<'_>,
        reshift_allowed: bool,
        progress: Option<&dyn Fn(usize, usize)>,
    ) -> Result<ElasticModes> {
        let (n, b, nev) = (self.v.nrows(), self.sizes.b, self.sizes.nev);
        let q = self.ortho.deflation.count();
        let init = Mat::from_fn(n, b, |_, _| self.ortho.rng.symmetric());
        self.start(init)?;
        let mut inner = INNER_TOLERANCE_INITIAL * self.tolerance;
        let mut reshift_pending = reshift_allowed;
        let mut seconds_factor = 0.0;
        let mut worst = f64::INFINITY;
        let mut previous_worst = f64::INFINITY;
        let mut converged = 0;
        while self.iterations < self.max_iterations {
            self.expand(factor)?;
            let ritz = self.rayleigh_ritz()?;
            if reshift_pending {
                reshift_pending = false;
                let lambda_r = factor.shift() + 1.0 / ritz.theta[nev - 1];
                if lambda_r > 0.0 && -factor.shift() > SHIFT_MAX_FRACTION * lambda_r {
                    let (phi, _) = self.ritz_vectors(&ritz, b);
                    let t = Instant::now();
                    factorize_pencil(factor, -SHIFT_FRACTION * lambda_r)?;
                    seconds_factor += t.elapsed().as_secs_f64();
                    self.start(phi)?;
                    continue;
                }
            }
            converged = (0..nev)
                .filter(|&i| ritz.theta[i] > 0.0 && ritz.estimates[i] <= inner * ritz.theta[i])
                .count();
            if let Some(p) = progress {
                p(q + converged, q + nev);
            }
            if converged == nev {
                let (phi, mphi) = self.ritz_vectors(&ritz, nev);
                let (lambdas, residuals) = self.true_residuals(phi.as_ref(), mphi.as_ref());
                worst = residuals.iter().cloned().fold(0.0, f64::max);
                let stalled =
                    worst > STALL_IMPROVEMENT * previous_worst && worst <= STALLED_RESIDUAL_LIMIT;
                if worst <= self.tolerance {
                    return Ok(self.finish(phi, lambdas, residuals, seconds_factor));
                }
                if stalled {
                    let (phi, lambdas, residuals) =
                        self.polish(factor, phi, mphi, lambdas, residuals)?;
                    return Ok(self.finish(phi, lambdas, residuals, seconds_factor));
                }
                previous_worst = worst;
                inner = (inner * INNER_TOLERANCE_REDUCTION).max(INNER_TOLERANCE_FLOOR);
            }
            self.restart(&ritz);
        }
        Err(Error::Numerical(format!(
            "modal: no convergence after {} block iterations ({} restarts): {converged}/{nev} \
             elastic modes converged in the shift-invert space, worst true residual {worst:.2e} \
             (tolerance {:.1e})",
            self.iterations, self.restarts, self.tolerance
        )))
    }

    /// Block inverse iteration from the Ritz vectors `phi` (`mphi = M phi`), each step followed
    /// by Rayleigh–Ritz on the pencil (K, M) itself, for as long as the worst true residual
    /// improves (at most [`POLISH_STEPS`] steps). The Ritz estimates of the shift-invert space
    /// cannot see error components along high modes (T scales them by `1/(λ − σ)`), yet those
    /// dominate `‖Kφ − λMφ‖` when K is stiff (pins): one application of T damps them by
    /// `(λ − σ)/(λ_high − σ)`. Returns the best (vectors, eigenvalues, residuals).
    fn polish(
        &self,
        factor: &ShiftedCholesky<'_>,
        mut phi: Mat<f64>,
        mut mphi: Mat<f64>,
        mut lambdas: Vec<f64>,
        mut residuals: Vec<f64>,
    ) -> Result<(Mat<f64>, Vec<f64>, Vec<f64>)> {
        let nev = phi.ncols();
        let worst_of = |r: &[f64]| r.iter().cloned().fold(0.0, f64::max);
        for _ in 0..POLISH_STEPS {
            let mut w = mphi.clone();
            factor.solve_in_place(w.as_mut());
            for _pass in 0..2 {
                self.ortho.deflation.project(w.as_mut(), None);
            }
            let mut mw = csr_mul_mat(self.ortho.m, w.as_ref());
            let reference = max_norm2(w.as_ref(), mw.as_ref());
            let (_, rank) = svqb(&mut w, &mut mw, DROP_TOLERANCE * DROP_TOLERANCE * reference)?;
            if rank < nev {
                break;
            }
            let kw = csr_mul_mat(self.k, w.as_ref());
            let a = w.transpose() * &kw;
            let a = Mat::from_fn(nev, nev, |i, j| 0.5 * (a[(i, j)] + a[(j, i)]));
            let eig = a
                .self_adjoint_eigen(Side::Lower)
                .map_err(|e| Error::Numerical(format!("modal: polishing eigen: {e:?}")))?;
            let (new_phi, new_mphi) = (&w * eig.U(), &mw * eig.U());
            let (new_lambdas, new_residuals) =
                self.true_residuals(new_phi.as_ref(), new_mphi.as_ref());
            if worst_of(&new_residuals) >= worst_of(&residuals) {
                break;
            }
            (phi, mphi, lambdas, residuals) = (new_phi, new_mphi, new_lambdas, new_residuals);
            if worst_of(&residuals) <= self.tolerance {
                break;
            }
        }
        Ok((phi, lambdas, residuals))
    }

    fn finish(
        &self,
        phi: Mat<f64>,
        lambdas: Vec<f64>,
        residuals: Vec<f64>,
        seconds_factor: f64,
    ) -> ElasticModes {
        let mut order: Vec<usize> = (0..lambdas.len()).collect();
        order.sort_by(|&a, &b| lambdas[a].total_cmp(&lambdas[b]));
        ElasticModes {
            eigenvalues: order.iter().map(|&i| lambdas[i]).collect(),
            vectors: Mat::from_fn(phi.nrows(), order.len(), |i, c| phi[(i, order[c])]),
            residuals: order.iter().map(|&i| residuals[i]).collect(),
            iterations: self.iterations,
            restarts: self.restarts,
            seconds_factor,
        }
    }
}
