//! Rigid-mode deflation and M-orthonormalisation of Krylov blocks (SVQB, classical Gram–Schmidt
//! twice, random refill of directions lost to an invariant subspace).

use faer::linalg::matmul::matmul;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatMut, MatRef, Side};
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::math::sparse::CsrMatrix;

use super::{DROP_TOLERANCE, RIGID_RESIDUAL_LIMIT};
use crate::linalg::csr::csr_mul_mat;
use crate::linalg::par;
use crate::{Error, Result};

/// The M-orthonormal rigid modes `R` (n × q) with `M R`, and their residuals.
pub(super) struct Deflation {
    pub(super) r: Mat<f64>,
    pub(super) mr: Mat<f64>,
    pub(super) residuals: Vec<f64>,
}

impl Deflation {
    pub(super) fn new(
        k: &CsrMatrix,
        m: &CsrMatrix,
        rigid: Option<MatRef<'_, f64>>,
        k_norm: f64,
    ) -> Result<Self> {
        let n = k.nrows;
        let Some(rigid) = rigid else {
            return Ok(Self {
                r: Mat::zeros(n, 0),
                mr: Mat::zeros(n, 0),
                residuals: vec![],
            });
        };
        if rigid.nrows() != n {
            return Err(Error::Invalid(format!(
                "modal: rigid modes have {} rows, expected {n}",
                rigid.nrows()
            )));
        }
        if (0..rigid.ncols()).any(|j| (0..n).any(|i| !rigid[(i, j)].is_finite())) {
            return Err(Error::Invalid(
                "modal: rigid modes contain non-finite values".into(),
            ));
        }
        let q = rigid.ncols();
        let mut r = rigid.to_owned();
        for _pass in 0..2 {
            let mut mr = csr_mul_mat(m, r.as_ref());
            let reference = max_norm2(r.as_ref(), mr.as_ref());
            let (_, rank) = svqb(&mut r, &mut mr, DROP_TOLERANCE * DROP_TOLERANCE * reference)?;
            if rank < q {
                return Err(Error::Invalid(format!(
                    "modal: the {q} rigid modes are linearly dependent (rank {rank})"
                )));
            }
        }
        let mr = csr_mul_mat(m, r.as_ref());
        let kr = csr_mul_mat(k, r.as_ref());
        let residuals: Vec<f64> = (0..q)
            .map(|j| kr.col(j).norm_l2() / (k_norm * r.col(j).norm_l2()).max(f64::MIN_POSITIVE))
            .collect();
        if let Some((j, res)) = residuals
            .iter()
            .enumerate()
            .find(|(_, res)| **res > RIGID_RESIDUAL_LIMIT)
        {
            return Err(Error::Invalid(format!(
                "modal: rigid mode {j} is not in the null space of K (‖Kφ‖/‖K‖‖φ‖ = {res:.2e} > \
                 {RIGID_RESIDUAL_LIMIT:.0e})"
            )));
        }
        Ok(Self { r, mr, residuals })
    }

    pub(super) fn count(&self) -> usize {
        self.r.ncols()
    }

    /// `w ← w − R (MR)ᵀ w` (and the same update of `mw = M w` when given).
    pub(super) fn project(&self, mut w: MatMut<'_, f64>, mw: Option<MatMut<'_, f64>>) {
        if self.count() == 0 {
            return;
        }
        let c = self.mr.transpose() * w.rb();
        matmul(w.rb_mut(), Accum::Add, &self.r, &c, -1.0, par());
        if let Some(mw) = mw {
            matmul(mw, Accum::Add, &self.mr, &c, -1.0, par());
        }
    }
}

/// Largest squared M-norm of the columns of `w` given `mw = M w`.
pub(super) fn max_norm2(w: MatRef<'_, f64>, mw: MatRef<'_, f64>) -> f64 {
    (0..w.ncols())
        .map(|j| w.col(j).transpose() * mw.col(j))
        .fold(0.0, f64::max)
}

/// SVQB M-orthonormalisation of the block `w` (n × b) with `mw = M w`: with `G = wᵀ mw = U S Uᵀ`,
/// the directions with `s_i > drop2` become `w U S^{-½}` in the leading `rank` columns (and `mw`
/// alike); the trailing columns are left for the caller to replace. Returns `(B, rank)` with
/// `w_old = w_new B` up to the dropped directions (`B` is b × b, rows `rank..` zero).
pub(super) fn svqb(w: &mut Mat<f64>, mw: &mut Mat<f64>, drop2: f64) -> Result<(Mat<f64>, usize)> {
    let b = w.ncols();
    let mut g = w.transpose() * &*mw;
    for i in 0..b {
        for j in 0..i {
            let s = 0.5 * (g[(i, j)] + g[(j, i)]);
            g[(i, j)] = s;
            g[(j, i)] = s;
        }
    }
    let eig = g
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| Error::Numerical(format!("modal: block Gram eigen-decomposition: {e:?}")))?;
    let (s, u) = (eig.S().column_vector(), eig.U());
    let good: Vec<usize> = (0..b).rev().filter(|&i| s[i] > drop2).collect();
    let rank = good.len();
    let x = Mat::from_fn(b, rank, |i, c| u[(i, good[c])] / s[good[c]].sqrt());
    let mut bmat = Mat::zeros(b, b);
    for (c, &gi) in good.iter().enumerate() {
        for j in 0..b {
            bmat[(c, j)] = s[gi].sqrt() * u[(j, gi)];
        }
    }
    let w_new = &*w * &x;
    let mw_new = &*mw * &x;
    w.as_mut().subcols_mut(0, rank).copy_from(&w_new);
    mw.as_mut().subcols_mut(0, rank).copy_from(&mw_new);
    Ok((bmat, rank))
}

/// M-orthonormalises blocks against a growing basis `V` (with `MV` stored) and the rigid modes.
pub(super) struct Orthogonalizer<'a> {
    pub(super) m: &'a CsrMatrix,
    pub(super) deflation: &'a Deflation,
    pub(super) rng: SplitMix64,
}

impl Orthogonalizer<'_> {
    /// One classical Gram–Schmidt pass of `w` against `v` (coefficients `(MV)ᵀw`) and the rigid
    /// modes; updates `mw` alike when given. Returns the coefficients against `v`.
    pub(super) fn project(
        &self,
        v: MatRef<'_, f64>,
        mv: MatRef<'_, f64>,
        mut w: MatMut<'_, f64>,
        mut mw: Option<MatMut<'_, f64>>,
    ) -> Mat<f64> {
        self.deflation
            .project(w.rb_mut(), mw.as_mut().map(|x| x.rb_mut()));
        let c = mv.transpose() * w.rb();
        if v.ncols() > 0 {
            matmul(w.rb_mut(), Accum::Add, v, &c, -1.0, par());
            if let Some(mw) = mw {
                matmul(mw, Accum::Add, mv, &c, -1.0, par());
            }
        }
        c
    }

    /// M-orthonormalises `w` (n × b) against `v` (M-orthonormal, `mv = M v`) and the rigid modes.
    /// Returns `(C, B, mw)` with `w_old = v C + w_new B` (C: j × b, B: b × b) and `mw = M w_new`.
    /// Directions lost to an invariant subspace are replaced by random ones (zero rows in B).
    pub(super) fn orthonormalize(
        &mut self,
        v: MatRef<'_, f64>,
        mv: MatRef<'_, f64>,
        w: &mut Mat<f64>,
    ) -> Result<(Mat<f64>, Mat<f64>, Mat<f64>)> {
        let b = w.ncols();
        let mut c = self.project(v, mv, w.as_mut(), None);
        c += self.project(v, mv, w.as_mut(), None);
        let mut mw = csr_mul_mat(self.m, w.as_ref());
        let reference = (0..b)
            .map(|j| c.col(j).squared_norm_l2() + w.col(j).transpose() * mw.col(j))
            .fold(0.0, f64::max);
        let (b1, rank) = svqb(w, &mut mw, DROP_TOLERANCE * DROP_TOLERANCE * reference)?;
        if rank < b {
            self.refill(v, mv, w, &mut mw, rank)?;
        }
        let c2 = self.project(v, mv, w.as_mut(), Some(mw.as_mut()));
        let (b2, rank2) = svqb(w, &mut mw, 0.25)?;
        if rank2 < b {
            return Err(Error::Numerical(
                "modal: lost M-orthogonality in the Krylov basis".into(),
            ));
        }
        Ok((c + &c2 * &b1, &b2 * &b1, mw))
    }

    /// Replaces columns `rank..` of `w` by random vectors M-orthonormal to `v`, the rigid modes and
    /// columns `..rank`.
    fn refill(
        &mut self,
        v: MatRef<'_, f64>,
        mv: MatRef<'_, f64>,
        w: &mut Mat<f64>,
        mw: &mut Mat<f64>,
        rank: usize,
    ) -> Result<()> {
        let (n, d) = (w.nrows(), w.ncols() - rank);
        let mut x = Mat::from_fn(n, d, |_, _| self.rng.symmetric());
        for _pass in 0..2 {
            self.project(v, mv, x.as_mut(), None);
            self.project(w.subcols(0, rank), mw.subcols(0, rank), x.as_mut(), None);
        }
        let mut mx = csr_mul_mat(self.m, x.as_ref());
        let reference = max_norm2(x.as_ref(), mx.as_ref());
        let (_, got) = svqb(&mut x, &mut mx, DROP_TOLERANCE * DROP_TOLERANCE * reference)?;
        if got < d {
            return Err(Error::Numerical(
                "modal: cannot extend the Krylov basis (the search space is exhausted)".into(),
            ));
        }
        w.as_mut().subcols_mut(rank, d).copy_from(&x);
        mw.as_mut().subcols_mut(rank, d).copy_from(&mx);
        Ok(())
    }
}
