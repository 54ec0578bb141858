//! One time step: the frozen step quantities, Φ and its derivatives over the step unknowns, its
//! minimisation by [`newton::minimise`], sub-stepping and the energy check of Newmark steps.

use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3};

use super::{ENERGY_GROWTH_LIMIT, Integrator, MAX_SUBSTEP_DEPTH, Simulator, StepReport};
use crate::sim::forces::Evaluation;
use crate::sim::newton::{self, DenseFactor, Objective, ResidualScale, Value};

/// Quantities frozen during one step.
pub(super) struct StepFrame {
    pub(super) z_pred: DVector<f64>,
    pub(super) v_pred: DVector<f64>,
    pub(super) c_pred: Vector3<f64>,
    pub(super) omega_dt: Vector3<f64>,
    pub(super) inertia: Matrix3<f64>,
    pub(super) r_n: UnitQuaternion<f64>,
    pub(super) beta: f64,
    pub(super) gamma: f64,
    /// Gravity load on the elastic modes, and the constant damping force C ṽ.
    pub(super) linear_load: DVector<f64>,
    /// Active pokes at the end of the step.
    pub(super) pokes: Vec<usize>,
    /// IPs that may reach the ground during the step (see [`Simulator::contact_candidates`]).
    pub(super) contact_candidates: Vec<usize>,
    /// Each grab's material point `x̄_n` (m, world) at the start of the step.
    pub(super) grab_start: Vec<Vector3<f64>>,
}

impl Simulator {
    /// The current state as step unknowns (θ = 0) with the frame it refers to.
    /// Only the frame rotation and (with `contacts`) the contact candidates of the returned
    /// frame are meaningful: it serves position and energy queries, not a step.
    pub(super) fn current_unknowns(&self, contacts: bool) -> (DVector<f64>, StepFrame) {
        let (beta, gamma) = self.opts.integrator.coefficients();
        let sf = StepFrame {
            z_pred: self.z.clone(),
            v_pred: self.v.clone(),
            c_pred: self.rigid.c,
            omega_dt: Vector3::zeros(),
            inertia: Matrix3::zeros(),
            r_n: self.rigid.rotation,
            beta,
            gamma,
            linear_load: DVector::zeros(self.r),
            pokes: Vec::new(),
            contact_candidates: if contacts {
                self.contact_candidates(self.opts.dt)
            } else {
                Vec::new()
            },
            grab_start: Vec::new(),
        };
        let mut y = DVector::zeros(self.dims());
        y.rows_mut(0, self.r).copy_from(&self.z);
        if self.free {
            y.rows_mut(self.r, 3).copy_from(&self.rigid.c);
        }
        (y, sf)
    }

    /// Mechanical energy (J): kinetic + elastic + ground penalty + gravity potential, and a
    /// positive scale for relative comparisons (the same without the gravity potential).
    fn mechanical_energy(&self) -> (f64, f64) {
        let (y, sf) = self.current_unknowns(true);
        let ground = self.ground_energy(&y, &sf);
        let gravity = if self.free {
            -self.model.rigid.mass * Vector3::from(self.opts.gravity).dot(&self.rigid.c)
        } else {
            0.0
        } - self.gravity_load().dot(&self.z);
        let positive = self.kinetic_energy() + self.elastic_energy() + ground + self.grab_energy();
        (positive + gravity, positive.max(f64::MIN_POSITIVE))
    }

    fn prepare(&self) -> StepFrame {
        let dt = self.opts.dt;
        let (beta, gamma) = self.opts.integrator.coefficients();
        let newmark = self.opts.integrator == Integrator::Newmark;
        let (z_pred, v_pred, c_pred) = if newmark {
            (
                &self.z + &self.v * dt + &self.a * (dt * dt / 4.0),
                &self.v + &self.a * (dt / 2.0),
                self.rigid.c + self.rigid.v * dt + self.rigid.a * (dt * dt / 4.0),
            )
        } else {
            (
                &self.z + &self.v * dt,
                self.v.clone(),
                self.rigid.c + self.rigid.v * dt,
            )
        };
        let inertia = self.world_inertia();
        let omega = inertia.try_inverse().unwrap_or_else(Matrix3::zeros) * self.rigid.momentum;
        let linear_load = self.gravity_load() - &self.damping * &v_pred;
        let t_end = self.time + dt;
        let pokes = (0..self.pokes.len())
            .filter(|&i| self.pokes[i].t0 <= t_end && t_end < self.pokes[i].t1)
            .collect();
        StepFrame {
            z_pred,
            v_pred,
            c_pred,
            omega_dt: omega * dt,
            inertia,
            r_n: self.rigid.rotation,
            beta,
            gamma,
            linear_load,
            pokes,
            contact_candidates: self.contact_candidates(dt),
            grab_start: self.grab_positions(),
        }
    }

    /// Φ(y), and when asked its gradient and Gauss–Newton/exact Newton matrix (without the
    /// elastic tangent, which the caller adds).
    fn objective(
        &self,
        y: &DVector<f64>,
        sf: &StepFrame,
        derivatives: bool,
    ) -> (f64, DVector<f64>, DMatrix<f64>, usize) {
        let dt = self.opts.dt;
        let n = self.dims();
        let r = self.r;
        let mut grad = DVector::zeros(n);
        let mut hess = if derivatives {
            DMatrix::zeros(n, n)
        } else {
            DMatrix::zeros(0, 0)
        };
        let dz = y.rows(0, r) - &sf.z_pred;
        let inv = 1.0 / (sf.beta * dt * dt);
        let cdamp = sf.gamma / (sf.beta * dt);
        let c_dz = &self.damping * &dz;
        let mut phi = 0.5 * inv * dz.norm_squared() + 0.5 * cdamp * dz.dot(&c_dz)
            - sf.linear_load.dot(&y.rows(0, r));
        if derivatives {
            grad.rows_mut(0, r)
                .copy_from(&(&dz * inv + &c_dz * cdamp - &sf.linear_load));
            let mut block = &self.damping * cdamp;
            for i in 0..r {
                block[(i, i)] += inv;
            }
            hess.view_mut((0, 0), (r, r)).copy_from(&block);
        }
        if self.free {
            let m = self.model.rigid.mass;
            let c = Vector3::new(y[r], y[r + 1], y[r + 2]);
            let theta = Vector3::new(y[r + 3], y[r + 4], y[r + 5]);
            let g = Vector3::from(self.opts.gravity);
            let dc = c - sf.c_pred;
            let dth = theta - sf.omega_dt;
            let ith = sf.inertia * dth / (dt * dt);
            phi += 0.5 * m * inv * dc.norm_squared() - m * g.dot(&c) + 0.5 * dth.dot(&ith);
            if derivatives {
                grad.rows_mut(r, 3).copy_from(&(dc * (m * inv) - g * m));
                grad.rows_mut(r + 3, 3).copy_from(&ith);
                hess.view_mut((r, r), (3, 3))
                    .copy_from(&(Matrix3::identity() * (m * inv)));
                hess.view_mut((r + 3, r + 3), (3, 3))
                    .copy_from(&(sf.inertia / (dt * dt)));
            }
        }
        for &p in &sf.pokes {
            let poke = &self.pokes[p];
            for &(k, w) in &poke.ips {
                let (x, jac) = self.ip_position(k, y, sf, derivatives);
                let f = poke.force * w;
                phi -= f.dot(&x);
                if let Some(j) = jac {
                    grad -= j.transpose() * DVector::from_column_slice(f.as_slice());
                }
            }
        }
        phi += self.grab_terms(y, sf, &mut grad, &mut hess, derivatives);
        let mut contacts = 0;
        if let Some(ground) = self.may_touch_ground(y) {
            for &k in &sf.contact_candidates {
                let (x, _) = self.ip_position(k, y, sf, false);
                let depth = ground - x.y;
                if depth <= 0.0 {
                    continue;
                }
                contacts += 1;
                let kappa = self.ground_stiffness[k];
                phi += 0.5 * kappa * depth * depth;
                if derivatives {
                    let (_, jac) = self.ip_position(k, y, sf, true);
                    let jy = jac.expect("jacobian").row(1).transpose();
                    grad -= &jy * (kappa * depth);
                    hess.ger(kappa, &jy, &jy, 1.0);
                }
            }
        }
        (phi, grad, hess, contacts)
    }

    /// Advances one time step of `dt`. A step whose Newton iteration does not converge is
    /// retried as two half steps, recursively up to [`MAX_SUBSTEP_DEPTH`] halvings. A sub-step
    /// that still fails keeps its best configuration but drops the elastic velocity (a state
    /// that is not finite is rolled back instead), and is reported as unconverged: a failure
    /// can only remove energy, and the simulation never produces NaN.
    ///
    /// With [`SimulationOptions::threads`](super::SimulationOptions::threads) set, the step
    /// runs in the simulator's own pool.
    pub fn step(&mut self) -> StepReport {
        let pool = self.pool.take();
        let report = match &pool {
            Some(p) => p.install(|| self.step_here()),
            None => self.step_here(),
        };
        self.pool = pool;
        report
    }

    fn step_here(&mut self) -> StepReport {
        let dt = self.opts.dt;
        let mut rep = self.step_adaptive(dt, 0);
        if self.opts.dt != dt {
            self.opts.dt = dt;
            self.factor.clear();
        }
        self.steps += 1;
        rep.substeps = rep.substeps.max(1);
        rep
    }

    fn step_adaptive(&mut self, dt: f64, depth: usize) -> StepReport {
        let saved = (
            self.z.clone(),
            self.v.clone(),
            self.a.clone(),
            self.rigid.clone(),
            self.time,
            self.elastic_energy,
        );
        if self.opts.dt != dt {
            self.opts.dt = dt;
            self.factor.clear();
        }
        let check_energy = self.opts.integrator == Integrator::Newmark;
        let before = check_energy.then(|| (self.mechanical_energy(), self.poke_positions()));
        let mut rep = self.single_step();
        rep.substeps = 1;
        let finite = self.z.iter().chain(self.v.iter()).all(|x| x.is_finite())
            && self
                .rigid
                .c
                .iter()
                .chain(self.rigid.v.iter())
                .all(|x| x.is_finite());
        if let (Some(((e0, scale), x0)), true) = (before, finite && rep.converged) {
            let work = self.poke_work(&x0);
            let (e1, _) = self.mechanical_energy();
            if e1 - e0 - work > ENERGY_GROWTH_LIMIT * (scale + work.abs()) {
                rep.converged = false;
                rep.energy_rejections += 1;
            }
        }
        if rep.converged && finite {
            return rep;
        }
        let restore = |sim: &mut Self| {
            (sim.z, sim.v, sim.a, sim.rigid, sim.time, sim.elastic_energy) = saved.clone();
            sim.factor.clear();
        };
        if depth == MAX_SUBSTEP_DEPTH {
            // Last resort: keep the configuration with the lowest incremental potential found
            // (or the previous one if it is not finite) and drop the elastic velocity, so that
            // a failed step can only remove energy.
            if !finite {
                restore(self);
                self.rigid.v = Vector3::zeros();
                self.rigid.momentum = Vector3::zeros();
                self.time += dt;
            }
            self.v.fill(0.0);
            self.a.fill(0.0);
            rep.converged = false;
            return rep;
        }
        restore(self);
        let first = self.step_adaptive(dt / 2.0, depth + 1);
        let second = self.step_adaptive(dt / 2.0, depth + 1);
        StepReport {
            newton_iterations: rep.newton_iterations
                + first.newton_iterations
                + second.newton_iterations,
            tangent_evaluations: rep.tangent_evaluations
                + first.tangent_evaluations
                + second.tangent_evaluations,
            converged: first.converged && second.converged,
            relative_residual: first.relative_residual.max(second.relative_residual),
            regularized: rep.regularized || first.regularized || second.regularized,
            contacts: second.contacts,
            substeps: first.substeps + second.substeps,
            energy_rejections: rep.energy_rejections
                + first.energy_rejections
                + second.energy_rejections,
        }
    }

    fn single_step(&mut self) -> StepReport {
        let sf = self.prepare();
        let n = self.dims();
        let r = self.r;
        let mut y = DVector::zeros(n);
        y.rows_mut(0, r).copy_from(&sf.z_pred);
        if self.free {
            y.rows_mut(r, 3).copy_from(&sf.c_pred);
            y.rows_mut(r + 3, 3).copy_from(&sf.omega_dt);
        }
        let newton = self.opts.newton;
        let factor = std::mem::take(&mut self.factor);
        let scale = ResidualScale::Initial {
            floor: self.force_scale(),
        };
        let mut objective = StepObjective::new(self, &sf, factor);
        let (y, result) = newton::minimise(&mut objective, y, scale, &newton);
        let (factor, elastic, contacts) = objective.finish(&y);
        if newton.reuse_tangent {
            self.factor = factor;
        }
        self.elastic_energy = elastic.energy;
        self.finish_step(&y, &sf);
        StepReport {
            newton_iterations: result.iterations,
            tangent_evaluations: result.tangent_evaluations,
            converged: result.converged(),
            relative_residual: result.relative_residual,
            regularized: result.regularized,
            contacts,
            substeps: 0,
            energy_rejections: 0,
        }
    }

    /// The floor of the convergence test's residual scale, for steps whose predictor is already
    /// (nearly) stationary: the largest of the inertial force of a 10⁻⁶ change of a coordinate
    /// within one step, the body's weight `m|g|` and the norm of the elastic gravity load (both
    /// when the body is free or pinned), and the applied forces. A body resting on the ground
    /// balances its weight against contact forces of the same size, so the residual cannot be
    /// computed more accurately than about `ε·m|g|`: a floor below that (the inertial term
    /// alone, 4·10⁻² N at dt = 5 ms against 7.7 kN for Spot) asks Newton for an accuracy that
    /// rounding forbids, and once the body is at rest every step then fails, is halved down to
    /// 16 sub-steps and takes ~20× longer (the stall of issue 18).
    fn force_scale(&self) -> f64 {
        let dt = self.opts.dt;
        let inertial = 1e-6 * (1.0 / (dt * dt)).max(1.0);
        let g = Vector3::from(self.opts.gravity).norm();
        let weight = self.model.rigid.mass * g;
        let elastic: f64 = self
            .mass_moments
            .iter()
            .map(|m| (m.norm() * g).powi(2))
            .sum();
        let applied: f64 = self.pokes.iter().map(|p| p.force.norm()).sum();
        inertial.max(weight).max(elastic.sqrt()).max(applied)
    }

    fn finish_step(&mut self, y: &DVector<f64>, sf: &StepFrame) {
        let dt = self.opts.dt;
        let r = self.r;
        let z = y.rows(0, r).into_owned();
        let a = (&z - &sf.z_pred) / (sf.beta * dt * dt);
        self.v = &sf.v_pred + &a * (sf.gamma * dt);
        self.a = a;
        self.z = z;
        if self.free {
            let c = Vector3::new(y[r], y[r + 1], y[r + 2]);
            let theta = Vector3::new(y[r + 3], y[r + 4], y[r + 5]);
            let (c_vpred, newmark) = match self.opts.integrator {
                Integrator::Newmark => (self.rigid.v + self.rigid.a * (dt / 2.0), true),
                Integrator::BackwardEuler => (self.rigid.v, false),
            };
            let ac = (c - sf.c_pred) / (sf.beta * dt * dt);
            self.rigid.v = c_vpred + ac * (sf.gamma * dt);
            self.rigid.a = if newmark { ac } else { Vector3::zeros() };
            self.rigid.c = c;
            self.rigid.momentum = sf.inertia * theta / dt;
            self.rigid.rotation = UnitQuaternion::from_scaled_axis(theta) * sf.r_n;
        }
        self.time += dt;
    }
}

/// Φ of one time step (module docs) over the step unknowns y, for [`newton::minimise`]. The
/// elastic evaluation (energy and force) made for a value is reused by the gradient at the same
/// point; the factorised Newton matrix is handed in and back so that it can outlive the step.
struct StepObjective<'s> {
    sim: &'s Simulator,
    frame: &'s StepFrame,
    factor: DenseFactor,
    /// The elastic evaluation at the last value's point.
    trial: Option<(DVector<f64>, Evaluation)>,
    /// The elastic evaluation at the last gradient's point.
    current: Option<(DVector<f64>, Evaluation)>,
    /// The Newton matrix without the elastic tangent at the last gradient's point.
    rest_hessian: Option<(DVector<f64>, DMatrix<f64>)>,
    /// IPs in contact with the ground at the last gradient's point.
    contacts: usize,
}

impl<'s> StepObjective<'s> {
    fn new(sim: &'s Simulator, frame: &'s StepFrame, factor: DenseFactor) -> Self {
        StepObjective {
            sim,
            frame,
            factor,
            trial: None,
            current: None,
            rest_hessian: None,
            contacts: 0,
        }
    }

    fn elastic(&self, y: &DVector<f64>) -> Evaluation {
        self.sim
            .forces
            .evaluate(y.rows(0, self.sim.r).as_slice(), false)
    }

    /// The factor, the elastic evaluation at the final unknowns `y` and the contact count.
    fn finish(self, y: &DVector<f64>) -> (DenseFactor, Evaluation, usize) {
        let elastic = match (self.current, self.trial) {
            (Some((at, ev)), _) if at == *y => ev,
            (_, Some((at, ev))) if at == *y => ev,
            _ => self
                .sim
                .forces
                .evaluate(y.rows(0, self.sim.r).as_slice(), false),
        };
        (self.factor, elastic, self.contacts)
    }
}

impl Objective for StepObjective<'_> {
    fn value(&mut self, y: &DVector<f64>) -> Value {
        let ev = self.elastic(y);
        let value = self.sim.objective(y, self.frame, false).0 + ev.energy;
        self.trial = Some((y.clone(), ev));
        Value {
            value,
            magnitude: value.abs(),
        }
    }

    fn gradient(&mut self, y: &DVector<f64>) -> DVector<f64> {
        let ev = match self.trial.take() {
            Some((at, ev)) if at == *y => ev,
            _ => self.elastic(y),
        };
        let (_, mut grad, hess, contacts) = self.sim.objective(y, self.frame, true);
        {
            let mut head = grad.rows_mut(0, self.sim.r);
            head += &ev.force;
        }
        self.contacts = contacts;
        self.rest_hessian = Some((y.clone(), hess));
        self.current = Some((y.clone(), ev));
        grad
    }

    fn factorise(&mut self, y: &DVector<f64>) -> Result<f64, String> {
        let r = self.sim.r;
        let mut a = match self.rest_hessian.take() {
            Some((at, hess)) if at == *y => hess,
            _ => self.sim.objective(y, self.frame, true).2,
        };
        let t = self.sim.forces.tangent(y.rows(0, r).as_slice());
        let mut block = a.view_mut((0, 0), (r, r));
        block += t;
        let inertia = 1.0 / (self.frame.beta * self.sim.opts.dt * self.sim.opts.dt);
        Ok(self.factor.factorise(a, inertia))
    }

    fn solve(&self, r: &DVector<f64>) -> DVector<f64> {
        self.factor.solve(r)
    }

    fn is_factorised(&self) -> bool {
        self.factor.is_factorised()
    }
}
