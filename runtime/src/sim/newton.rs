//! Newton's method with a backtracking (Armijo) line search for minimising a smooth objective
//! `Φ: ℝⁿ → ℝ`: the one minimiser behind the reduced time step and the reduced statics
//! ([`crate::sim::dynamics`]) and the precompute's full-space nonlinear reference.
//!
//! # Iteration
//! From `x₀`, iteration i takes `g = ∇Φ(xᵢ)` and stops when `‖g‖₂ ≤ tolerance · ρ`, with the
//! residual scale ρ fixed at `x₀` ([`ResidualScale`]). Otherwise it solves `H d = −g` with the
//! objective's Newton matrix H (its Hessian, or a positive definite stand-in: see
//! [`Objective::factorise`]) and searches along d ([`LineSearch`]). At most
//! [`NewtonOptions::max_iterations`] iterations are taken.
//!
//! # Step test
//! A stiff term (a penalty spring, static friction's regularised spring) makes `‖g‖` large for
//! a displacement far below anything that shows: the residual test then asks for picometres.
//! So from the second iterate on, when the last iteration contracted `‖g‖` by at least
//! [`REUSE_CONTRACTION`] (its Newton matrix is a good model) and the new Newton step `d` moves
//! no point by more than `tolerance` times the system's size ([`Objective::relative_step`]),
//! the iterate is accepted as converged without taking `d`. The solve for `d` is then the only
//! extra work; it is not counted as an iteration.
//!
//! # Tangent reuse (modified Newton)
//! With [`NewtonOptions::reuse_tangent`] the factorised H is kept across iterations, and across
//! minimisations when the objective holds on to it, and rebuilt at the current iterate only
//! when an iteration reduced `‖g‖` by less than [`REUSE_CONTRACTION`] or the line search had to
//! backtrack: the same converged answer, far fewer factorisations. Without reuse every iteration
//! factorises H anew (full Newton).
//!
//! # Line-search failure
//! When no step length is accepted, the iteration is repeated once at the same iterate with a
//! freshly factorised H; a second failure in a row stops the minimisation
//! ([`Stop::LineSearch`]).
//!
//! # Buffers
//! [`minimise_in`] works on the caller's iterate and a [`NewtonWorkspace`] (gradient,
//! direction, trial point, history), and the [`Objective`] writes gradients and solves into
//! those buffers: with an objective that allocates nothing, a minimisation allocates nothing.
//! [`minimise`] is the same with buffers of its own.
//!
//! # Dense Newton matrices
//! [`positive_factor`] is the Cholesky factorisation of a small dense H that is made positive
//! definite by clamping its eigenvalues where needed (the reduced objectives' Newton matrix);
//! [`DenseFactor`] holds one for [`Objective::solve`], factorising in place in storage it keeps
//! (only the eigenvalue fallback allocates).

use std::fmt;

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

/// Residual reduction below which a reused tangent is kept (modified Newton).
pub const REUSE_CONTRACTION: f64 = 0.25;
/// Eigenvalue floor (relative to the largest) of the positive-definite fallback of
/// [`positive_factor`].
pub const EIGEN_FLOOR: f64 = 1e-8;
/// Default Armijo sufficient-decrease constant c₁.
pub const DEFAULT_ARMIJO: f64 = 1e-4;
/// Default relative round-off allowance on Φ ([`Rounding::Slack`]): Φ is a sum of many IP
/// energies.
pub const DEFAULT_LINE_SEARCH_NOISE: f64 = 1e-13;
/// Default number of step lengths tried by the line search (α down to 2⁻²⁹).
pub const DEFAULT_MAX_HALVINGS: usize = 30;
/// Default relative residual at convergence.
pub const DEFAULT_TOLERANCE: f64 = 1e-8;
/// Default cap on Newton iterations per minimisation.
pub const DEFAULT_MAX_ITERATIONS: usize = 30;

/// How a trial point whose change of Φ is at rounding level is judged by the line search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rounding {
    /// The Armijo condition with the slack `ε |Φ(x)|`:
    /// `Φ(x + αd) ≤ Φ(x) + c₁ α gᵀd + ε |Φ(x)|`.
    Slack(f64),
    /// The strict Armijo condition; in addition, a trial with
    /// `|Φ(x + αd) − Φ(x)| ≤ ε · m(x + αd)` (m the magnitude of [`Value`]) is accepted when it
    /// lowers `‖∇Φ‖₂`.
    GradientDecrease(f64),
}

/// The backtracking line search along a descent direction d from x: step lengths
/// `α = 2⁻ʰ`, h = 0, 1, …, `max_halvings − 1`; the first α whose Φ(x + αd) is finite and passes
/// the Armijo condition `Φ(x + αd) ≤ Φ(x) + c₁ α gᵀd` (as relaxed by [`LineSearch::rounding`])
/// is taken. A direction with `gᵀd ≥ 0` (or NaN) is rejected outright.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineSearch {
    /// Armijo sufficient-decrease constant c₁ (dimensionless). Default [`DEFAULT_ARMIJO`].
    pub armijo: f64,
    /// Number of step lengths tried. Default [`DEFAULT_MAX_HALVINGS`].
    pub max_halvings: usize,
    /// Rounding allowance. Default `Slack(`[`DEFAULT_LINE_SEARCH_NOISE`]`)`.
    pub rounding: Rounding,
    /// When no step length passes, take the shortest one tried anyway (so that every iteration
    /// moves) instead of failing. Default false.
    pub accept_last: bool,
}

impl Default for LineSearch {
    fn default() -> Self {
        LineSearch {
            armijo: DEFAULT_ARMIJO,
            max_halvings: DEFAULT_MAX_HALVINGS,
            rounding: Rounding::Slack(DEFAULT_LINE_SEARCH_NOISE),
            accept_last: false,
        }
    }
}

/// Settings of [`minimise`]. The defaults are the reduced time step's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewtonOptions {
    /// Converged when `‖∇Φ‖₂ ≤ tolerance · ρ` ([`ResidualScale`]). Default
    /// [`DEFAULT_TOLERANCE`].
    pub tolerance: f64,
    /// Newton iterations allowed; the minimiser stops unconverged at the limit. Default
    /// [`DEFAULT_MAX_ITERATIONS`].
    pub max_iterations: usize,
    /// Keep the factorised Newton matrix across iterations (and minimisations) while each
    /// iteration reduces the residual by at least [`REUSE_CONTRACTION`] and the line search
    /// takes full steps (a modified Newton method; the converged result is the same to the
    /// tolerance). Default true.
    pub reuse_tangent: bool,
    /// The line search. Default [`LineSearch::default`].
    pub line_search: LineSearch,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        NewtonOptions {
            tolerance: DEFAULT_TOLERANCE,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            reuse_tangent: true,
            line_search: LineSearch::default(),
        }
    }
}

/// The residual scale ρ of the convergence test `‖∇Φ‖₂ ≤ tolerance · ρ`, in the units of ∇Φ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ResidualScale {
    /// ρ given.
    Fixed(f64),
    /// `ρ = max(‖∇Φ(x₀)‖₂, floor)`: relative to the starting residual, with a floor for
    /// starts that are already (nearly) stationary.
    Initial { floor: f64 },
}

impl ResidualScale {
    fn at(self, initial: f64) -> f64 {
        match self {
            ResidualScale::Fixed(rho) => rho,
            ResidualScale::Initial { floor } => initial.max(floor),
        }
    }
}

/// `Φ(x)` and the magnitude of the terms it sums.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Value {
    /// Φ(x), in the objective's unit (J for the mechanical potentials).
    pub value: f64,
    /// A scale of the rounding error of Φ(x), same unit, at least |Φ(x)|: the size of the
    /// terms that cancel in it (used by [`Rounding::GradientDecrease`]).
    pub magnitude: f64,
}

/// What [`minimise`] needs of an objective: values, gradients and solves with its Newton
/// matrix. Points are vectors of the n unknowns; results are written into buffers the
/// minimiser owns (sized n), so an objective that allocates nothing keeps the whole
/// minimisation allocation-free ([`minimise_in`]).
pub trait Objective {
    /// Φ(x) and its rounding magnitude.
    fn value(&mut self, x: &DVector<f64>) -> Value;
    /// Writes `∇Φ(x)` into `gradient` (n). Called at every iterate the minimiser accepts, right
    /// after [`Objective::value`] at the same point (an implementation may reuse what that
    /// computed), and, with [`Rounding::GradientDecrease`], at trial points that may then be
    /// rejected.
    fn gradient(&mut self, x: &DVector<f64>, gradient: &mut DVector<f64>);
    /// Builds the Newton matrix H at the current iterate x and factorises it, keeping the
    /// factorisation for [`Objective::solve`]. Returns the size of the regularisation that made
    /// H positive definite (0 when H was factorised as it is; its meaning is the objective's),
    /// or why no positive definite factorisation was found.
    fn factorise(&mut self, x: &DVector<f64>) -> Result<f64, String>;
    /// Overwrites `r` (n) with `H⁻¹ r`, using the held factorisation.
    fn solve(&self, r: &mut DVector<f64>);
    /// Whether a factorisation is held (from this minimisation or an earlier one).
    fn is_factorised(&self) -> bool;
    /// Called at every iteration that keeps the held factorisation: an objective whose Newton
    /// matrix has a cheap part that changes faster than the costly one may rebuild and
    /// refactorise the matrix at x from the fresh cheap part and the held costly one, and
    /// return true; false (the default) keeps the held factorisation as it is. A failed
    /// rebuild must leave no factorisation ([`Objective::is_factorised`] false), so that the
    /// minimiser builds H in full.
    fn refresh_cheap_part(&mut self, _x: &DVector<f64>) -> bool {
        false
    }
    /// A bound on how far the Newton step `p` from x moves any point of the system, relative to
    /// the system's size (dimensionless), for the step test of the iteration (module docs);
    /// `None` (the default) leaves only the residual test.
    fn relative_step(&self, _x: &DVector<f64>, _p: &DVector<f64>) -> Option<f64> {
        None
    }
}

/// Why [`minimise`] stopped.
#[derive(Clone, Debug, PartialEq)]
pub enum Stop {
    /// `‖∇Φ‖₂ ≤ tolerance · ρ`, or the step test (module docs).
    Converged,
    /// The iteration limit was reached first.
    IterationLimit {
        iterations: usize,
        relative_residual: f64,
        tolerance: f64,
    },
    /// No step length decreased Φ, twice in a row (the second time with a fresh H).
    LineSearch { gradient_norm: f64, slope: f64 },
    /// The gradient is not finite.
    NotFinite,
    /// The Newton matrix could not be factorised (the objective's reason).
    Factorisation(String),
}

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Stop::Converged => write!(f, "converged"),
            Stop::IterationLimit {
                iterations,
                relative_residual,
                tolerance,
            } => write!(
                f,
                "no convergence in {iterations} Newton iterations (relative residual \
                 {relative_residual:.3e} > {tolerance:.1e})"
            ),
            Stop::LineSearch {
                gradient_norm,
                slope,
            } => write!(
                f,
                "line search found no decrease (‖∇Φ‖ = {gradient_norm:.3e}, slope {slope:.3e})"
            ),
            Stop::NotFinite => write!(f, "the gradient is not finite"),
            Stop::Factorisation(reason) => write!(f, "{reason}"),
        }
    }
}

/// One accepted Newton step.
#[derive(Clone, Debug, PartialEq)]
pub struct Iteration {
    /// Iteration index within the minimisation, from 0.
    pub iteration: usize,
    /// `‖∇Φ‖₂ / ρ` before the step.
    pub residual: f64,
    /// Φ before the step.
    pub value: f64,
    /// Accepted step length α.
    pub step_length: f64,
    /// Regularisation of the factorisation made for this step ([`Objective::factorise`]);
    /// `None` when a held factorisation was reused.
    pub regularization: Option<f64>,
}

/// What one minimisation did.
#[derive(Clone, Debug, PartialEq)]
pub struct NewtonReport {
    /// Newton iterations (solves with H followed by a line search, failed ones included).
    pub iterations: usize,
    /// Factorisations of the Newton matrix.
    pub tangent_evaluations: usize,
    /// Whether any factorisation needed a regularisation.
    pub regularized: bool,
    /// The last `‖∇Φ‖₂ / ρ` computed (0 when the first gradient was not finite).
    pub relative_residual: f64,
    /// Why the minimisation stopped.
    pub stop: Stop,
    /// Every accepted step, in order.
    pub history: Vec<Iteration>,
}

impl NewtonReport {
    /// The report of a minimisation that had nothing to do (a caller's stationary start):
    /// converged, no iterations, residual 0.
    pub fn stationary() -> Self {
        NewtonReport {
            iterations: 0,
            tangent_evaluations: 0,
            regularized: false,
            relative_residual: 0.0,
            stop: Stop::Converged,
            history: Vec::new(),
        }
    }

    /// Whether the minimisation converged.
    pub fn converged(&self) -> bool {
        self.stop == Stop::Converged
    }
}

/// What [`minimise_in`] did: a [`NewtonReport`] without the history (kept in the workspace).
#[derive(Clone, Debug, PartialEq)]
pub struct NewtonSummary {
    /// Newton iterations (solves with H followed by a line search, failed ones included).
    pub iterations: usize,
    /// Factorisations of the Newton matrix.
    pub tangent_evaluations: usize,
    /// Whether any factorisation needed a regularisation.
    pub regularized: bool,
    /// The last `‖∇Φ‖₂ / ρ` computed (0 when the first gradient was not finite).
    pub relative_residual: f64,
    /// Why the minimisation stopped.
    pub stop: Stop,
}

impl NewtonSummary {
    /// Whether the minimisation converged.
    pub fn converged(&self) -> bool {
        self.stop == Stop::Converged
    }
}

/// The buffers of [`minimise_in`] for n unknowns: gradient, direction, trial point and trial
/// gradient, and the history of accepted steps (room for [`NewtonOptions::max_iterations`]).
/// Made once and reused, a minimisation allocates nothing of its own.
#[derive(Clone, Debug, Default)]
pub struct NewtonWorkspace {
    gradient: DVector<f64>,
    direction: DVector<f64>,
    trial: DVector<f64>,
    trial_gradient: DVector<f64>,
    /// Every accepted step of the last minimisation, in order.
    pub history: Vec<Iteration>,
}

impl NewtonWorkspace {
    /// Buffers for `n` unknowns and up to `max_iterations` iterations.
    pub fn new(n: usize, max_iterations: usize) -> Self {
        let mut ws = NewtonWorkspace::default();
        ws.resize(n, max_iterations);
        ws
    }

    /// Resizes for `n` unknowns and `max_iterations` iterations (allocates only when either
    /// grows or n changes).
    pub fn resize(&mut self, n: usize, max_iterations: usize) {
        for v in [
            &mut self.gradient,
            &mut self.direction,
            &mut self.trial,
            &mut self.trial_gradient,
        ] {
            if v.len() != n {
                *v = DVector::zeros(n);
            }
        }
        self.history.clear();
        self.history.reserve(max_iterations);
    }
}

/// Minimises Φ from `x0` (module docs). Returns the last accepted iterate (the minimiser when
/// the report says converged) and the report. Allocates its buffers; see [`minimise_in`].
pub fn minimise<O: Objective + ?Sized>(
    objective: &mut O,
    x0: DVector<f64>,
    scale: ResidualScale,
    options: &NewtonOptions,
) -> (DVector<f64>, NewtonReport) {
    let mut x = x0;
    let mut ws = NewtonWorkspace::new(x.len(), options.max_iterations);
    let s = minimise_in(objective, &mut x, &mut ws, scale, options);
    let report = NewtonReport {
        iterations: s.iterations,
        tangent_evaluations: s.tangent_evaluations,
        regularized: s.regularized,
        relative_residual: s.relative_residual,
        stop: s.stop,
        history: ws.history,
    };
    (x, report)
}

/// [`minimise`] in place: `x` holds x₀ on entry and the last accepted iterate on return; the
/// accepted steps are left in `ws.history`. With `ws` sized for `x` ([`NewtonWorkspace::new`])
/// it allocates nothing itself (a failed factorisation's reason is the objective's string).
pub fn minimise_in<O: Objective + ?Sized>(
    objective: &mut O,
    x: &mut DVector<f64>,
    ws: &mut NewtonWorkspace,
    scale: ResidualScale,
    options: &NewtonOptions,
) -> NewtonSummary {
    ws.resize(x.len(), options.max_iterations);
    let mut value = objective.value(x).value;
    objective.gradient(x, &mut ws.gradient);
    let mut report = NewtonSummary {
        iterations: 0,
        tangent_evaluations: 0,
        regularized: false,
        relative_residual: 0.0,
        stop: Stop::Converged,
    };
    let mut rho = None;
    let mut previous = f64::INFINITY;
    let mut refresh = !options.reuse_tangent || !objective.is_factorised();
    let mut stalled = false;
    let mut iteration = 0;
    report.stop = loop {
        let norm = ws.gradient.norm();
        if !norm.is_finite() {
            break Stop::NotFinite;
        }
        let rho = *rho.get_or_insert_with(|| scale.at(norm));
        report.relative_residual = norm / rho;
        let contracted = norm <= REUSE_CONTRACTION * previous;
        if !contracted {
            refresh = true;
        }
        previous = norm;
        if norm <= options.tolerance * rho {
            break Stop::Converged;
        }
        if iteration == options.max_iterations {
            break Stop::IterationLimit {
                iterations: options.max_iterations,
                relative_residual: report.relative_residual,
                tolerance: options.tolerance,
            };
        }
        let mut regularization = None;
        if refresh || !objective.is_factorised() {
            match objective.factorise(x) {
                Ok(size) => {
                    report.tangent_evaluations += 1;
                    report.regularized |= size > 0.0;
                    regularization = Some(size);
                }
                Err(reason) => break Stop::Factorisation(reason),
            }
            refresh = !options.reuse_tangent;
        } else if !objective.refresh_cheap_part(x) && !objective.is_factorised() {
            match objective.factorise(x) {
                Ok(size) => {
                    report.tangent_evaluations += 1;
                    report.regularized |= size > 0.0;
                    regularization = Some(size);
                }
                Err(reason) => break Stop::Factorisation(reason),
            }
        }
        ws.direction.copy_from(&ws.gradient);
        objective.solve(&mut ws.direction);
        ws.direction.neg_mut();
        let settled = || {
            objective
                .relative_step(x, &ws.direction)
                .is_some_and(|step| step <= options.tolerance)
        };
        if iteration > 0 && contracted && settled() {
            break Stop::Converged;
        }
        let slope = ws.gradient.dot(&ws.direction);
        report.iterations += 1;
        match line_search(objective, x, ws, value, slope, norm, &options.line_search) {
            Some(step) => {
                refresh |= step.backtracked;
                ws.history.push(Iteration {
                    iteration,
                    residual: report.relative_residual,
                    value,
                    step_length: step.alpha,
                    regularization,
                });
                std::mem::swap(x, &mut ws.trial);
                value = step.value;
                if step.has_gradient {
                    std::mem::swap(&mut ws.gradient, &mut ws.trial_gradient);
                } else {
                    objective.gradient(x, &mut ws.gradient);
                }
                stalled = false;
            }
            // No decrease along a possibly stale direction: retry once with a fresh tangent;
            // at a fresh tangent the iterate is as good as it gets (round-off floor).
            None if !stalled => {
                stalled = true;
                refresh = true;
            }
            None => {
                break Stop::LineSearch {
                    gradient_norm: norm,
                    slope,
                };
            }
        }
        iteration += 1;
    };
    report
}

/// An accepted line-search step (the point itself is left in the workspace's trial buffer).
struct Step {
    value: f64,
    /// Whether `∇Φ` at the point was computed (into the workspace's trial gradient).
    has_gradient: bool,
    alpha: f64,
    backtracked: bool,
}

/// Backtracking from α = 1 along the workspace's direction d ([`LineSearch`]); `value` is
/// Φ(x), `slope` gᵀd and `gradient_norm` ‖g‖₂ at x. The accepted point is left in `ws.trial`;
/// `None` when no step length is accepted.
fn line_search<O: Objective + ?Sized>(
    objective: &mut O,
    x: &DVector<f64>,
    ws: &mut NewtonWorkspace,
    value: f64,
    slope: f64,
    gradient_norm: f64,
    search: &LineSearch,
) -> Option<Step> {
    if slope.is_nan() || slope >= 0.0 {
        return None;
    }
    let slack = match search.rounding {
        Rounding::Slack(eps) => eps * value.abs(),
        Rounding::GradientDecrease(_) => 0.0,
    };
    let mut alpha = 1.0;
    let mut last = None;
    for halvings in 0..search.max_halvings {
        ws.trial.copy_from(x);
        ws.trial.axpy(alpha, &ws.direction, 1.0);
        let t = objective.value(&ws.trial);
        let backtracked = halvings > 0;
        if t.value.is_finite() {
            if t.value <= value + search.armijo * alpha * slope + slack {
                return Some(Step {
                    value: t.value,
                    has_gradient: false,
                    alpha,
                    backtracked,
                });
            }
            if let Rounding::GradientDecrease(eps) = search.rounding
                && (t.value - value).abs() <= eps * t.magnitude
            {
                objective.gradient(&ws.trial, &mut ws.trial_gradient);
                if ws.trial_gradient.norm() < gradient_norm {
                    return Some(Step {
                        value: t.value,
                        has_gradient: true,
                        alpha,
                        backtracked,
                    });
                }
            }
        }
        last = Some(Step {
            value: t.value,
            has_gradient: false,
            alpha,
            backtracked: true,
        });
        alpha *= 0.5;
    }
    if search.accept_last { last } else { None }
}

/// Cholesky factor of a symmetric matrix made positive definite where needed: when the
/// factorisation of A fails, A is replaced by `V max(Λ, floor) Vᵀ` from its
/// eigen-decomposition, `floor = max(EIGEN_FLOOR·λ_max, min_floor)`. In a time step
/// `min_floor` is the inertia `1/(βdt²)`, so a direction of negative curvature moves no farther
/// than a free mass would. Returns the factor and the floor when the fallback was used.
pub fn positive_factor(a: DMatrix<f64>, min_floor: f64) -> (Cholesky<f64, Dyn>, Option<f64>) {
    if let Some(ch) = a.clone().cholesky() {
        return (ch, None);
    }
    let eig = a.symmetric_eigen();
    let top = eig.eigenvalues.amax().max(f64::MIN_POSITIVE);
    let floor = (EIGEN_FLOOR * top).max(min_floor);
    let clamped = eig.eigenvalues.map(|l| l.max(floor));
    let v = &eig.eigenvectors;
    let projected = v * DMatrix::from_diagonal(&clamped) * v.transpose();
    let sym = (&projected + projected.transpose()) * 0.5;
    let ch = sym
        .cholesky()
        .expect("a clamped eigen-decomposition is positive definite");
    (ch, Some(floor))
}

/// The held factorisation of a dense Newton matrix (none at first): the lower Cholesky factor
/// L of A (or of its positive-definite stand-in, as [`positive_factor`] makes it) in storage
/// that is reused from one factorisation to the next, so that refactorising a matrix of the
/// same size allocates nothing unless the eigenvalue fallback is needed.
#[derive(Clone, Debug, Default)]
pub struct DenseFactor {
    /// L in the lower triangle (n × n; the strict upper triangle is scratch).
    l: DMatrix<f64>,
    factorised: bool,
}

impl DenseFactor {
    /// Factorises `a` (n × n, symmetric; only its lower triangle is read) and keeps the factor.
    /// When A is not positive definite it is replaced as in [`positive_factor`] (this path
    /// allocates). Returns the eigenvalue floor of the fallback, 0 when `a` was positive
    /// definite.
    pub fn factorise(&mut self, a: &DMatrix<f64>, min_floor: f64) -> f64 {
        if self.l.shape() != a.shape() {
            self.l = DMatrix::zeros(a.nrows(), a.ncols());
        }
        self.l.copy_from(a);
        self.factorised = cholesky_in_place(&mut self.l);
        if self.factorised {
            return 0.0;
        }
        let (factor, floor) = positive_factor(a.clone(), min_floor);
        self.l = factor.unpack();
        self.factorised = true;
        floor.unwrap_or(0.0)
    }

    /// Overwrites `r` with `A⁻¹ r` using the held factor (forward then back substitution).
    /// Panics when there is none.
    pub fn solve_in_place(&self, r: &mut DVector<f64>) {
        assert!(self.factorised, "a factorised Newton matrix");
        let l = &self.l;
        let n = l.nrows();
        for i in 0..n {
            let mut s = r[i];
            for k in 0..i {
                s -= l[(i, k)] * r[k];
            }
            r[i] = s / l[(i, i)];
        }
        for i in (0..n).rev() {
            let mut s = r[i];
            for k in i + 1..n {
                s -= l[(k, i)] * r[k];
            }
            r[i] = s / l[(i, i)];
        }
    }

    /// `A⁻¹ r` with the held factor. Panics when there is none.
    pub fn solve(&self, r: &DVector<f64>) -> DVector<f64> {
        let mut x = r.clone();
        self.solve_in_place(&mut x);
        x
    }

    /// Whether a factor is held.
    pub fn is_factorised(&self) -> bool {
        self.factorised
    }

    /// Drops the held factor (the storage is kept).
    pub fn clear(&mut self) {
        self.factorised = false;
    }
}

/// Overwrites the lower triangle of the symmetric `a` with its Cholesky factor L (`A = L Lᵀ`,
/// column by column). Returns false, leaving `a` partly overwritten, when a pivot is not
/// positive and finite (A not positive definite).
fn cholesky_in_place(a: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Rosenbrock function `(1 − x)² + 100 (y − x²)²` with its exact Hessian, made positive
    /// definite by [`positive_factor`].
    struct Rosenbrock {
        factor: DenseFactor,
    }

    impl Objective for Rosenbrock {
        fn value(&mut self, p: &DVector<f64>) -> Value {
            let (x, y) = (p[0], p[1]);
            let v = (1.0 - x).powi(2) + 100.0 * (y - x * x).powi(2);
            Value {
                value: v,
                magnitude: v.abs(),
            }
        }
        fn gradient(&mut self, p: &DVector<f64>, g: &mut DVector<f64>) {
            let (x, y) = (p[0], p[1]);
            g[0] = -2.0 * (1.0 - x) - 400.0 * x * (y - x * x);
            g[1] = 200.0 * (y - x * x);
        }
        fn factorise(&mut self, p: &DVector<f64>) -> Result<f64, String> {
            let (x, y) = (p[0], p[1]);
            let h = DMatrix::from_row_slice(
                2,
                2,
                &[
                    2.0 - 400.0 * (y - 3.0 * x * x),
                    -400.0 * x,
                    -400.0 * x,
                    200.0,
                ],
            );
            Ok(self.factor.factorise(&h, 0.0))
        }
        fn solve(&self, r: &mut DVector<f64>) {
            self.factor.solve_in_place(r)
        }
        fn is_factorised(&self) -> bool {
            self.factor.is_factorised()
        }
    }

    fn rosenbrock() -> Rosenbrock {
        Rosenbrock {
            factor: DenseFactor::default(),
        }
    }

    #[test]
    fn full_and_modified_newton_find_the_minimum() {
        for reuse_tangent in [false, true] {
            let options = NewtonOptions {
                tolerance: 1e-12,
                max_iterations: 200,
                reuse_tangent,
                ..NewtonOptions::default()
            };
            let mut f = rosenbrock();
            let x0 = DVector::from_vec(vec![-1.2, 1.0]);
            let (x, report) = minimise(&mut f, x0, ResidualScale::Initial { floor: 1.0 }, &options);
            assert!(report.converged(), "{report:?}");
            assert!(
                (x[0] - 1.0).abs() < 1e-9 && (x[1] - 1.0).abs() < 1e-9,
                "{x}"
            );
            assert!(report.relative_residual <= 1e-12);
            assert_eq!(report.history.len(), report.iterations);
            assert!(report.history.iter().any(|i| i.step_length < 1.0));
            assert!(report.history.windows(2).all(|w| w[1].value <= w[0].value));
            if reuse_tangent {
                assert!(report.tangent_evaluations <= report.iterations);
            } else {
                assert_eq!(report.tangent_evaluations, report.iterations);
                assert!(report.history.iter().all(|i| i.regularization.is_some()));
            }
        }
    }

    /// Rosenbrock times `scale`, shifted by `SHIFT`: a stiff objective whose residual test is
    /// met only where rounding happens to zero the gradient; with `step_test` it bounds a step
    /// by its largest component.
    struct Stiff {
        inner: Rosenbrock,
        scale: f64,
        step_test: bool,
    }

    const SHIFT: [f64; 2] = [1.0 / 3.0, 1.0 / 7.0];

    fn shifted(p: &DVector<f64>) -> DVector<f64> {
        DVector::from_vec(vec![p[0] + SHIFT[0], p[1] + SHIFT[1]])
    }

    impl Objective for Stiff {
        fn value(&mut self, p: &DVector<f64>) -> Value {
            let v = self.inner.value(&shifted(p)).value * self.scale;
            Value {
                value: v,
                magnitude: v.abs(),
            }
        }
        fn gradient(&mut self, p: &DVector<f64>, g: &mut DVector<f64>) {
            self.inner.gradient(&shifted(p), g);
            *g *= self.scale;
        }
        fn factorise(&mut self, p: &DVector<f64>) -> Result<f64, String> {
            self.inner.factorise(&shifted(p))
        }
        fn solve(&self, r: &mut DVector<f64>) {
            self.inner.solve(r);
            *r /= self.scale;
        }
        fn is_factorised(&self) -> bool {
            self.inner.is_factorised()
        }
        fn relative_step(&self, _x: &DVector<f64>, p: &DVector<f64>) -> Option<f64> {
            self.step_test.then(|| p.amax())
        }
    }

    #[test]
    fn the_step_test_stops_a_stiff_objective_at_its_minimum() {
        let options = NewtonOptions {
            tolerance: 1e-10,
            max_iterations: 60,
            reuse_tangent: false,
            ..NewtonOptions::default()
        };
        let solve = |step_test| {
            let mut f = Stiff {
                inner: rosenbrock(),
                scale: 1e14,
                step_test,
            };
            let x0 = DVector::from_vec(vec![-1.2, 1.0]);
            let (x, report) = minimise(&mut f, x0, ResidualScale::Fixed(1.0), &options);
            assert!(report.converged(), "step test {step_test}: {report:?}");
            let (x0, x1) = (1.0 - SHIFT[0], 1.0 - SHIFT[1]);
            assert!((x[0] - x0).abs() < 1e-9 && (x[1] - x1).abs() < 1e-9, "{x}");
            report.iterations
        };
        let (with, without) = (solve(true), solve(false));
        assert!(
            with < without,
            "{with} iterations with the step test, {without} without"
        );
    }

    #[test]
    fn the_iteration_limit_and_a_fixed_scale_are_honoured() {
        let options = NewtonOptions {
            max_iterations: 3,
            reuse_tangent: false,
            ..NewtonOptions::default()
        };
        let mut f = rosenbrock();
        let x0 = DVector::from_vec(vec![-1.2, 1.0]);
        let mut g0 = DVector::zeros(2);
        f.gradient(&x0, &mut g0);
        let g0 = g0.norm();
        let (_, report) = minimise(&mut f, x0, ResidualScale::Fixed(2.0 * g0), &options);
        assert_eq!(report.iterations, 3);
        assert!(matches!(
            report.stop,
            Stop::IterationLimit { iterations: 3, .. }
        ));
        assert_eq!(report.history[0].residual, 0.5);
        assert!(report.stop.to_string().contains("3 Newton iterations"));
    }

    /// `Φ = x²` with a Newton matrix of the wrong sign: every direction points uphill.
    struct Uphill;

    impl Objective for Uphill {
        fn value(&mut self, x: &DVector<f64>) -> Value {
            let v = x[0] * x[0];
            Value {
                value: v,
                magnitude: v,
            }
        }
        fn gradient(&mut self, x: &DVector<f64>, g: &mut DVector<f64>) {
            g[0] = 2.0 * x[0];
        }
        fn factorise(&mut self, _: &DVector<f64>) -> Result<f64, String> {
            Ok(0.0)
        }
        // H⁻¹ with a negative "H": the direction goes uphill.
        fn solve(&self, r: &mut DVector<f64>) {
            r.neg_mut();
        }
        fn is_factorised(&self) -> bool {
            true
        }
    }

    #[test]
    fn a_failed_line_search_is_retried_once_with_a_fresh_tangent() {
        let options = NewtonOptions::default();
        let (x, report) = minimise(
            &mut Uphill,
            DVector::from_vec(vec![1.0]),
            ResidualScale::Fixed(1.0),
            &options,
        );
        assert_eq!(x[0], 1.0);
        assert_eq!(report.iterations, 2);
        assert_eq!(report.tangent_evaluations, 1);
        assert!(matches!(report.stop, Stop::LineSearch { .. }));
        assert!(!report.converged());
    }

    /// A constant Φ = 1 whose gradient `10⁻³ (x − 2)` vanishes at x = 2.
    struct Plateau;

    impl Objective for Plateau {
        fn value(&mut self, _: &DVector<f64>) -> Value {
            Value {
                value: 1.0,
                magnitude: 1.0,
            }
        }
        fn gradient(&mut self, x: &DVector<f64>, g: &mut DVector<f64>) {
            g[0] = 1e-3 * (x[0] - 2.0);
        }
        fn factorise(&mut self, _: &DVector<f64>) -> Result<f64, String> {
            Ok(0.0)
        }
        fn solve(&self, r: &mut DVector<f64>) {
            *r *= 1e3;
        }
        fn is_factorised(&self) -> bool {
            true
        }
    }

    #[test]
    fn only_the_gradient_rule_accepts_a_plateau() {
        // The Newton step reaches x = 2 without changing Φ: it fails the strict Armijo test,
        // but the gradient vanishes there. The slack instead admits only steps whose predicted
        // decrease c₁α|gᵀd| is below the allowance ε|Φ|, which creep.
        let options = |rounding| NewtonOptions {
            tolerance: 1e-6,
            line_search: LineSearch {
                rounding,
                ..LineSearch::default()
            },
            ..NewtonOptions::default()
        };
        let start = DVector::from_vec(vec![0.0]);
        let (x, report) = minimise(
            &mut Plateau,
            start.clone(),
            ResidualScale::Fixed(1.0),
            &options(Rounding::GradientDecrease(1e-13)),
        );
        assert!(report.converged(), "{report:?}");
        assert_eq!((x[0], report.history[0].step_length), (2.0, 1.0));
        let (x, report) = minimise(
            &mut Plateau,
            start,
            ResidualScale::Fixed(1.0),
            &options(Rounding::Slack(1e-13)),
        );
        assert!(!report.converged());
        assert!(report.history.iter().all(|i| i.step_length < 1e-6));
        assert!(x[0] > 0.0 && x[0] < 1e-3);
    }

    /// `Φ = 1 + |x|` with the gradient −1 everywhere: the "descent" direction +1 only rises.
    struct Rising;

    impl Objective for Rising {
        fn value(&mut self, x: &DVector<f64>) -> Value {
            let v = 1.0 + x[0].abs();
            Value {
                value: v,
                magnitude: v,
            }
        }
        fn gradient(&mut self, _: &DVector<f64>, g: &mut DVector<f64>) {
            g[0] = -1.0;
        }
        fn factorise(&mut self, _: &DVector<f64>) -> Result<f64, String> {
            Ok(0.0)
        }
        fn solve(&self, _: &mut DVector<f64>) {}
        fn is_factorised(&self) -> bool {
            true
        }
    }

    #[test]
    fn accept_last_takes_the_shortest_step_when_nothing_passes() {
        let options = NewtonOptions {
            line_search: LineSearch {
                max_halvings: 4,
                accept_last: true,
                ..LineSearch::default()
            },
            max_iterations: 1,
            ..NewtonOptions::default()
        };
        let (x, report) = minimise(
            &mut Rising,
            DVector::from_vec(vec![0.0]),
            ResidualScale::Fixed(1.0),
            &options,
        );
        assert_eq!(x[0], 0.125);
        assert_eq!(report.history[0].step_length, 0.125);
        assert!(matches!(report.stop, Stop::IterationLimit { .. }));
    }

    #[test]
    fn positive_factor_clamps_negative_curvature() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -4.0]);
        let (ch, floor) = positive_factor(a, 0.5);
        assert_eq!(floor, Some(0.5));
        let x = ch.solve(&DVector::from_vec(vec![1.0, 1.0]));
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 2.0).abs() < 1e-12);
        let (_, none) = positive_factor(DMatrix::identity(2, 2), 0.5);
        assert_eq!(none, None);
    }

    #[test]
    fn dense_factor_solves_and_reuses_its_storage() {
        let a = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let b = DVector::from_vec(vec![1.0, -2.0, 0.5]);
        let mut f = DenseFactor::default();
        assert!(!f.is_factorised());
        assert_eq!(f.factorise(&a, 0.0), 0.0);
        let x = f.solve(&b);
        assert!((&a * &x - &b).norm() < 1e-12);
        // Not positive definite: the clamped fallback, as positive_factor makes it.
        let bad = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -4.0]);
        assert_eq!(f.factorise(&bad, 0.5), 0.5);
        let y = f.solve(&DVector::from_vec(vec![1.0, 1.0]));
        assert!((y[0] - 1.0).abs() < 1e-12 && (y[1] - 2.0).abs() < 1e-12);
        f.clear();
        assert!(!f.is_factorised());
    }
}
