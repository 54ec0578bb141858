//! Checks of the pencil (K, M) and of the options, the norms and diagonals they need, the
//! automatic initial shift and the factorisation of `K − σM`.

use pienerf_runtime::math::sparse::CsrMatrix;
use rayon::prelude::*;

use super::{INITIAL_SHIFT_RELATIVE, ModalOptions, SYMMETRY_TOLERANCE};
use crate::linalg::cholesky::ShiftedCholesky;
use crate::linalg::csr::validate_square;
use crate::{Error, Result};

pub(super) fn validate_pencil(k: &CsrMatrix, m: &CsrMatrix, check_symmetry: bool) -> Result<()> {
    validate_square(k, "modal: K")?;
    validate_square(m, "modal: M")?;
    if k.nrows != m.nrows {
        return Err(Error::Invalid(format!(
            "modal: K is {0}×{0} but M is {1}×{1}",
            k.nrows, m.nrows
        )));
    }
    if k.nrows == 0 {
        return Err(Error::Invalid("modal: K and M are empty".into()));
    }
    if check_symmetry {
        check_symmetric(k, "K")?;
        check_symmetric(m, "M")?;
    }
    let (dk, dm) = (diagonal(k), diagonal(m));
    if let Some(i) = dm.iter().position(|&d| d <= 0.0) {
        return Err(Error::Invalid(format!(
            "modal: M is not positive definite: M[{i},{i}] = {:e}",
            dm[i]
        )));
    }
    if let Some(i) = dk.iter().position(|&d| d < 0.0) {
        return Err(Error::Invalid(format!(
            "modal: K is not positive semi-definite: K[{i},{i}] = {:e}",
            dk[i]
        )));
    }
    Ok(())
}

pub(super) fn validate_options(opts: &ModalOptions, n: usize, q: usize, b: usize) -> Result<()> {
    if opts.modes == 0 || opts.modes > n {
        return Err(Error::Invalid(format!(
            "modal: {} modes requested for {n} DOFs (need 1..={n})",
            opts.modes
        )));
    }
    if q > opts.modes {
        return Err(Error::Invalid(format!(
            "modal: {q} rigid modes exceed the {} modes requested (they count among them)",
            opts.modes
        )));
    }
    if !(opts.tolerance.is_finite() && opts.tolerance > 0.0) {
        return Err(Error::Invalid(format!(
            "modal: tolerance {} must be positive",
            opts.tolerance
        )));
    }
    if b == 0 {
        return Err(Error::Invalid(
            "modal: block size must be at least 1".into(),
        ));
    }
    if opts.max_iterations == 0 {
        return Err(Error::Invalid(
            "modal: max_iterations must be at least 1".into(),
        ));
    }
    if let Some(s) = opts.shift
        && !s.is_finite()
    {
        return Err(Error::Invalid(format!("modal: shift {s} is not finite")));
    }
    Ok(())
}

fn check_symmetric(a: &CsrMatrix, name: &str) -> Result<()> {
    let scale = a.data.iter().fold(0.0_f64, |s, v| s.max(v.abs()));
    let tol = SYMMETRY_TOLERANCE * scale;
    let bad = (0..a.nrows).into_par_iter().find_map_any(|i| {
        (a.indptr[i]..a.indptr[i + 1]).find_map(|p| {
            let j = a.indices[p];
            let mirror = entry(a, j, i);
            match mirror {
                Some(w) if (w - a.data[p]).abs() <= tol => None,
                _ => Some((i, j, a.data[p], mirror.unwrap_or(0.0))),
            }
        })
    });
    match bad {
        None => Ok(()),
        Some((i, j, v, w)) => Err(Error::Invalid(format!(
            "modal: {name} is not symmetric (full storage expected): {name}[{i},{j}] = {v:e} \
             but {name}[{j},{i}] = {w:e}"
        ))),
    }
}

/// The stored value `a[i, j]`, if any.
fn entry(a: &CsrMatrix, i: usize, j: usize) -> Option<f64> {
    let (lo, hi) = (a.indptr[i], a.indptr[i + 1]);
    a.indices[lo..hi]
        .binary_search(&j)
        .ok()
        .map(|p| a.data[lo + p])
}

fn diagonal(a: &CsrMatrix) -> Vec<f64> {
    (0..a.nrows)
        .map(|i| entry(a, i, i).unwrap_or(0.0))
        .collect()
}

/// `‖A‖₁` = max column sum of `|a_ij|` (= max row sum for symmetric A).
pub(super) fn norm_1(a: &CsrMatrix) -> f64 {
    (0..a.nrows)
        .map(|i| {
            a.data[a.indptr[i]..a.indptr[i + 1]]
                .iter()
                .map(|v| v.abs())
                .sum::<f64>()
        })
        .fold(0.0, f64::max)
}

pub(super) fn initial_shift(k: &CsrMatrix, m: &CsrMatrix) -> f64 {
    let rho = diagonal(k)
        .iter()
        .zip(diagonal(m))
        .map(|(kd, md)| kd / md)
        .fold(0.0, f64::max);
    if rho > 0.0 {
        -INITIAL_SHIFT_RELATIVE * rho
    } else {
        -INITIAL_SHIFT_RELATIVE
    }
}

/// Numeric factorisation of `K − σM`, with the failure explained in terms of the pencil.
pub(super) fn factorize_pencil(factor: &mut ShiftedCholesky<'_>, sigma: f64) -> Result<()> {
    factor.factorize(sigma).map_err(|e| match e {
        Error::Numerical(reason) => Error::Numerical(format!(
            "modal: {reason}; K must be positive semi-definite and M positive definite"
        )),
        other => other,
    })
}
