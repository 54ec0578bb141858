//! Sparse linear algebra on symmetric [`CsrMatrix`](pienerf_runtime::math::sparse::CsrMatrix)
//! matrices (full symmetric storage) over faer: CSR helpers ([`csr`]), the fill-reducing
//! ordering ([`ordering`]) and the one sparse Cholesky factorisation ([`cholesky`]) that modal
//! analysis, statics, the full-space reference, modal derivatives and the deformation benchmark
//! share.

pub mod cholesky;
pub mod csr;
pub mod ordering;

use faer::Par;

/// faer's parallelism for the sparse kernels and the dense block products: rayon, all threads.
pub(crate) fn par() -> Par {
    Par::rayon(0)
}
