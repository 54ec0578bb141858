//! Contact that costs little: a bounded set of surface proxies, a broad phase against the
//! colliders, the penalty and friction terms of Φ over the step's candidates, and the contact
//! report (docs/CONTACT.md).
//!
//! # Proxies
//! At [`Simulator::new`] the surface IPs (those with a cuboid face that no other IP's cuboid
//! covers) are thinned by farthest-point sampling to at most [`MAX_PROXIES`]; every surface
//! IP is owned by its nearest proxy, and a proxy's stiffness is the sum of its owned IPs'
//! stiffness `GROUND_STIFFNESS (2μ + λ) V^{1/3}`, so the total stiffness of a patch does not
//! depend on how many proxies carry it. A proxy moves with its IP centre (its exact position and
//! Jacobian from the modes); its radius, used only between bodies, is half the larger of its
//! cell size and the sampling's covering distance.
//!
//! # Broad phase and candidates
//! At the start of a step each collider is tested against the body's bounding ball (centre of
//! mass, rest radius plus the elastic reach `Σ |z_m| max_k |U_km|`, plus the motion margin of
//! [`CONTACT_MARGIN`](super::CONTACT_MARGIN)); only then are the proxies tested, and those
//! within the margin become the step's candidates (with the pair contacts a [`World`] hands
//! in). Φ then loops over the candidates only.
//!
//! # Terms of Φ
//! Candidate i of proxy p against a shape with signed distance `d(x)` adds `½ κ_p d₋²` (d₋ =
//! min(d, 0)) with the Gauss–Newton matrix `κ_p Jᵀ n nᵀ J`, and with friction μ > 0 the
//! regularised Coulomb potential `μ N_i h(|u|)` of the tangential slip `u = P (x_p(y) − x_p,n −
//! s_i)` (P = I − n nᵀ with the normal n at the step's start, `s_i` the surface's own motion
//! over the step), lagged normal force `N_i = κ_p max(−d(x_p,n), 0)` (IPC-style: N and n from
//! the step's start), with IPC's C² smoothing `h(s) = −s³/(3ε²) + s²/ε + ε/3` for s < ε and
//! s beyond, ε = [`FRICTION_SLIP`] · dt; its matrix is the exact, positive semi-definite
//! `μ N_i Jᵀ (h''(|u|) û ûᵀ + h'(|u|)/|u| t tᵀ) J` (û the slip direction, t = n × û).
//!
//! # Normal dashpots
//! A penalty spring alone makes resting contact an undamped oscillator: a body settles on its
//! contact stiffness and keeps bouncing on it at a few tens of hertz with micrometre amplitudes,
//! so every step's acceleration differs from the last one and Newton's start (which assumes it
//! stays) is off by a sizeable fraction of the weight. Every candidate already touching at the
//! step's start therefore also gets a dashpot on its normal motion `w = n·(x_p(y) − x_p,n)` over
//! the step (n lagged), the dissipation potential `½ (c_i/dt) w²`, with `c_i = 2ζ κ_p √(M/K)`:
//! M the body's mass and K the summed stiffness of the candidates touching at the step's start,
//! so that ζ is the damping ratio of the body's bounce on its contact springs
//! ([`Simulator::set_contact_damping`]). The potential is quadratic in y (no kink for Newton);
//! a proxy that leaves the shape within the step is held back by it for that step only.
//!
//! [`World`]: crate::sim::world::World

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::rigid::Pose;
use super::workspace::Scratch;
use super::{GROUND_STIFFNESS, Simulator};
use crate::model::ReducedModel;
use crate::sim::collider::Collider;

/// Most contact proxies of a body.
pub const MAX_PROXIES: usize = 256;
/// The slip speed (m/s) below which regularised friction acts as a stiff spring.
pub const FRICTION_SLIP: f64 = 1e-2;

/// What the contact did at the end of the last step.
#[derive(Clone, Copy, Debug, Default)]
pub struct ContactReport {
    /// Candidates in contact (a proxy touching two shapes counts twice).
    pub contacts: usize,
    /// Largest penetration depth, m.
    pub max_penetration: f64,
    /// Penalty energy, J.
    pub energy: f64,
}

/// A contact proxy: an IP on the surface standing for a patch of it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Proxy {
    pub(crate) ip: usize,
    /// Penalty stiffness, N/m.
    pub(crate) stiffness: f64,
    /// Radius for contact between bodies, m.
    pub(crate) radius: f64,
}

/// A proxy's state for contact between bodies.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ProxyState {
    /// World position, m.
    pub(crate) position: Vector3<f64>,
    /// World velocity, m/s (rigid and elastic).
    pub(crate) velocity: Vector3<f64>,
    /// Radius, m, and penalty stiffness, N/m.
    pub(crate) radius: f64,
    pub(crate) stiffness: f64,
}

/// One proxy against one shape for one step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Candidate {
    pub(crate) proxy: usize,
    pub(crate) shape: Collider,
    /// Penalty stiffness, N/m.
    pub(crate) stiffness: f64,
    /// Filled at the step's start: the lagged normal force (N), the dashpot coefficient
    /// (N·s/m, 0 when not touching), the normal and the proxy's position (m).
    pub(crate) normal_force: f64,
    pub(crate) dashpot: f64,
    pub(crate) normal: Vector3<f64>,
    pub(crate) start: Vector3<f64>,
}

impl Candidate {
    /// A candidate of `proxy` against `shape` (the start-of-step fields are filled by the
    /// step).
    pub(crate) fn new(proxy: usize, shape: Collider, stiffness: f64) -> Self {
        Candidate {
            proxy,
            shape,
            stiffness,
            normal_force: 0.0,
            dashpot: 0.0,
            normal: Vector3::zeros(),
            start: Vector3::zeros(),
        }
    }
}

/// The contact proxies of `model` from the rest offsets `offsets` (m, from the centre of mass).
pub(super) fn select_proxies(model: &ReducedModel, offsets: &[Vector3<f64>]) -> Vec<Proxy> {
    let ips = &model.ips;
    let stiffness =
        |k: usize| GROUND_STIFFNESS * (2.0 * ips.mu[k] + ips.lambda[k]) * ips.volume[k].cbrt();
    let surface = surface_ips(model, offsets);
    if surface.is_empty() {
        return Vec::new();
    }
    let start = surface
        .iter()
        .copied()
        .max_by(|&a, &b| {
            offsets[a]
                .norm()
                .total_cmp(&offsets[b].norm())
                .then(b.cmp(&a))
        })
        .unwrap_or(surface[0]);
    let mut chosen = vec![start];
    let mut dist: Vec<f64> = surface
        .iter()
        .map(|&k| (offsets[k] - offsets[start]).norm())
        .collect();
    let mut owner = vec![0usize; surface.len()];
    while chosen.len() < MAX_PROXIES {
        let (far, d) =
            dist.iter().enumerate().fold(
                (0, -1.0),
                |best, (i, &d)| if d > best.1 { (i, d) } else { best },
            );
        if d <= 0.0 {
            break;
        }
        let next = surface[far];
        let index = chosen.len();
        chosen.push(next);
        for (i, &k) in surface.iter().enumerate() {
            let e = (offsets[k] - offsets[next]).norm();
            if e < dist[i] {
                dist[i] = e;
                owner[i] = index;
            }
        }
    }
    let covering = dist.iter().copied().fold(0.0, f64::max);
    let mut proxies: Vec<Proxy> = chosen
        .iter()
        .map(|&ip| Proxy {
            ip,
            stiffness: 0.0,
            radius: 0.5 * ips.volume[ip].cbrt().max(covering),
        })
        .collect();
    for (i, &k) in surface.iter().enumerate() {
        proxies[owner[i]].stiffness += stiffness(k);
    }
    proxies
}

/// IPs with a cuboid face whose outside no other IP's cuboid covers, ascending. A hash grid of
/// cell size the largest cuboid edge finds the neighbours.
fn surface_ips(model: &ReducedModel, offsets: &[Vector3<f64>]) -> Vec<usize> {
    let ips = &model.ips;
    let cell = ips
        .extent
        .iter()
        .flat_map(|e| e.iter().copied())
        .fold(0.0, f64::max);
    if cell.is_nan() || cell <= 0.0 {
        return (0..ips.len()).collect();
    }
    let key = |x: &Vector3<f64>| x.map(|v| (v / cell).floor() as i64);
    let mut grid: std::collections::HashMap<[i64; 3], Vec<usize>> = Default::default();
    for (k, o) in offsets.iter().enumerate() {
        let c = key(o);
        grid.entry([c.x, c.y, c.z]).or_default().push(k);
    }
    let covered = |p: &Vector3<f64>, own: usize| {
        let c = key(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = grid.get(&[c.x + dx, c.y + dy, c.z + dz]) else {
                        continue;
                    };
                    for &j in list {
                        let e = ips.extent[j];
                        let inside = (0..3)
                            .all(|a| (p[a] - offsets[j][a]).abs() <= 0.5 * e[a] * (1.0 + 1e-6));
                        if j != own && inside {
                            return true;
                        }
                    }
                }
            }
        }
        false
    };
    (0..ips.len())
        .filter(|&k| {
            let e = ips.extent[k];
            let step = 0.25 * e.iter().copied().fold(f64::INFINITY, f64::min);
            (0..6).any(|face| {
                let (axis, sign) = (face / 2, if face % 2 == 0 { 1.0 } else { -1.0 });
                let mut probe = offsets[k];
                probe[axis] += sign * (0.5 * e[axis] + step);
                !covered(&probe, k)
            })
        })
        .collect()
}

/// The smoothed slip potential of IPC, `h(s) = −s³/(3ε²) + s²/ε + ε/3` for s < ε and s
/// beyond (m, C² at ε), with `h'(s)/s` (1/m, the weight of the slip in the gradient) and `h''(s)`
/// (1/m), at slip length s (m) over `eps` (m).
pub(super) fn slip_potential(s: f64, eps: f64) -> (f64, f64, f64) {
    if s < eps {
        let h = -s * s * s / (3.0 * eps * eps) + s * s / eps + eps / 3.0;
        (
            h,
            2.0 / eps - s / (eps * eps),
            2.0 / eps - 2.0 * s / (eps * eps),
        )
    } else {
        (s, 1.0 / s, 0.0)
    }
}

/// A unit vector perpendicular to the unit vector `n`.
pub(super) fn any_tangent(n: &Vector3<f64>) -> Vector3<f64> {
    let axis = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    n.cross(&axis).normalize()
}

impl Simulator {
    /// The static shapes of the step: the ground plane of the options, then the colliders.
    fn static_shapes(&self) -> impl Iterator<Item = Collider> + '_ {
        let s = self.model.scale;
        let ground = self.opts.ground.map(|g| Collider::Plane {
            point: [0.0, g * s, 0.0],
            normal: [0.0, 1.0, 0.0],
        });
        ground.into_iter().chain(self.colliders.iter().copied())
    }

    /// The bounding radius (m) of the body about its centre of mass with the elastic
    /// coordinates `z`.
    pub(super) fn bounding_radius(&self, z: &[f64]) -> f64 {
        let reach: f64 = (0..self.r).map(|m| z[m].abs() * self.mode_reach[m]).sum();
        self.rest_radius + reach
    }

    /// A bound (m) on how far a change `p` of the step unknowns at `y` (elastic coordinates,
    /// then for a free body the centre of mass, m, and the rotation vector, rad) moves any point
    /// of the body.
    pub(super) fn step_reach(&self, y: &[f64], p: &[f64]) -> f64 {
        let r = self.r;
        let elastic: f64 = (0..r).map(|m| p[m].abs() * self.mode_reach[m]).sum();
        if !self.free {
            return elastic;
        }
        let norm = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>().sqrt();
        let radius = self.bounding_radius(&y[..r]);
        elastic + norm(&p[r..r + 3]) + norm(&p[r + 3..r + 6]) * radius
    }

    /// The distance (m) a point of the body can move within a step of `dt`, with the
    /// [`CONTACT_MARGIN`](super::CONTACT_MARGIN) of the body's radius: twice the reach of the
    /// frame, the rotation, the elastic motion and gravity.
    pub(crate) fn contact_margin(&self, dt: f64) -> f64 {
        let inertia = self.world_inertia();
        let omega = inertia.try_inverse().unwrap_or_else(Matrix3::zeros) * self.rigid.momentum;
        let elastic: f64 = (0..self.r)
            .map(|m| self.v[m].abs() * self.mode_reach[m])
            .sum();
        let reach = self.rigid.v.norm() + omega.norm() * self.rest_radius + elastic;
        let g = Vector3::from(self.opts.gravity).norm();
        super::CONTACT_MARGIN * self.rest_radius + 2.0 * (reach * dt + g * dt * dt)
    }

    /// Writes into `out` the step's contact candidates: proxies within the margin of a static
    /// shape that passes the broad phase, then the pair contacts handed in by a world, with
    /// their start-of-step normal force, dashpot coefficient, normal and position.
    pub(super) fn contact_candidates(&self, dt: f64, out: &mut Vec<Candidate>) {
        out.clear();
        let pose = self.pose_now();
        let z = self.z.as_slice();
        let margin = self.contact_margin(dt);
        let radius = self.bounding_radius(z);
        for shape in self.static_shapes() {
            if !shape.near_ball(&pose.c, radius, margin) {
                continue;
            }
            for (p, proxy) in self.proxies.iter().enumerate() {
                let x = self.ip_world(proxy.ip, z, &pose);
                if shape.distance(&x).0 < margin {
                    out.push(Candidate::new(p, shape, proxy.stiffness));
                }
            }
        }
        for c in out.iter_mut() {
            let x = self.ip_world(self.proxies[c.proxy].ip, z, &pose);
            let (d, n) = c.shape.distance(&x);
            c.normal_force = c.stiffness * (-d).max(0.0);
            c.normal = n;
            c.start = x;
        }
        let touching: f64 = out
            .iter()
            .filter(|c| c.normal_force > 0.0)
            .map(|c| c.stiffness)
            .sum();
        if touching > 0.0 {
            let time = (self.model.rigid.mass / touching).sqrt();
            for c in out.iter_mut().filter(|c| c.normal_force > 0.0) {
                c.dashpot = 2.0 * self.contact_damping * c.stiffness * time;
            }
        }
    }

    /// The contact at the current state over `candidates`.
    pub(super) fn contact_now(&self, candidates: &[Candidate]) -> ContactReport {
        let pose = self.pose_now();
        let z = self.z.as_slice();
        let mut rep = ContactReport::default();
        for c in candidates {
            let x = self.ip_world(self.proxies[c.proxy].ip, z, &pose);
            let d = c.shape.distance(&x).0;
            if d < 0.0 {
                rep.contacts += 1;
                rep.max_penetration = rep.max_penetration.max(-d);
                rep.energy += 0.5 * c.stiffness * d * d;
            }
        }
        rep
    }

    /// The contact's part of Φ at the elastic coordinates `z` and `pose` over `candidates`
    /// (module docs), and the number of candidates in contact; adds the gradient and the
    /// Newton matrix when given. Allocates nothing.
    pub(super) fn contact_terms(
        &self,
        candidates: &[Candidate],
        z: &[f64],
        pose: &Pose,
        s: &mut Scratch,
        mut grad: Option<&mut DVector<f64>>,
        mut hess: Option<&mut DMatrix<f64>>,
    ) -> (f64, usize) {
        let mu = self.friction;
        let eps = FRICTION_SLIP * self.opts.dt;
        let derivatives = grad.is_some() || hess.is_some();
        let (mut phi, mut contacts) = (0.0, 0);
        for c in candidates {
            let ip = self.proxies[c.proxy].ip;
            let x = self.ip_world(ip, z, pose);
            let (d, n) = c.shape.distance(&x);
            let rubbing = mu > 0.0 && c.normal_force > 0.0;
            let damped = c.dashpot > 0.0;
            if d >= 0.0 && !rubbing && !damped {
                continue;
            }
            if derivatives {
                s.contact_jac.fill(0.0);
                self.add_ip_jacobian(ip, z, pose, 1.0, &mut s.contact_jac);
            }
            if d < 0.0 {
                contacts += 1;
                phi += 0.5 * c.stiffness * d * d;
                if derivatives {
                    s.jy.gemv_tr(1.0, &s.contact_jac, &n, 0.0);
                }
                if let Some(g) = grad.as_deref_mut() {
                    g.axpy(c.stiffness * d, &s.jy, 1.0);
                }
                if let Some(h) = hess.as_deref_mut() {
                    h.ger(c.stiffness, &s.jy, &s.jy, 1.0);
                }
            }
            if damped {
                let k = c.dashpot / self.opts.dt;
                let w = c.normal.dot(&(x - c.start));
                phi += 0.5 * k * w * w;
                if derivatives {
                    s.jy.gemv_tr(1.0, &s.contact_jac, &c.normal, 0.0);
                }
                if let Some(g) = grad.as_deref_mut() {
                    g.axpy(k * w, &s.jy, 1.0);
                }
                if let Some(h) = hess.as_deref_mut() {
                    h.ger(k, &s.jy, &s.jy, 1.0);
                }
            }
            if rubbing {
                let slip = (x - c.start) - c.normal * c.normal.dot(&(x - c.start));
                let len = slip.norm();
                let (h_s, dh, d2h) = slip_potential(len, eps);
                let scale = mu * c.normal_force;
                phi += scale * h_s;
                if let Some(g) = grad.as_deref_mut() {
                    g.gemv_tr(scale * dh, &s.contact_jac, &slip, 1.0);
                }
                if let Some(h) = hess.as_deref_mut() {
                    let along = if len > 1e-6 * eps {
                        slip / len
                    } else {
                        any_tangent(&c.normal)
                    };
                    let across = c.normal.cross(&along);
                    s.jy.gemv_tr(1.0, &s.contact_jac, &along, 0.0);
                    h.ger(scale * d2h, &s.jy, &s.jy, 1.0);
                    s.jy.gemv_tr(1.0, &s.contact_jac, &across, 0.0);
                    h.ger(scale * dh, &s.jy, &s.jy, 1.0);
                }
            }
        }
        (phi, contacts)
    }

    /// Each proxy's world position, velocity, radius and stiffness now, into `out`.
    pub(crate) fn proxy_states(&self, out: &mut Vec<ProxyState>) {
        let pose = self.pose_now();
        let z = self.z.as_slice();
        let omega = if self.free {
            self.world_inertia()
                .try_inverse()
                .unwrap_or_else(Matrix3::zeros)
                * self.rigid.momentum
        } else {
            Vector3::zeros()
        };
        out.clear();
        out.extend(self.proxies.iter().map(|p| {
            let arm = self.ip_arm(p.ip, z, &pose);
            let elastic = pose.rot * self.displacement(p.ip, self.v.as_slice());
            ProxyState {
                position: pose.c + arm,
                velocity: self.rigid.v + omega.cross(&arm) + elastic,
                radius: p.radius,
                stiffness: p.stiffness,
            }
        }));
    }

    /// Centre (m, world) and radius (m) of the body's bounding ball now.
    pub(crate) fn bounding_ball(&self) -> (Vector3<f64>, f64) {
        (self.rigid.c, self.bounding_radius(self.z.as_slice()))
    }

    /// Number of contact proxies.
    pub fn proxy_count(&self) -> usize {
        self.proxies.len()
    }

    /// The contact at the end of the last step.
    pub fn contact_report(&self) -> ContactReport {
        self.contact
    }
}
