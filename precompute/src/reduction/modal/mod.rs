//! Modal analysis: the lowest eigenpairs of the generalized symmetric problem `K φ = λ M φ`
//! (DESIGN §4). `K` (stiffness, N/m-like units) is symmetric positive semi-definite, `M` (mass) is
//! symmetric positive definite; both are sparse [`CsrMatrix`] with full symmetric storage. `λ` is
//! an angular frequency squared (s⁻²); the natural frequency is `f = √λ / 2π` Hz.
//!
//! # Method
//! Thick-restart block Lanczos (a block Krylov–Schur iteration) with full M-reorthogonalisation on
//! the shift-inverted operator `T = (K − σM)⁻¹ M`, which is self-adjoint in the M inner product and
//! maps an eigenpair `(λ, φ)` to `(θ = 1/(λ − σ), φ)`: the lowest λ become the largest, best
//! separated θ. `K − σM` is factorised once per shift by the sparse Cholesky `LLᵀ` of
//! [`crate::linalg::cholesky::ShiftedCholesky`]; the symbolic analysis (ordering, elimination
//! tree) is done once. Blocks of `b` vectors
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

use std::time::Instant;

use faer::{Mat, MatRef};
use pienerf_runtime::math::sparse::CsrMatrix;

use crate::Result;
use crate::linalg::cholesky::ShiftedCholesky;
use crate::linalg::csr::{csr_mul_mat, without_zeros};

use deflation::Deflation;
use lanczos::{ElasticModes, Lanczos, LanczosSizes};
use pencil::{factorize_pencil, initial_shift, norm_1, validate_options, validate_pencil};

mod deflation;
mod lanczos;
mod pencil;
pub mod testing;
#[cfg(test)]
mod tests;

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
///
/// [`Error::Invalid`]: crate::Error::Invalid
/// [`Error::Numerical`]: crate::Error::Numerical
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
    let mut factor = ShiftedCholesky::analyse(k, m)?;
    let mut shift = match opts.shift {
        Some(s) => s,
        None => initial_shift(k, m),
    };
    factorize_pencil(&mut factor, shift)?;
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
        shift = factor.shift();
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
