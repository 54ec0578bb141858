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

use nalgebra::DMatrix;
use nalgebra::DVector;
use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_runtime::sim::dynamics::Integrator;
use pienerf_runtime::sim::material::{self, CuboidPoint, Hessian36, MaterialModel, Vector36};
use pienerf_runtime::sim::newton::{
    self, LineSearch, NewtonOptions, NewtonReport, Objective, ResidualScale, Rounding, Value,
};
use rayon::prelude::*;

use crate::linalg::cholesky::SparseCholesky;
use crate::mechanics::assembly;
use crate::meshless::kernels::Kernels;
use crate::meshless::qgmls::ShapeFunctions;
use crate::sampling::IntegrationPoints;
use crate::{Error, Result};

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

/// The inertia term `c/(2h²) (q − q̃)ᵀ M (q − q̃)` of the incremental potential.
struct Inertia<'m> {
    mass: &'m CsrMatrix,
    /// `c/h²`, s⁻².
    coefficient: f64,
    target: Vec<f64>,
}

/// `Π(q) = U(q) − fᵀq (+ inertia)`.
struct Potential<'m> {
    load: Vec<f64>,
    inertia: Option<Inertia<'m>>,
}

/// Π of one Newton solve with the sparse factorisation of its (shifted) Hessian, for
/// [`newton::minimise`].
struct FullSpaceNewton<'s, 'a, 'p> {
    model: &'s NonlinearModel<'a>,
    potential: &'s Potential<'s>,
    factor: &'s mut SparseCholesky<'p>,
    /// The Hessian's values on the pattern of K.
    hessian: Vec<f64>,
    factorised: bool,
}

impl Objective for FullSpaceNewton<'_, '_, '_> {
    fn value(&mut self, q: &DVector<f64>) -> Value {
        let (value, magnitude) = self.model.potential_value(self.potential, q.as_slice());
        Value { value, magnitude }
    }

    fn gradient(&mut self, q: &DVector<f64>) -> DVector<f64> {
        DVector::from_vec(self.model.potential_gradient(self.potential, q.as_slice()))
    }

    fn factorise(&mut self, q: &DVector<f64>) -> std::result::Result<f64, String> {
        self.factorised = false;
        self.model
            .potential_hessian(self.potential, q.as_slice(), &mut self.hessian);
        let shift = factorize_shifted(self.factor, &self.model.pattern, &self.hessian)?;
        self.factorised = true;
        Ok(shift)
    }

    fn solve(&self, r: &DVector<f64>) -> DVector<f64> {
        DVector::from_vec(self.factor.solve(r.as_slice()))
    }

    fn is_factorised(&self) -> bool {
        self.factorised
    }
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

    /// The sparse tangent `∇²U(q)` (full symmetric CSR, the block pattern of K), N/m.
    pub fn tangent(&self, q: &[f64]) -> CsrMatrix {
        let mut t = self.pattern.clone();
        self.tangent_into(q, &mut t.data);
        t
    }

    /// Writes the values of `∇²U(q)` into `data` (the pattern's order; overwritten). The
    /// per-IP 36×36 Hessians are computed once (10 KiB per IP), then each kernel's row block.
    fn tangent_into(&self, q: &[f64], data: &mut [f64]) {
        let hessians: Vec<Hessian36> = (0..self.ips.len())
            .into_par_iter()
            .map(|k| {
                let (v, _) = Self::kinematics(&self.jacobian(k), q);
                let (f, d) = material::unpack(v.as_slice());
                material::hessian(self.model, &self.point(k), &f, &d)
            })
            .collect();
        let block = 3 * self.slots;
        let indptr = &self.pattern.indptr;
        let mut chunks = Vec::with_capacity(self.n_kernels);
        let mut rest = data;
        for i in 0..self.n_kernels {
            let len = indptr[(i + 1) * block] - indptr[i * block];
            let (head, tail) = rest.split_at_mut(len);
            chunks.push(head);
            rest = tail;
        }
        chunks
            .into_par_iter()
            .enumerate()
            .for_each(|(i, chunk)| self.tangent_rows(&hessians, i, chunk));
    }

    /// Kernel i's 3S tangent rows (`chunk`: row-major, each row `nbrs·3S` wide).
    fn tangent_rows(&self, hessians: &[Hessian36], i: usize, chunk: &mut [f64]) {
        let s = self.slots;
        let block = 3 * s;
        chunk.fill(0.0);
        let row0 = self.pattern.indptr[i * block];
        let width = self.pattern.indptr[i * block + 1] - row0;
        let nbrs: Vec<usize> = self.pattern.indices[row0..row0 + width]
            .iter()
            .step_by(block)
            .map(|&c| c / block)
            .collect();
        for &(k, local) in &self.by_kernel[i] {
            let jac = self.jacobian(k);
            let h = &hessians[k];
            // Column offset within the row of every local slot γ.
            let cols: Vec<usize> = jac
                .dof
                .iter()
                .map(|&dof| {
                    let kernel = dof / block;
                    let slot = (dof % block) / 3;
                    nbrs.binary_search(&kernel).expect("kernel pair in pattern") * block + 3 * slot
                })
                .collect();
            // G_d = J_iᵀ H restricted to the columns V_INDEX[d][·] (3S × 12), then the rows are
            // G_d B (B: 12 × local slots, the chain coefficients), one small GEMM per d.
            let n_local = jac.coef.len();
            let b = DMatrix::from_fn(TOUCHED, n_local, |t, g| jac.coef[g][t]);
            let mut g_d = [(); 3].map(|_| DMatrix::<f64>::zeros(block, TOUCHED));
            for a in 0..s {
                let cb = &jac.coef[local * s + a];
                for c in 0..3 {
                    let mut w = [0.0; 36];
                    for (t, &bt) in cb.iter().enumerate() {
                        for (wv, hv) in w.iter_mut().zip(h.column(V_INDEX[c][t]).iter()) {
                            *wv += bt * hv;
                        }
                    }
                    for (d, g) in g_d.iter_mut().enumerate() {
                        for t in 0..TOUCHED {
                            g[(3 * a + c, t)] = w[V_INDEX[d][t]];
                        }
                    }
                }
            }
            for (d, g) in g_d.iter().enumerate() {
                let rows = g * &b;
                for r in 0..block {
                    let out = &mut chunk[r * width..(r + 1) * width];
                    for (gamma, &col) in cols.iter().enumerate() {
                        out[col + d] += rows[(r, gamma)];
                    }
                }
            }
            for a in 0..s {
                let pin = self.pin[k] * jac.value[local * s + a];
                if pin == 0.0 {
                    continue;
                }
                for c in 0..3 {
                    let out = &mut chunk[(3 * a + c) * width..(3 * a + c + 1) * width];
                    for (&col, &ng) in cols.iter().zip(&jac.value) {
                        out[col + c] += pin * ng;
                    }
                }
            }
        }
    }

    /// `(∂(∇²U)/∂q · x) y` at q (N/m² · m²): the third derivative of U contracted with x and y,
    /// symmetric in x and y. Per IP, `J_kᵀ [H_k(v + εa) − H_k(v − εa)] b / 2ε` with `a = J_k x`,
    /// `b = J_k y` and ε chosen so that the largest strain-like entry of εa (|a_F|, `h_l |a_D_l|`)
    /// is `strain_step` (default [`DERIVATIVE_STRAIN_STEP`]). The pin penalty is quadratic and
    /// contributes nothing.
    pub fn tangent_derivative(
        &self,
        q: &[f64],
        x: &[f64],
        y: &[f64],
        strain_step: f64,
    ) -> Vec<f64> {
        let per_ip: Vec<(Vector36, [f64; 3])> = (0..self.ips.len())
            .into_par_iter()
            .map(|k| {
                let jac = self.jacobian(k);
                let (v, _) = Self::kinematics(&jac, q);
                let (mut a, _) = Self::kinematics(&jac, x);
                let (mut b, _) = Self::kinematics(&jac, y);
                for c in 0..3 {
                    a[4 * c] -= 1.0;
                    b[4 * c] -= 1.0;
                }
                let h = self.ips.extent[k];
                let size = (0..36)
                    .map(|i| {
                        if i < 9 {
                            a[i].abs()
                        } else {
                            h[(i - 9) / 9] * a[i].abs()
                        }
                    })
                    .fold(0.0, f64::max);
                if size == 0.0 {
                    return (Vector36::zeros(), [0.0; 3]);
                }
                let eps = strain_step / size;
                let p = self.point(k);
                let at = |sign: f64| {
                    let w = v + a * (sign * eps);
                    let (f, d) = material::unpack(w.as_slice());
                    material::hessian(self.model, &p, &f, &d) * b
                };
                ((at(1.0) - at(-1.0)) / (2.0 * eps), [0.0; 3])
            })
            .collect();
        self.gather(&per_ip)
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

    /// The static equilibrium under the generalised load `f` (N): minimises `U(q) − fᵀq` (module
    /// docs). Needs a pinned body. Errors: [`Error::Invalid`] for bad input or a free body,
    /// [`Error::Numerical`] when an increment fails after all bisections.
    pub fn solve_static(&self, f: &[f64], opts: &StaticOptions) -> Result<StaticSolution> {
        self.check_len("load", f)?;
        validate_options(&opts.newton)?;
        if opts.load_steps == 0 {
            return Err(Error::Invalid(
                "fullspace: load steps must be at least 1".into(),
            ));
        }
        if !self.is_pinned() {
            return Err(Error::Invalid(
                "fullspace: a free body has no static equilibrium under load; pin some IPs".into(),
            ));
        }
        let reference = norm(f);
        let mut q = vec![0.0; self.dofs()];
        let mut solution = StaticSolution {
            q: Vec::new(),
            increments: Vec::new(),
            relative_residual: 0.0,
        };
        if reference == 0.0 {
            solution.q = q;
            return Ok(solution);
        }
        let mut factor = SparseCholesky::analyse(&self.pattern)?;
        let mut lambda = 0.0;
        let mut increment = 1.0 / opts.load_steps as f64;
        let mut bisections = 0;
        while lambda < 1.0 {
            let target = (lambda + increment).min(1.0);
            let potential = Potential {
                load: f.iter().map(|x| target * x).collect(),
                inertia: None,
            };
            let (next, report) =
                self.minimise(&potential, &q, reference, &opts.newton, &mut factor);
            if report.converged() {
                q = next;
                lambda = target;
                solution.relative_residual = report.relative_residual;
            } else {
                bisections += 1;
                if bisections > opts.max_bisections {
                    return Err(Error::Numerical(format!(
                        "fullspace: static solve failed at load factor {target:.4} after {} \
                         halvings: {}",
                        opts.max_bisections, report.stop
                    )));
                }
                increment *= 0.5;
            }
            solution.increments.push(LoadIncrement {
                load_factor: target,
                newton: report,
            });
        }
        solution.q = q;
        Ok(solution)
    }

    /// `M a = f − ∇U(q)`: the acceleration that starts a Newmark trajectory, m/s².
    pub fn initial_acceleration(&self, mass: &CsrMatrix, q: &[f64], f: &[f64]) -> Result<Vec<f64>> {
        self.check_len("q", q)?;
        self.check_len("load", f)?;
        self.check_pattern(mass)?;
        let mut factor = SparseCholesky::analyse(mass)?;
        factor.factorize(&mass.data)?;
        let force = self.force(q);
        let rhs: Vec<f64> = f.iter().zip(&force).map(|(a, b)| a - b).collect();
        Ok(factor.solve(&rhs))
    }

    /// One implicit time step of length `dt` (s) under the generalised load `f` (N), with the
    /// consistent mass `mass` (module docs). Errors as [`NonlinearModel::solve_static`].
    pub fn step_implicit(
        &self,
        mass: &CsrMatrix,
        state: &DynamicState,
        dt: f64,
        f: &[f64],
        integrator: Integrator,
        opts: &NewtonOptions,
    ) -> Result<(DynamicState, NewtonReport)> {
        for (what, v) in [
            ("q", &state.q),
            ("v", &state.v),
            ("a", &state.a),
            ("load", &f.to_vec()),
        ] {
            self.check_len(what, v)?;
        }
        self.check_pattern(mass)?;
        validate_options(opts)?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(Error::Invalid(format!(
                "fullspace: time step {dt} must be positive"
            )));
        }
        let (c, target): (f64, Vec<f64>) = match integrator {
            Integrator::BackwardEuler => (
                1.0,
                (0..self.dofs())
                    .map(|i| state.q[i] + dt * state.v[i])
                    .collect(),
            ),
            Integrator::Newmark => (
                4.0,
                (0..self.dofs())
                    .map(|i| state.q[i] + dt * state.v[i] + 0.25 * dt * dt * state.a[i])
                    .collect(),
            ),
        };
        let potential = Potential {
            load: f.to_vec(),
            inertia: Some(Inertia {
                mass,
                coefficient: c / (dt * dt),
                target: target.clone(),
            }),
        };
        let reference = norm(f).max(norm(&self.potential_gradient(&potential, &state.q)));
        let (q, report) = if reference == 0.0 {
            (state.q.clone(), NewtonReport::stationary())
        } else {
            let mut factor = SparseCholesky::analyse(&self.pattern)?;
            let (q, report) = self.minimise(&potential, &state.q, reference, opts, &mut factor);
            if !report.converged() {
                return Err(Error::Numerical(format!(
                    "fullspace: time step failed: {}",
                    report.stop
                )));
            }
            (q, report)
        };
        let n = self.dofs();
        let next = match integrator {
            Integrator::BackwardEuler => {
                let v: Vec<f64> = (0..n).map(|i| (q[i] - state.q[i]) / dt).collect();
                let a = (0..n).map(|i| (v[i] - state.v[i]) / dt).collect();
                DynamicState { q, v, a }
            }
            Integrator::Newmark => {
                let a: Vec<f64> = (0..n)
                    .map(|i| 4.0 / (dt * dt) * (q[i] - target[i]))
                    .collect();
                let v = (0..n)
                    .map(|i| state.v[i] + 0.5 * dt * (state.a[i] + a[i]))
                    .collect();
                DynamicState { q, v, a }
            }
        };
        Ok((next, report))
    }

    /// Fails unless `m` has exactly the block pattern of K (as the assembled M does).
    fn check_pattern(&self, m: &CsrMatrix) -> Result<()> {
        if m.nrows != self.pattern.nrows
            || m.indptr != self.pattern.indptr
            || m.indices != self.pattern.indices
            || m.data.len() != self.pattern.data.len()
        {
            return Err(Error::Invalid(
                "fullspace: the mass matrix does not have the assembled block pattern".into(),
            ));
        }
        Ok(())
    }

    /// `Π(q)` and the magnitude of its terms (for the rounding test).
    fn potential_value(&self, obj: &Potential<'_>, q: &[f64]) -> (f64, f64) {
        let u = self.energy(q);
        let work: f64 = obj.load.iter().zip(q).map(|(a, b)| a * b).sum();
        let kinetic = obj.inertia.as_ref().map_or(0.0, |inertia| {
            let d: Vec<f64> = q.iter().zip(&inertia.target).map(|(a, b)| a - b).collect();
            let md = inertia.mass.mul_vec(&d);
            0.5 * inertia.coefficient * d.iter().zip(&md).map(|(a, b)| a * b).sum::<f64>()
        });
        (
            u - work + kinetic,
            self.energy_scale + u.abs() + work.abs() + kinetic.abs(),
        )
    }

    fn potential_gradient(&self, obj: &Potential<'_>, q: &[f64]) -> Vec<f64> {
        let mut g = self.force(q);
        for (gi, fi) in g.iter_mut().zip(&obj.load) {
            *gi -= fi;
        }
        if let Some(inertia) = &obj.inertia {
            let d: Vec<f64> = q.iter().zip(&inertia.target).map(|(a, b)| a - b).collect();
            let md = inertia.mass.mul_vec(&d);
            for (gi, mi) in g.iter_mut().zip(&md) {
                *gi += inertia.coefficient * mi;
            }
        }
        g
    }

    fn potential_hessian(&self, obj: &Potential<'_>, q: &[f64], data: &mut [f64]) {
        self.tangent_into(q, data);
        if let Some(inertia) = &obj.inertia {
            for (a, m) in data.iter_mut().zip(&inertia.mass.data) {
                *a += inertia.coefficient * m;
            }
        }
    }

    /// Newton with line search on Π from `q0` until `‖∇Π‖ ≤ tolerance · reference` (module
    /// docs). Returns the last iterate and the report.
    fn minimise(
        &self,
        potential: &Potential<'_>,
        q0: &[f64],
        reference: f64,
        opts: &NewtonOptions,
        factor: &mut SparseCholesky<'_>,
    ) -> (Vec<f64>, NewtonReport) {
        let mut objective = FullSpaceNewton {
            model: self,
            potential,
            factor,
            hessian: self.pattern.data.clone(),
            factorised: false,
        };
        let (q, report) = newton::minimise(
            &mut objective,
            DVector::from_column_slice(q0),
            ResidualScale::Fixed(reference),
            opts,
        );
        (q.as_slice().to_vec(), report)
    }
}

fn validate_options(opts: &NewtonOptions) -> Result<()> {
    if !(opts.tolerance.is_finite() && opts.tolerance > 0.0) {
        return Err(Error::Invalid(format!(
            "fullspace: tolerance {} must be positive",
            opts.tolerance
        )));
    }
    if opts.max_iterations == 0 {
        return Err(Error::Invalid(
            "fullspace: Newton iterations must be at least 1".into(),
        ));
    }
    Ok(())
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

/// Factorises `A` (values `a` on `pattern`), or `A + τ diag(A)` with the smallest τ of the
/// module docs' sequence that is positive definite. Returns τ (0 when A itself was).
fn factorize_shifted(
    factor: &mut SparseCholesky<'_>,
    pattern: &CsrMatrix,
    a: &[f64],
) -> std::result::Result<f64, String> {
    if factor.factorize(a).is_ok() {
        return Ok(0.0);
    }
    let diagonal: Vec<usize> = (0..pattern.nrows)
        .map(|i| {
            let row = &pattern.indices[pattern.indptr[i]..pattern.indptr[i + 1]];
            pattern.indptr[i] + row.binary_search(&i).expect("diagonal stored")
        })
        .collect();
    let mut tau = SHIFT_INITIAL;
    while tau <= SHIFT_MAX {
        let mut shifted = a.to_vec();
        for &p in &diagonal {
            shifted[p] += tau * a[p].abs();
        }
        if factor.factorize(&shifted).is_ok() {
            return Ok(tau);
        }
        tau *= SHIFT_GROWTH;
    }
    Err(format!(
        "tangent not positive definite even with diagonal shift {SHIFT_MAX}"
    ))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mechanics::assembly::Operator;
    use crate::mechanics::statics;
    use crate::meshless::kernels::{self, KernelOptions};
    use crate::meshless::qgmls::{self, Basis};
    use crate::sampling::Material;
    use pienerf_runtime::math::fd::{approximate_gradient, approximate_jacobian, relative_error};

    /// Steel: E = 210 GPa, ν = 0.3, ρ = 7850 kg/m³.
    pub(crate) const STEEL: Material = Material {
        young: 210.0e9,
        poisson: 0.3,
        density: 7850.0,
    };
    /// Bar length (x), m.
    pub(crate) const LENGTH: f64 = 0.2;
    /// Bar thickness (y and z), m.
    pub(crate) const THICKNESS: f64 = 0.04;

    /// A discretised bar: IPs on a 1 cm grid of `[0, LENGTH] × [0, THICKNESS]²`, the IPs with
    /// x < `pin_below` pinned, `n_kernels` kernels.
    pub(crate) fn bar(
        pin_below: f64,
        n_kernels: usize,
    ) -> (IntegrationPoints, Kernels, ShapeFunctions) {
        let h = 0.01;
        let counts = [
            (LENGTH / h).round() as usize,
            (THICKNESS / h).round() as usize,
            (THICKNESS / h).round() as usize,
        ];
        let (mu, lambda) = STEEL.lame();
        let mut ips = IntegrationPoints::default();
        for z in 0..counts[2] {
            for y in 0..counts[1] {
                for x in 0..counts[0] {
                    let p = [x, y, z].map(|i| (i as f64 + 0.5) * h);
                    ips.position.push(p);
                    ips.volume.push(h * h * h);
                    ips.extent.push([h; 3]);
                    ips.mu.push(mu);
                    ips.lambda.push(lambda);
                    ips.density.push(STEEL.density);
                    ips.pinned.push(p[0] < pin_below);
                }
            }
        }
        let opts = KernelOptions {
            target_count: n_kernels,
            ..KernelOptions::default()
        };
        let kernels = kernels::place_kernels(&ips.position, &ips.volume, &opts).unwrap();
        let (sf, _) = qgmls::shape_functions(&kernels, &ips.position, Basis::Quadratic).unwrap();
        (ips, kernels, sf)
    }

    /// Deterministic pseudo-random numbers in [-1, 1).
    pub(crate) fn noise(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect()
    }

    /// Stride of the DOFs whose force is checked by finite differences.
    const FD_DOF_STRIDE: usize = 7;

    /// Tip IPs (last layer) of the bar.
    fn tip(ips: &IntegrationPoints) -> Vec<usize> {
        (0..ips.len())
            .filter(|&k| ips.position[k][0] > LENGTH - 0.01)
            .collect()
    }

    /// A transverse (−z) load of `total` N spread over the tip IPs.
    fn tip_load(ips: &IntegrationPoints, sf: &ShapeFunctions, dofs: usize, total: f64) -> Vec<f64> {
        let tip = tip(ips);
        let loads: Vec<(usize, [f64; 3])> = tip
            .iter()
            .map(|&k| (k, [0.0, 0.0, -total / tip.len() as f64]))
            .collect();
        statics::ip_load_vector(sf, dofs, &loads)
    }

    fn tip_deflection(ips: &IntegrationPoints, sf: &ShapeFunctions, q: &[f64]) -> f64 {
        let tip = tip(ips);
        -tip.iter()
            .map(|&k| qgmls::interpolate(sf, k, q).0[2])
            .sum::<f64>()
            / tip.len() as f64
    }

    #[test]
    fn force_is_the_gradient_of_the_energy_and_tangent_the_jacobian_of_the_force() {
        let (ips, kernels, sf) = bar(0.02, 32);
        for model in [MaterialModel::NeoHookean, MaterialModel::Arap] {
            let nl = NonlinearModel::new(&ips, &kernels, &sf, model).unwrap();
            // DOFs of a few mm on a 20 cm bar: strains of a few percent.
            let q: Vec<f64> = noise(nl.dofs(), 1).iter().map(|x| 2e-3 * x).collect();
            let f = nl.force(&q);
            // Every 7th DOF (all kernels, slots and components are hit): x ↦ U(q + Σ x_i e_i).
            let picked: Vec<usize> = (0..nl.dofs()).step_by(FD_DOF_STRIDE).collect();
            let f_fd = approximate_gradient(
                |x| {
                    let mut p = q.clone();
                    for (&i, &xi) in picked.iter().zip(x) {
                        p[i] += xi;
                    }
                    nl.energy(&p)
                },
                &vec![0.0; picked.len()],
                1e-8,
            );
            let f: Vec<f64> = picked.iter().map(|&i| f[i]).collect();
            let err = relative_error(&f, &f_fd, 1e-9);
            eprintln!("{model:?}: force vs FD of energy {err:.2e}");
            assert!(err < 1e-6, "{model:?} force error {err}");
            let t = nl.tangent(&q);
            for seed in 2..5 {
                let d = noise(nl.dofs(), seed);
                let col = approximate_jacobian(
                    |s| {
                        let x: Vec<f64> = q.iter().zip(&d).map(|(a, b)| a + s[0] * b).collect();
                        nl.force(&x)
                    },
                    &[0.0],
                    1e-7,
                );
                let td = t.mul_vec(&d);
                let err = relative_error(&td, &col, 1e-9);
                eprintln!("{model:?}: tangent·d vs FD of force {err:.2e}");
                assert!(err < 1e-6, "{model:?} tangent error {err}");
            }
            let mut asym = 0.0_f64;
            for i in 0..t.nrows {
                for p in t.indptr[i]..t.indptr[i + 1] {
                    let j = t.indices[p];
                    let row = &t.indices[t.indptr[j]..t.indptr[j + 1]];
                    let pt = t.indptr[j] + row.binary_search(&i).unwrap();
                    asym = asym.max((t.data[p] - t.data[pt]).abs());
                }
            }
            let max = t.data.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            assert!(asym <= 1e-12 * max, "{model:?} asymmetry {asym:e}");
        }
    }

    #[test]
    fn tangent_at_rest_is_the_assembled_stiffness() {
        for pin in [0.0, 0.02] {
            let (ips, kernels, sf) = bar(pin, 32);
            let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
            let t = nl.tangent(&vec![0.0; nl.dofs()]);
            let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
            assert_eq!(t.indptr, k.indptr);
            assert_eq!(t.indices, k.indices);
            let diff: f64 = t
                .data
                .iter()
                .zip(&k.data)
                .map(|(a, b)| (a - b).powi(2))
                .sum();
            let rel = (diff / k.data.iter().map(|b| b * b).sum::<f64>()).sqrt();
            eprintln!("pin {pin}: ‖T(0) − K‖_F / ‖K‖_F = {rel:.2e}");
            assert!(rel <= 1e-10, "relative Frobenius {rel:e}");
            assert!(norm(&nl.force(&vec![0.0; nl.dofs()])) == 0.0);
        }
    }

    #[test]
    fn small_load_matches_the_linear_solve() {
        let (ips, kernels, sf) = bar(0.02, 32);
        let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
        let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
        let f = tip_load(&ips, &sf, nl.dofs(), 100.0);
        let linear = statics::solve(&k, &f).unwrap();
        let opts = StaticOptions::default();
        let sol = nl.solve_static(&f, &opts).unwrap();
        let diff: Vec<f64> = sol.q.iter().zip(&linear).map(|(a, b)| a - b).collect();
        let rel = norm(&diff) / norm(&linear);
        let tip = tip_deflection(&ips, &sf, &linear);
        eprintln!(
            "small load: tip {tip:.3e} m, ‖q − q_lin‖/‖q_lin‖ = {rel:.2e}, {} iterations, \
             residual {:.2e}",
            sol.iterations(),
            sol.relative_residual
        );
        assert!(rel <= 1e-3, "nonlinear vs linear {rel:e}");
        assert!(sol.relative_residual <= opts.newton.tolerance);
    }

    /// Heavy (about 26 Newton iterations, 15 s on 2 busy cores; measured: 34% tip deflection,
    /// residual 1.6e-11). Run with `cargo test --release -p pienerf-precompute --lib
    /// fullspace -- --ignored`.
    #[test]
    #[ignore]
    fn large_load_converges_to_the_tolerance() {
        let (ips, kernels, sf) = bar(0.02, 32);
        let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
        let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
        let f = tip_load(&ips, &sf, nl.dofs(), 100.0);
        let tip = tip_deflection(&ips, &sf, &statics::solve(&k, &f).unwrap());
        // A load whose linear tip deflection is 40% of the length.
        let scale = 0.4 * LENGTH / tip;
        let big: Vec<f64> = f.iter().map(|x| x * scale).collect();
        let opts = StaticOptions {
            load_steps: 4,
            ..StaticOptions::default()
        };
        let sol = nl.solve_static(&big, &opts).unwrap();
        let tip_nl = tip_deflection(&ips, &sf, &sol.q);
        let residual = norm(
            &nl.force(&sol.q)
                .iter()
                .zip(&big)
                .map(|(a, b)| a - b)
                .collect::<Vec<_>>(),
        ) / norm(&big);
        eprintln!(
            "large load: tip {tip_nl:.4} m ({:.1}% of L), {} increments, {} iterations, \
             residual {residual:.2e}",
            100.0 * tip_nl / LENGTH,
            sol.solved_increments(),
            sol.iterations()
        );
        assert!(residual <= opts.newton.tolerance, "residual {residual:e}");
        assert!(tip_nl >= 0.2 * LENGTH, "tip deflection {tip_nl}");
        // Geometric stiffening: less than the linear 40%.
        assert!(tip_nl < 0.4 * LENGTH);
    }

    /// Heavy (20 implicit steps, 15 s on 2 busy cores; measured: Newmark drift 1.6e-3, backward
    /// Euler keeps 3.9% of the energy). Run with `--ignored` as above.
    #[test]
    #[ignore]
    fn newmark_conserves_and_backward_euler_dissipates_energy() {
        let (ips, kernels, sf) = bar(0.02, 32);
        let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
        let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
        let m = assembly::assemble(Operator::Mass, &ips, &kernels, &sf);
        let f = tip_load(&ips, &sf, nl.dofs(), 2e4);
        let q0 = statics::solve(&k, &f).unwrap();
        let zero = vec![0.0; nl.dofs()];
        let total = |s: &DynamicState| {
            let mv = m.mul_vec(&s.v);
            0.5 * s.v.iter().zip(&mv).map(|(a, b)| a * b).sum::<f64>() + nl.energy(&s.q)
        };
        // First bending period ≈ 1.2 ms; 10 steps of 0.1 ms cover most of one.
        let dt = 1e-4;
        let opts = NEWTON_OPTIONS;
        for integrator in [Integrator::Newmark, Integrator::BackwardEuler] {
            let a = nl.initial_acceleration(&m, &q0, &zero).unwrap();
            let mut s = DynamicState {
                q: q0.clone(),
                v: zero.clone(),
                a,
            };
            let e0 = total(&s);
            let mut energies = vec![e0];
            for _ in 0..10 {
                let (next, report) = nl
                    .step_implicit(&m, &s, dt, &zero, integrator, &opts)
                    .unwrap();
                assert!(report.relative_residual <= opts.tolerance);
                s = next;
                energies.push(total(&s));
            }
            let drift = energies.iter().map(|e| (e - e0).abs()).fold(0.0, f64::max) / e0;
            eprintln!(
                "{integrator:?}: max |E − E0|/E0 = {drift:.2e}, final {:.4}",
                energies[10] / e0
            );
            match integrator {
                // Exact conservation holds for linear systems; measured 1.6e-3 here.
                Integrator::Newmark => assert!(drift < 1e-2, "Newmark drift {drift:e}"),
                Integrator::BackwardEuler => {
                    assert!(energies.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-9)));
                    assert!(energies[10] < 0.9 * e0);
                }
            }
        }
    }

    #[test]
    fn tangent_derivative_is_the_derivative_of_the_tangent() {
        let (ips, kernels, sf) = bar(0.0, 32);
        let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
        let n = nl.dofs();
        let x: Vec<f64> = noise(n, 7).iter().map(|v| 1e-3 * v).collect();
        let y = noise(n, 8);
        for q in [vec![0.0; n], noise(n, 9).iter().map(|v| 1e-3 * v).collect()] {
            let t = nl.tangent_derivative(&q, &x, &y, DERIVATIVE_STRAIN_STEP);
            let t2 = nl.tangent_derivative(&q, &x, &y, 2.0 * DERIVATIVE_STRAIN_STEP);
            let fd = approximate_jacobian(
                |s| {
                    let p: Vec<f64> = q.iter().zip(&x).map(|(a, b)| a + s[0] * b).collect();
                    nl.tangent(&p).mul_vec(&y)
                },
                &[0.0],
                1e-3,
            );
            let e_step = relative_error(&t, &t2, 1e-9);
            let e_fd = relative_error(&t, &fd, 1e-9);
            let sym = relative_error(
                &t,
                &nl.tangent_derivative(&q, &y, &x, DERIVATIVE_STRAIN_STEP),
                1e-9,
            );
            eprintln!(
                "third derivative: step vs 2·step {e_step:.2e}, vs FD of tangent {e_fd:.2e}, x↔y {sym:.2e}"
            );
            assert!(e_step < 1e-7 && e_fd < 1e-6 && sym < 1e-7);
        }
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        let (ips, kernels, sf) = bar(0.0, 32);
        let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
        let f = vec![1.0; nl.dofs()];
        assert!(matches!(
            nl.solve_static(&f, &StaticOptions::default()),
            Err(Error::Invalid(_))
        ));
        assert!(matches!(
            nl.solve_static(&f[1..], &StaticOptions::default()),
            Err(Error::Invalid(_))
        ));
    }
}
