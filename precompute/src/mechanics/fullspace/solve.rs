//! Static equilibrium and implicit time steps of the full-space model: the incremental potential
//! Π, its Newton minimisation with the sparse (shifted) Cholesky of its Hessian.

use nalgebra::DVector;
use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_runtime::sim::dynamics::Integrator;
use pienerf_runtime::sim::newton::{
    self, NewtonOptions, NewtonReport, Objective, ResidualScale, Value,
};

use super::{
    DynamicState, LoadIncrement, NonlinearModel, SHIFT_GROWTH, SHIFT_INITIAL, SHIFT_MAX,
    StaticOptions, StaticSolution, norm,
};
use crate::linalg::cholesky::SparseCholesky;
use crate::{Error, Result};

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

    fn gradient(&mut self, q: &DVector<f64>, gradient: &mut DVector<f64>) {
        let g = self.model.potential_gradient(self.potential, q.as_slice());
        gradient.as_mut_slice().copy_from_slice(&g);
    }

    fn factorise(&mut self, q: &DVector<f64>) -> std::result::Result<f64, String> {
        self.factorised = false;
        self.model
            .potential_hessian(self.potential, q.as_slice(), &mut self.hessian);
        let shift = factorize_shifted(self.factor, &self.model.pattern, &self.hessian)?;
        self.factorised = true;
        Ok(shift)
    }

    fn solve(&self, r: &mut DVector<f64>) {
        let x = self.factor.solve(r.as_slice());
        r.as_mut_slice().copy_from_slice(&x);
    }

    fn is_factorised(&self) -> bool {
        self.factorised
    }
}

impl NonlinearModel<'_> {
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
            path: Vec::new(),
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
                solution.path.push((target, next.clone()));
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
