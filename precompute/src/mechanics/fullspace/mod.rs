//! The full-space nonlinear reference: the cuboid-integrated hyperelastic energy on all 3·S·n
//! Q-GMLS DOFs, its exact force and sparse tangent, static equilibrium by Newton with line
//! search, and implicit time steps. It is the oracle that reduced simulations are judged by; it
//! need not be fast, it must be right.
//!
//! # Energy
//! For a DOF vector q (metres, the layout of [`crate::meshless::qgmls`]) the displacement at IP k is
//! `u(X_k) = Σ N_β(X_k) q_β` (β runs over the slots of the kernels covering k). Its kinematics
//! are `F = I + ∇u` and `D_l[c][j] = ∂²u_c/∂X_j∂X_l`, and
//!
//! `U(q) = Σ_k U_k(F_k, D_k) + Σ_pinned κ_k |u(X_k)|²/2`
//!
//! with `U_k` from [`pienerf_runtime::sim::material`] (the flat 36-vector `v` of that module) and
//! `κ_k` = [`assembly::pin_penalty`]. For Neo-Hookean the tangent at q = 0 is exactly the
//! stiffness K of [`crate::mechanics::assembly`] (tested). The chain rule runs through the per-IP Jacobian
//! `J_k = ∂v/∂q`: slot β, component c moves `v[3c + j]` by `∂_j N_β` and `v[9 + 9l + 3c + j]` by
//! `∂_j∂_l N_β`, twelve entries per (β, c). Force `∇U = Σ_k J_kᵀ ∇_v U_k + pins`, tangent
//! `∇²U = Σ_k J_kᵀ ∇²_v U_k J_k + pins`, assembled into the block pattern of K (kernel pairs that
//! share an IP), one kernel's row block per rayon task.
//!
//! # Static equilibrium ([`NonlinearModel::solve_static`])
//! Minimises `Π(q) = U(q) − λ fᵀq` for load factors λ rising to 1 in increments (`load_steps`
//! equal ones; an increment whose Newton iteration fails is halved, up to `max_bisections`
//! times), by the runtime's Newton minimiser [`pienerf_runtime::sim::newton`] with
//! [`NEWTON_OPTIONS`]. Each Newton step solves `A δ = −∇Π` with the sparse Cholesky of
//! [`crate::linalg::cholesky`] (symbolic analysis once, numeric factorisation per iteration).
//! If `A = ∇²Π` is not positive definite the factorisation is retried on `A + τ diag(A)` with
//! `τ` = [`SHIFT_INITIAL`], multiplied by [`SHIFT_GROWTH`] per retry up to [`SHIFT_MAX`] (a
//! Levenberg–Marquardt style Jacobi-scaled shift, which keeps δ a descent direction). The step
//! length α is found by backtracking (halving, at most [`LINE_SEARCH_HALVINGS`] lengths) from 1
//! until the Armijo condition `Π(q + αδ) ≤ Π(q) + c₁ α ∇Πᵀδ` holds (c₁ = [`ARMIJO`]); once the
//! energy change is at rounding level ([`ENERGY_ROUNDOFF`]) a step that lowers ‖∇Π‖ is accepted
//! instead. Converged when `‖∇Π‖₂ ≤ tolerance · ‖f‖₂` (default [`DEFAULT_TOLERANCE`]), checked
//! at every load factor against the full load.
//!
//! # Implicit dynamics ([`NonlinearModel::step_implicit`])
//! Both integrators minimise the incremental potential
//! `Π(q) = c/(2h²) (q − q̃)ᵀ M (q − q̃) + U(q) − fᵀq` with the consistent mass M:
//! backward Euler `c = 1, q̃ = q_n + h v_n`; Newmark average acceleration (β = ¼, γ = ½)
//! `c = 4, q̃ = q_n + h v_n + h²/4 a_n`. Its stationarity is the implicit equation of motion
//! `M a_{n+1} + ∇U(q_{n+1}) = f`. No damping is added. Convergence: `‖∇Π‖ ≤ tolerance · ρ` with
//! `ρ = max(‖f‖, ‖∇Π(q_n)‖)`, the residual scale at the start. Newton starts from `q_n`
//! (not from the predictor q̃, which for stiff pins and large `h` lies far outside the physical
//! range).

use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_runtime::sim::material::{self, CuboidPoint, MaterialModel, Vector36};
use pienerf_runtime::sim::newton::{LineSearch, NewtonOptions, NewtonReport, Rounding};
use rayon::prelude::*;

use crate::mechanics::assembly;
use crate::meshless::kernels::Kernels;
use crate::meshless::qgmls::ShapeFunctions;
use crate::sampling::IntegrationPoints;
use crate::{Error, Result};

mod solve;
mod tangent;
#[cfg(test)]
pub(crate) mod tests;

/// Default relative residual `‖∇Π‖₂ / ‖f‖₂` at convergence.
pub const DEFAULT_TOLERANCE: f64 = 1e-9;
/// Default cap on Newton iterations per load increment (or time step).
pub const DEFAULT_MAX_ITERATIONS: usize = 50;
/// Default number of equal load increments.
pub const DEFAULT_LOAD_STEPS: usize = 1;
/// Default number of times a failed load increment may be halved.
pub const DEFAULT_MAX_BISECTIONS: usize = 10;
/// First relative diagonal shift `τ` tried when the tangent is not positive definite.
pub const SHIFT_INITIAL: f64 = 1e-8;
/// Factor by which `τ` grows per failed factorisation.
pub const SHIFT_GROWTH: f64 = 10.0;
/// Largest relative diagonal shift tried before giving up.
pub const SHIFT_MAX: f64 = 1.0;
/// Armijo sufficient-decrease constant c₁ of the backtracking line search.
pub const ARMIJO: f64 = 1e-4;
/// Energy changes below this fraction of the energy's rounding scale (`Σ_k (2μ_k + λ_k) V_k`,
/// the size of the per-IP terms that cancel at small strain, plus |U|, |fᵀq| and the inertia
/// term) are rounding noise (≈ 500 ε).
pub const ENERGY_ROUNDOFF: f64 = 1e-13;
/// Step lengths tried by the line search, `α = 1, ½, …, 2⁻³³`: all those at least 10⁻¹⁰.
pub const LINE_SEARCH_HALVINGS: usize = 34;
/// The line search of every full-space Newton solve: strict Armijo with [`ARMIJO`], the
/// rounding-level fallback of [`ENERGY_ROUNDOFF`] (module docs), [`LINE_SEARCH_HALVINGS`].
pub const LINE_SEARCH: LineSearch = LineSearch {
    armijo: ARMIJO,
    max_halvings: LINE_SEARCH_HALVINGS,
    rounding: Rounding::GradientDecrease(ENERGY_ROUNDOFF),
    accept_last: false,
};
/// The Newton settings of the full-space reference: [`DEFAULT_TOLERANCE`],
/// [`DEFAULT_MAX_ITERATIONS`], a fresh tangent every iteration (full Newton), [`LINE_SEARCH`].
pub const NEWTON_OPTIONS: NewtonOptions = NewtonOptions {
    tolerance: DEFAULT_TOLERANCE,
    max_iterations: DEFAULT_MAX_ITERATIONS,
    reuse_tangent: false,
    line_search: LINE_SEARCH,
};
/// Default strain-sized central-difference step of [`NonlinearModel::tangent_derivative`]:
/// truncation error O(step²) ≈ 1e-10 and rounding error O(ε/step) ≈ 1e-11, relative.
pub const DERIVATIVE_STRAIN_STEP: f64 = 1e-5;
/// Entries of `v` touched per (slot, component): 3 of F, 9 of D.
const TOUCHED: usize = 12;

/// `V_INDEX[c][t]`: the entry of the flat 36-vector moved by table entry t of component c
/// (t < 3: `F[c][t]`; t = 3 + 3l + j: `D_l[c][j]`).
const V_INDEX: [[usize; TOUCHED]; 3] = {
    let mut out = [[0; TOUCHED]; 3];
    let mut c = 0;
    while c < 3 {
        let mut t = 0;
        while t < TOUCHED {
            out[c][t] = if t < 3 {
                3 * c + t
            } else {
                let (l, j) = ((t - 3) / 3, (t - 3) % 3);
                9 + 9 * l + 3 * c + j
            };
            t += 1;
        }
        c += 1;
    }
    out
};

/// The local chain-rule data of one IP: for every covering slot β (entry-major), its first
/// global DOF `(kernel·S + a)·3`, its value N_β and its 12 coefficients
/// `[∂_0 N, ∂_1 N, ∂_2 N, ∂_0∂_0 N, ∂_1∂_0 N, ∂_2∂_0 N, ∂_0∂_1 N, …]` (index `3 + 3l + j` for
/// `∂_j∂_l N`).
struct IpJacobian {
    dof: Vec<usize>,
    value: Vec<f64>,
    coef: Vec<[f64; TOUCHED]>,
}

/// The nonlinear full-space model of one discretisation.
pub struct NonlinearModel<'a> {
    ips: &'a IntegrationPoints,
    sf: &'a ShapeFunctions,
    model: MaterialModel,
    slots: usize,
    n_kernels: usize,
    /// Pin penalty κ_k per IP, N/m.
    pin: Vec<f64>,
    /// For each kernel, its (IP, local entry position) pairs.
    by_kernel: Vec<Vec<(usize, usize)>>,
    /// Empty (all-zero) matrix with the block pattern of K.
    pattern: CsrMatrix,
    /// `Σ_k (2μ_k + λ_k) V_k`, J: the scale of rounding errors in U.
    energy_scale: f64,
}

/// Settings of [`NonlinearModel::solve_static`]; [`StaticOptions::default`] documents the
/// defaults.
#[derive(Clone, Debug)]
pub struct StaticOptions {
    /// The Newton solve of each increment ([`NEWTON_OPTIONS`]).
    pub newton: NewtonOptions,
    /// Initial equal load increments ([`DEFAULT_LOAD_STEPS`]).
    pub load_steps: usize,
    /// Halvings allowed per failed increment ([`DEFAULT_MAX_BISECTIONS`]).
    pub max_bisections: usize,
}

impl Default for StaticOptions {
    fn default() -> Self {
        Self {
            newton: NEWTON_OPTIONS,
            load_steps: DEFAULT_LOAD_STEPS,
            max_bisections: DEFAULT_MAX_BISECTIONS,
        }
    }
}

/// One load increment of a static solve: the load factor it solved for and its Newton report.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadIncrement {
    /// Load factor λ of the increment.
    pub load_factor: f64,
    /// The Newton minimisation (its residuals relative to `‖f‖₂` of the full load).
    pub newton: NewtonReport,
}

/// A converged static equilibrium.
#[derive(Clone, Debug)]
pub struct StaticSolution {
    /// DOF vector, m.
    pub q: Vec<f64>,
    /// Every load increment attempted, in order (a failed one is followed by its halves).
    pub increments: Vec<LoadIncrement>,
    /// Final `‖∇Π‖₂ / ‖f‖₂`.
    pub relative_residual: f64,
    /// The load path: `(λ, q)` after every accepted increment, λ ascending, ending at
    /// `(1, q)` (empty for a zero load).
    pub path: Vec<(f64, Vec<f64>)>,
}

impl StaticSolution {
    /// Accepted Newton steps over all increments, failed ones included.
    pub fn iterations(&self) -> usize {
        self.increments.iter().map(|i| i.newton.history.len()).sum()
    }

    /// Load increments solved (more than requested when some were halved).
    pub fn solved_increments(&self) -> usize {
        self.increments
            .iter()
            .filter(|i| i.newton.converged())
            .count()
    }
}

/// Position (m), velocity (m/s) and acceleration (m/s²) in DOF space.
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicState {
    pub q: Vec<f64>,
    pub v: Vec<f64>,
    pub a: Vec<f64>,
}

impl<'a> NonlinearModel<'a> {
    /// Prepares the model. Fails when the IPs, shape functions and kernels disagree.
    pub fn new(
        ips: &'a IntegrationPoints,
        kernels: &Kernels,
        sf: &'a ShapeFunctions,
        model: MaterialModel,
    ) -> Result<Self> {
        let n_kernels = kernels.len();
        if sf.ip_count() != ips.len() {
            return Err(Error::Invalid(format!(
                "fullspace: {} IPs but shape functions for {}",
                ips.len(),
                sf.ip_count()
            )));
        }
        if let Some(&bad) = sf.kernel_index.iter().find(|&&i| i as usize >= n_kernels) {
            return Err(Error::Invalid(format!(
                "fullspace: shape functions refer to kernel {bad} of {n_kernels}"
            )));
        }
        let mut by_kernel = vec![Vec::new(); n_kernels];
        for k in 0..sf.ip_count() {
            for (local, e) in sf.entries(k).enumerate() {
                by_kernel[sf.kernel_index[e] as usize].push((k, local));
            }
        }
        let slots = sf.basis.slots();
        let pattern = block_pattern(sf, &by_kernel, slots);
        Ok(Self {
            ips,
            sf,
            model,
            slots,
            n_kernels,
            pin: (0..ips.len())
                .map(|k| assembly::pin_penalty(ips, k))
                .collect(),
            by_kernel,
            pattern,
            energy_scale: (0..ips.len())
                .map(|k| (2.0 * ips.mu[k] + ips.lambda[k]) * ips.volume[k])
                .sum(),
        })
    }

    /// Number of DOFs, 3·S·kernels.
    pub fn dofs(&self) -> usize {
        self.n_kernels * 3 * self.slots
    }

    /// Whether any IP is pinned.
    pub fn is_pinned(&self) -> bool {
        self.pin.iter().any(|&p| p > 0.0)
    }

    fn check_len(&self, what: &str, v: &[f64]) -> Result<()> {
        if v.len() != self.dofs() {
            return Err(Error::Invalid(format!(
                "fullspace: {what} has {} entries, expected {} DOFs",
                v.len(),
                self.dofs()
            )));
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(Error::Invalid(format!(
                "fullspace: {what} has non-finite entries"
            )));
        }
        Ok(())
    }

    fn point(&self, k: usize) -> CuboidPoint {
        CuboidPoint {
            volume: self.ips.volume[k],
            extent_sq: self.ips.extent[k].map(|h| h * h),
            mu: self.ips.mu[k],
            lambda: self.ips.lambda[k],
        }
    }

    fn jacobian(&self, k: usize) -> IpJacobian {
        let s = self.slots;
        let sf = self.sf;
        let count = sf.entries(k).len() * s;
        let mut out = IpJacobian {
            dof: Vec::with_capacity(count),
            value: Vec::with_capacity(count),
            coef: Vec::with_capacity(count),
        };
        for e in sf.entries(k) {
            let kernel = sf.kernel_index[e] as usize;
            for a in 0..s {
                let idx = e * s + a;
                out.dof.push((kernel * s + a) * 3);
                out.value.push(sf.value[idx]);
                let mut c = [0.0; TOUCHED];
                c[..3].copy_from_slice(&sf.gradient[idx * 3..idx * 3 + 3]);
                for l in 0..3 {
                    for j in 0..3 {
                        c[3 + 3 * l + j] = sf.hessian[idx * 9 + 3 * j + l];
                    }
                }
                out.coef.push(c);
            }
        }
        out
    }

    /// The flat kinematics `v` (F = I + ∇u, D) and the displacement u at IP k.
    fn kinematics(jac: &IpJacobian, q: &[f64]) -> (Vector36, [f64; 3]) {
        let mut v = Vector36::zeros();
        let mut u = [0.0; 3];
        for ((&dof, &n), coef) in jac.dof.iter().zip(&jac.value).zip(&jac.coef) {
            for c in 0..3 {
                let qc = q[dof + c];
                u[c] += n * qc;
                for (t, &b) in coef.iter().enumerate() {
                    v[V_INDEX[c][t]] += b * qc;
                }
            }
        }
        for c in 0..3 {
            v[4 * c] += 1.0;
        }
        (v, u)
    }

    /// Elastic energy plus pin penalty `U(q)`, J.
    pub fn energy(&self, q: &[f64]) -> f64 {
        (0..self.ips.len())
            .into_par_iter()
            .map(|k| {
                let (v, u) = Self::kinematics(&self.jacobian(k), q);
                let (f, d) = material::unpack(v.as_slice());
                let pin = 0.5 * self.pin[k] * (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
                material::energy(self.model, &self.point(k), &f, &d) + pin
            })
            .sum()
    }

    /// Internal force `∇U(q)`, N (generalised; same layout as q).
    pub fn force(&self, q: &[f64]) -> Vec<f64> {
        let per_ip: Vec<(Vector36, [f64; 3])> = (0..self.ips.len())
            .into_par_iter()
            .map(|k| {
                let (v, u) = Self::kinematics(&self.jacobian(k), q);
                let (f, d) = material::unpack(v.as_slice());
                let g = material::gradient(self.model, &self.point(k), &f, &d);
                (g, u.map(|x| self.pin[k] * x))
            })
            .collect();
        self.gather(&per_ip)
    }

    /// `Σ_k J_kᵀ g_k + Σ_k N_k p_k` for per-IP 36-vectors g_k and point forces p_k (N).
    fn gather(&self, per_ip: &[(Vector36, [f64; 3])]) -> Vec<f64> {
        let s = self.slots;
        let mut out = vec![0.0; self.dofs()];
        out.par_chunks_mut(3 * s).enumerate().for_each(|(i, rows)| {
            for &(k, local) in &self.by_kernel[i] {
                let e = self.sf.offset[k] + local;
                let (g, p) = &per_ip[k];
                for a in 0..s {
                    let idx = e * s + a;
                    let n = self.sf.value[idx];
                    let mut coef = [0.0; TOUCHED];
                    coef[..3].copy_from_slice(&self.sf.gradient[idx * 3..idx * 3 + 3]);
                    for l in 0..3 {
                        for j in 0..3 {
                            coef[3 + 3 * l + j] = self.sf.hessian[idx * 9 + 3 * j + l];
                        }
                    }
                    for c in 0..3 {
                        let dot: f64 = (0..TOUCHED).map(|t| coef[t] * g[V_INDEX[c][t]]).sum();
                        rows[3 * a + c] += dot + n * p[c];
                    }
                }
            }
        });
        out
    }

    /// Gravity as a generalised load: `Σ_k ρ_k V_k N(X_k) g` (g in m/s²), N.
    pub fn gravity_load(&self, g: [f64; 3]) -> Vec<f64> {
        let per_ip: Vec<(Vector36, [f64; 3])> = (0..self.ips.len())
            .map(|k| {
                let m = self.ips.density[k] * self.ips.volume[k];
                (Vector36::zeros(), g.map(|x| m * x))
            })
            .collect();
        self.gather(&per_ip)
    }
}

/// Euclidean norm, computed as the Newton minimiser computes gradient norms (so a residual
/// relative to a norm of this function is exactly 1 at the start).
pub fn norm(v: &[f64]) -> f64 {
    nalgebra::DVectorView::from_slice(v, v.len()).norm()
}

/// The all-zero full symmetric CSR matrix whose nonzero blocks are the kernel pairs that share
/// an IP (each block dense 3S × 3S), in the column order of [`assembly::assemble`].
fn block_pattern(sf: &ShapeFunctions, by_kernel: &[Vec<(usize, usize)>], s: usize) -> CsrMatrix {
    let block = 3 * s;
    let n = by_kernel.len() * block;
    let mut out = CsrMatrix {
        nrows: n,
        ncols: n,
        indptr: Vec::with_capacity(n + 1),
        indices: Vec::new(),
        data: Vec::new(),
    };
    out.indptr.push(0);
    for covered in by_kernel {
        let mut nbrs: Vec<usize> = covered
            .iter()
            .flat_map(|&(k, _)| sf.entries(k).map(|e| sf.kernel_index[e] as usize))
            .collect();
        nbrs.sort_unstable();
        nbrs.dedup();
        for _ in 0..block {
            for &j in &nbrs {
                out.indices.extend(j * block..(j + 1) * block);
            }
            out.indptr.push(out.indices.len());
        }
    }
    out.data = vec![0.0; out.indices.len()];
    out
}
