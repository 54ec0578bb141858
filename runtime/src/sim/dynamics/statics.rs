//! Reduced statics: the equilibrium of the reduced forces under a load or gravity, by the
//! Newton minimiser of [`crate::sim::newton`].

use nalgebra::{DMatrix, DVector, Vector3};

use crate::error::{Error, Result};
use crate::model::ReducedModel;
use crate::sim::forces::ReducedForces;
use crate::sim::newton::{
    self, DenseFactor, LineSearch, NewtonOptions, Objective, ResidualScale, Rounding, Value,
};

/// Statics: the reduced equilibrium `f_int(z) = Σ_k ρ_k V_k U_kᵀ g` of a pinned body under
/// gravity `g` (m/s²), by [`static_solve`] in one load step. Returns z.
pub fn static_gravity_sag(
    forces: &ReducedForces,
    model: &ReducedModel,
    gravity: [f64; 3],
    tolerance: f64,
) -> Result<Vec<f64>> {
    let r = forces.coordinates();
    let first = model.modes.rigid_modes;
    let g = Vector3::from(gravity);
    let mut f = vec![0.0; r];
    for k in 0..model.ips.len() {
        let w = model.ips.density[k] * model.ips.volume[k];
        for (m, fm) in f.iter_mut().enumerate() {
            let d = model.modes.displacement(k, first + m);
            *fm += w * (d[0] as f64 * g.x + d[1] as f64 * g.y + d[2] as f64 * g.z);
        }
    }
    static_solve(forces, &f, 1, tolerance)
}

/// Statics under a general load: the reduced equilibrium `f_int(z) = f`, where `load` is the
/// generalised force on the elastic coordinates (`[r]`, N·m per unit coordinate; for point
/// forces `F_k` (N) at IPs, `f_m = Σ_k U_{k,m} · F_k` with the mode displacements U). Full Newton
/// ([`newton::minimise`]) with the [`STATIC_LINE_SEARCH`] on `Π(z) = U(z) − fᵀz`, the tangent
/// made positive definite by [`newton::positive_factor`]; the load is applied in `load_steps` equal
/// increments, each solved from the previous solution. Converged when `‖∇Π‖ ≤ tolerance · ‖f‖`
/// at every increment.
pub fn static_solve(
    forces: &ReducedForces,
    load: &[f64],
    load_steps: usize,
    tolerance: f64,
) -> Result<Vec<f64>> {
    let r = forces.coordinates();
    if load.len() != r || load_steps == 0 || !load.iter().all(|v| v.is_finite()) {
        return Err(Error::InvalidOption(format!(
            "static solve: {} load values for {r} coordinates, {load_steps} load steps",
            load.len()
        )));
    }
    let full = DVector::from_column_slice(load);
    let fnorm = full.norm();
    let mut z = DVector::<f64>::zeros(r);
    if fnorm == 0.0 {
        return Ok(z.as_slice().to_vec());
    }
    let options = NewtonOptions {
        tolerance,
        max_iterations: STATIC_MAX_ITERATIONS,
        reuse_tangent: false,
        line_search: STATIC_LINE_SEARCH,
    };
    for step in 1..=load_steps {
        let load = &full * (step as f64 / load_steps as f64);
        let mut objective = StaticObjective {
            forces,
            load: &load,
            tangent: None,
            factor: DenseFactor::default(),
        };
        let (solution, report) =
            newton::minimise(&mut objective, z, ResidualScale::Fixed(fnorm), &options);
        if !report.converged() {
            return Err(Error::Numerical(format!(
                "static solve did not converge at load step {step} of {load_steps}: {}",
                report.stop
            )));
        }
        z = solution;
    }
    Ok(z.as_slice().to_vec())
}

/// Newton iterations allowed per load increment of [`static_solve`].
const STATIC_MAX_ITERATIONS: usize = 100;

/// The line search of [`static_solve`]: step lengths down to 2⁻³⁴ (the first below 10⁻¹⁰), a
/// slack of `10⁻¹² |Π|`, and the shortest step taken when none decreases Π.
pub const STATIC_LINE_SEARCH: LineSearch = LineSearch {
    armijo: newton::DEFAULT_ARMIJO,
    max_halvings: 35,
    rounding: Rounding::Slack(1e-12),
    accept_last: true,
};

/// `Π(z) = U(z) − fᵀz` of [`static_solve`] for the reduced forces, with the dense tangent.
struct StaticObjective<'a> {
    forces: &'a ReducedForces,
    /// The load f of the increment (`[r]`).
    load: &'a DVector<f64>,
    /// The tangent `∂²U/∂z²` at the point of the last gradient, kept for the factorisation.
    tangent: Option<(DVector<f64>, DMatrix<f64>)>,
    factor: DenseFactor,
}

impl Objective for StaticObjective<'_> {
    fn value(&mut self, z: &DVector<f64>) -> Value {
        let value = self.forces.energy(z.as_slice()) - self.load.dot(z);
        Value {
            value,
            magnitude: value.abs(),
        }
    }

    fn gradient(&mut self, z: &DVector<f64>, gradient: &mut DVector<f64>) {
        let ev = self.forces.evaluate(z.as_slice(), true);
        self.tangent = Some((z.clone(), ev.tangent.expect("tangent")));
        gradient.copy_from(&(&ev.force - self.load));
    }

    fn factorise(&mut self, z: &DVector<f64>) -> Result<f64, String> {
        let tangent = match self.tangent.take() {
            Some((at, t)) if at == *z => t,
            _ => self.forces.tangent(z.as_slice()),
        };
        Ok(self.factor.factorise(&tangent, 0.0))
    }

    fn solve(&self, r: &mut DVector<f64>) {
        self.factor.solve_in_place(r)
    }

    fn is_factorised(&self) -> bool {
        self.factor.is_factorised()
    }
}
