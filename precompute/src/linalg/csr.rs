//! Helpers on [`CsrMatrix`]: a view as a faer matrix, products with dense blocks, dropping
//! stored zeros, and the union of two sparsity patterns.

use std::borrow::Cow;

use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, MatRef};
use pienerf_runtime::math::sparse::CsrMatrix;
use rayon::prelude::*;

use crate::{Error, Result};

/// Rows per rayon task in the sparse × dense products.
const ROWS_PER_TASK: usize = 256;

/// Checks that `a` is a well-formed square CSR matrix ([`CsrMatrix::validate`]); `what` names it
/// in the error.
pub fn validate_square(a: &CsrMatrix, what: &str) -> Result<()> {
    a.validate()
        .map_err(|e| Error::Invalid(format!("{what}: {e}")))?;
    if a.nrows != a.ncols {
        return Err(Error::Invalid(format!(
            "{what} is {}×{}, expected square",
            a.nrows, a.ncols
        )));
    }
    Ok(())
}

/// Views a symmetric CSR matrix as faer's CSC without copying: for `A = Aᵀ` the CSR arrays of
/// `A` are the CSC arrays of `Aᵀ = A`. Fails on a malformed or non-square matrix.
pub fn csr_as_faer(a: &CsrMatrix) -> Result<SparseColMatRef<'_, usize, f64>> {
    validate_square(a, "sparse matrix")?;
    let symbolic =
        SymbolicSparseColMatRef::new_checked(a.nrows, a.ncols, &a.indptr, None, &a.indices);
    Ok(SparseColMatRef::new(symbolic, &a.data))
}

/// `A X` for a CSR matrix `A` (nrows × ncols) and a dense `X` (ncols × b), rows in parallel.
/// Panics if the shapes disagree (an internal invariant; callers validate their inputs).
pub fn csr_mul_mat(a: &CsrMatrix, x: MatRef<'_, f64>) -> Mat<f64> {
    assert_eq!(x.nrows(), a.ncols, "csr_mul_mat: shape mismatch");
    let b = x.ncols();
    let mut out = Mat::zeros(a.nrows, b);
    if b == 0 || a.nrows == 0 {
        return out;
    }
    let mut xt = vec![0.0; a.ncols * b];
    for j in 0..b {
        for i in 0..a.ncols {
            xt[i * b + j] = x[(i, j)];
        }
    }
    let mut yt = vec![0.0; a.nrows * b];
    yt.par_chunks_mut(ROWS_PER_TASK * b)
        .enumerate()
        .for_each(|(task, chunk)| {
            for (local, acc) in chunk.chunks_exact_mut(b).enumerate() {
                let row = task * ROWS_PER_TASK + local;
                for p in a.indptr[row]..a.indptr[row + 1] {
                    let v = a.data[p];
                    let xr = &xt[a.indices[p] * b..a.indices[p] * b + b];
                    for (s, xv) in acc.iter_mut().zip(xr) {
                        *s += v * xv;
                    }
                }
            }
        });
    for j in 0..b {
        for i in 0..a.nrows {
            out[(i, j)] = yt[i * b + j];
        }
    }
    out
}

/// `a` without its stored zeros, when at least a quarter of its entries are zeros (else `None`:
/// not worth a copy). The result is the same matrix with a sparser pattern.
pub fn without_zeros(a: &CsrMatrix) -> Option<CsrMatrix> {
    let zeros = a.data.iter().filter(|&&v| v == 0.0).count();
    if 4 * zeros < a.nnz() {
        return None;
    }
    let mut out = CsrMatrix {
        nrows: a.nrows,
        ncols: a.ncols,
        indptr: Vec::with_capacity(a.nrows + 1),
        indices: Vec::with_capacity(a.nnz() - zeros),
        data: Vec::with_capacity(a.nnz() - zeros),
    };
    out.indptr.push(0);
    for row in 0..a.nrows {
        for p in a.indptr[row]..a.indptr[row + 1] {
            if a.data[p] != 0.0 {
                out.indices.push(a.indices[p]);
                out.data.push(a.data[p]);
            }
        }
        out.indptr.push(out.indices.len());
    }
    Some(out)
}

/// The union of the sparsity patterns of two n × n CSR matrices A and B: A's arrays when both
/// share a pattern (no copy), else the merged arrays with the position of every entry of A and
/// of B in them.
pub struct PatternUnion<'a> {
    /// `n + 1` row pointers of the union.
    pub indptr: Cow<'a, [usize]>,
    /// Sorted, unique column indices of the union, row by row.
    pub indices: Cow<'a, [usize]>,
    /// Where the entries of A and B sit in the union.
    pub positions: UnionPositions,
}

/// Positions of the entries of A and B in their [`PatternUnion`].
pub enum UnionPositions {
    /// A and B have the same pattern, which is the union.
    Same,
    /// `a[p]` (`b[p]`): the index in the union of A's (B's) p-th stored entry.
    Merged { a: Vec<usize>, b: Vec<usize> },
}

impl<'a> PatternUnion<'a> {
    /// The union of the patterns of `a` and `b` (both n × n, well-formed).
    pub fn new(a: &'a CsrMatrix, b: &'a CsrMatrix) -> Self {
        if a.indptr == b.indptr && a.indices == b.indices {
            return Self {
                indptr: Cow::Borrowed(&a.indptr),
                indices: Cow::Borrowed(&a.indices),
                positions: UnionPositions::Same,
            };
        }
        let n = a.nrows;
        let mut indptr = Vec::with_capacity(n + 1);
        let mut indices = Vec::with_capacity(a.nnz().max(b.nnz()));
        let (mut a_pos, mut b_pos) = (vec![0; a.nnz()], vec![0; b.nnz()]);
        indptr.push(0);
        for i in 0..n {
            let (mut p, pe) = (a.indptr[i], a.indptr[i + 1]);
            let (mut s, se) = (b.indptr[i], b.indptr[i + 1]);
            while p < pe || s < se {
                let ja = if p < pe { a.indices[p] } else { usize::MAX };
                let jb = if s < se { b.indices[s] } else { usize::MAX };
                let j = ja.min(jb);
                if ja == j {
                    a_pos[p] = indices.len();
                    p += 1;
                }
                if jb == j {
                    b_pos[s] = indices.len();
                    s += 1;
                }
                indices.push(j);
            }
            indptr.push(indices.len());
        }
        Self {
            indptr: Cow::Owned(indptr),
            indices: Cow::Owned(indices),
            positions: UnionPositions::Merged { a: a_pos, b: b_pos },
        }
    }

    /// Number of entries of the union.
    pub fn nnz(&self) -> usize {
        self.indices.len()
    }
}

impl UnionPositions {
    /// Writes the values of `A − σB` on the union pattern into `out` (length: the union's nnz).
    pub fn shifted_values(&self, a: &CsrMatrix, b: &CsrMatrix, sigma: f64, out: &mut [f64]) {
        match self {
            UnionPositions::Same => out
                .par_iter_mut()
                .zip(a.data.par_iter().zip(&b.data))
                .for_each(|(o, (av, bv))| *o = av - sigma * bv),
            UnionPositions::Merged { a: a_pos, b: b_pos } => {
                out.fill(0.0);
                for (&p, v) in a_pos.iter().zip(&a.data) {
                    out[p] += v;
                }
                for (&p, v) in b_pos.iter().zip(&b.data) {
                    out[p] -= sigma * v;
                }
            }
        }
    }
}
