//! One time step: the frozen step quantities, Φ and its derivatives over the step unknowns, its
//! minimisation by [`newton::minimise_in`], sub-stepping and the energy check of Newmark steps.
//! Everything works in the buffers of the simulator's [`Workspace`].

use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3};

use super::contact::Candidate;
use super::workspace::{Elastic, EvalBuffers, Scratch, Secant, Workspace};
use super::{ENERGY_GROWTH_LIMIT, Integrator, MAX_SUBSTEP_DEPTH, Simulator, StepReport};
use crate::sim::newton::{self, DenseFactor, Objective, ResidualScale, Value};

/// Quantities frozen during one step (buffers sized once, refilled by [`Simulator::prepare`]).
#[derive(Clone, Debug, Default)]
pub(super) struct StepFrame {
    pub(super) z_pred: DVector<f64>,
    pub(super) v_pred: DVector<f64>,
    pub(super) c_pred: Vector3<f64>,
    pub(super) omega_dt: Vector3<f64>,
    pub(super) inertia: Matrix3<f64>,
    pub(super) r_n: UnitQuaternion<f64>,
    pub(super) beta: f64,
    pub(super) gamma: f64,
    /// Gravity load on the elastic modes, less the constant damping force C ṽ.
    pub(super) linear_load: DVector<f64>,
    /// Active pokes at the end of the step.
    pub(super) pokes: Vec<usize>,
    /// Proxy–shape pairs that may touch during the step (see
    /// [`Simulator::contact_candidates`]).
    pub(super) contact_candidates: Vec<Candidate>,
    /// Each grab's material point `x̄_n` (m, world) at the start of the step.
    pub(super) grab_start: Vec<Vector3<f64>>,
}

impl Simulator {
    /// Mechanical energy (J): kinetic + elastic + contact penalty (over the step's contact
    /// candidates, as in Φ) + grabs + gravity potential, and a positive scale for relative
    /// comparisons (the same without the gravity potential).
    pub(super) fn mechanical_energy(&self, candidates: &[Candidate]) -> (f64, f64) {
        let ground = self.contact_now(candidates).energy;
        let gravity = if self.free {
            -self.model.rigid.mass * Vector3::from(self.opts.gravity).dot(&self.rigid.c)
        } else {
            0.0
        } - self.gravity_work(self.z.as_slice());
        let positive = self.kinetic_energy() + self.elastic_energy() + ground + self.grab_energy();
        (positive + gravity, positive.max(f64::MIN_POSITIVE))
    }

    /// Fills `sf` for a step of `dt` from the current state (all but the contact candidates,
    /// which the caller has set).
    fn prepare(&self, sf: &mut StepFrame) {
        let dt = self.opts.dt;
        (sf.beta, sf.gamma) = self.opts.integrator.coefficients();
        sf.z_pred.copy_from(&self.z);
        sf.z_pred.axpy(dt, &self.v, 1.0);
        sf.v_pred.copy_from(&self.v);
        if self.opts.integrator == Integrator::Newmark {
            sf.z_pred.axpy(dt * dt / 4.0, &self.a, 1.0);
            sf.v_pred.axpy(dt / 2.0, &self.a, 1.0);
            sf.c_pred = self.rigid.c + self.rigid.v * dt + self.rigid.a * (dt * dt / 4.0);
        } else {
            sf.c_pred = self.rigid.c + self.rigid.v * dt;
        }
        sf.inertia = self.world_inertia();
        let omega = sf.inertia.try_inverse().unwrap_or_else(Matrix3::zeros) * self.rigid.momentum;
        sf.omega_dt = omega * dt;
        sf.r_n = self.rigid.rotation;
        self.gravity_load_into(&mut sf.linear_load);
        sf.linear_load.gemv(-1.0, &self.damping, &sf.v_pred, 1.0);
        let t_end = self.time + dt;
        sf.pokes.clear();
        sf.pokes.extend(
            (0..self.pokes.len())
                .filter(|&i| self.pokes[i].t0 <= t_end && t_end < self.pokes[i].t1),
        );
        let pose = self.pose_now();
        sf.grab_start.clear();
        sf.grab_start.extend(
            self.grabs
                .iter()
                .map(|g| self.centroid(&g.ips, self.z.as_slice(), &pose)),
        );
    }

    /// Φ(y) and the number of contact candidates touching; with `grad` its gradient and with `hess`
    /// its Gauss–Newton/exact Newton matrix, both without the elastic part (which the caller
    /// adds). Allocates nothing.
    fn objective(
        &self,
        y: &DVector<f64>,
        sf: &StepFrame,
        s: &mut Scratch,
        mut grad: Option<&mut DVector<f64>>,
        mut hess: Option<&mut DMatrix<f64>>,
    ) -> (f64, usize) {
        let dt = self.opts.dt;
        let r = self.r;
        let z = &y.as_slice()[..r];
        let inv = 1.0 / (sf.beta * dt * dt);
        let cdamp = sf.gamma / (sf.beta * dt);
        s.dz.copy_from(&y.rows(0, r));
        s.dz -= &sf.z_pred;
        s.c_dz.gemv(1.0, &self.damping, &s.dz, 0.0);
        let mut phi = 0.5 * inv * s.dz.norm_squared() + 0.5 * cdamp * s.dz.dot(&s.c_dz)
            - sf.linear_load.dot(&y.rows(0, r));
        if let Some(g) = grad.as_deref_mut() {
            g.fill(0.0);
            let mut head = g.rows_mut(0, r);
            head.copy_from(&s.dz);
            head *= inv;
            head.axpy(cdamp, &s.c_dz, 1.0);
            head -= &sf.linear_load;
        }
        if let Some(h) = hess.as_deref_mut() {
            h.fill(0.0);
            let mut block = h.view_mut((0, 0), (r, r));
            block.copy_from(&self.damping);
            block *= cdamp;
            for i in 0..r {
                block[(i, i)] += inv;
            }
        }
        if self.free {
            phi += self.frame_terms(y, sf, inv, grad.as_deref_mut(), hess.as_deref_mut());
        }
        let pose = self.pose_at(y, sf);
        for &p in &sf.pokes {
            let poke = &self.pokes[p];
            for &(k, w) in &poke.ips {
                let f = poke.force * w;
                phi -= f.dot(&self.ip_world(k, z, &pose));
                if let Some(g) = grad.as_deref_mut() {
                    self.sub_ip_force(k, z, &pose, &f, g);
                }
            }
        }
        phi += self.grab_terms(y, sf, &pose, s, grad.as_deref_mut(), hess.as_deref_mut());
        let (contact, contacts) =
            self.contact_terms(&sf.contact_candidates, z, &pose, s, grad, hess);
        phi += contact;
        (phi, contacts)
    }

    /// The rigid frame's part of Φ (translation inertia and gravity, rotation inertia) with its
    /// gradient and Newton matrix blocks; `inv = 1/(β dt²)`.
    fn frame_terms(
        &self,
        y: &DVector<f64>,
        sf: &StepFrame,
        inv: f64,
        grad: Option<&mut DVector<f64>>,
        hess: Option<&mut DMatrix<f64>>,
    ) -> f64 {
        let (dt, r) = (self.opts.dt, self.r);
        let m = self.model.rigid.mass;
        let c = Vector3::new(y[r], y[r + 1], y[r + 2]);
        let theta = Vector3::new(y[r + 3], y[r + 4], y[r + 5]);
        let g = Vector3::from(self.opts.gravity);
        let dc = c - sf.c_pred;
        let dth = theta - sf.omega_dt;
        let ith = sf.inertia * dth / (dt * dt);
        if let Some(grad) = grad {
            grad.fixed_rows_mut::<3>(r)
                .copy_from(&(dc * (m * inv) - g * m));
            grad.fixed_rows_mut::<3>(r + 3).copy_from(&ith);
        }
        if let Some(h) = hess {
            h.fixed_view_mut::<3, 3>(r, r)
                .copy_from(&(Matrix3::identity() * (m * inv)));
            h.fixed_view_mut::<3, 3>(r + 3, r + 3)
                .copy_from(&(sf.inertia / (dt * dt)));
        }
        0.5 * m * inv * dc.norm_squared() - m * g.dot(&c) + 0.5 * dth.dot(&ith)
    }

    /// Advances one time step of `dt`. A step whose Newton iteration does not converge is
    /// retried as two half steps, recursively up to [`MAX_SUBSTEP_DEPTH`] halvings. A sub-step
    /// that still fails keeps its best configuration but drops the elastic velocity (a state
    /// that is not finite is rolled back instead), and is reported as unconverged: a failure
    /// can only remove energy, and the simulation never produces NaN.
    ///
    /// With more than one thread (the simulator's own pool when
    /// [`SimulationOptions::threads`](super::SimulationOptions::threads) is set, else the
    /// caller's), the step runs as one job in that pool; with one thread it runs on the
    /// calling thread without rayon. See the module docs for what allocates.
    pub fn step(&mut self) -> StepReport {
        let mut ws = std::mem::take(&mut self.work);
        let pool = self.pool.take();
        let threads = pool
            .as_ref()
            .map_or_else(rayon::current_num_threads, |p| p.current_num_threads());
        ws.eval.forces.set_parallel(threads > 1);
        let report = match &pool {
            _ if threads == 1 => self.step_here(&mut ws),
            Some(p) => p.install(|| self.step_here(&mut ws)),
            None if rayon::current_thread_index().is_none() => {
                rayon::scope(|_| self.step_here(&mut ws))
            }
            None => self.step_here(&mut ws),
        };
        self.pool = pool;
        self.work = ws;
        report
    }

    /// Runs `f` with the simulator on a thread of its own pool (when
    /// [`SimulationOptions::threads`](super::SimulationOptions::threads) is set; otherwise on
    /// the calling thread). Steps taken inside need no hand-over to the pool, which from
    /// outside it costs a wake-up and, in rayon's job queue, one small allocation per 63 steps
    /// (see the module docs); a host can run its whole frame loop this way.
    pub fn in_pool<R: Send>(&mut self, f: impl FnOnce(&mut Simulator) -> R + Send) -> R {
        match self.pool.take() {
            Some(pool) => {
                let out = pool.install(|| f(self));
                self.pool = Some(pool);
                out
            }
            None => f(self),
        }
    }

    fn step_here(&mut self, ws: &mut Workspace) -> StepReport {
        let dt = self.opts.dt;
        let mut rep = self.step_adaptive(dt, 0, ws);
        if self.opts.dt != dt {
            self.opts.dt = dt;
            self.factor.clear();
        }
        self.steps += 1;
        rep.substeps = rep.substeps.max(1);
        rep
    }

    fn step_adaptive(&mut self, dt: f64, depth: usize, ws: &mut Workspace) -> StepReport {
        let before = self.begin_attempt(dt, depth, ws);
        let mut rep = self.single_step(ws);
        rep.substeps = 1;
        let finite = self.is_finite_state();
        if let (Some(e0), true) = (before, finite && rep.converged) {
            let (gain, allowance) = self.energy_gain(e0, ws);
            if gain > allowance {
                rep.converged = false;
                rep.energy_rejections += 1;
            }
        }
        if rep.converged && finite {
            self.contact = self.contact_now(&ws.frame.contact_candidates);
            return rep;
        }
        if depth == MAX_SUBSTEP_DEPTH {
            self.give_up(finite, dt, depth, ws);
            rep.converged = false;
            return rep;
        }
        ws.saved[depth].restore(self);
        let first = self.step_adaptive(dt / 2.0, depth + 1, ws);
        let second = self.step_adaptive(dt / 2.0, depth + 1, ws);
        merge_halves(&rep, &first, &second)
    }

    /// Starts an attempt at a step of `dt` at sub-step level `depth`: saves the state for its
    /// rollback, sets the time step, finds the static contact candidates, fills the step frame
    /// and writes the Newton start into `ws.y`. Returns, for Newmark's energy check, the
    /// mechanical energy and its scale before the step ([`Simulator::energy_gain`]).
    pub(super) fn begin_attempt(
        &mut self,
        dt: f64,
        depth: usize,
        ws: &mut Workspace,
    ) -> Option<(f64, f64)> {
        ws.saved[depth].save(self);
        if self.opts.dt != dt {
            self.opts.dt = dt;
            self.factor.clear();
        }
        self.contact_candidates(dt, &mut ws.frame.contact_candidates);
        let before = (self.opts.integrator == Integrator::Newmark).then(|| {
            self.poke_positions(&mut ws.poke_start);
            self.mechanical_energy(&ws.frame.contact_candidates)
        });
        self.prepare(&mut ws.frame);
        self.start_point(&ws.frame, &mut ws.y);
        before
    }

    /// Whether the dynamic state is finite.
    pub(super) fn is_finite_state(&self) -> bool {
        self.z.iter().chain(self.v.iter()).all(|x| x.is_finite())
            && self
                .rigid
                .c
                .iter()
                .chain(self.rigid.v.iter())
                .all(|x| x.is_finite())
    }

    /// Newmark's energy check after an attempt that started with the energy and scale
    /// `before` (J): the gain of mechanical energy less the pokes' work, and the gain allowed,
    /// [`ENERGY_GROWTH_LIMIT`] times the scale plus the work's size.
    pub(super) fn energy_gain(&self, before: (f64, f64), ws: &Workspace) -> (f64, f64) {
        let (e0, scale) = before;
        let work = self.poke_work(&ws.poke_start);
        let (e1, _) = self.mechanical_energy(&ws.frame.contact_candidates);
        (e1 - e0 - work, ENERGY_GROWTH_LIMIT * (scale + work.abs()))
    }

    /// The last resort of a sub-step that failed at the deepest level: keep the configuration
    /// with the lowest incremental potential found (or the previous one if it is not
    /// `finite`) and drop the elastic velocity, so that a failed step can only remove energy.
    pub(super) fn give_up(&mut self, finite: bool, dt: f64, depth: usize, ws: &mut Workspace) {
        if !finite {
            ws.saved[depth].restore(self);
            self.rigid.v = Vector3::zeros();
            self.rigid.momentum = Vector3::zeros();
            self.time += dt;
        }
        self.v.fill(0.0);
        self.a.fill(0.0);
        self.contact = self.contact_now(&ws.frame.contact_candidates);
    }

    /// The Newton solve of an attempt that [`Simulator::begin_attempt`] set up.
    fn single_step(&mut self, ws: &mut Workspace) -> StepReport {
        let Workspace {
            frame,
            y,
            newton: newton_ws,
            eval,
            ..
        } = ws;
        let newton = self.opts.newton;
        let factor = std::mem::take(&mut self.factor);
        let scale = ResidualScale::Initial {
            floor: self.force_scale(),
        };
        let mut objective = StepObjective::new(self, frame, factor, eval);
        let result = newton::minimise_in(&mut objective, y, newton_ws, scale, &newton);
        let (factor, elastic, contacts) = objective.finish(y);
        self.factor = factor;
        if !newton.reuse_tangent {
            self.factor.clear();
        }
        self.elastic_energy = elastic;
        self.finish_step(y, frame);
        StepReport::from_newton(&result, contacts)
    }

    /// Writes the Newton iteration's start into `y`: the predictor plus `β dt²` times the last
    /// acceleration (elastic and translational), i.e. the step's answer if the acceleration
    /// stays what it was. In resting or sliding contact the acceleration hardly changes from
    /// step to step, so the start is already close to the answer (the predictor alone is off
    /// by `β dt² a`, the whole contact force's worth).
    fn start_point(&self, sf: &StepFrame, y: &mut DVector<f64>) {
        let r = self.r;
        let h = sf.beta * self.opts.dt * self.opts.dt;
        let mut head = y.rows_mut(0, r);
        head.copy_from(&sf.z_pred);
        head.axpy(h, &self.a, 1.0);
        if self.free {
            y.fixed_rows_mut::<3>(r)
                .copy_from(&(sf.c_pred + self.rigid.a * h));
            y.fixed_rows_mut::<3>(r + 3).copy_from(&sf.omega_dt);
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
    pub(super) fn force_scale(&self) -> f64 {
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

    pub(super) fn finish_step(&mut self, y: &DVector<f64>, sf: &StepFrame) {
        let dt = self.opts.dt;
        let r = self.r;
        self.a.copy_from(&y.rows(0, r));
        self.a -= &sf.z_pred;
        self.a /= sf.beta * dt * dt;
        self.v.copy_from(&sf.v_pred);
        self.v.axpy(sf.gamma * dt, &self.a, 1.0);
        self.z.copy_from(&y.rows(0, r));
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

/// The report of a step that was retried as two halves: the failed attempt `rep`, then the
/// halves `first` and `second`.
pub(super) fn merge_halves(
    rep: &StepReport,
    first: &StepReport,
    second: &StepReport,
) -> StepReport {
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

/// Φ of one time step (module docs) over the step unknowns y, for [`newton::minimise_in`]. The
/// elastic evaluation (energy and force) made for a value is reused by the gradient at the same
/// point; the factorised Newton matrix is handed in and back so that it can outlive the step.
pub(super) struct StepObjective<'s> {
    pub(super) sim: &'s Simulator,
    pub(super) frame: &'s StepFrame,
    factor: DenseFactor,
    buf: &'s mut EvalBuffers,
    /// IPs in contact with the ground at the last gradient's point.
    contacts: usize,
}

impl<'s> StepObjective<'s> {
    pub(super) fn new(
        sim: &'s Simulator,
        frame: &'s StepFrame,
        factor: DenseFactor,
        buf: &'s mut EvalBuffers,
    ) -> Self {
        buf.trial.valid = false;
        buf.current.valid = false;
        StepObjective {
            sim,
            frame,
            factor,
            buf,
            contacts: 0,
        }
    }

    /// Evaluates the elastic energy and force at y into `which`.
    fn elastic(sim: &Simulator, y: &DVector<f64>, buf: &mut EvalBuffers, trial: bool) {
        let z = &y.as_slice()[..sim.r];
        let e = if trial {
            &mut buf.trial
        } else {
            &mut buf.current
        };
        e.energy = sim.forces.force_in(z, &mut buf.forces, &mut e.force);
        e.at.copy_from(y);
        e.valid = true;
    }

    /// Builds the Newton matrix at y (with the exact elastic tangent, which becomes the secant
    /// update's start) into the evaluation buffers; returns the inertia `1/(β dt²)`, the floor of
    /// its positive-definite fallback.
    pub(super) fn newton_matrix(&mut self, y: &DVector<f64>) -> f64 {
        let r = self.sim.r;
        let b = &mut *self.buf;
        self.sim
            .objective(y, self.frame, &mut b.scratch, None, Some(&mut b.hess));
        let z = &y.as_slice()[..r];
        self.sim.forces.tangent_in(z, &mut b.forces, &mut b.tangent);
        b.secant.valid = b.current.valid && b.current.at == *y;
        if b.secant.valid {
            b.secant.z.copy_from(&b.current.at.rows(0, r));
            b.secant.force.copy_from(&b.current.force);
        }
        let mut block = b.hess.view_mut((0, 0), (r, r));
        block += &b.tangent;
        1.0 / (self.frame.beta * self.sim.opts.dt * self.sim.opts.dt)
    }

    /// How far the change `p` of the unknowns at `y` moves any point of the body, relative to
    /// its rest radius ([`Objective::relative_step`]).
    pub(super) fn relative_step_of(&self, y: &[f64], p: &[f64]) -> f64 {
        self.sim.step_reach(y, p) / self.sim.rest_radius.max(f64::MIN_POSITIVE)
    }

    /// The Newton matrix last built by [`StepObjective::newton_matrix`] (n × n).
    pub(super) fn matrix(&self) -> &DMatrix<f64> {
        &self.buf.hess
    }

    /// The factor, the elastic energy at the final unknowns `y` and the contact count.
    pub(super) fn finish(self, y: &DVector<f64>) -> (DenseFactor, f64, usize) {
        let held = |e: &Elastic| (e.valid && e.at == *y).then_some(e.energy);
        let energy = held(&self.buf.current)
            .or_else(|| held(&self.buf.trial))
            .unwrap_or_else(|| {
                let z = &y.as_slice()[..self.sim.r];
                self.sim.forces.energy_in(z, &mut self.buf.forces)
            });
        (self.factor, energy, self.contacts)
    }
}

impl Objective for StepObjective<'_> {
    fn value(&mut self, y: &DVector<f64>) -> Value {
        Self::elastic(self.sim, y, self.buf, true);
        let (phi, _) = self
            .sim
            .objective(y, self.frame, &mut self.buf.scratch, None, None);
        let value = phi + self.buf.trial.energy;
        Value {
            value,
            magnitude: value.abs(),
        }
    }

    fn gradient(&mut self, y: &DVector<f64>, grad: &mut DVector<f64>) {
        let b = &mut *self.buf;
        if b.trial.valid && b.trial.at == *y {
            std::mem::swap(&mut b.trial, &mut b.current);
            b.trial.valid = false;
        } else {
            Self::elastic(self.sim, y, b, false);
        }
        let (_, contacts) = self
            .sim
            .objective(y, self.frame, &mut b.scratch, Some(grad), None);
        let mut head = grad.rows_mut(0, self.sim.r);
        head += &b.current.force;
        self.contacts = contacts;
    }

    fn factorise(&mut self, y: &DVector<f64>) -> Result<f64, String> {
        let inertia = self.newton_matrix(y);
        Ok(self.factor.factorise(&self.buf.hess, inertia))
    }

    /// With contact candidates, rebuilds the Newton matrix at y from its fresh non-elastic
    /// part (inertia, damping, frame, grabs and the contact's Gauss–Newton terms, whose active
    /// set changes from iteration to iteration) and the held elastic tangent after a BFGS
    /// secant update toward y ([`secant_update`]), and refactorises it: a dense Cholesky of
    /// n ≤ r + 6 unknowns, far cheaper than an exact elastic tangent.
    fn refresh_cheap_part(&mut self, y: &DVector<f64>) -> bool {
        if self.frame.contact_candidates.is_empty() {
            return false;
        }
        let r = self.sim.r;
        let b = &mut *self.buf;
        if !(b.current.valid && b.current.at == *y) {
            return false;
        }
        secant_update(&mut b.tangent, &mut b.secant, &b.current);
        self.sim
            .objective(y, self.frame, &mut b.scratch, None, Some(&mut b.hess));
        let mut block = b.hess.view_mut((0, 0), (r, r));
        block += &b.tangent;
        let inertia = 1.0 / (self.frame.beta * self.sim.opts.dt * self.sim.opts.dt);
        self.factor.factorise(&b.hess, inertia);
        self.factor.is_factorised()
    }

    fn solve(&self, r: &mut DVector<f64>) {
        self.factor.solve_in_place(r)
    }

    fn is_factorised(&self) -> bool {
        self.factor.is_factorised()
    }

    fn relative_step(&self, y: &DVector<f64>, p: &DVector<f64>) -> Option<f64> {
        Some(self.relative_step_of(y.as_slice(), p.as_slice()))
    }
}

/// BFGS update of the elastic tangent `k` (r × r) from the secant point to the evaluation `at`:
/// with `s = z − z_s`, `y = f(z) − f(z_s)` (f the elastic force), `K ← K + y yᵀ/(yᵀs) −
/// (K s)(K s)ᵀ/(sᵀ K s)`, so that `K s = y` afterwards; skipped (the point still becomes the
/// secant point) unless both curvatures `yᵀs` and `sᵀKs` are positive. Allocates nothing.
fn secant_update(k: &mut DMatrix<f64>, sec: &mut Secant, at: &Elastic) {
    let r = sec.z.len();
    if sec.valid {
        sec.s.copy_from(&at.at.rows(0, r));
        sec.s -= &sec.z;
        sec.y.copy_from(&at.force);
        sec.y -= &sec.force;
        sec.ks.gemv(1.0, k, &sec.s, 0.0);
        let (ys, sks) = (sec.y.dot(&sec.s), sec.s.dot(&sec.ks));
        let tiny = 1e-12 * sec.y.norm() * sec.s.norm();
        if ys > tiny && sks > 0.0 {
            k.ger(1.0 / ys, &sec.y, &sec.y, 1.0);
            k.ger(-1.0 / sks, &sec.ks, &sec.ks, 1.0);
        }
    }
    sec.z.copy_from(&at.at.rows(0, r));
    sec.force.copy_from(&at.force);
    sec.valid = true;
}
