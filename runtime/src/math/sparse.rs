//! A plain compressed-sparse-row matrix in SciPy's layout, the exchange type between the
//! precompute (which assembles with nalgebra-sparse and factorises with faer) and the model file.

use serde::{Deserialize, Serialize};

/// CSR matrix: row `i` holds `indices[indptr[i]..indptr[i+1]]` (column indices, sorted,
/// unique) with values `data[indptr[i]..indptr[i+1]]`. `indptr.len() == nrows + 1`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CsrMatrix {
    pub nrows: usize,
    pub ncols: usize,
    pub indptr: Vec<usize>,
    pub indices: Vec<usize>,
    pub data: Vec<f64>,
}

impl CsrMatrix {
    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.data.len()
    }

    /// Checks the structural invariants; returns a description of the first violation.
    pub fn validate(&self) -> Result<(), String> {
        if self.indptr.len() != self.nrows + 1 {
            return Err(format!(
                "indptr has {} entries, expected {}",
                self.indptr.len(),
                self.nrows + 1
            ));
        }
        if self.indptr[0] != 0 || *self.indptr.last().unwrap() != self.data.len() {
            return Err("indptr does not span data".into());
        }
        if self.indices.len() != self.data.len() {
            return Err("indices and data differ in length".into());
        }
        for i in 0..self.nrows {
            let (a, b) = (self.indptr[i], self.indptr[i + 1]);
            if a > b || b > self.indices.len() {
                return Err(format!("indptr not monotone at row {i}"));
            }
            let row = &self.indices[a..b];
            if row.iter().any(|&j| j >= self.ncols) {
                return Err(format!("column index out of range in row {i}"));
            }
            if row.windows(2).any(|w| w[0] >= w[1]) {
                return Err(format!("column indices not sorted/unique in row {i}"));
            }
        }
        if self.data.iter().any(|v| !v.is_finite()) {
            return Err("non-finite value".into());
        }
        Ok(())
    }

    /// y = A x.
    pub fn mul_vec(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.ncols);
        (0..self.nrows)
            .map(|i| {
                (self.indptr[i]..self.indptr[i + 1])
                    .map(|p| self.data[p] * x[self.indices[p]])
                    .sum()
            })
            .collect()
    }
}
