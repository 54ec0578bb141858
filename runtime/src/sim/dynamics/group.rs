//! One implicit step of a group of bodies in contact with each other: a joint Newton solve over
//! the stacked unknowns of all the group's bodies (docs/CONTACT.md, "Several bodies").
//!
//! # The joint objective
//! For bodies 1…k with step unknowns `y_i` (each as in the module docs of
//! [`crate::sim::dynamics`]), the group's Φ is `Σ_i Φ_i(y_i) + Σ_pairs E_p(y_a, y_b)`: each
//! body's own Φ (inertia, elasticity, gravity, pokes, grabs, static contact and friction) plus,
//! for each proxy pair (a of body A, b of body B), the penalty `½ κ d₋²` with
//! `d = |x_a(y_A) − x_b(y_B)| − (ρ_a + ρ_b)`, κ the series stiffness `κ_a κ_b / (κ_a + κ_b)`,
//! and with friction the regularised Coulomb potential `μ N h(|u|)` of the relative slip
//! `u = P ((x_a − x_a,n) − (x_b − x_b,n))` (P the projection off the normal at the step's
//! start, N the lagged normal force, h and ε as for static contact; μ the mean of the two
//! bodies' coefficients). A pair's energy depends on both bodies' positions only through
//! `x_a − x_b`, so its forces on A and B are equal and opposite; the translation unknowns see
//! them with the identity Jacobian, so the total linear momentum changes only by the external
//! forces and by the Newton residual.
//!
//! # Newton matrix
//! Block diagonal in the bodies' own Newton matrices (each as the single-body step builds it,
//! with its exact elastic tangent), plus the pairs' Gauss–Newton terms `κ gᵀg` with
//! `g = (J_aᵀ n, −J_bᵀ n)` and the friction matrix in the relative Jacobian `(J_a, −J_b)`;
//! factorised densely (Σ n_i unknowns).
//!
//! # Sub-steps and the energy check
//! As for one body: an attempt that does not converge, or (Newmark) whose mechanical energy
//! summed over the group (plus the pairs' penalty energy, less the pokes' work) grows by more
//! than [`ENERGY_GROWTH_LIMIT`](super::ENERGY_GROWTH_LIMIT) of its scale, is retried as two
//! half steps, down to [`MAX_SUBSTEP_DEPTH`] halvings, with the bodies' own last resort at the
//! deepest level.

use nalgebra::{DMatrix, DVector, Vector3};

use super::contact::{FRICTION_SLIP, any_tangent, slip_potential};
use super::rigid::Pose;
use super::step::{StepObjective, merge_halves};
use super::workspace::Workspace;
use super::{ENERGY_GROWTH_LIMIT, MAX_SUBSTEP_DEPTH, Simulator, StepReport};
use crate::sim::newton::{self, DenseFactor, NewtonWorkspace, Objective, ResidualScale, Value};

/// A proxy pair between two bodies of a group, for one step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PairContact {
    /// Slots in the group's member list of the two bodies, and their proxies.
    pub(crate) a: usize,
    pub(crate) proxy_a: usize,
    pub(crate) b: usize,
    pub(crate) proxy_b: usize,
    /// Contact distance `ρ_a + ρ_b`, m.
    pub(crate) radius: f64,
    /// Series penalty stiffness, N/m.
    pub(crate) stiffness: f64,
    /// Friction coefficient.
    pub(crate) friction: f64,
    /// Filled at the start of each attempt: the lagged normal force (N), the normal from b to
    /// a, and both proxies' positions (m).
    normal_force: f64,
    normal: Vector3<f64>,
    start_a: Vector3<f64>,
    start_b: Vector3<f64>,
}

impl PairContact {
    /// The pair of proxy `proxy_a` of slot `a` and `proxy_b` of slot `b` (the start-of-attempt
    /// fields are filled by the step).
    pub(crate) fn new(
        (a, proxy_a): (usize, usize),
        (b, proxy_b): (usize, usize),
        radius: f64,
        stiffness: f64,
        friction: f64,
    ) -> Self {
        PairContact {
            a,
            proxy_a,
            b,
            proxy_b,
            radius,
            stiffness,
            friction,
            normal_force: 0.0,
            normal: Vector3::zeros(),
            start_a: Vector3::zeros(),
            start_b: Vector3::zeros(),
        }
    }
}

/// What the pairs do at the current state: contacts, deepest overlap (m), penalty energy (J).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct PairReport {
    pub(crate) contacts: usize,
    pub(crate) max_penetration: f64,
    pub(crate) energy: f64,
}

/// The buffers of group steps, kept from one step to the next (they grow to the largest group
/// seen; the single-body step does not use them).
#[derive(Default)]
pub(crate) struct GroupStepper {
    /// The members' own step buffers, taken out of them for the step.
    works: Vec<Workspace>,
    /// Each member's first unknown in the stacked vector, then the total.
    offsets: Vec<usize>,
    /// Each member's gradient (n_i).
    grads: Vec<DVector<f64>>,
    y: DVector<f64>,
    newton: NewtonWorkspace,
    hess: DMatrix<f64>,
    factor: DenseFactor,
    /// Two proxies' Jacobians (3 × the largest n_i) and a stacked row (Σ n_i).
    jac_a: DMatrix<f64>,
    jac_b: DMatrix<f64>,
    row: DVector<f64>,
}

impl GroupStepper {
    /// Advances the bodies `members` of `bodies` by `dt` in `substeps` equal sub-steps; before
    /// each, `find_pairs(bodies, h, out)` writes into `out` the proxy pairs between members
    /// for a sub-step of h. Returns the group's report (its Newton iterations are those of
    /// the joint solves) and the pairs' contact: the most pairs in contact and the deepest
    /// overlap at the end of any sub-step, and the penalty energy at the end.
    pub(crate) fn step(
        &mut self,
        bodies: &mut [Simulator],
        members: &[usize],
        dt: f64,
        substeps: usize,
        pairs: &mut Vec<PairContact>,
        mut find_pairs: impl FnMut(&[Simulator], f64, &mut Vec<PairContact>),
    ) -> (StepReport, PairReport) {
        self.works.clear();
        self.offsets.clear();
        let mut total = 0;
        for &i in members {
            let b = &mut bodies[i];
            b.work.eval.forces.set_parallel(false);
            self.works.push(std::mem::take(&mut b.work));
            self.offsets.push(total);
            total += b.dims();
        }
        self.offsets.push(total);
        self.resize(bodies, members);
        let h = dt / substeps as f64;
        let mut rep = StepReport::default();
        let mut most = PairReport::default();
        for k in 0..substeps {
            find_pairs(bodies, h, pairs);
            let r = self.adaptive(bodies, members, pairs, h, 0);
            let now = self.pair_report(bodies, members, pairs);
            most.contacts = most.contacts.max(now.contacts);
            most.max_penetration = most.max_penetration.max(now.max_penetration);
            rep = if k == 0 {
                r
            } else {
                merge_halves(&StepReport::default(), &rep, &r)
            };
        }
        let contact = PairReport {
            energy: self.pair_report(bodies, members, pairs).energy,
            ..most
        };
        self.add_pair_contacts(bodies, members, pairs);
        for (slot, &i) in members.iter().enumerate() {
            let b = &mut bodies[i];
            b.work = std::mem::take(&mut self.works[slot]);
            if b.opts.dt != dt {
                b.opts.dt = dt;
            }
            b.factor.clear();
            b.steps += 1;
        }
        rep.substeps = rep.substeps.max(1);
        (rep, contact)
    }

    /// Sizes the stacked buffers for the members (allocates only when they grow).
    fn resize(&mut self, bodies: &[Simulator], members: &[usize]) {
        let total = *self.offsets.last().unwrap_or(&0);
        let widest = members.iter().map(|&i| bodies[i].dims()).max().unwrap_or(0);
        let max_iterations = members
            .first()
            .map_or(1, |&i| bodies[i].opts.newton.max_iterations);
        if self.y.len() != total {
            self.y = DVector::zeros(total);
            self.hess = DMatrix::zeros(total, total);
            self.row = DVector::zeros(total);
        }
        self.newton.resize(total, max_iterations);
        if self.jac_a.ncols() < widest {
            self.jac_a = DMatrix::zeros(3, widest);
            self.jac_b = DMatrix::zeros(3, widest);
        }
        self.grads.resize_with(members.len(), || DVector::zeros(0));
        for (g, &i) in self.grads.iter_mut().zip(members) {
            if g.len() != bodies[i].dims() {
                *g = DVector::zeros(bodies[i].dims());
            }
        }
    }

    /// One attempt at a joint step of `dt` at sub-step level `depth`, halved on failure.
    fn adaptive(
        &mut self,
        bodies: &mut [Simulator],
        members: &[usize],
        pairs: &mut [PairContact],
        dt: f64,
        depth: usize,
    ) -> StepReport {
        let mut before = Some((0.0, 0.0));
        for (slot, &i) in members.iter().enumerate() {
            let e = bodies[i].begin_attempt(dt, depth, &mut self.works[slot]);
            before = before.zip(e).map(|((a, s), (e0, s0))| (a + e0, s + s0));
        }
        let start = self.start_pairs(bodies, members, pairs);
        let mut rep = self.solve(bodies, members, pairs, dt);
        rep.substeps = 1;
        let finite = members.iter().all(|&i| bodies[i].is_finite_state());
        if let (Some((e0, scale)), true) = (before, finite && rep.converged) {
            let (mut gain, mut allowance) = (-e0 - start, ENERGY_GROWTH_LIMIT * (scale + start));
            for (slot, &i) in members.iter().enumerate() {
                let (g, a) = bodies[i].energy_gain((0.0, 0.0), &self.works[slot]);
                gain += g;
                allowance += a;
            }
            gain += self.pair_report(bodies, members, pairs).energy;
            if gain > allowance {
                rep.converged = false;
                rep.energy_rejections += 1;
            }
        }
        if rep.converged && finite {
            for (slot, &i) in members.iter().enumerate() {
                let b = &mut bodies[i];
                b.contact = b.contact_now(&self.works[slot].frame.contact_candidates);
            }
            return rep;
        }
        if depth == MAX_SUBSTEP_DEPTH {
            for (slot, &i) in members.iter().enumerate() {
                bodies[i].give_up(finite, dt, depth, &mut self.works[slot]);
            }
            rep.converged = false;
            return rep;
        }
        for (slot, &i) in members.iter().enumerate() {
            self.works[slot].saved[depth].restore(&mut bodies[i]);
        }
        let first = self.adaptive(bodies, members, pairs, dt / 2.0, depth + 1);
        let second = self.adaptive(bodies, members, pairs, dt / 2.0, depth + 1);
        merge_halves(&rep, &first, &second)
    }

    /// Fills the pairs' start-of-attempt fields from the current states; returns their
    /// penalty energy (J).
    fn start_pairs(
        &self,
        bodies: &[Simulator],
        members: &[usize],
        pairs: &mut [PairContact],
    ) -> f64 {
        let mut energy = 0.0;
        for p in pairs.iter_mut() {
            let (sa, sb) = (&bodies[members[p.a]], &bodies[members[p.b]]);
            let xa = sa.ip_world(sa.proxies[p.proxy_a].ip, sa.z.as_slice(), &sa.pose_now());
            let xb = sb.ip_world(sb.proxies[p.proxy_b].ip, sb.z.as_slice(), &sb.pose_now());
            let (d, n) = separation(&xa, &xb, p.radius);
            p.normal_force = p.stiffness * (-d).max(0.0);
            p.normal = n;
            p.start_a = xa;
            p.start_b = xb;
            energy += 0.5 * p.stiffness * d.min(0.0).powi(2);
        }
        energy
    }

    /// The pairs' contact at the current states.
    fn pair_report(
        &self,
        bodies: &[Simulator],
        members: &[usize],
        pairs: &[PairContact],
    ) -> PairReport {
        let mut rep = PairReport::default();
        for p in pairs {
            let d = pair_separation(bodies, members, p);
            if d < 0.0 {
                rep.contacts += 1;
                rep.max_penetration = rep.max_penetration.max(-d);
                rep.energy += 0.5 * p.stiffness * d * d;
            }
        }
        rep
    }

    /// Adds the pairs in contact to both bodies' contact reports (half the energy each).
    fn add_pair_contacts(
        &self,
        bodies: &mut [Simulator],
        members: &[usize],
        pairs: &[PairContact],
    ) {
        for p in pairs {
            let d = pair_separation(bodies, members, p);
            if d < 0.0 {
                for slot in [p.a, p.b] {
                    let c = &mut bodies[members[slot]].contact;
                    c.contacts += 1;
                    c.max_penetration = c.max_penetration.max(-d);
                    c.energy += 0.25 * p.stiffness * d * d;
                }
            }
        }
    }

    /// The joint Newton solve of an attempt whose members [`Simulator::begin_attempt`] set up;
    /// finishes each member's step.
    fn solve(
        &mut self,
        bodies: &mut [Simulator],
        members: &[usize],
        pairs: &[PairContact],
        dt: f64,
    ) -> StepReport {
        for (slot, w) in self.works.iter().enumerate() {
            let (o, n) = (self.offsets[slot], w.y.len());
            self.y.rows_mut(o, n).copy_from(&w.y);
        }
        let floor = members
            .iter()
            .map(|&i| bodies[i].force_scale())
            .fold(0.0, f64::max);
        let options = bodies[members[0]].opts.newton;
        let shared: &[Simulator] = bodies;
        let mut parts: Vec<Part> = self
            .works
            .iter_mut()
            .zip(&mut self.grads)
            .zip(members)
            .map(|((w, g), &i)| {
                let Workspace { frame, y, eval, .. } = w;
                Part {
                    objective: StepObjective::new(&shared[i], frame, DenseFactor::default(), eval),
                    y,
                    grad: g,
                }
            })
            .collect();
        let mut joint = Joint {
            parts: &mut parts,
            pairs,
            offsets: &self.offsets,
            hess: &mut self.hess,
            factor: &mut self.factor,
            jac_a: &mut self.jac_a,
            jac_b: &mut self.jac_b,
            row: &mut self.row,
            eps: FRICTION_SLIP * dt,
        };
        joint.factor.clear();
        let scale = ResidualScale::Initial { floor };
        let result =
            newton::minimise_in(&mut joint, &mut self.y, &mut self.newton, scale, &options);
        joint.spread(&self.y);
        let finished: Vec<(f64, usize)> = parts
            .into_iter()
            .map(|p| {
                let (_, elastic, contacts) = p.objective.finish(p.y);
                (elastic, contacts)
            })
            .collect();
        let mut contacts = 0;
        for ((slot, &i), (elastic, c)) in members.iter().enumerate().zip(finished) {
            let b = &mut bodies[i];
            b.elastic_energy = elastic;
            let w = &self.works[slot];
            b.finish_step(&w.y, &w.frame);
            contacts += c;
        }
        StepReport::from_newton(&result, contacts)
    }
}

/// The signed separation `|x_a − x_b| − radius` (m) of two proxies and the unit normal from b
/// to a (an arbitrary axis when they coincide).
fn separation(xa: &Vector3<f64>, xb: &Vector3<f64>, radius: f64) -> (f64, Vector3<f64>) {
    let delta = xa - xb;
    let dist = delta.norm();
    let n = if dist > 0.0 {
        delta / dist
    } else {
        Vector3::x()
    };
    (dist - radius, n)
}

/// The signed separation (m) of pair p at the bodies' current states.
fn pair_separation(bodies: &[Simulator], members: &[usize], p: &PairContact) -> f64 {
    let (sa, sb) = (&bodies[members[p.a]], &bodies[members[p.b]]);
    let xa = sa.ip_world(sa.proxies[p.proxy_a].ip, sa.z.as_slice(), &sa.pose_now());
    let xb = sb.ip_world(sb.proxies[p.proxy_b].ip, sb.z.as_slice(), &sb.pose_now());
    separation(&xa, &xb, p.radius).0
}

/// One member of a joint solve: its own step objective, its unknowns and its gradient.
struct Part<'a> {
    objective: StepObjective<'a>,
    y: &'a mut DVector<f64>,
    grad: &'a mut DVector<f64>,
}

/// The group's Φ over the stacked unknowns (module docs).
struct Joint<'a, 'p> {
    parts: &'a mut [Part<'p>],
    pairs: &'a [PairContact],
    offsets: &'a [usize],
    hess: &'a mut DMatrix<f64>,
    factor: &'a mut DenseFactor,
    jac_a: &'a mut DMatrix<f64>,
    jac_b: &'a mut DMatrix<f64>,
    row: &'a mut DVector<f64>,
    /// Friction's slip regularisation ε (m).
    eps: f64,
}

impl Joint<'_, '_> {
    /// Copies each member's part of the stacked `x` into its unknowns.
    fn spread(&mut self, x: &DVector<f64>) {
        for (slot, p) in self.parts.iter_mut().enumerate() {
            let n = p.y.len();
            p.y.copy_from(&x.rows(self.offsets[slot], n));
        }
    }

    /// Writes into `row` the stacked `(J_aᵀ v, −J_bᵀ v)` of pair p (Jacobians in `jac_a`,
    /// `jac_b`).
    fn relative_row(&mut self, p: &PairContact, v: &Vector3<f64>) {
        let (oa, ob) = (self.offsets[p.a], self.offsets[p.b]);
        let (na, nb) = (self.parts[p.a].y.len(), self.parts[p.b].y.len());
        self.row.fill(0.0);
        self.row
            .rows_mut(oa, na)
            .gemv_tr(1.0, &self.jac_a.columns(0, na), v, 0.0);
        self.row
            .rows_mut(ob, nb)
            .gemv_tr(-1.0, &self.jac_b.columns(0, nb), v, 1.0);
    }

    /// The pairs' part of Φ at the members' unknowns, and the pairs in contact; adds the
    /// gradient and the Newton matrix when given.
    fn pair_terms(&mut self, mut grad: Option<&mut DVector<f64>>, hess: bool) -> (f64, usize) {
        let derivatives = grad.is_some() || hess;
        let (mut phi, mut contacts) = (0.0, 0);
        for p in self.pairs {
            let (pa, pb) = (&self.parts[p.a], &self.parts[p.b]);
            let (sa, sb) = (pa.objective.sim, pb.objective.sim);
            let (ya, yb) = (&*pa.y, &*pb.y);
            let pose_a: Pose = sa.pose_at(ya, pa.objective.frame);
            let pose_b: Pose = sb.pose_at(yb, pb.objective.frame);
            let (za, zb) = (&ya.as_slice()[..sa.r], &yb.as_slice()[..sb.r]);
            let (ia, ib) = (sa.proxies[p.proxy_a].ip, sb.proxies[p.proxy_b].ip);
            let (xa, xb) = (sa.ip_world(ia, za, &pose_a), sb.ip_world(ib, zb, &pose_b));
            let (d, n) = separation(&xa, &xb, p.radius);
            let rubbing = p.friction > 0.0 && p.normal_force > 0.0;
            if d >= 0.0 && !rubbing {
                continue;
            }
            if derivatives {
                self.jac_a.fill(0.0);
                self.jac_b.fill(0.0);
                sa.add_ip_jacobian(ia, za, &pose_a, 1.0, self.jac_a);
                sb.add_ip_jacobian(ib, zb, &pose_b, 1.0, self.jac_b);
            }
            if d < 0.0 {
                contacts += 1;
                phi += 0.5 * p.stiffness * d * d;
                if derivatives {
                    self.relative_row(p, &n);
                }
                if let Some(g) = grad.as_deref_mut() {
                    g.axpy(p.stiffness * d, self.row, 1.0);
                }
                if hess {
                    self.hess.ger(p.stiffness, self.row, self.row, 1.0);
                }
            }
            if rubbing {
                let moved = (xa - p.start_a) - (xb - p.start_b);
                let slip = moved - p.normal * p.normal.dot(&moved);
                let len = slip.norm();
                let (h_s, dh, d2h) = slip_potential(len, self.eps);
                let scale = p.friction * p.normal_force;
                phi += scale * h_s;
                if let Some(g) = grad.as_deref_mut() {
                    self.relative_row(p, &slip);
                    g.axpy(scale * dh, self.row, 1.0);
                }
                if hess {
                    let along = if len > 1e-6 * self.eps {
                        slip / len
                    } else {
                        any_tangent(&p.normal)
                    };
                    let across = p.normal.cross(&along);
                    self.relative_row(p, &along);
                    self.hess.ger(scale * d2h, self.row, self.row, 1.0);
                    self.relative_row(p, &across);
                    self.hess.ger(scale * dh, self.row, self.row, 1.0);
                }
            }
        }
        (phi, contacts)
    }
}

impl Objective for Joint<'_, '_> {
    fn value(&mut self, x: &DVector<f64>) -> Value {
        self.spread(x);
        let (mut value, mut magnitude) = (0.0, 0.0);
        for p in self.parts.iter_mut() {
            let v = p.objective.value(p.y);
            value += v.value;
            magnitude += v.magnitude;
        }
        let (pairs, _) = self.pair_terms(None, false);
        Value {
            value: value + pairs,
            magnitude: magnitude + pairs.abs(),
        }
    }

    fn gradient(&mut self, x: &DVector<f64>, gradient: &mut DVector<f64>) {
        self.spread(x);
        for (slot, p) in self.parts.iter_mut().enumerate() {
            p.objective.gradient(p.y, p.grad);
            let n = p.y.len();
            gradient.rows_mut(self.offsets[slot], n).copy_from(p.grad);
        }
        self.pair_terms(Some(gradient), false);
    }

    fn factorise(&mut self, x: &DVector<f64>) -> Result<f64, String> {
        self.spread(x);
        self.hess.fill(0.0);
        let mut inertia = f64::INFINITY;
        for (slot, p) in self.parts.iter_mut().enumerate() {
            inertia = inertia.min(p.objective.newton_matrix(p.y));
            let (o, n) = (self.offsets[slot], p.y.len());
            self.hess
                .view_mut((o, o), (n, n))
                .copy_from(p.objective.matrix());
        }
        self.pair_terms(None, true);
        Ok(self.factor.factorise(self.hess, inertia))
    }

    fn solve(&self, r: &mut DVector<f64>) {
        self.factor.solve_in_place(r)
    }

    fn is_factorised(&self) -> bool {
        self.factor.is_factorised()
    }

    /// The largest of the members' relative steps.
    fn relative_step(&self, x: &DVector<f64>, p: &DVector<f64>) -> Option<f64> {
        let mut worst = 0.0f64;
        for (slot, part) in self.parts.iter().enumerate() {
            let (o, n) = (self.offsets[slot], part.y.len());
            let range = o..o + n;
            let step = part
                .objective
                .relative_step_of(&x.as_slice()[range.clone()], &p.as_slice()[range]);
            worst = worst.max(step);
        }
        Some(worst)
    }
}
