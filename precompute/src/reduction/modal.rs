//! Modal analysis: the lowest eigenpairs of the generalized symmetric problem `K φ = λ M φ`
//! (DESIGN §4). `K` (stiffness, N/m-like units) is symmetric positive semi-definite, `M` (mass) is
//! symmetric positive definite; both are sparse [`CsrMatrix`] with full symmetric storage. `λ` is
//! an angular frequency squared (s⁻²); the natural frequency is `f = √λ / 2π` Hz.
//!
//! # Method
//! Thick-restart block Lanczos (a block Krylov–Schur iteration) with full M-reorthogonalisation on
//! the shift-inverted operator `T = (K − σM)⁻¹ M`, which is self-adjoint in the M inner product and
//! maps an eigenpair `(λ, φ)` to `(θ = 1/(λ − σ), φ)`: the lowest λ become the largest, best
//! separated θ. `K − σM` is factorised once per shift by faer's supernodal sparse Cholesky (`LLᵀ`);
//! the symbolic analysis (AMD ordering, elimination tree) is done once. Blocks of `b` vectors
//! (default [`DEFAULT_BLOCK_SIZE`]) let repeated eigenvalues of multiplicity up to `b` be found
//! with all their copies.
//!
//! # Rigid modes
//! For a free body the caller passes the rigid motions (n × q, usually q = 6, any basis). They are
//! M-orthonormalised, every Krylov vector is kept M-orthogonal to them, and they are returned first
//! with eigenvalue exactly 0.
//!
//! # Shift
//! Unless [`ModalOptions::shift`] fixes it, `σ₀ = −INITIAL_SHIFT_RELATIVE · max_i K_ii/M_ii`. Every
//! ratio `K_ii/M_ii` is a Rayleigh quotient, so `max_i K_ii/M_ii ≤ λ_max`: `σ₀` is negative (so
//! `K − σ₀M` is positive definite even when K is singular) and tiny against the spectrum, while
//! keeping `cond(K − σ₀M)` near `1/INITIAL_SHIFT_RELATIVE`. After the first Rayleigh–Ritz step, if
//! `|σ|` turns out not to be small against the wanted spectrum (`|σ| > SHIFT_MAX_FRACTION · λ̂_r`,
//! with `λ̂_r` the Ritz estimate of the highest wanted eigenvalue, an upper bound), the pencil is
//! refactorised once at `σ = −SHIFT_FRACTION · λ̂_r` and the iteration restarts from the Ritz
//! vectors.
//!
//! # Residuals
//! Elastic mode: `‖Kφ − λMφ‖₂ / ‖Kφ‖₂` with `λ` the Rayleigh quotient `φᵀKφ / φᵀMφ`; for a
//! numerically null mode that was not deflated (`‖Kφ‖₂ < NULL_THRESHOLD · ‖K‖₁ ‖φ‖₂`, a free body
//! solved without its rigid modes) the backward error `‖Kφ − λMφ‖₂ / (‖K‖₁ ‖φ‖₂)` instead. Rigid
//! mode: `‖Kφ‖₂ / (‖K‖₁ ‖φ‖₂)`, where `‖K‖₁` (max column sum) bounds `‖K‖₂` from above.

use std::borrow::Cow;
use std::time::Instant;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::matmul::matmul;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::sparse::linalg::cholesky::{
    LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Accum, Conj, Mat, MatMut, MatRef, Par, Side};
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::math::sparse::CsrMatrix;
use rayon::prelude::*;

use crate::{Error, Result};

/// Default total number of modes (rigid included).
pub const DEFAULT_MODES: usize = 30;
/// Default target relative residual of the elastic modes.
pub const DEFAULT_TOLERANCE: f64 = 1e-10;
/// Default cap on block applications of `(K − σM)⁻¹M`.
pub const DEFAULT_MAX_ITERATIONS: usize = 1000;
/// Default block size: covers the multiplicities of symmetric shapes (cube: 6, sphere l = 3: 7).
pub const DEFAULT_BLOCK_SIZE: usize = 8;
/// Default seed of the pseudo-random start block.
pub const DEFAULT_SEED: u64 = 0x5eed_1e55_cafe_f00d;

/// Automatic initial shift relative to `max_i K_ii/M_ii` (a lower bound of `λ_max`), negated.
const INITIAL_SHIFT_RELATIVE: f64 = 1e-6;
/// Refactorise when `|σ|` exceeds this fraction of the highest wanted Ritz eigenvalue.
const SHIFT_MAX_FRACTION: f64 = 0.5;
/// The re-chosen shift is this fraction of the highest wanted Ritz eigenvalue, negated.
const SHIFT_FRACTION: f64 = 0.1;
/// Relative size (against `‖K‖₁‖φ‖₂`) below which `‖Kφ‖₂` counts as numerically zero: such a
/// (non-deflated null) mode is measured by the backward error `‖Kφ − λMφ‖₂ / (‖K‖₁‖φ‖₂)`.
const NULL_THRESHOLD: f64 = 1e-8;
/// Largest accepted rigid-mode residual `‖Kφ‖₂ / (‖K‖₁‖φ‖₂)`: rigid modes must be null modes.
const RIGID_RESIDUAL_LIMIT: f64 = 1e-6;
/// Allowed asymmetry `|a_ij − a_ji|` relative to `max |a|`.
const SYMMETRY_TOLERANCE: f64 = 1e-10;
/// A block direction whose M-norm after projection is below this fraction of the block's norm
/// before projection is dropped (the Krylov space became invariant) and replaced at random.
const DROP_TOLERANCE: f64 = 1e-10;
/// The Ritz residual estimates (shift-invert space, relative to θ) must first reach this fraction
/// of the tolerance before true residuals are computed: true residuals run about 10× higher.
const INNER_TOLERANCE_INITIAL: f64 = 0.1;
/// The inner tolerance is never tightened below this (Ritz estimates at rounding level).
const INNER_TOLERANCE_FLOOR: f64 = 1e-14;
/// The true residual has stalled when a tighter inner tolerance improved it by less than this
/// factor (a stiff, pinned K: see `Lanczos::polish`, which then takes over).
const STALL_IMPROVEMENT: f64 = 0.5;
/// Modes whose true residual stalled are accepted (and their residuals reported) when below
/// this; otherwise the solve fails.
const STALLED_RESIDUAL_LIMIT: f64 = 1e-6;
/// Most block inverse-iteration steps that polish stalled modes (see `Lanczos::polish`).
const POLISH_STEPS: usize = 4;
/// Each time the Ritz estimates pass but true residuals do not, the inner tolerance shrinks so.
const INNER_TOLERANCE_REDUCTION: f64 = 1e-2;
/// Between restarts the basis grows by `EXPANSION_FACTOR × ⌈nev/b⌉` blocks (ARPACK's `ncv ≈ 2 nev`
/// rule for the part beyond the kept Ritz vectors), and by at least `MIN_EXPANSION_BLOCKS`.
const EXPANSION_FACTOR: usize = 2;
/// Smallest basis growth between restarts, in blocks.
const MIN_EXPANSION_BLOCKS: usize = 3;
/// Rows per rayon task in the sparse × dense products.
const ROWS_PER_TASK: usize = 256;

/// Settings of [`solve`]; every field has a documented default ([`ModalOptions::default`]).
#[derive(Clone, Debug)]
pub struct ModalOptions {
    /// Total number of modes returned, rigid modes included (`--modes R`). Default 30.
    pub modes: usize,
    /// Target relative residual `‖Kφ − λMφ‖₂ / ‖Kφ‖₂` of every elastic mode. Default 1e-10.
    pub tolerance: f64,
    /// Maximum number of block applications of `(K − σM)⁻¹M`. Default 1000.
    pub max_iterations: usize,
    /// Block size `b`, at least the largest multiplicity expected. `None`: 8.
    pub block_size: Option<usize>,
    /// Fixed shift σ (s⁻²), below the spectrum. `None`: automatic (module docs).
    pub shift: Option<f64>,
    /// Seed of the deterministic pseudo-random start block.
    pub seed: u64,
    /// Check that K and M are symmetric (entry by entry, O(nnz log) with random access: seconds
    /// on 50M non-zeros). Callers whose matrices are symmetric by construction may skip it.
    pub check_symmetry: bool,
}

impl Default for ModalOptions {
    fn default() -> Self {
        Self {
            modes: DEFAULT_MODES,
            tolerance: DEFAULT_TOLERANCE,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            block_size: None,
            shift: None,
            seed: DEFAULT_SEED,
            check_symmetry: true,
        }
    }
}

/// The lowest eigenpairs of `K φ = λ M φ`.
#[derive(Clone, Debug)]
pub struct ModalResult {
    /// `[r]` eigenvalues λ (s⁻²), ascending; the `rigid_modes` rigid ones first, exactly 0.
    pub eigenvalues: Vec<f64>,
    /// `n × r` eigenvectors in DOF space, column `j` for `eigenvalues[j]`, M-orthonormal.
    pub vectors: Mat<f64>,
    /// Number of leading rigid (deflated) modes.
    pub rigid_modes: usize,
    /// `[r]` relative residuals as defined in the module docs.
    pub residuals: Vec<f64>,
    /// Block applications of `(K − σM)⁻¹M` (each is `block_size` solves).
    pub iterations: usize,
    /// Thick restarts (Rayleigh–Ritz steps).
    pub restarts: usize,
    /// Block size used.
    pub block_size: usize,
    /// Wall-clock seconds in symbolic and numeric factorisation (all shifts).
    pub seconds_factor: f64,
    /// Wall-clock seconds in the iteration (solves, orthogonalisation, Rayleigh–Ritz, residuals).
    pub seconds_iterate: f64,
    /// The final shift σ (s⁻²).
    pub shift: f64,
}

impl ModalResult {
    /// Natural frequencies in Hz, one per mode
    /// ([`pienerf_runtime::model::frequencies_hz`]).
    pub fn frequencies_hz(&self) -> Vec<f64> {
        pienerf_runtime::model::frequencies_hz(&self.eigenvalues)
    }
}

/// Computes the lowest `opts.modes` eigenpairs of `K φ = λ M φ`.
///
/// `k`, `m`: n × n, symmetric, full storage. `rigid`: the rigid modes of a free body (n × q, any
/// basis of the null space of K), or `None` for a pinned body. `progress(converged, wanted)` is
/// called after every Rayleigh–Ritz step with counts that include the rigid modes.
///
/// Errors: [`Error::Invalid`] for malformed or mismatched input (dimensions, non-finite values,
/// asymmetry, rigid modes that are dependent or not null), [`Error::Numerical`] when `K − σM`
/// cannot be factorised (K not positive semi-definite or M not positive definite) or the iteration
/// does not converge.
pub fn solve(
    k: &CsrMatrix,
    m: &CsrMatrix,
    rigid: Option<MatRef<'_, f64>>,
    opts: &ModalOptions,
    progress: Option<&dyn Fn(usize, usize)>,
) -> Result<ModalResult> {
    validate_pencil(k, m, opts.check_symmetry)?;
    let n = k.nrows;
    let q = rigid.map_or(0, |r| r.ncols());
    let b = opts.block_size.unwrap_or(DEFAULT_BLOCK_SIZE);
    validate_options(opts, n, q, b)?;
    let k_norm = norm_1(k);
    let deflation = Deflation::new(k, m, rigid, k_norm)?;

    let start = Instant::now();
    let mut factor = ShiftedFactor::analyse(k, m)?;
    let mut shift = match opts.shift {
        Some(s) => s,
        None => initial_shift(k, m),
    };
    factor.factorize(shift)?;
    let mut seconds_factor = start.elapsed().as_secs_f64();

    let nev = opts.modes - q;
    let start = Instant::now();
    let elastic = if nev == 0 {
        ElasticModes::empty(n)
    } else {
        // The products with M stream it once per block: its stored zeros (2/3 of the entries
        // of an assembled Q-GMLS mass, which keeps K's 3×3 block pattern) are dropped for them.
        let m_products = without_zeros(m);
        let mut run = Lanczos::new(
            k,
            m_products.as_ref().unwrap_or(m),
            &deflation,
            LanczosSizes::new(n - q, nev, b)?,
            k_norm,
            opts,
        );
        let reshift_allowed = opts.shift.is_none();
        let out = run.iterate(&mut factor, reshift_allowed, progress)?;
        seconds_factor += out.seconds_factor;
        shift = factor.shift;
        out
    };
    let seconds_iterate = start.elapsed().as_secs_f64() - elastic.seconds_factor;
    Ok(assemble(
        &deflation,
        elastic,
        b,
        seconds_factor,
        seconds_iterate,
        shift,
    ))
}

/// Views a symmetric CSR matrix as faer's CSC without copying: for `A = Aᵀ` the CSR arrays of
/// `A` are the CSC arrays of `Aᵀ = A`. Fails on a malformed or non-square matrix.
pub fn csr_as_faer(a: &CsrMatrix) -> Result<SparseColMatRef<'_, usize, f64>> {
    a.validate()
        .map_err(|e| Error::Invalid(format!("sparse matrix: {e}")))?;
    if a.nrows != a.ncols {
        return Err(Error::Invalid(format!(
            "sparse matrix is {}×{}, expected square",
            a.nrows, a.ncols
        )));
    }
    let symbolic =
        SymbolicSparseColMatRef::new_checked(a.nrows, a.ncols, &a.indptr, None, &a.indices);
    Ok(SparseColMatRef::new(symbolic, &a.data))
}

/// `A X` for a CSR matrix `A` (nrows × ncols) and a dense `X` (ncols × b), rows in parallel.
/// Panics if the shapes disagree (an internal invariant; inputs are validated by [`solve`]).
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
fn without_zeros(a: &CsrMatrix) -> Option<CsrMatrix> {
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

/// Largest entry of `|VᵀMV − I|` for `V` n × r: 0 for exactly M-orthonormal columns.
pub fn m_orthonormality_error(m: &CsrMatrix, v: MatRef<'_, f64>) -> f64 {
    let mv = csr_mul_mat(m, v);
    let g = v.transpose() * &mv;
    let mut worst = 0.0_f64;
    for j in 0..g.ncols() {
        for i in 0..g.nrows() {
            let target = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((g[(i, j)] - target).abs());
        }
    }
    worst
}

/// Relative residuals `‖Kφ_j − λ_j Mφ_j‖₂ / ‖Kφ_j‖₂` (backward error for numerically null
/// modes, module docs) of the columns of `vectors` (n × r) for the `eigenvalues` (`[r]`).
pub fn relative_residuals(
    k: &CsrMatrix,
    m: &CsrMatrix,
    eigenvalues: &[f64],
    vectors: MatRef<'_, f64>,
) -> Vec<f64> {
    let kv = csr_mul_mat(k, vectors);
    let mv = csr_mul_mat(m, vectors);
    let k_norm = norm_1(k);
    (0..vectors.ncols())
        .map(|j| residual_of(kv.col(j), mv.col(j), vectors.col(j), eigenvalues[j], k_norm))
        .collect()
}

fn residual_of(
    kv: faer::ColRef<'_, f64>,
    mv: faer::ColRef<'_, f64>,
    v: faer::ColRef<'_, f64>,
    lambda: f64,
    k_norm: f64,
) -> f64 {
    let r = kv - mv * faer::Scale(lambda);
    let scale = k_norm * v.norm_l2();
    let kv_norm = kv.norm_l2();
    let denominator = if kv_norm < NULL_THRESHOLD * scale {
        scale
    } else {
        kv_norm
    };
    r.norm_l2() / denominator.max(f64::MIN_POSITIVE)
}

fn par() -> Par {
    Par::rayon(0)
}

// ---------------------------------------------------------------------------------------------
// Validation
// ---------------------------------------------------------------------------------------------

fn validate_pencil(k: &CsrMatrix, m: &CsrMatrix, check_symmetry: bool) -> Result<()> {
    for (name, a) in [("K", k), ("M", m)] {
        a.validate()
            .map_err(|e| Error::Invalid(format!("modal: {name}: {e}")))?;
        if a.nrows != a.ncols {
            return Err(Error::Invalid(format!(
                "modal: {name} is {}×{}, expected square",
                a.nrows, a.ncols
            )));
        }
    }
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

fn validate_options(opts: &ModalOptions, n: usize, q: usize, b: usize) -> Result<()> {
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
fn norm_1(a: &CsrMatrix) -> f64 {
    (0..a.nrows)
        .map(|i| {
            a.data[a.indptr[i]..a.indptr[i + 1]]
                .iter()
                .map(|v| v.abs())
                .sum::<f64>()
        })
        .fold(0.0, f64::max)
}

fn initial_shift(k: &CsrMatrix, m: &CsrMatrix) -> f64 {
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

// ---------------------------------------------------------------------------------------------
// Shifted factorisation
// ---------------------------------------------------------------------------------------------

/// Sparsity pattern of `K − σM`: K's arrays when K and M share a pattern (no copy), else the
/// union with the positions of K's and M's entries in it.
struct PencilPattern<'a> {
    indptr: Cow<'a, [usize]>,
    indices: Cow<'a, [usize]>,
    /// `(k_pos, m_pos)`: index into the union of every stored entry of K and M.
    positions: Option<(Vec<usize>, Vec<usize>)>,
}

impl<'a> PencilPattern<'a> {
    fn new(k: &'a CsrMatrix, m: &'a CsrMatrix) -> Self {
        if k.indptr == m.indptr && k.indices == m.indices {
            return Self {
                indptr: Cow::Borrowed(&k.indptr),
                indices: Cow::Borrowed(&k.indices),
                positions: None,
            };
        }
        let n = k.nrows;
        let mut indptr = Vec::with_capacity(n + 1);
        let mut indices = Vec::with_capacity(k.nnz().max(m.nnz()));
        let (mut k_pos, mut m_pos) = (vec![0; k.nnz()], vec![0; m.nnz()]);
        indptr.push(0);
        for i in 0..n {
            let (mut p, pe) = (k.indptr[i], k.indptr[i + 1]);
            let (mut s, se) = (m.indptr[i], m.indptr[i + 1]);
            while p < pe || s < se {
                let jk = if p < pe { k.indices[p] } else { usize::MAX };
                let jm = if s < se { m.indices[s] } else { usize::MAX };
                let j = jk.min(jm);
                if jk == j {
                    k_pos[p] = indices.len();
                    p += 1;
                }
                if jm == j {
                    m_pos[s] = indices.len();
                    s += 1;
                }
                indices.push(j);
            }
            indptr.push(indices.len());
        }
        Self {
            indptr: Cow::Owned(indptr),
            indices: Cow::Owned(indices),
            positions: Some((k_pos, m_pos)),
        }
    }

    fn nnz(&self) -> usize {
        self.indices.len()
    }

    /// Writes the values of `K − σM` on this pattern into `out`.
    fn values(&self, k: &CsrMatrix, m: &CsrMatrix, sigma: f64, out: &mut [f64]) {
        match &self.positions {
            None => out
                .par_iter_mut()
                .zip(k.data.par_iter().zip(&m.data))
                .for_each(|(o, (kv, mv))| *o = kv - sigma * mv),
            Some((k_pos, m_pos)) => {
                out.fill(0.0);
                for (&p, v) in k_pos.iter().zip(&k.data) {
                    out[p] += v;
                }
                for (&p, v) in m_pos.iter().zip(&m.data) {
                    out[p] -= sigma * v;
                }
            }
        }
    }
}

/// Block sizes tried by [`block_ordering`]: the DOFs of one quadratic kernel (30), one linear
/// kernel (12), one node (3).
const ORDERING_BLOCKS: [usize; 3] = [30, 12, 3];

/// A fill-reducing ordering computed on the block graph when the pattern consists of dense
/// B×B blocks (as kernel-DOF matrices do): AMD on n/B nodes instead of n, expanded so each
/// block stays contiguous. That is both much cheaper to compute and gives the supernodal
/// factorisation whole blocks. Returns (forward, inverse) permutations, or `None` when no block
/// structure is found (then plain AMD is used).
pub(crate) fn block_ordering(
    indptr: &[usize],
    indices: &[usize],
    n: usize,
) -> Option<(Vec<usize>, Vec<usize>)> {
    let b = ORDERING_BLOCKS
        .into_iter()
        .find(|&b| n % b == 0 && n > b && has_block_pattern(indptr, indices, n, b))?;
    let nb = n / b;
    let mut bptr = Vec::with_capacity(nb + 1);
    let mut bidx = Vec::new();
    bptr.push(0);
    for p in 0..nb {
        let row = &indices[indptr[p * b]..indptr[p * b + 1]];
        bidx.extend(row.iter().step_by(b).map(|&c| c / b));
        bptr.push(bidx.len());
    }
    let graph = SymbolicSparseColMatRef::new_checked(nb, nb, &bptr, None, &bidx);
    let mut fwd = vec![0usize; nb];
    let mut inv = vec![0usize; nb];
    let mut mem = MemBuffer::try_new(faer::sparse::linalg::amd::order_scratch::<usize>(
        nb,
        bidx.len(),
    ))
    .ok()?;
    faer::sparse::linalg::amd::order(
        &mut fwd,
        &mut inv,
        graph,
        Default::default(),
        MemStack::new(&mut mem),
    )
    .ok()?;
    let forward: Vec<usize> = fwd.iter().flat_map(|&p| p * b..(p + 1) * b).collect();
    let mut inverse = vec![0usize; n];
    for (new, &old) in forward.iter().enumerate() {
        inverse[old] = new;
    }
    Some((forward, inverse))
}

/// True when rows come in groups of `b` with identical column lists made of whole blocks.
fn has_block_pattern(indptr: &[usize], indices: &[usize], n: usize, b: usize) -> bool {
    (0..n / b).all(|p| {
        let first = &indices[indptr[p * b]..indptr[p * b + 1]];
        first.len() % b == 0
            && first
                .chunks_exact(b)
                .all(|c| c[0] % b == 0 && c.windows(2).all(|w| w[1] == w[0] + 1))
            && (1..b).all(|r| &indices[indptr[p * b + r]..indptr[p * b + r + 1]] == first)
    })
}

/// Sparse `LLᵀ` of `K − σM`: symbolic once, numeric per shift.
pub struct ShiftedFactor<'a> {
    k: &'a CsrMatrix,
    m: &'a CsrMatrix,
    pattern: PencilPattern<'a>,
    symbolic: SymbolicCholesky<usize>,
    a_values: Vec<f64>,
    l_values: Vec<f64>,
    shift: f64,
}

impl<'a> ShiftedFactor<'a> {
    pub fn analyse(k: &'a CsrMatrix, m: &'a CsrMatrix) -> Result<Self> {
        let pattern = PencilPattern::new(k, m);
        let n = k.nrows;
        let symbolic_a =
            SymbolicSparseColMatRef::new_checked(n, n, &pattern.indptr, None, &pattern.indices);
        let ordering = block_ordering(&pattern.indptr, &pattern.indices, n);
        let order = match &ordering {
            Some((fwd, inv)) => {
                SymmetricOrdering::Custom(faer::perm::PermRef::new_checked(fwd, inv, n))
            }
            None => SymmetricOrdering::Amd,
        };
        let symbolic =
            factorize_symbolic_cholesky(symbolic_a, Side::Lower, order, Default::default())
                .map_err(|e| {
                    Error::Numerical(format!("modal: symbolic Cholesky of K − σM: {e:?}"))
                })?;
        let nnz = pattern.nnz();
        let len_l = symbolic.len_val();
        Ok(Self {
            k,
            m,
            pattern,
            symbolic,
            a_values: vec![0.0; nnz],
            l_values: vec![0.0; len_l],
            shift: f64::NAN,
        })
    }

    /// Numeric factorisation of `K − σM`.
    pub fn factorize(&mut self, sigma: f64) -> Result<()> {
        self.pattern
            .values(self.k, self.m, sigma, &mut self.a_values);
        let n = self.k.nrows;
        let a = SparseColMatRef::new(
            SymbolicSparseColMatRef::new_checked(
                n,
                n,
                &self.pattern.indptr,
                None,
                &self.pattern.indices,
            ),
            &self.a_values[..],
        );
        let req = self
            .symbolic
            .factorize_numeric_llt_scratch::<f64>(par(), Default::default());
        let mut mem = MemBuffer::try_new(req)
            .map_err(|_| Error::Numerical("modal: out of memory for the Cholesky".into()))?;
        let result = self.symbolic.factorize_numeric_llt(
            &mut self.l_values,
            a,
            Side::Lower,
            Default::default(),
            par(),
            MemStack::new(&mut mem),
            Default::default(),
        );
        self.shift = f64::NAN;
        match result {
            Ok(_) => {
                self.shift = sigma;
                Ok(())
            }
            Err(e) => Err(Error::Numerical(format!(
                "modal: K − σM is not positive definite at σ = {sigma:.6e} ({e:?}); K must be \
                 positive semi-definite and M positive definite"
            ))),
        }
    }

    /// `x ← (K − σM)⁻¹ x` for a dense block `x` (n × b).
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
}

// ---------------------------------------------------------------------------------------------
// Rigid-mode deflation and M-orthonormalisation
// ---------------------------------------------------------------------------------------------

/// The M-orthonormal rigid modes `R` (n × q) with `M R`, and their residuals.
struct Deflation {
    r: Mat<f64>,
    mr: Mat<f64>,
    residuals: Vec<f64>,
}

impl Deflation {
    fn new(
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

    fn count(&self) -> usize {
        self.r.ncols()
    }

    /// `w ← w − R (MR)ᵀ w` (and the same update of `mw = M w` when given).
    fn project(&self, mut w: MatMut<'_, f64>, mw: Option<MatMut<'_, f64>>) {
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
fn max_norm2(w: MatRef<'_, f64>, mw: MatRef<'_, f64>) -> f64 {
    (0..w.ncols())
        .map(|j| w.col(j).transpose() * mw.col(j))
        .fold(0.0, f64::max)
}

/// SVQB M-orthonormalisation of the block `w` (n × b) with `mw = M w`: with `G = wᵀ mw = U S Uᵀ`,
/// the directions with `s_i > drop2` become `w U S^{-½}` in the leading `rank` columns (and `mw`
/// alike); the trailing columns are left for the caller to replace. Returns `(B, rank)` with
/// `w_old = w_new B` up to the dropped directions (`B` is b × b, rows `rank..` zero).
fn svqb(w: &mut Mat<f64>, mw: &mut Mat<f64>, drop2: f64) -> Result<(Mat<f64>, usize)> {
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
struct Orthogonalizer<'a> {
    m: &'a CsrMatrix,
    deflation: &'a Deflation,
    rng: SplitMix64,
}

impl Orthogonalizer<'_> {
    /// One classical Gram–Schmidt pass of `w` against `v` (coefficients `(MV)ᵀw`) and the rigid
    /// modes; updates `mw` alike when given. Returns the coefficients against `v`.
    fn project(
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
    fn orthonormalize(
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

// ---------------------------------------------------------------------------------------------
// Thick-restart block Lanczos
// ---------------------------------------------------------------------------------------------

/// Basis sizes of the block Krylov–Schur iteration.
#[derive(Clone, Copy, Debug)]
struct LanczosSizes {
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
    fn new(free: usize, nev: usize, b: usize) -> Result<Self> {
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
struct ElasticModes {
    eigenvalues: Vec<f64>,
    vectors: Mat<f64>,
    residuals: Vec<f64>,
    iterations: usize,
    restarts: usize,
    seconds_factor: f64,
}

impl ElasticModes {
    fn empty(n: usize) -> Self {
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
struct Lanczos<'a> {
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
    fn new(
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
    fn expand(&mut self, factor: &ShiftedFactor<'_>) -> Result<()> {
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
    fn iterate(
        &mut self,
        factor: &mut ShiftedFactor<'_>,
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
                let lambda_r = factor.shift + 1.0 / ritz.theta[nev - 1];
                if lambda_r > 0.0 && -factor.shift > SHIFT_MAX_FRACTION * lambda_r {
                    let (phi, _) = self.ritz_vectors(&ritz, b);
                    let t = Instant::now();
                    factor.factorize(-SHIFT_FRACTION * lambda_r)?;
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
        factor: &ShiftedFactor<'_>,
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

fn assemble(
    deflation: &Deflation,
    elastic: ElasticModes,
    block_size: usize,
    seconds_factor: f64,
    seconds_iterate: f64,
    shift: f64,
) -> ModalResult {
    let (n, q) = (deflation.r.nrows(), deflation.count());
    let r = q + elastic.eigenvalues.len();
    let mut vectors = Mat::zeros(n, r);
    vectors.as_mut().subcols_mut(0, q).copy_from(&deflation.r);
    vectors
        .as_mut()
        .subcols_mut(q, r - q)
        .copy_from(&elastic.vectors);
    let mut eigenvalues = vec![0.0; q];
    eigenvalues.extend(&elastic.eigenvalues);
    let mut residuals = deflation.residuals.clone();
    residuals.extend(&elastic.residuals);
    ModalResult {
        eigenvalues,
        vectors,
        rigid_modes: q,
        residuals,
        iterations: elastic.iterations,
        restarts: elastic.restarts,
        block_size,
        seconds_factor,
        seconds_iterate,
        shift,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// Assembles a CSR matrix from (row, col, value) triplets, summing duplicates.
    fn csr(n: usize, triplets: &[(usize, usize, f64)]) -> CsrMatrix {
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

    fn dense(a: &CsrMatrix) -> Mat<f64> {
        let mut d = Mat::zeros(a.nrows, a.ncols);
        for i in 0..a.nrows {
            for p in a.indptr[i]..a.indptr[i + 1] {
                d[(i, a.indices[p])] = a.data[p];
            }
        }
        d
    }

    /// All eigenvalues of the dense pencil, ascending, via `L⁻¹ K L⁻ᵀ` with `M = L Lᵀ`.
    fn dense_eigenvalues(k: &CsrMatrix, m: &CsrMatrix) -> Vec<f64> {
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
    fn laplacian_pencil(dims: [usize; 3], d: impl Fn(usize) -> f64) -> (CsrMatrix, CsrMatrix) {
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
    fn laplacian_spectrum(dims: [usize; 3]) -> Vec<f64> {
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

    fn relative_error(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(f64::MIN_POSITIVE)
    }

    fn assert_spectrum(result: &ModalResult, exact: &[f64], tol: f64) {
        let q = result.rigid_modes;
        for (j, (&got, &want)) in result.eigenvalues[q..].iter().zip(exact).enumerate() {
            let e = relative_error(got, want);
            assert!(e < tol, "mode {j}: {got} vs exact {want} (rel {e:.2e})");
        }
    }

    fn options(modes: usize) -> ModalOptions {
        ModalOptions {
            modes,
            ..Default::default()
        }
    }

    #[test]
    fn cube_laplacian_with_multiplicities() {
        let dims = [8, 8, 8];
        let (k, m) = laplacian_pencil(dims, |_| 2.5);
        let exact = laplacian_spectrum(dims);
        let r = 40;
        let res = solve(&k, &m, None, &options(r), None).unwrap();
        assert_eq!(res.eigenvalues.len(), r);
        assert_eq!(res.rigid_modes, 0);
        // The cube has 1-, 3- and 6-fold eigenvalues among the lowest 40.
        let six_fold = exact[..r]
            .windows(6)
            .any(|w| relative_error(w[0], w[5]) < 1e-12);
        assert!(six_fold, "test spectrum lacks a 6-fold eigenvalue");
        assert_spectrum(&res, &exact, 1e-9);
        assert!(
            res.residuals.iter().all(|&x| x < 1e-8),
            "{:?}",
            res.residuals
        );
        let ortho = m_orthonormality_error(&m, res.vectors.as_ref());
        assert!(ortho < 1e-10, "M-orthonormality {ortho:e}");
        let recomputed = relative_residuals(&k, &m, &res.eigenvalues, res.vectors.as_ref());
        assert!(recomputed.iter().all(|&x| x < 1e-8));
        eprintln!(
            "cube: {} block iterations, {} restarts, worst residual {:.1e}, ortho {ortho:.1e}",
            res.iterations,
            res.restarts,
            res.residuals.iter().cloned().fold(0.0, f64::max)
        );
    }

    #[test]
    fn box_laplacian_with_variable_diagonal_mass() {
        let dims = [7, 9, 11];
        let (k, m) = laplacian_pencil(dims, |i| 1.0 + 0.7 * ((i * 37 % 101) as f64 / 101.0));
        let exact = laplacian_spectrum(dims);
        let res = solve(&k, &m, None, &options(25), None).unwrap();
        assert_spectrum(&res, &exact, 1e-9);
        assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
        assert!(res.residuals.iter().all(|&x| x < 1e-8));
    }

    /// A free 3D spring network: nodes on an `nx × ny × nz` grid, axial springs to all 26
    /// neighbours (random stiffness), diagonal plus consistent edge mass. Returns (K, M, rigid)
    /// with the six rigid modes (translations, rotations about the origin, not orthonormal).
    fn spring_network(dims: [usize; 3]) -> (CsrMatrix, CsrMatrix, Mat<f64>) {
        let [nx, ny, nz] = dims;
        let nodes = nx * ny * nz;
        let id = |x: usize, y: usize, z: usize| x + nx * (y + ny * z);
        let pos = |i: usize| {
            [
                (i % nx) as f64,
                ((i / nx) % ny) as f64,
                (i / (nx * ny)) as f64,
            ]
        };
        let mut rng = SplitMix64::new(7);
        let (mut kt, mut mt) = (vec![], vec![]);
        for i in 0..nodes {
            let mass = 1.0 + 0.5 * rng.symmetric();
            for c in 0..3 {
                mt.push((3 * i + c, 3 * i + c, mass));
            }
        }
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    let i = id(x, y, z);
                    for (dx, dy, dz) in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1)]
                        .into_iter()
                        .chain([(0, 1, 1), (1, 1, 1), (1, -1, 0), (1, 0, -1), (0, 1, -1)])
                        .chain([(1, -1, -1), (1, 1, -1), (1, -1, 1)])
                    {
                        let (x2, y2, z2) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                        if x2 < 0 || y2 < 0 || z2 < 0 {
                            continue;
                        }
                        let (x2, y2, z2) = (x2 as usize, y2 as usize, z2 as usize);
                        if x2 >= nx || y2 >= ny || z2 >= nz {
                            continue;
                        }
                        let j = id(x2, y2, z2);
                        let (pi, pj) = (pos(i), pos(j));
                        let d: Vec<f64> = (0..3).map(|c| pj[c] - pi[c]).collect();
                        let len = d.iter().map(|v| v * v).sum::<f64>().sqrt();
                        let stiffness = 1.5 + rng.symmetric();
                        let edge_mass = 0.2 * (1.0 + 0.5 * rng.symmetric());
                        for a in 0..3 {
                            for c in 0..3 {
                                let kv = stiffness * d[a] * d[c] / (len * len);
                                kt.push((3 * i + a, 3 * i + c, kv));
                                kt.push((3 * j + a, 3 * j + c, kv));
                                kt.push((3 * i + a, 3 * j + c, -kv));
                                kt.push((3 * j + a, 3 * i + c, -kv));
                                let (md, mo) = if a == c {
                                    (edge_mass / 3.0, edge_mass / 6.0)
                                } else {
                                    (0.0, 0.0)
                                };
                                mt.push((3 * i + a, 3 * i + c, md));
                                mt.push((3 * j + a, 3 * j + c, md));
                                mt.push((3 * i + a, 3 * j + c, mo));
                                mt.push((3 * j + a, 3 * i + c, mo));
                            }
                        }
                    }
                }
            }
        }
        let n = 3 * nodes;
        let rigid = Mat::from_fn(n, 6, |row, mode| {
            let (node, c) = (row / 3, row % 3);
            let p = pos(node);
            match mode {
                0..=2 => f64::from(u8::from(c == mode)),
                _ => {
                    // Rotation about axis (mode − 3): ω × p.
                    let w = [0, 1, 2].map(|a| f64::from(u8::from(a == mode - 3)));
                    let cross = [
                        w[1] * p[2] - w[2] * p[1],
                        w[2] * p[0] - w[0] * p[2],
                        w[0] * p[1] - w[1] * p[0],
                    ];
                    cross[c]
                }
            }
        });
        (csr(n, &kt), csr(n, &mt), rigid)
    }

    #[test]
    fn free_spring_network_deflates_rigid_modes() {
        let (k, m, rigid) = spring_network([4, 5, 5]);
        assert_eq!(k.nrows, 300);
        let reference = dense_eigenvalues(&k, &m);
        let top = reference[reference.len() - 1];
        let null = reference.iter().filter(|l| l.abs() < 1e-10 * top).count();
        assert_eq!(null, 6, "test network must have exactly 6 zero modes");
        let r = 26;
        let res = solve(&k, &m, Some(rigid.as_ref()), &options(r), None).unwrap();
        assert_eq!(res.rigid_modes, 6);
        assert_eq!(&res.eigenvalues[..6], &[0.0; 6]);
        assert!(
            res.residuals[..6].iter().all(|&x| x < 1e-12),
            "{:?}",
            &res.residuals[..6]
        );
        assert_spectrum(&res, &reference[6..], 1e-9);
        assert!(res.residuals[6..].iter().all(|&x| x < 1e-8));
        let ortho = m_orthonormality_error(&m, res.vectors.as_ref());
        assert!(ortho < 1e-10, "M-orthonormality {ortho:e}");
        let worst = (6..r)
            .map(|j| relative_error(res.eigenvalues[j], reference[j]))
            .fold(0.0, f64::max);
        eprintln!(
            "springs: worst eigenvalue error {worst:.1e}, ortho {ortho:.1e}, {} iterations",
            res.iterations
        );
    }

    #[test]
    fn free_body_without_rigid_modes_still_converges() {
        let (k, m, _) = spring_network([4, 4, 5]);
        let reference = dense_eigenvalues(&k, &m);
        let res = solve(&k, &m, None, &options(16), None).unwrap();
        let top = reference[reference.len() - 1];
        assert!(res.eigenvalues[..6].iter().all(|l| l.abs() < 1e-9 * top));
        for (got, want) in res.eigenvalues[6..].iter().zip(&reference[6..16]) {
            assert!(relative_error(*got, *want) < 1e-9, "{got} vs {want}");
        }
        assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
    }

    /// A random sparse diagonally dominant SPD pencil with a non-diagonal M on K's pattern.
    fn random_pencil(n: usize, per_row: usize, seed: u64) -> (CsrMatrix, CsrMatrix) {
        let mut rng = SplitMix64::new(seed);
        let (mut kt, mut mt) = (vec![], vec![]);
        let (mut kd, mut md) = (vec![0.0; n], vec![0.0; n]);
        for i in 0..n {
            for _ in 0..per_row {
                let j = ((rng.symmetric() + 1.0) * 0.5 * n as f64) as usize % n;
                if j == i {
                    continue;
                }
                let (kv, mv) = (rng.symmetric(), 0.1 * rng.symmetric());
                for (t, d, v) in [(&mut kt, &mut kd, kv), (&mut mt, &mut md, mv)] {
                    t.push((i, j, v));
                    t.push((j, i, v));
                    d[i] += v.abs();
                    d[j] += v.abs();
                }
            }
        }
        for i in 0..n {
            kt.push((i, i, kd[i] + 0.55 + 0.45 * rng.symmetric()));
            mt.push((i, i, md[i] + 1.0 + 0.5 * rng.symmetric()));
        }
        (csr(n, &kt), csr(n, &mt))
    }

    #[test]
    fn random_spd_pencil_matches_dense() {
        let (k, m) = random_pencil(300, 4, 11);
        let reference = dense_eigenvalues(&k, &m);
        let res = solve(&k, &m, None, &options(20), None).unwrap();
        assert_spectrum(&res, &reference, 1e-9);
        assert!(res.residuals.iter().all(|&x| x < 1e-8));
        assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
        assert!(res.shift < 0.0 && -res.shift < 0.1 * res.eigenvalues[0]);
    }

    #[test]
    fn progress_reports_until_all_converged() {
        let (k, m, rigid) = spring_network([3, 4, 5]);
        let calls = std::cell::RefCell::new(vec![]);
        let record = |c: usize, w: usize| calls.borrow_mut().push((c, w));
        let res = solve(&k, &m, Some(rigid.as_ref()), &options(14), Some(&record)).unwrap();
        let calls = calls.into_inner();
        assert!(!calls.is_empty());
        assert!(calls.iter().all(|&(c, w)| w == 14 && (6..=14).contains(&c)));
        assert_eq!(calls.last(), Some(&(14, 14)));
        assert_eq!(res.restarts + 1, calls.len());
    }

    #[test]
    fn fixed_shift_and_block_size_are_honoured() {
        let dims = [6, 6, 7];
        let (k, m) = laplacian_pencil(dims, |_| 1.0);
        let exact = laplacian_spectrum(dims);
        let opts = ModalOptions {
            modes: 12,
            block_size: Some(4),
            shift: Some(-0.05),
            ..Default::default()
        };
        let res = solve(&k, &m, None, &opts, None).unwrap();
        assert_eq!(res.shift, -0.05);
        assert_eq!(res.block_size, 4);
        assert_spectrum(&res, &exact, 1e-9);
    }

    #[test]
    fn bad_input_is_rejected() {
        let (k, m) = laplacian_pencil([4, 4, 4], |_| 1.0);
        let invalid = |r: Result<ModalResult>| matches!(r, Err(Error::Invalid(_)));
        let (k5, _) = laplacian_pencil([5, 4, 4], |_| 1.0);
        assert!(invalid(solve(&k5, &m, None, &options(4), None)));
        let mut nan = k.clone();
        nan.data[3] = f64::NAN;
        assert!(invalid(solve(&nan, &m, None, &options(4), None)));
        let mut asym = k.clone();
        asym.data[1] *= 2.0;
        assert!(invalid(solve(&asym, &m, None, &options(4), None)));
        assert!(invalid(solve(&k, &m, None, &options(0), None)));
        assert!(invalid(solve(&k, &m, None, &options(65), None)));
        let mut opts = options(4);
        opts.tolerance = f64::NAN;
        assert!(invalid(solve(&k, &m, None, &opts, None)));
        // Rigid modes: wrong shape, more than the modes asked for, not in the null space of K.
        let ones = Mat::from_fn(64, 1, |_, _| 1.0);
        assert!(invalid(solve(
            &k,
            &m,
            Some(Mat::<f64>::zeros(63, 1).as_ref()),
            &options(4),
            None
        )));
        assert!(invalid(solve(
            &k,
            &m,
            Some(ones.as_ref()),
            &options(4),
            None
        )));
        let twice = Mat::from_fn(64, 2, |_, _| 1.0);
        let (kf, mf, rigid) = spring_network([3, 3, 3]);
        assert!(invalid(solve(
            &kf,
            &mf,
            Some(rigid.as_ref()),
            &options(4),
            None
        )));
        let dependent = Mat::from_fn(81, 2, |i, _| rigid[(i, 0)]);
        assert!(invalid(solve(
            &kf,
            &mf,
            Some(dependent.as_ref()),
            &options(8),
            None
        )));
        let _ = twice;
        // Too small a problem for the requested modes and block size.
        assert!(invalid(solve(&k, &m, None, &options(60), None)));
    }

    #[test]
    fn indefinite_stiffness_is_a_numerical_error() {
        let (mut k, m) = laplacian_pencil([5, 5, 5], |_| 1.0);
        for i in 0..k.nrows {
            let p = k.indptr[i]
                + k.indices[k.indptr[i]..k.indptr[i + 1]]
                    .binary_search(&i)
                    .unwrap();
            k.data[p] -= 3.0;
        }
        let err = solve(&k, &m, None, &options(6), None).unwrap_err();
        assert!(matches!(err, Error::Numerical(_)), "{err}");
        let mut m_bad = m.clone();
        m_bad.data.iter_mut().for_each(|v| *v = -*v);
        assert!(solve(&k, &m_bad, None, &options(6), None).is_err());
    }

    #[test]
    fn non_convergence_is_reported() {
        let (k, m) = laplacian_pencil([8, 8, 8], |_| 1.0);
        let opts = ModalOptions {
            modes: 40,
            max_iterations: 3,
            ..Default::default()
        };
        let err = solve(&k, &m, None, &opts, None).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, Error::Numerical(_)) && text.contains("/40"),
            "{text}"
        );
    }

    /// Kronecker pencil `K = L ⊗ S`, `M = I ⊗ T` (L: Dirichlet Laplacian on a grid, S, T dense
    /// SPD `dofs × dofs`): dense blocks like Q-GMLS kernels, spectrum `{λ_L μ_(S,T)}` known.
    fn kronecker_pencil(dims: [usize; 3], dofs: usize) -> (CsrMatrix, CsrMatrix, Vec<f64>) {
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

    #[test]
    fn dense_blocks_with_different_mass_pattern() {
        let (k, m, exact) = kronecker_pencil([4, 4, 5], 6);
        let res = solve(&k, &m, None, &options(24), None).unwrap();
        assert_spectrum(&res, &exact, 1e-9);
        assert!(m_orthonormality_error(&m, res.vectors.as_ref()) < 1e-10);
    }

    #[test]
    fn badly_scaled_initial_shift_is_corrected() {
        // One nearly pinned DOF makes max K_ii/M_ii ≈ 1e9, so σ₀ ≈ −1e3 ≫ the wanted λ ≲ 3.
        let (mut k, m) = laplacian_pencil([6, 6, 6], |_| 1.0);
        k.data[0] += 1e9;
        let reference = dense_eigenvalues(&k, &m);
        let res = solve(&k, &m, None, &options(12), None).unwrap();
        // Re-chosen from the Ritz estimate of λ_12 (an upper bound): small against the spectrum.
        assert!(res.shift < 0.0 && -res.shift < SHIFT_MAX_FRACTION * reference[0]);
        assert_spectrum(&res, &reference, 1e-9);
        assert!(res.residuals.iter().all(|&x| x < 1e-8));
    }

    /// `cargo test --release -p pienerf-precompute --lib modal::tests::benchmark -- --ignored
    /// --nocapture`: 30,000 DOFs in dense 30 × 30 blocks, 210 non-zeros per row, r = 30.
    #[test]
    #[ignore]
    fn benchmark_30k_dofs() {
        let t = Instant::now();
        let (k, m, exact) = kronecker_pencil([10, 10, 10], 30);
        eprintln!(
            "pencil: n = {}, nnz(K) = {} ({} per row), built in {:.2} s",
            k.nrows,
            k.nnz(),
            k.nnz() / k.nrows,
            t.elapsed().as_secs_f64()
        );
        let t = Instant::now();
        let res = solve(&k, &m, None, &options(30), None).unwrap();
        let total = t.elapsed().as_secs_f64();
        let worst_eig = (0..30)
            .map(|j| relative_error(res.eigenvalues[j], exact[j]))
            .fold(0.0, f64::max);
        let worst_res = res.residuals.iter().cloned().fold(0.0, f64::max);
        let ortho = m_orthonormality_error(&m, res.vectors.as_ref());
        eprintln!(
            "r = 30: factor {:.2} s, iterate {:.2} s, total {total:.2} s; {} block iterations, \
             {} restarts, shift {:.3e}; worst eigenvalue error {worst_eig:.1e}, worst residual \
             {worst_res:.1e}, M-orthonormality {ortho:.1e}",
            res.seconds_factor, res.seconds_iterate, res.iterations, res.restarts, res.shift
        );
        assert!(worst_eig < 1e-9 && worst_res < 1e-8 && ortho < 1e-10);
    }
}
