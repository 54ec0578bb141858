//! Several bodies in one scene: static colliders for all, and contact between bodies.
//!
//! # Contact between bodies (a symmetric splitting)
//! Each [`World::step`] first runs a broad phase: pairs of bodies whose bounding balls (plus
//! each body's step margin and the largest proxy radii) overlap; for such a pair, the other
//! body's proxies go into a hash grid and each proxy of the first body looks up the proxies of
//! the other within reach (the sum of radii plus both margins). Every proxy pair (a, b) found
//! becomes a contact of both bodies for the step: body A sees a ball of radius `ρ_a + ρ_b`
//! about b's predicted position `x̂_b = x_b + dt ẋ_b`, body B sees the same ball about `x̂_a`,
//! both with the series stiffness `κ_a κ_b / (κ_a + κ_b)`, and friction relative to the
//! other's predicted motion. Each body then takes its own implicit step ([`Simulator::step`]).
//! The two contact forces of a pair are equal and opposite when both bodies move as predicted;
//! the difference (the pair's acceleration over a step) is the splitting's momentum error,
//! measured by the integration test `contact::two_free_bodies_colliding_conserve_momentum`.

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::sim::collider::Collider;
use crate::sim::dynamics::contact::{Candidate, ProxyState};
use crate::sim::dynamics::{Simulator, StepReport};

/// Handle of a body of a [`World`] (its index, in the order of [`World::add_body`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BodyId(pub usize);

/// What one world step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WorldStepReport {
    /// Newton iterations of all bodies together.
    pub newton_iterations: usize,
    /// Whether every body's step converged.
    pub converged: bool,
    /// Candidates in contact at the end of the step, all bodies (static and between bodies).
    pub contacts: usize,
    /// Proxy pairs between bodies handed to the bodies for the step.
    pub pair_candidates: usize,
}

/// Bodies stepped together with object–object contact.
#[derive(Default)]
pub struct World {
    bodies: Vec<Simulator>,
    /// Per body: its proxies' states at the step's start.
    states: Vec<Vec<ProxyState>>,
    /// Per body: the pair contacts of the step being set up.
    pairs: Vec<Vec<Candidate>>,
    reports: Vec<StepReport>,
    grid: ProxyGrid,
}

impl World {
    pub fn new() -> World {
        World::default()
    }

    /// Adds a body; the world owns it from now on.
    pub fn add_body(&mut self, sim: Simulator) -> BodyId {
        self.bodies.push(sim);
        self.states.push(Vec::new());
        self.pairs.push(Vec::new());
        self.reports.push(StepReport::default());
        BodyId(self.bodies.len() - 1)
    }

    /// Number of bodies.
    pub fn len(&self) -> usize {
        self.bodies.len()
    }

    pub fn is_empty(&self) -> bool {
        self.bodies.is_empty()
    }

    /// A body. Panics when `id` is not one of this world's ([`World::add_body`] returns them).
    pub fn body(&self, id: BodyId) -> &Simulator {
        &self.bodies[id.0]
    }

    /// A body, mutably (its live API). Panics when `id` is not one of this world's.
    pub fn body_mut(&mut self, id: BodyId) -> &mut Simulator {
        &mut self.bodies[id.0]
    }

    /// Every body's last step report, in body order.
    pub fn reports(&self) -> &[StepReport] {
        &self.reports
    }

    /// Sets the static colliders of every body ([`Simulator::set_colliders`]).
    pub fn set_colliders(&mut self, colliders: &[Collider]) -> Result<()> {
        for c in colliders {
            c.validate()?;
        }
        for b in &mut self.bodies {
            b.set_colliders(colliders)?;
        }
        Ok(())
    }

    /// Sets the friction coefficient of every body ([`Simulator::set_friction`]; in contact
    /// between two bodies each side uses its own).
    pub fn set_friction(&mut self, coefficient: f64) -> Result<()> {
        for b in &mut self.bodies {
            b.set_friction(coefficient)?;
        }
        Ok(())
    }

    /// Advances every body one time step (all must have the same dt), with contact between
    /// bodies (module docs).
    pub fn step(&mut self) -> Result<WorldStepReport> {
        let Some(first) = self.bodies.first() else {
            return Ok(WorldStepReport {
                converged: true,
                ..Default::default()
            });
        };
        let dt = first.options().dt;
        if let Some(b) = self.bodies.iter().position(|b| b.options().dt != dt) {
            return Err(Error::InvalidOption(format!(
                "body {b} has time step {} s, body 0 {dt} s: a world needs one time step",
                self.bodies[b].options().dt
            )));
        }
        self.broad_phase(dt);
        let mut rep = WorldStepReport {
            converged: true,
            ..Default::default()
        };
        for (i, body) in self.bodies.iter_mut().enumerate() {
            rep.pair_candidates += self.pairs[i].len();
            body.set_pair_contacts(self.pairs[i].drain(..));
            let r = body.step();
            body.set_pair_contacts(std::iter::empty());
            rep.newton_iterations += r.newton_iterations;
            rep.converged &= r.converged;
            rep.contacts += r.contacts;
            self.reports[i] = r;
        }
        Ok(rep)
    }

    /// Fills `self.pairs` with the contacts between bodies for a step of `dt`.
    fn broad_phase(&mut self, dt: f64) {
        for (body, state) in self.bodies.iter().zip(&mut self.states) {
            body.proxy_states(state);
        }
        let n = self.bodies.len();
        for i in 0..n {
            for j in i + 1..n {
                if self.may_touch(i, j, dt) {
                    self.pair_contacts(i, j, dt);
                }
            }
        }
    }

    /// Whether bodies i and j can touch within a step of `dt` (bounding balls).
    fn may_touch(&self, i: usize, j: usize, dt: f64) -> bool {
        let reach = |k: usize| {
            let b = &self.bodies[k];
            let (c, r) = b.bounding_ball();
            let rho = self.states[k].iter().map(|p| p.radius).fold(0.0, f64::max);
            (c, r + rho + b.contact_margin(dt))
        };
        let ((ci, ri), (cj, rj)) = (reach(i), reach(j));
        (ci - cj).norm() <= ri + rj
    }

    /// Adds the proxy pairs of bodies i < j within reach to both bodies' pair contacts.
    fn pair_contacts(&mut self, i: usize, j: usize, dt: f64) {
        let margin = self.bodies[i].contact_margin(dt) + self.bodies[j].contact_margin(dt);
        let mu_cell = self.states[j].iter().map(|p| p.radius).fold(0.0, f64::max);
        let rho_i = self.states[i].iter().map(|p| p.radius).fold(0.0, f64::max);
        let cell = (rho_i + mu_cell + margin).max(f64::MIN_POSITIVE);
        self.grid.build(&self.states[j], cell);
        let (left, right) = self.pairs.split_at_mut(j);
        let (pairs_i, pairs_j) = (&mut left[i], &mut right[0]);
        let (si, sj) = (&self.states[i], &self.states[j]);
        for (a, pa) in si.iter().enumerate() {
            self.grid.near(&pa.position, |b| {
                let pb = &sj[b];
                let radius = pa.radius + pb.radius;
                if (pa.position - pb.position).norm() > radius + margin {
                    return;
                }
                let k = pa.stiffness * pb.stiffness / (pa.stiffness + pb.stiffness);
                let (ma, mb) = (pa.velocity * dt, pb.velocity * dt);
                let ball = |p: Vector3<f64>| Collider::Sphere {
                    center: p.into(),
                    radius,
                };
                pairs_i.push(Candidate::new(a, ball(pb.position + mb), k, mb));
                pairs_j.push(Candidate::new(b, ball(pa.position + ma), k, ma));
            });
        }
    }
}

/// Buckets of the hash grid.
const GRID_BUCKETS: usize = 4096;

/// A hash grid over proxy positions: linked lists per bucket of hashed cell coordinates.
#[derive(Default)]
struct ProxyGrid {
    cell: f64,
    heads: Vec<usize>,
    next: Vec<usize>,
}

impl ProxyGrid {
    fn cell_of(&self, x: &Vector3<f64>) -> [i64; 3] {
        let c = x.map(|v| (v / self.cell).floor() as i64);
        [c.x, c.y, c.z]
    }

    fn bucket(c: [i64; 3]) -> usize {
        let h = (c[0].wrapping_mul(73_856_093))
            ^ (c[1].wrapping_mul(19_349_663))
            ^ (c[2].wrapping_mul(83_492_791));
        (h as u64 % GRID_BUCKETS as u64) as usize
    }

    /// Rebuilds the grid over `states` with cells of edge `cell` (m).
    fn build(&mut self, states: &[ProxyState], cell: f64) {
        self.cell = cell;
        self.heads.clear();
        self.heads.resize(GRID_BUCKETS, usize::MAX);
        self.next.clear();
        self.next.resize(states.len(), usize::MAX);
        for (k, s) in states.iter().enumerate() {
            let b = Self::bucket(self.cell_of(&s.position));
            self.next[k] = self.heads[b];
            self.heads[b] = k;
        }
    }

    /// Calls `f` with every proxy in the 27 cells around `x` (each once; cells that share a
    /// bucket are visited once).
    fn near(&self, x: &Vector3<f64>, mut f: impl FnMut(usize)) {
        let c = self.cell_of(x);
        let mut seen = [usize::MAX; 27];
        let mut count = 0;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let b = Self::bucket([c[0] + dx, c[1] + dy, c[2] + dz]);
                    if seen[..count].contains(&b) {
                        continue;
                    }
                    seen[count] = b;
                    count += 1;
                    let mut k = self.heads[b];
                    while k != usize::MAX {
                        f(k);
                        k = self.next[k];
                    }
                }
            }
        }
    }
}
