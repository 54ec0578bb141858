//! The sparse Cholesky factorisation `A = LLᵀ` of symmetric positive definite matrices in
//! [`CsrMatrix`] form (full symmetric storage), by faer's supernodal solver.
//!
//! [`SparseCholesky`] analyses a pattern once (fill-reducing ordering: the block ordering of
//! [`block_ordering`] when the pattern is made of dense kernel blocks, else AMD; elimination
//! tree; storage of L) and then factorises any matrix with that pattern, as often as needed.
//! [`ShiftedCholesky`] does the same for the pencil `A − σB` on the union of the patterns of A
//! and B, one numeric factorisation per shift σ. Both solve in place for one or many
//! right-hand sides.

use std::borrow::Cow;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{
    LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, Mat, MatMut, Side};
use pienerf_runtime::math::sparse::CsrMatrix;

use crate::linalg::csr::{PatternUnion, UnionPositions, validate_square};
use crate::linalg::ordering::block_ordering;
use crate::linalg::par;
use crate::{Error, Result};

/// Sparse `LLᵀ` of symmetric positive definite n × n matrices sharing one pattern: symbolic
/// analysis once, numeric factorisation per call. The pattern is borrowed when it comes from a
/// matrix ([`SparseCholesky::analyse`]), so no copy of the index arrays is made.
pub struct SparseCholesky<'a> {
    n: usize,
    indptr: Cow<'a, [usize]>,
    indices: Cow<'a, [usize]>,
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
}

impl<'a> SparseCholesky<'a> {
    /// Symbolic analysis of the pattern of `a` (n × n, full symmetric storage; its values are
    /// ignored). Fails on a malformed or non-square matrix.
    pub fn analyse(a: &'a CsrMatrix) -> Result<Self> {
        validate_square(a, "sparse Cholesky: matrix")?;
        Self::analyse_pattern(a.nrows, Cow::Borrowed(&a.indptr), Cow::Borrowed(&a.indices))
    }

    /// Symbolic analysis of the n × n symmetric pattern with CSR arrays `indptr` (n + 1 entries)
    /// and `indices` (sorted, unique column indices per row, both triangles stored).
    pub fn analyse_pattern(
        n: usize,
        indptr: Cow<'a, [usize]>,
        indices: Cow<'a, [usize]>,
    ) -> Result<Self> {
        let pattern = SymbolicSparseColMatRef::new_checked(n, n, &indptr, None, &indices);
        let ordering = block_ordering(&indptr, &indices, n);
        let order = match &ordering {
            Some((fwd, inv)) => {
                SymmetricOrdering::Custom(faer::perm::PermRef::new_checked(fwd, inv, n))
            }
            None => SymmetricOrdering::Amd,
        };
        let symbolic = factorize_symbolic_cholesky(pattern, Side::Lower, order, Default::default())
            .map_err(|e| Error::Numerical(format!("sparse Cholesky: symbolic analysis: {e:?}")))?;
        let len = symbolic.len_val();
        Ok(Self {
            n,
            indptr,
            indices,
            symbolic,
            l_values: vec![0.0; len],
        })
    }

    /// Dimension n.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Numeric factorisation of the matrix with the analysed pattern and these `values` (one per
    /// stored entry, in the pattern's order). Fails when the matrix is not positive definite;
    /// the previous factorisation is lost then.
    pub fn factorize(&mut self, values: &[f64]) -> Result<()> {
        self.numeric(values)?.map_err(|detail| {
            Error::Numerical(format!(
                "sparse Cholesky: the matrix is not positive definite ({detail})"
            ))
        })
    }

    /// The numeric factorisation: `Ok(Err(faer's reason))` when the matrix is not positive
    /// definite, `Err` when the workspace cannot be allocated.
    fn numeric(&mut self, values: &[f64]) -> Result<std::result::Result<(), String>> {
        assert_eq!(
            values.len(),
            self.indices.len(),
            "sparse Cholesky: values do not match the analysed pattern"
        );
        let a = SparseColMatRef::new(
            SymbolicSparseColMatRef::new_checked(self.n, self.n, &self.indptr, None, &self.indices),
            values,
        );
        let req = self
            .symbolic
            .factorize_numeric_llt_scratch::<f64>(par(), Default::default());
        let mut mem = MemBuffer::try_new(req)
            .map_err(|_| Error::Numerical("sparse Cholesky: out of memory".into()))?;
        Ok(self
            .symbolic
            .factorize_numeric_llt(
                &mut self.l_values,
                a,
                Side::Lower,
                Default::default(),
                par(),
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map(|_| ())
            .map_err(|e| format!("{e:?}")))
    }

    /// `x ← A⁻¹ x` with the last factorisation, for a dense block `x` (n × b: b right-hand
    /// sides).
    pub fn solve_in_place(&self, x: MatMut<'_, f64>) {
        let req = self
            .symbolic
            .solve_in_place_scratch::<f64>(x.ncols(), par());
        let mut mem = MemBuffer::new(req);
        LltRef::new(&self.symbolic, &self.l_values).solve_in_place_with_conj(
            Conj::No,
            x,
            par(),
            MemStack::new(&mut mem),
        );
    }

    /// `A⁻¹ b` with the last factorisation (`b`: n entries).
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let mut x = Mat::<f64>::from_fn(b.len(), 1, |i, _| b[i]);
        self.solve_in_place(x.as_mut());
        (0..b.len()).map(|i| x[(i, 0)]).collect()
    }
}

/// Sparse `LLᵀ` of the pencil `A − σB` (A, B symmetric n × n): symbolic analysis of the union
/// of their patterns once, numeric factorisation per shift σ.
pub struct ShiftedCholesky<'a> {
    a: &'a CsrMatrix,
    b: &'a CsrMatrix,
    positions: UnionPositions,
    factor: SparseCholesky<'a>,
    values: Vec<f64>,
    shift: f64,
}

impl<'a> ShiftedCholesky<'a> {
    /// Symbolic analysis of `A − σB`. Fails on malformed matrices or mismatched dimensions.
    pub fn analyse(a: &'a CsrMatrix, b: &'a CsrMatrix) -> Result<Self> {
        validate_square(a, "sparse Cholesky: A")?;
        validate_square(b, "sparse Cholesky: B")?;
        if a.nrows != b.nrows {
            return Err(Error::Invalid(format!(
                "sparse Cholesky: A is {0}×{0} but B is {1}×{1}",
                a.nrows, b.nrows
            )));
        }
        let union = PatternUnion::new(a, b);
        let nnz = union.nnz();
        let factor = SparseCholesky::analyse_pattern(a.nrows, union.indptr, union.indices)?;
        Ok(Self {
            a,
            b,
            positions: union.positions,
            factor,
            values: vec![0.0; nnz],
            shift: f64::NAN,
        })
    }

    /// Numeric factorisation of `A − σB` (σ in the units of A/B). Fails when it is not positive
    /// definite; [`ShiftedCholesky::shift`] is NaN until a factorisation succeeds.
    pub fn factorize(&mut self, sigma: f64) -> Result<()> {
        self.shift = f64::NAN;
        self.positions
            .shifted_values(self.a, self.b, sigma, &mut self.values);
        self.factor.numeric(&self.values)?.map_err(|detail| {
            Error::Numerical(format!(
                "sparse Cholesky: A − σB is not positive definite at σ = {sigma:.6e} ({detail})"
            ))
        })?;
        self.shift = sigma;
        Ok(())
    }

    /// The shift σ of the current factorisation (NaN when there is none).
    pub fn shift(&self) -> f64 {
        self.shift
    }

    /// `x ← (A − σB)⁻¹ x` for a dense block `x` (n × b).
    pub fn solve_in_place(&self, x: MatMut<'_, f64>) {
        self.factor.solve_in_place(x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 1D Dirichlet Laplacian tridiag(−1, 2, −1), n × n.
    fn laplacian(n: usize) -> CsrMatrix {
        let mut a = CsrMatrix {
            nrows: n,
            ncols: n,
            indptr: vec![0],
            ..Default::default()
        };
        for i in 0..n {
            for j in i.saturating_sub(1)..(i + 2).min(n) {
                a.indices.push(j);
                a.data.push(if i == j { 2.0 } else { -1.0 });
            }
            a.indptr.push(a.indices.len());
        }
        a
    }

    fn identity(n: usize) -> CsrMatrix {
        CsrMatrix {
            nrows: n,
            ncols: n,
            indptr: (0..=n).collect(),
            indices: (0..n).collect(),
            data: vec![1.0; n],
        }
    }

    #[test]
    fn solves_and_refactorises_on_one_analysis() {
        let pattern = laplacian(40);
        let x: Vec<f64> = (0..40).map(|i| (i as f64 * 0.3).sin()).collect();
        let mut factor = SparseCholesky::analyse(&pattern).unwrap();
        assert_eq!(factor.dim(), 40);
        for scale in [1.0, 3.0] {
            let mut a = pattern.clone();
            a.data.iter_mut().for_each(|v| *v *= scale);
            factor.factorize(&a.data).unwrap();
            let got = factor.solve(&a.mul_vec(&x));
            let err = got
                .iter()
                .zip(&x)
                .map(|(g, w)| (g - w).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-10, "scale {scale}: error {err:e}");
        }
        let negative: Vec<f64> = pattern.data.iter().map(|v| -v).collect();
        assert!(matches!(
            factor.factorize(&negative),
            Err(Error::Numerical(_))
        ));
        let mut bad = pattern.clone();
        bad.indices.swap(0, 1);
        assert!(matches!(
            SparseCholesky::analyse(&bad),
            Err(Error::Invalid(_))
        ));
    }

    #[test]
    fn shifted_pencil_on_a_union_pattern() {
        // A = Laplacian, B = I (diagonal pattern ⊂ A's): A − σB for σ = −1 is tridiag(−1, 3, −1).
        let (a, b) = (laplacian(30), identity(30));
        let mut factor = ShiftedCholesky::analyse(&a, &b).unwrap();
        assert!(factor.shift().is_nan());
        factor.factorize(-1.0).unwrap();
        assert_eq!(factor.shift(), -1.0);
        let x: Vec<f64> = (0..30).map(|i| 1.0 + i as f64).collect();
        let mut rhs = faer::Mat::<f64>::from_fn(30, 2, |i, j| {
            let ax = a.mul_vec(&x)[i] + x[i];
            ax * (j + 1) as f64
        });
        factor.solve_in_place(rhs.as_mut());
        for j in 0..2 {
            for i in 0..30 {
                assert!((rhs[(i, j)] - x[i] * (j + 1) as f64).abs() < 1e-10);
            }
        }
        // σ above the lowest eigenvalue of the Laplacian: indefinite.
        assert!(factor.factorize(1.0).is_err());
        assert!(factor.shift().is_nan());
        let small = identity(29);
        assert!(matches!(
            ShiftedCholesky::analyse(&a, &small),
            Err(Error::Invalid(_))
        ));
    }
}
