//! Several bodies in one scene: static colliders for all, and contact between bodies.
//!
//! # Contact between bodies (a joint solve per group)
//! Each [`World::step`] first runs a broad phase: pairs of bodies whose bounding balls (plus
//! each body's step margin and the largest proxy radii) overlap; for such a pair, the other
//! body's proxies go into a hash grid and each proxy of the first body looks up the proxies of
//! the other within reach (the sum of radii plus both margins). Bodies linked by such proxy
//! pairs form groups (connected components); a body in no group takes its own step
//! ([`Simulator::step`]), and each group takes one joint implicit step over the stacked
//! unknowns of its bodies, with the pairs' penalty and friction a function of both bodies'
//! positions (`dynamics/group.rs`): the pair forces are equal and opposite, so the group's
//! total linear momentum changes only by the external forces, up to the Newton tolerance.
//! A pinned body counts as infinitely heavy.
//!
//! # Fast bodies (no tunnelling)
//! A group's step is split into equal sub-steps so that no proxy pair closes by more than
//! [`CLOSING_FRACTION`] of the smallest contact distance `ρ_a + ρ_b` per sub-step (the
//! closing speed of a pair is `−(v_a − v_b)·n` at the step's start, n from b to a, rigid and
//! elastic velocities), at most [`MAX_CLOSING_SUBSTEPS`]; each sub-step searches the group's
//! proxy pairs again. Bodies closing faster than a proxy's size per step would otherwise pass
//! through each other between two steps' searches.

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::sim::collider::Collider;
use crate::sim::dynamics::contact::ProxyState;
use crate::sim::dynamics::group::{GroupStepper, PairContact};
use crate::sim::dynamics::{Simulator, StepReport};

/// Largest fraction of the smallest contact distance `ρ_a + ρ_b` that a proxy pair may close
/// by in one (sub-)step.
pub const CLOSING_FRACTION: f64 = 0.5;
/// Default penalty stiffness of a proxy pair between bodies, as a multiple of the series
/// stiffness `κ_a κ_b / (κ_a + κ_b)` of the two proxies ([`World::set_pair_stiffness`]): two
/// 0.2 m rubber cubes closing at 10 m/s overlap by 1.2 cm (6% of their size) with 1, 2.8 mm
/// (1.4%) with 10 (`contact::fast_bodies_bounce_instead_of_tunnelling`).
pub const PAIR_STIFFNESS: f64 = 10.0;
/// Most sub-steps a group's step is split into for its closing speed.
pub const MAX_CLOSING_SUBSTEPS: usize = 64;

/// Handle of a body of a [`World`] (its index, in the order of [`World::add_body`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BodyId(pub usize);

/// What one world step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WorldStepReport {
    /// Newton iterations of all bodies together (a group's joint solve counts once).
    pub newton_iterations: usize,
    /// Whether every body's step converged.
    pub converged: bool,
    /// Candidates in contact at the end of the step, all bodies (static, and the pairs between
    /// bodies of `pair_contacts`).
    pub contacts: usize,
    /// Proxy pairs between bodies found by the step's broad phase.
    pub pair_candidates: usize,
    /// Proxy pairs between bodies overlapping at the end of the step (the most at the end of
    /// any of its closing sub-steps; also counted in `contacts`).
    pub pair_contacts: usize,
    /// Deepest overlap of a proxy pair between bodies at the end of the step or of any of
    /// its closing sub-steps, m.
    pub pair_penetration: f64,
    /// Most sub-steps a group's step was split into for its closing speed (1 without groups).
    pub closing_substeps: usize,
}

/// Bodies stepped together with object–object contact.
pub struct World {
    bodies: Vec<Simulator>,
    /// Per body: its proxies' states at the step's start.
    states: Vec<Vec<ProxyState>>,
    reports: Vec<StepReport>,
    grid: ProxyGrid,
    /// Union–find parents of the bodies (groups), and one group's members.
    parent: Vec<usize>,
    members: Vec<usize>,
    /// The proxy pairs of the group being stepped.
    pairs: Vec<PairContact>,
    stepper: GroupStepper,
    /// Pair stiffness multiple ([`World::set_pair_stiffness`]).
    pair_stiffness: f64,
}

impl Default for World {
    fn default() -> World {
        World::new()
    }
}

impl World {
    pub fn new() -> World {
        World {
            bodies: Vec::new(),
            states: Vec::new(),
            reports: Vec::new(),
            grid: ProxyGrid::default(),
            parent: Vec::new(),
            members: Vec::new(),
            pairs: Vec::new(),
            stepper: GroupStepper::default(),
            pair_stiffness: PAIR_STIFFNESS,
        }
    }

    /// Adds a body; the world owns it from now on.
    pub fn add_body(&mut self, sim: Simulator) -> BodyId {
        self.bodies.push(sim);
        self.states.push(Vec::new());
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

    /// Sets the penalty stiffness of proxy pairs between bodies as a multiple of the two
    /// proxies' series stiffness (default [`PAIR_STIFFNESS`]; must be positive).
    pub fn set_pair_stiffness(&mut self, factor: f64) -> Result<()> {
        if !(factor.is_finite() && factor > 0.0) {
            return Err(Error::InvalidOption(format!(
                "pair stiffness factor {factor} is not a positive number"
            )));
        }
        self.pair_stiffness = factor;
        Ok(())
    }

    /// Sets the friction coefficient of every body ([`Simulator::set_friction`]; in contact
    /// between two bodies the mean of the two bodies' coefficients acts).
    pub fn set_friction(&mut self, coefficient: f64) -> Result<()> {
        for b in &mut self.bodies {
            b.set_friction(coefficient)?;
        }
        Ok(())
    }

    /// Sets the damping ratio of every body's normal dashpots against the static colliders
    /// ([`Simulator::set_contact_damping`]).
    pub fn set_contact_damping(&mut self, ratio: f64) -> Result<()> {
        for b in &mut self.bodies {
            b.set_contact_damping(ratio)?;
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
            closing_substeps: 1,
            ..Default::default()
        };
        for root in 0..self.bodies.len() {
            self.members.clear();
            self.members
                .extend((0..self.bodies.len()).filter(|&i| find(&mut self.parent, i) == root));
            let r = match self.members[..] {
                [] => continue,
                [i] => {
                    let r = self.bodies[i].step();
                    self.reports[i] = r;
                    r
                }
                _ => self.step_group(dt, &mut rep),
            };
            rep.newton_iterations += r.newton_iterations;
            rep.converged &= r.converged;
            rep.contacts += r.contacts;
        }
        Ok(rep)
    }

    /// Proxy states of every body, and the groups (`self.parent`) of bodies linked by proxy
    /// pairs within reach for a step of `dt`.
    fn broad_phase(&mut self, dt: f64) {
        for (body, state) in self.bodies.iter().zip(&mut self.states) {
            body.proxy_states(state);
        }
        let n = self.bodies.len();
        self.parent.clear();
        self.parent.extend(0..n);
        for i in 0..n {
            for j in i + 1..n {
                let touch = may_touch(&self.bodies, &self.states, i, j, dt)
                    && search_pairs(
                        &self.bodies,
                        &self.states,
                        &mut self.grid,
                        (i, 0),
                        (j, 1),
                        dt,
                        None,
                    )
                    .is_some();
                if touch {
                    let (ri, rj) = (find(&mut self.parent, i), find(&mut self.parent, j));
                    self.parent[ri.max(rj)] = ri.min(rj);
                }
            }
        }
    }

    /// One joint step of the group `self.members` (module docs); returns its report and
    /// records it as each member's, and adds the pairs to `rep`.
    fn step_group(&mut self, dt: f64, rep: &mut WorldStepReport) -> StepReport {
        let members = &self.members;
        let factor = self.pair_stiffness;
        let (bodies, states, grid) = (&self.bodies, &self.states, &mut self.grid);
        let mut pairs = std::mem::take(&mut self.pairs);
        pairs.clear();
        let mut closing = 0.0f64;
        let mut reach = f64::INFINITY;
        for (si, &i) in members.iter().enumerate() {
            for (sj, &j) in members.iter().enumerate().skip(si + 1) {
                let out = Some((&mut pairs, factor));
                if may_touch(bodies, states, i, j, dt)
                    && let Some((c, r)) =
                        search_pairs(bodies, states, grid, (i, si), (j, sj), dt, out)
                {
                    closing = closing.max(c);
                    reach = reach.min(r);
                }
            }
        }
        rep.pair_candidates += pairs.len();
        let substeps = ((closing * dt) / (CLOSING_FRACTION * reach))
            .ceil()
            .clamp(1.0, MAX_CLOSING_SUBSTEPS as f64) as usize;
        rep.closing_substeps = rep.closing_substeps.max(substeps);
        let states = &mut self.states;
        let grid = &mut self.grid;
        let (r, contact) = self.stepper.step(
            &mut self.bodies,
            members,
            dt,
            substeps,
            &mut pairs,
            |bodies, h, out| {
                out.clear();
                for &i in members {
                    bodies[i].proxy_states(&mut states[i]);
                }
                for (si, &i) in members.iter().enumerate() {
                    for (sj, &j) in members.iter().enumerate().skip(si + 1) {
                        if may_touch(bodies, states, i, j, h) {
                            search_pairs(
                                bodies,
                                states,
                                grid,
                                (i, si),
                                (j, sj),
                                h,
                                Some((out, factor)),
                            );
                        }
                    }
                }
            },
        );
        self.pairs = pairs;
        rep.pair_contacts += contact.contacts;
        rep.contacts += contact.contacts;
        rep.pair_penetration = rep.pair_penetration.max(contact.max_penetration);
        for &i in members {
            self.reports[i] = r;
        }
        r
    }
}

/// The root of body i's group (with path halving).
fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// The largest proxy radius of a body's proxy states, m.
fn largest_radius(states: &[ProxyState]) -> f64 {
    states.iter().map(|p| p.radius).fold(0.0, f64::max)
}

/// Whether bodies i and j can touch within a step of `dt` (bounding balls).
fn may_touch(
    bodies: &[Simulator],
    states: &[Vec<ProxyState>],
    i: usize,
    j: usize,
    dt: f64,
) -> bool {
    let reach = |k: usize| {
        let b = &bodies[k];
        let (c, r) = b.bounding_ball();
        (c, r + largest_radius(&states[k]) + b.contact_margin(dt))
    };
    let ((ci, ri), (cj, rj)) = (reach(i), reach(j));
    (ci - cj).norm() <= ri + rj
}

/// The proxy pairs of bodies i and j (at group slots si, sj) within reach for a step of `dt`,
/// appended to `out` when given (with the stiffness multiple of [`World::set_pair_stiffness`]). Returns `None` when there are none, else the largest closing
/// speed (m/s) and the smallest contact distance `ρ_a + ρ_b` (m) of the pairs.
fn search_pairs(
    bodies: &[Simulator],
    states: &[Vec<ProxyState>],
    grid: &mut ProxyGrid,
    (i, si): (usize, usize),
    (j, sj): (usize, usize),
    dt: f64,
    mut out: Option<(&mut Vec<PairContact>, f64)>,
) -> Option<(f64, f64)> {
    let (bi, bj) = (&bodies[i], &bodies[j]);
    let margin = bi.contact_margin(dt) + bj.contact_margin(dt);
    let (si_states, sj_states) = (&states[i], &states[j]);
    let cell =
        (largest_radius(si_states) + largest_radius(sj_states) + margin).max(f64::MIN_POSITIVE);
    grid.build(sj_states, cell);
    let friction = 0.5 * (bi.friction() + bj.friction());
    let mut found: Option<(f64, f64)> = None;
    for (a, pa) in si_states.iter().enumerate() {
        grid.near(&pa.position, |b| {
            let pb = &sj_states[b];
            let radius = pa.radius + pb.radius;
            let delta = pa.position - pb.position;
            let dist = delta.norm();
            if dist > radius + margin {
                return;
            }
            let closing = if dist > 0.0 {
                -(pa.velocity - pb.velocity).dot(&delta) / dist
            } else {
                (pa.velocity - pb.velocity).norm()
            };
            let (c, r) = found.unwrap_or((0.0, f64::INFINITY));
            found = Some((c.max(closing), r.min(radius)));
            if let Some((out, factor)) = out.as_mut() {
                let k = *factor * pa.stiffness * pb.stiffness / (pa.stiffness + pb.stiffness);
                out.push(PairContact::new((si, a), (sj, b), radius, k, friction));
            }
        });
    }
    found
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
