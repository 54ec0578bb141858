//! Q-GMLS shape functions (seed §A) evaluated at integration points.
//!
//! # DOF layout (fixed; the assembly, export and tests rely on it)
//! Each kernel i carries S "slots" (S = 10 for [`Basis::Quadratic`], 4 for [`Basis::Linear`]),
//! each slot a 3-vector (x, y, z components), so 3S DOFs per kernel. Global DOF index:
//! `(i·S + a)·3 + c`. Slot meaning, with r_i the kernel's support radius (so every DOF has
//! units of length):
//! - a = 0: displacement u(x_i)
//! - a = 1, 2, 3: r_i ∂u/∂x, r_i ∂u/∂y, r_i ∂u/∂z at x_i
//! - a = 4..9 (quadratic only): r_i² ∂²u/∂x², ∂²u/∂x∂y, ∂²u/∂x∂z, ∂²u/∂y², ∂²u/∂y∂z, ∂²u/∂z²
//!
//! The interpolated field is `u(x) = Σ_i Σ_a N_i^a(x) q_{i,a}`.
//!
//! # The fit
//! Kernel i has weight `w_i(x) = W((x − x_i)/r_i)`, `W(d) = (1 − |d|²)³` for |d| < 1, else 0
//! (C² at the support boundary). Its S×S *functional matrix* `P_i` has as rows the slot
//! functionals applied to the monomials `p`: row 0 = `p(x_i)`, rows 1–3 = `r_i ∂_j p(x_i)`, rows
//! 4–9 = `r_i² ∂_j∂_k p(x_i)` in the slot order above. The GMLS fit at x minimises
//! `Σ_i w_i(x) |P_i a − q_i|²`, so with `G(x) = Σ_i w_i P_iᵀP_i` and `b(x) = G⁻¹p(x)`:
//! `N_i^a(x) = w_i(x) (P_i b(x))_a`. Derivatives follow from
//! `b_,j = G⁻¹(p_,j − G_,j b)` and `b_,jk = G⁻¹(p_,jk − G_,jk b − G_,j b_,k − G_,k b_,j)`.
//!
//! The monomials are taken in a local frame centred at the evaluation point X and scaled by
//! the mean radius s of the covering kernels, `p̂(y) = p((y − X)/s)`. The MLS result does not
//! depend on that choice (it changes the basis by an invertible linear map), but it keeps G
//! well conditioned and makes the shape functions invariant to translating or scaling the
//! scene. All derivatives are taken in the scaled coordinates ξ = (x − X)/s and converted.

use crate::meshless::kernel_index::KernelIndex;
use crate::meshless::kernels::Kernels;
use crate::{Error, Result};
use nalgebra::{Cholesky, SMatrix, SVector};
use rayon::prelude::*;

/// Polynomial basis of the GMLS fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Basis {
    /// 10 monomials up to degree 2, 30 DOFs per kernel.
    #[default]
    Quadratic,
    /// 4 monomials up to degree 1, 12 DOFs per kernel (for the locking comparison).
    Linear,
}

impl Basis {
    /// Slots (scalar shape functions) per kernel: 10 or 4.
    pub fn slots(self) -> usize {
        match self {
            Basis::Quadratic => 10,
            Basis::Linear => 4,
        }
    }
    /// DOFs per kernel: 3 × slots.
    pub fn dofs_per_kernel(self) -> usize {
        3 * self.slots()
    }
}

/// Shape functions at every IP, stored sparsely: IP k is covered by kernels
/// `kernel_index[offset[k]..offset[k+1]]`; each such (IP, kernel) pair is an *entry* e.
///
/// - `value[e·S + a]` = N_i^a(X_k) (dimensionless)
/// - `gradient[(e·S + a)·3 + j]` = ∂N_i^a/∂x_j (1/m)
/// - `hessian[(e·S + a)·9 + 3j + l]` = ∂²N_i^a/∂x_j∂x_l (1/m², full symmetric 3×3)
#[derive(Clone, Debug, Default)]
pub struct ShapeFunctions {
    pub basis: Basis,
    pub offset: Vec<usize>,
    pub kernel_index: Vec<u32>,
    pub value: Vec<f64>,
    pub gradient: Vec<f64>,
    pub hessian: Vec<f64>,
}

impl ShapeFunctions {
    /// Number of IPs.
    pub fn ip_count(&self) -> usize {
        self.offset.len().saturating_sub(1)
    }
    /// Entry range of IP k.
    pub fn entries(&self, k: usize) -> std::ops::Range<usize> {
        self.offset[k]..self.offset[k + 1]
    }
}

/// Largest accepted condition number (2-norm, λ_max/λ_min) of the scaled moment matrix G; an IP
/// whose G is worse is rejected, because its shape functions would lose more than ~12 of the 16
/// significant digits.
pub const MAX_CONDITION: f64 = 1e12;

/// Index pairs (j, k), j ≤ k, of the second-derivative slots and monomials, in slot order
/// (xx, xy, xz, yy, yz, zz).
const PAIRS: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];

/// IPs per parallel task in [`shape_functions`] (large enough to amortise scheduling).
const POINTS_PER_TASK: usize = 64;

/// Jacobi sweeps of the eigenvalue solver behind the condition number (it converges
/// quadratically; 10×10 SPD matrices need 5–7).
const JACOBI_MAX_SWEEPS: usize = 30;

/// Jacobi stops when the off-diagonal Frobenius norm is below this fraction of the diagonal's.
const JACOBI_TOLERANCE: f64 = 1e-15;

/// Statistics of an evaluation of the shape functions over a point set.
#[derive(Clone, Debug, PartialEq)]
pub struct CoverageReport {
    /// Fewest kernels covering any point.
    pub min: usize,
    /// Median number of covering kernels.
    pub median: usize,
    /// Most kernels covering any point.
    pub max: usize,
    /// Mean number of covering kernels (= entries per point).
    pub mean: f64,
    /// Largest condition number (λ_max/λ_min) of the scaled moment matrix G over all points.
    pub worst_condition: f64,
    /// Index of the point with the worst condition number.
    pub worst_point: usize,
}

/// Shape functions of the kernels covering one point, in the layout of [`ShapeFunctions`] with
/// local entries e = 0..kernels.len().
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointShape {
    /// Covering kernels, ascending.
    pub kernels: Vec<u32>,
    /// `value[e·S + a]` = N^a of kernel `kernels[e]`.
    pub value: Vec<f64>,
    /// `gradient[(e·S + a)·3 + j]` = ∂N^a/∂x_j (1/m).
    pub gradient: Vec<f64>,
    /// `hessian[(e·S + a)·9 + 3j + l]` = ∂²N^a/∂x_j∂x_l (1/m²).
    pub hessian: Vec<f64>,
    /// Condition number of the scaled moment matrix G.
    pub condition: f64,
}

/// Q-GMLS shape functions of `kernels` at every point (metres), in parallel.
///
/// Fails with [`Error::Invalid`] on bad kernels, a non-finite point, a point covered by no
/// kernel, or one whose moment matrix is singular or has a condition number above
/// [`MAX_CONDITION`]; the message names the first such point, its position and its coverage.
pub fn shape_functions(
    kernels: &Kernels,
    points: &[[f64; 3]],
    basis: Basis,
) -> Result<(ShapeFunctions, CoverageReport)> {
    shape_functions_restricted(kernels, points, basis, None)
}

/// [`shape_functions`] where point k may only use the kernels in `allowed[k]` (ascending; e.g.
/// the connected supports of [`crate::meshless::supports`]), unless fewer than
/// [`MIN_RESTRICTED_COVERAGE`] of its covering kernels are allowed.
pub fn shape_functions_restricted(
    kernels: &Kernels,
    points: &[[f64; 3]],
    basis: Basis,
    allowed: Option<&[Vec<u32>]>,
) -> Result<(ShapeFunctions, CoverageReport)> {
    if let Some(a) = allowed
        && a.len() != points.len()
    {
        return Err(Error::Invalid(format!(
            "shape functions: {} allowed-kernel lists for {} points",
            a.len(),
            points.len()
        )));
    }
    if points.is_empty() {
        return Err(Error::Invalid("shape functions: no points".into()));
    }
    if let Some(k) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::Invalid(format!(
            "shape functions: point {k} has a non-finite position {:?}",
            points[k]
        )));
    }
    let index = kernels.index()?;
    match basis {
        Basis::Quadratic => fill::<10>(&index, points, allowed, basis),
        Basis::Linear => fill::<4>(&index, points, allowed, basis),
    }
}

/// Fewest connected kernels an IP must keep for the restriction of
/// [`shape_functions_restricted`] to apply; below it the IP keeps all Euclidean kernels.
pub const MIN_RESTRICTED_COVERAGE: usize = 4;

/// The kernels covering x (ascending), restricted to `allowed` (ascending) when given and when
/// at least [`MIN_RESTRICTED_COVERAGE`] of them remain.
fn covering_allowed(index: &KernelIndex, x: [f64; 3], allowed: Option<&[u32]>, out: &mut Vec<u32>) {
    index.covering(x, out);
    if let Some(allowed) = allowed {
        let kept = out
            .iter()
            .filter(|i| allowed.binary_search(i).is_ok())
            .count();
        if kept >= MIN_RESTRICTED_COVERAGE {
            out.retain(|i| allowed.binary_search(i).is_ok());
        }
    }
}

/// Shape functions at one arbitrary point x (metres); `None` where x is covered by no kernel or
/// the fit is singular or too ill-conditioned (see [`MAX_CONDITION`]).
pub fn evaluate_at(index: &KernelIndex, basis: Basis, x: [f64; 3]) -> Option<PointShape> {
    match basis {
        Basis::Quadratic => evaluate_point::<10>(index, x),
        Basis::Linear => evaluate_point::<4>(index, x),
    }
}

/// Interpolates a displacement field at IP k from the global DOF vector `q` (layout
/// `(i·S + a)·3 + c`, length ≥ kernels × 3S): returns `u[c]`, `∂u_c/∂x_j` as `grad[c][j]` and
/// `∂²u_c/∂x_j∂x_l` as `hess[c][j][l]`. Panics if k or `q` is out of range (internal data).
#[allow(clippy::type_complexity)]
pub fn interpolate(
    sf: &ShapeFunctions,
    k: usize,
    q: &[f64],
) -> ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]) {
    let s = sf.basis.slots();
    let mut u = [0.0; 3];
    let mut grad = [[0.0; 3]; 3];
    let mut hess = [[[0.0; 3]; 3]; 3];
    for e in sf.entries(k) {
        let i = sf.kernel_index[e] as usize;
        for a in 0..s {
            let n = e * s + a;
            let dof = &q[(i * s + a) * 3..(i * s + a) * 3 + 3];
            let g = &sf.gradient[n * 3..n * 3 + 3];
            let h = &sf.hessian[n * 9..n * 9 + 9];
            for c in 0..3 {
                u[c] += sf.value[n] * dof[c];
                for (j, row) in hess[c].iter_mut().enumerate() {
                    grad[c][j] += g[j] * dof[c];
                    for (l, v) in row.iter_mut().enumerate() {
                        *v += h[3 * j + l] * dof[c];
                    }
                }
            }
        }
    }
    (u, grad, hess)
}

/// Global DOF vector (layout `(i·S + a)·3 + c`) that sets each kernel's slots from a field:
/// `f(x)` returns the value `u[c]`, gradient `grad[c][j] = ∂u_c/∂x_j` and Hessian
/// `hess[c][j][l] = ∂²u_c/∂x_j∂x_l`, scaled by r_i and r_i² as in the slot definition.
#[allow(clippy::type_complexity)]
pub fn dofs_from_field(
    kernels: &Kernels,
    basis: Basis,
    f: impl Fn([f64; 3]) -> ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]),
) -> Vec<f64> {
    let s = basis.slots();
    let mut q = vec![0.0; kernels.len() * s * 3];
    for (i, (&x, &r)) in kernels.position.iter().zip(&kernels.radius).enumerate() {
        let (u, grad, hess) = f(x);
        let slot = |a: usize, c: usize| (i * s + a) * 3 + c;
        for c in 0..3 {
            q[slot(0, c)] = u[c];
            for j in 0..3 {
                q[slot(1 + j, c)] = r * grad[c][j];
            }
            if s > 4 {
                for (m, &(j, l)) in PAIRS.iter().enumerate() {
                    q[slot(4 + m, c)] = r * r * hess[c][j][l];
                }
            }
        }
    }
    q
}

/// Why the fit failed at a point.
#[derive(Clone, Copy, Debug)]
enum Failure {
    Uncovered,
    Singular { coverage: usize },
    IllConditioned { coverage: usize, condition: f64 },
}

impl Failure {
    fn into_error(self, k: usize, x: [f64; 3]) -> Error {
        let what = match self {
            Failure::Uncovered => "is covered by no kernel".to_string(),
            Failure::Singular { coverage } => {
                format!("has a singular moment matrix ({coverage} covering kernels)")
            }
            Failure::IllConditioned {
                coverage,
                condition,
            } => format!(
                "has an ill-conditioned moment matrix (condition {condition:.3e} > {MAX_CONDITION:.0e}, {coverage} covering kernels)"
            ),
        };
        Error::Invalid(format!(
            "Q-GMLS: point {k} at ({:.6}, {:.6}, {:.6}) {what}",
            x[0], x[1], x[2]
        ))
    }
}

/// Per-kernel quantities of one fit, in the scaled coordinates ξ.
#[derive(Clone, Copy)]
struct Term<const S: usize> {
    /// Functional matrix P_i.
    p: SMatrix<f64, S, S>,
    /// w_i, ∂w_i/∂ξ_j, ∂²w_i/∂ξ_j∂ξ_k (PAIRS order).
    w: f64,
    dw: [f64; 3],
    ddw: [f64; 6],
    /// P_i b, P_i b_,j, P_i b_,jk.
    c: SVector<f64, S>,
    cd: [SVector<f64, S>; 3],
    cdd: [SVector<f64, S>; 6],
}

/// Reusable per-thread buffers, so the per-point work allocates nothing once warm.
struct Scratch<const S: usize> {
    covering: Vec<u32>,
    terms: Vec<Term<S>>,
}

impl<const S: usize> Scratch<S> {
    fn new() -> Self {
        Self {
            covering: Vec::new(),
            terms: Vec::new(),
        }
    }
}

/// Result of a fit: the length scale s of the local frame and the condition number of G.
#[derive(Clone, Copy)]
struct Fit {
    scale: f64,
    condition: f64,
}

/// `W(d) = (1 − |d|²)³`, `∂W/∂d_j` and `∂²W/∂d_j∂d_k` (PAIRS order); zero outside |d| < 1.
fn weight_jet(d: [f64; 3]) -> (f64, [f64; 3], [f64; 6]) {
    let q = (1.0 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])).max(0.0);
    let q2 = q * q;
    let dw = d.map(|v| -6.0 * v * q2);
    let ddw = PAIRS.map(|(j, k)| 24.0 * d[j] * d[k] * q - if j == k { 6.0 * q2 } else { 0.0 });
    (q2 * q, dw, ddw)
}

/// Second-derivative factor of the monomial of pair m: ∂_j∂_k(ξ_j ξ_k) = 2 if j = k, else 1.
fn pair_factor(m: usize) -> f64 {
    let (j, k) = PAIRS[m];
    if j == k { 2.0 } else { 1.0 }
}

/// Functional matrix of a kernel at ξ (scaled coordinates) with scaled radius ρ: row 0 =
/// p(ξ), rows 1–3 = ρ ∂_j p(ξ), rows 4–9 = ρ² ∂_j∂_k p(ξ); columns are the first S monomials
/// of [1, ξx, ξy, ξz, ξx², ξxξy, ξxξz, ξy², ξyξz, ξz²].
fn functional_matrix<const S: usize>(xi: [f64; 3], rho: f64) -> SMatrix<f64, S, S> {
    let mut p = SMatrix::<f64, S, S>::zeros();
    p[(0, 0)] = 1.0;
    for j in 0..3 {
        p[(0, 1 + j)] = xi[j];
        p[(1 + j, 1 + j)] = rho;
    }
    if S > 4 {
        for (m, &(j, k)) in PAIRS.iter().enumerate() {
            let col = 4 + m;
            p[(0, col)] = xi[j] * xi[k];
            // ∂_a(ξ_j ξ_k) = δ_aj ξ_k + δ_ak ξ_j
            p[(1 + j, col)] += rho * xi[k];
            p[(1 + k, col)] += rho * xi[j];
            p[(col, col)] = rho * rho * pair_factor(m);
        }
    }
    p
}

/// Fits the GMLS at x: fills `scratch.terms` (in `scratch.covering` order) with weights and
/// the vectors P_i b, P_i b_,j, P_i b_,jk.
fn fit<const S: usize>(
    index: &KernelIndex,
    x: [f64; 3],
    allowed: Option<&[u32]>,
    scratch: &mut Scratch<S>,
) -> Result<Fit, Failure> {
    covering_allowed(index, x, allowed, &mut scratch.covering);
    let coverage = scratch.covering.len();
    if coverage == 0 {
        return Err(Failure::Uncovered);
    }
    let scale = scratch
        .covering
        .iter()
        .map(|&i| index.radius()[i as usize])
        .sum::<f64>()
        / coverage as f64;
    scratch.terms.clear();
    let mut g = SMatrix::<f64, S, S>::zeros();
    for &i in &scratch.covering {
        let (xk, r) = (index.position()[i as usize], index.radius()[i as usize]);
        let xi = [0, 1, 2].map(|j| (xk[j] - x[j]) / scale);
        let rho = r / scale;
        let (w, dw, ddw) = weight_jet([0, 1, 2].map(|j| (x[j] - xk[j]) / r));
        let p = functional_matrix::<S>(xi, rho);
        g += p.tr_mul(&p) * w;
        scratch.terms.push(Term {
            p,
            w,
            dw: dw.map(|v| v / rho),
            ddw: ddw.map(|v| v / (rho * rho)),
            c: SVector::zeros(),
            cd: [SVector::zeros(); 3],
            cdd: [SVector::zeros(); 6],
        });
    }
    let condition = condition_number(&g);
    if !condition.is_finite() {
        return Err(Failure::Singular { coverage });
    }
    if condition > MAX_CONDITION {
        return Err(Failure::IllConditioned {
            coverage,
            condition,
        });
    }
    let chol = Cholesky::new(g).ok_or(Failure::Singular { coverage })?;
    solve_derivatives(&chol, &mut scratch.terms);
    Ok(Fit { scale, condition })
}

/// Given the Cholesky factor of G, computes b and its first and second derivatives in ξ (at
/// ξ = 0, where p = e_0, p_,j = e_{1+j}, p_,jk = pair_factor·e_{4+m}) and stores P_i times each.
fn solve_derivatives<const S: usize>(
    chol: &Cholesky<f64, nalgebra::Const<S>>,
    terms: &mut [Term<S>],
) {
    let unit = |k: usize, v: f64| {
        let mut e = SVector::<f64, S>::zeros();
        if k < S {
            e[k] = v;
        }
        e
    };
    let b = chol.solve(&unit(0, 1.0));
    let mut gb = [SVector::<f64, S>::zeros(); 3];
    for t in terms.iter_mut() {
        t.c = t.p * b;
        let ptc = t.p.tr_mul(&t.c);
        for (g, &dw) in gb.iter_mut().zip(&t.dw) {
            *g += ptc * dw;
        }
    }
    let bd = [0, 1, 2].map(|j| chol.solve(&(unit(1 + j, 1.0) - gb[j])));
    let mut h = [SVector::<f64, S>::zeros(); 6];
    for t in terms.iter_mut() {
        t.cd = bd.map(|v| t.p * v);
        for (m, &(j, k)) in PAIRS.iter().enumerate() {
            let v = t.c * t.ddw[m] + t.cd[k] * t.dw[j] + t.cd[j] * t.dw[k];
            h[m] += t.p.tr_mul(&v);
        }
    }
    let bdd = [0, 1, 2, 3, 4, 5].map(|m| chol.solve(&(unit(4 + m, pair_factor(m)) - h[m])));
    for t in terms.iter_mut() {
        t.cdd = bdd.map(|v| t.p * v);
    }
}

/// Writes the shape functions of a successful fit into the entry slices of one point (lengths
/// m·S, m·S·3, m·S·9 for m covering kernels), converting ξ-derivatives to x-derivatives.
fn write_entries<const S: usize>(
    terms: &[Term<S>],
    scale: f64,
    value: &mut [f64],
    gradient: &mut [f64],
    hessian: &mut [f64],
) {
    let (inv, inv2) = (1.0 / scale, 1.0 / (scale * scale));
    for (e, t) in terms.iter().enumerate() {
        for a in 0..S {
            let n = e * S + a;
            value[n] = t.w * t.c[a];
            for j in 0..3 {
                gradient[n * 3 + j] = (t.dw[j] * t.c[a] + t.w * t.cd[j][a]) * inv;
            }
            for (m, &(j, k)) in PAIRS.iter().enumerate() {
                let d2 = t.ddw[m] * t.c[a]
                    + t.dw[j] * t.cd[k][a]
                    + t.dw[k] * t.cd[j][a]
                    + t.w * t.cdd[m][a];
                hessian[n * 9 + 3 * j + k] = d2 * inv2;
                hessian[n * 9 + 3 * k + j] = d2 * inv2;
            }
        }
    }
}

fn evaluate_point<const S: usize>(index: &KernelIndex, x: [f64; 3]) -> Option<PointShape> {
    if !x.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut scratch = Scratch::<S>::new();
    let fit = fit(index, x, None, &mut scratch).ok()?;
    let m = scratch.covering.len();
    let mut shape = PointShape {
        kernels: scratch.covering.clone(),
        value: vec![0.0; m * S],
        gradient: vec![0.0; m * S * 3],
        hessian: vec![0.0; m * S * 9],
        condition: fit.condition,
    };
    write_entries(
        &scratch.terms,
        fit.scale,
        &mut shape.value,
        &mut shape.gradient,
        &mut shape.hessian,
    );
    Some(shape)
}

/// The output slices of one parallel task: points `first..first + count`.
struct Chunk<'a> {
    first: usize,
    count: usize,
    kernel_index: &'a mut [u32],
    value: &'a mut [f64],
    gradient: &'a mut [f64],
    hessian: &'a mut [f64],
}

/// Splits the output arrays into per-task chunks of [`POINTS_PER_TASK`] points.
fn split_chunks<'a, const S: usize>(
    offset: &[usize],
    mut kernel_index: &'a mut [u32],
    mut value: &'a mut [f64],
    mut gradient: &'a mut [f64],
    mut hessian: &'a mut [f64],
) -> Vec<Chunk<'a>> {
    let n = offset.len() - 1;
    let mut chunks = Vec::with_capacity(n.div_ceil(POINTS_PER_TASK));
    for first in (0..n).step_by(POINTS_PER_TASK) {
        let count = POINTS_PER_TASK.min(n - first);
        let m = offset[first + count] - offset[first];
        let (ki, rest) = std::mem::take(&mut kernel_index).split_at_mut(m);
        kernel_index = rest;
        let (v, rest) = std::mem::take(&mut value).split_at_mut(m * S);
        value = rest;
        let (g, rest) = std::mem::take(&mut gradient).split_at_mut(m * S * 3);
        gradient = rest;
        let (h, rest) = std::mem::take(&mut hessian).split_at_mut(m * S * 9);
        hessian = rest;
        chunks.push(Chunk {
            first,
            count,
            kernel_index: ki,
            value: v,
            gradient: g,
            hessian: h,
        });
    }
    chunks
}

/// Fits every point of a chunk; returns the worst (condition, point) or the first failure.
fn fill_chunk<const S: usize>(
    index: &KernelIndex,
    points: &[[f64; 3]],
    allowed: Option<&[Vec<u32>]>,
    offset: &[usize],
    scratch: &mut Scratch<S>,
    chunk: Chunk<'_>,
) -> Result<(f64, usize), (usize, Failure)> {
    let mut worst = (0.0f64, chunk.first);
    let base = offset[chunk.first];
    for k in chunk.first..chunk.first + chunk.count {
        let mask = allowed.map(|a| a[k].as_slice());
        let fit = fit(index, points[k], mask, scratch).map_err(|f| (k, f))?;
        if fit.condition > worst.0 {
            worst = (fit.condition, k);
        }
        let e = offset[k] - base..offset[k + 1] - base;
        chunk.kernel_index[e.clone()].copy_from_slice(&scratch.covering);
        write_entries(
            &scratch.terms,
            fit.scale,
            &mut chunk.value[e.start * S..e.end * S],
            &mut chunk.gradient[e.start * S * 3..e.end * S * 3],
            &mut chunk.hessian[e.start * S * 9..e.end * S * 9],
        );
    }
    Ok(worst)
}

fn fill<const S: usize>(
    index: &KernelIndex,
    points: &[[f64; 3]],
    allowed: Option<&[Vec<u32>]>,
    basis: Basis,
) -> Result<(ShapeFunctions, CoverageReport)> {
    let counts: Vec<usize> = points
        .par_iter()
        .enumerate()
        .map_init(Vec::new, |buf, (k, &x)| {
            covering_allowed(index, x, allowed.map(|a| a[k].as_slice()), buf);
            buf.len()
        })
        .collect();
    if let Some(k) = counts.iter().position(|&c| c == 0) {
        return Err(Failure::Uncovered.into_error(k, points[k]));
    }
    let mut offset = Vec::with_capacity(points.len() + 1);
    offset.push(0);
    for &c in &counts {
        offset.push(offset[offset.len() - 1] + c);
    }
    let total = offset[points.len()];
    let mut sf = ShapeFunctions {
        basis,
        offset,
        kernel_index: vec![0; total],
        value: vec![0.0; total * S],
        gradient: vec![0.0; total * S * 3],
        hessian: vec![0.0; total * S * 9],
    };
    let chunks = split_chunks::<S>(
        &sf.offset,
        &mut sf.kernel_index,
        &mut sf.value,
        &mut sf.gradient,
        &mut sf.hessian,
    );
    let offset = &sf.offset;
    let results: Vec<_> = chunks
        .into_par_iter()
        .map_init(Scratch::<S>::new, |scratch, chunk| {
            fill_chunk(index, points, allowed, offset, scratch, chunk)
        })
        .collect();
    let mut worst = (0.0f64, 0usize);
    for r in results {
        let (cond, k) = r.map_err(|(k, f)| f.into_error(k, points[k]))?;
        if cond > worst.0 {
            worst = (cond, k);
        }
    }
    let report = coverage_report(&counts, worst);
    Ok((sf, report))
}

fn coverage_report(counts: &[usize], worst: (f64, usize)) -> CoverageReport {
    let mut sorted = counts.to_vec();
    sorted.sort_unstable();
    CoverageReport {
        min: sorted[0],
        median: sorted[sorted.len() / 2],
        max: sorted[sorted.len() - 1],
        mean: counts.iter().sum::<usize>() as f64 / counts.len() as f64,
        worst_condition: worst.0,
        worst_point: worst.1,
    }
}

/// Condition number λ_max/λ_min of a symmetric matrix by cyclic Jacobi rotations (accurate for
/// SPD matrices); infinite when the matrix is not positive definite.
fn condition_number<const S: usize>(g: &SMatrix<f64, S, S>) -> f64 {
    let mut a = *g;
    for _ in 0..JACOBI_MAX_SWEEPS {
        let diag: f64 = (0..S).map(|i| a[(i, i)] * a[(i, i)]).sum();
        let off: f64 = (0..S)
            .flat_map(|i| (0..i).map(move |j| (i, j)))
            .map(|(i, j)| a[(i, j)] * a[(i, j)])
            .sum();
        if off <= JACOBI_TOLERANCE * JACOBI_TOLERANCE * diag {
            break;
        }
        for p in 0..S {
            for q in p + 1..S {
                jacobi_rotate(&mut a, p, q);
            }
        }
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..S {
        lo = lo.min(a[(i, i)]);
        hi = hi.max(a[(i, i)]);
    }
    if lo > 0.0 && hi.is_finite() {
        hi / lo
    } else {
        f64::INFINITY
    }
}

/// One Jacobi rotation A ← JᵀAJ that zeroes A[p, q] (Numerical Recipes' stable form).
fn jacobi_rotate<const S: usize>(a: &mut SMatrix<f64, S, S>, p: usize, q: usize) {
    let apq = a[(p, q)];
    if apq == 0.0 {
        return;
    }
    let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
    let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
    let c = 1.0 / (t * t + 1.0).sqrt();
    let s = t * c;
    for k in 0..S {
        let (akp, akq) = (a[(k, p)], a[(k, q)]);
        a[(k, p)] = c * akp - s * akq;
        a[(k, q)] = s * akp + c * akq;
    }
    for k in 0..S {
        let (apk, aqk) = (a[(p, k)], a[(q, k)]);
        a[(p, k)] = c * apk - s * aqk;
        a[(q, k)] = s * apk + c * aqk;
    }
}

#[cfg(test)]
mod tests;
