//! Implicit time stepping of a reduced model: elastic modal coordinates plus, for free bodies,
//! a rigid frame.
//!
//! # Unknowns and units
//! Each step solves for `y = (z, c, θ)`: the elastic coordinates z (r), and for free bodies
//! the centre of mass c (3, metres, world) and the rotation increment θ (3, radians, world
//! axes; the new orientation is `exp(θ) R_n`). Pinned bodies have only z; their frame stays at
//! rest. Internally positions are metres; [`State`] stores them in scene units.
//!
//! World position of IP k: `x_k = c + exp(θ) R_n b_k(z)` with `b_k = s (X_k − X_cm) + U_k z`
//! (s = metres per scene unit, `U_k` the IP's mode displacements).
//!
//! # The step as a minimisation
//! Both integrators write the new acceleration as `a = (z − z̃)/(β dt²)` and the new velocity
//! as `v = ṽ + γ dt a`, with the predictors `z̃, ṽ`:
//! - Newmark (β = 1/4, γ = 1/2, average acceleration): `z̃ = z_n + dt v_n + dt²/4 a_n`,
//!   `ṽ = v_n + dt/2 a_n`;
//! - backward Euler (β = γ = 1): `z̃ = z_n + dt v_n`, `ṽ = v_n`.
//!
//! The step's equations `M a + C v + f_int(z) = f_ext` are the stationarity conditions of
//!
//! `Φ(y) = ½|z − z̃|²/(βdt²) + ½ γ/(βdt) (z − z̃)ᵀC(z − z̃) + (Cṽ)ᵀz + U(z)`
//! `     + ½ m|c − c̃|²/(βdt²) − m g·c + ½ (θ − dt ω_n)ᵀ I_n (θ − dt ω_n)/dt²`
//! `     + Σ_ground ½ κ_k (Y − x_k,y)₊² − Σ_pokes f·x_k − f_gᵀ z`
//!
//! (reduced mass = I because the modes are M-orthonormal; `C = α I + β_K K₀` Rayleigh damping
//! with the reduced rest tangent K₀; `f_g = Σ_k ρ_k V_k U_kᵀ R_nᵀ g` the gravity load on the
//! elastic modes). Φ is minimised by Newton's method with a backtracking (Armijo) line search.
//!
//! # Frame–elastic coupling (stated simplifications)
//! - The frame's translation uses the chosen integrator; its rotation always uses an implicit
//!   update of the angular momentum, `L_{n+1} = L_n + dt τ(y)`, with the world inertia `I_n`
//!   of the rest shape at the start of the step and `ω = I⁻¹ L` (so L is exactly conserved in
//!   torque-free motion; gyroscopic terms inside a step are neglected).
//! - External forces act on frame and elastic coordinates together through the IP positions
//!   above (contact and pokes deform and push/turn the body). Inertial coupling between frame
//!   and deformation (centrifugal, Coriolis and Euler forces on the elastic part) is neglected:
//!   the elastic modes are M-orthogonal to the rigid ones, so a translating frame exerts none.
//!
//! # Tangent
//! The Newton matrix is the exact elastic tangent plus the inertia, damping and a Gauss–Newton
//! contact term `κ_k J_kᵀ n nᵀ J_k` (the second derivative of the rotation is dropped). When
//! its Cholesky factorisation fails (a non-convex region of the energy), the matrix is made
//! positive definite by clamping its eigenvalues to at least [`EIGEN_FLOOR`] times the largest.
//! By default ([`NewtonOptions::reuse_tangent`]) the factorised matrix is kept across
//! iterations and steps and rebuilt at the current iterate only when an iteration reduced the
//! residual by less than [`REUSE_CONTRACTION`] or the line search had to backtrack (a modified
//! Newton method: same converged answer, far fewer tangents). Without reuse every iteration
//! is a full Newton iteration.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn, Matrix3, UnitQuaternion, Vector3};

use crate::model::ReducedModel;
use crate::model::state::{RigidFrame, State};
use crate::sim::forces::{Evaluation, Quadrature, ReducedForces};
use crate::sim::material::MaterialModel;

/// Eigenvalue floor (relative to the largest) of the positive-definite fallback.
pub const EIGEN_FLOOR: f64 = 1e-8;
/// Residual reduction below which a reused tangent is kept (modified Newton).
pub const REUSE_CONTRACTION: f64 = 0.25;
/// Ground stiffness per IP relative to its own cell's stiffness `(2μ + λ) V^{1/3}`.
pub const GROUND_STIFFNESS: f64 = 1.0;
/// Fraction of the body's radius always kept as the contact candidates' height margin.
pub const CONTACT_MARGIN: f64 = 0.05;
/// Number of nearest IPs that share a poke's force (by volume).
pub const POKE_IPS: usize = 8;
/// Largest relative growth of the mechanical energy (kinetic + elastic + gravity + ground,
/// less the work of the pokes) that a Newmark step may show before it is retried as two half
/// steps. The trapezoidal rule conserves energy for linear problems but can gain energy on
/// stiff nonlinear ones at large steps (impacts, inversions); halving the step restores it.
pub const ENERGY_GROWTH_LIMIT: f64 = 0.01;
/// Most halvings of a time step whose Newton iteration fails (2⁴ = 16 sub-steps).
pub const MAX_SUBSTEP_DEPTH: usize = 4;
/// Armijo sufficient-decrease constant of the line search.
const ARMIJO: f64 = 1e-4;
/// Relative round-off allowance on Φ in the line search (Φ is a sum of many IP energies).
const LINE_SEARCH_NOISE: f64 = 1e-13;
/// Maximum halvings of the line search.
const MAX_HALVINGS: usize = 30;

/// Time integrator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Integrator {
    /// Implicit Newmark, β = 1/4, γ = 1/2 (no numerical damping).
    #[default]
    Newmark,
    /// Implicit (backward) Euler (numerically damped, very robust).
    BackwardEuler,
}

impl Integrator {
    /// (β, γ) of the update `a = (z − z̃)/(β dt²)`, `v = ṽ + γ dt a`.
    fn coefficients(self) -> (f64, f64) {
        match self {
            Integrator::Newmark => (0.25, 0.5),
            Integrator::BackwardEuler => (1.0, 1.0),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Integrator::Newmark => "newmark",
            Integrator::BackwardEuler => "euler",
        }
    }
}

impl std::str::FromStr for Integrator {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "newmark" => Ok(Integrator::Newmark),
            "euler" => Ok(Integrator::BackwardEuler),
            _ => Err(format!(
                "unknown integrator {s:?} (expected newmark or euler)"
            )),
        }
    }
}

/// A force applied at a material point over a time window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Poke {
    /// Rest position of the point, scene units (the force acts on the [`POKE_IPS`] nearest IPs).
    pub point: [f64; 3],
    /// Force in world axes, N.
    pub force: [f64; 3],
    /// Start and end time, s (active for `t0 ≤ t < t1`).
    pub t0: f64,
    pub t1: f64,
}

/// Newton solver settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewtonOptions {
    /// Converged when `‖∇Φ‖ ≤ tolerance · max(‖∇Φ(predictor)‖, force scale)`.
    pub tolerance: f64,
    /// Iteration limit per step (the step is accepted at the limit and counted as unconverged).
    pub max_iterations: usize,
    /// Keep the factorised Newton matrix across iterations and steps while each iteration
    /// reduces the residual by at least [`REUSE_CONTRACTION`] and the line search takes full
    /// steps (a modified Newton method; the converged result is the same to the tolerance).
    pub reuse_tangent: bool,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        NewtonOptions {
            tolerance: 1e-8,
            max_iterations: 30,
            reuse_tangent: true,
        }
    }
}

/// Everything that defines a simulation apart from the model.
#[derive(Clone, Debug, PartialEq)]
pub struct SimulationOptions {
    /// Time step, s.
    pub dt: f64,
    pub integrator: Integrator,
    /// Gravity, m/s², world axes.
    pub gravity: [f64; 3],
    /// Ground plane `y = ground` (scene units, normal +y), if any.
    pub ground: Option<f64>,
    pub pokes: Vec<Poke>,
    pub material: MaterialModel,
    /// Rayleigh damping `C = α M + β K₀`: (α in 1/s, β in s).
    pub rayleigh: (f64, f64),
    /// Elastic modes to use (the first ones; all when `None`).
    pub modes: Option<usize>,
    /// IPs carrying the nonlinear forces.
    pub quadrature: Quadrature,
    pub newton: NewtonOptions,
}

impl Default for SimulationOptions {
    fn default() -> Self {
        SimulationOptions {
            dt: 1.0 / 120.0,
            integrator: Integrator::Newmark,
            gravity: [0.0; 3],
            ground: None,
            pokes: Vec::new(),
            material: MaterialModel::NeoHookean,
            rayleigh: (0.0, 0.0),
            modes: None,
            quadrature: Quadrature::AllIps,
            newton: NewtonOptions::default(),
        }
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepReport {
    pub newton_iterations: usize,
    pub tangent_evaluations: usize,
    pub converged: bool,
    /// Final `‖∇Φ‖` relative to the convergence scale.
    pub relative_residual: f64,
    /// Whether the positive-definite fallback was used.
    pub regularized: bool,
    /// IPs in contact with the ground at the end of the step.
    pub contacts: usize,
    /// Sub-steps the step was split into (1 when the first attempt converged).
    pub substeps: usize,
    /// Newmark attempts rejected because they created energy (see [`ENERGY_GROWTH_LIMIT`]).
    pub energy_rejections: usize,
}

/// Rigid-body state in SI units.
#[derive(Clone, Debug)]
struct Rigid {
    /// Centre of mass, m.
    c: Vector3<f64>,
    v: Vector3<f64>,
    a: Vector3<f64>,
    rotation: UnitQuaternion<f64>,
    /// Angular momentum, kg·m²/s, world axes.
    momentum: Vector3<f64>,
}

/// A poke resolved to IPs.
#[derive(Clone, Debug)]
struct ResolvedPoke {
    ips: Vec<(usize, f64)>,
    force: Vector3<f64>,
    t0: f64,
    t1: f64,
}

/// The simulator: owns the dynamic state of one model.
pub struct Simulator<'m> {
    model: &'m ReducedModel,
    forces: ReducedForces<'m>,
    opts: SimulationOptions,
    free: bool,
    r: usize,
    first: usize,
    /// Reduced rest tangent K₀ (r×r) and the damping matrix C.
    damping: DMatrix<f64>,
    z: DVector<f64>,
    v: DVector<f64>,
    a: DVector<f64>,
    rigid: Rigid,
    body_inertia: Matrix3<f64>,
    /// Rest IP offsets from the centre of mass, m.
    offsets: Vec<Vector3<f64>>,
    /// Ground stiffness per IP, N/m.
    ground_stiffness: Vec<f64>,
    /// Radius of the rest shape about the centre of mass, m, and the largest IP displacement of
    /// each mode, m per unit coordinate (a bound for the contact broad phase).
    rest_radius: f64,
    mode_reach: Vec<f64>,
    /// `Σ_k ρ_k V_k U_k,m` per mode (kg·m per unit coordinate): the gravity load is its dot
    /// product with the body-frame gravity.
    mass_moments: Vec<Vector3<f64>>,
    /// Elastic energy at the current z (J), kept from the last evaluation.
    elastic_energy: f64,
    pokes: Vec<ResolvedPoke>,
    /// The factorised Newton matrix, kept across iterations and steps when reusing tangents.
    factor: Option<Cholesky<f64, Dyn>>,
    time: f64,
    steps: usize,
}

/// Quantities frozen during one step.
struct StepFrame {
    z_pred: DVector<f64>,
    v_pred: DVector<f64>,
    c_pred: Vector3<f64>,
    omega_dt: Vector3<f64>,
    inertia: Matrix3<f64>,
    r_n: UnitQuaternion<f64>,
    beta: f64,
    gamma: f64,
    /// Gravity load on the elastic modes, and the constant damping force C ṽ.
    linear_load: DVector<f64>,
    /// Active pokes at the end of the step.
    pokes: Vec<usize>,
    /// IPs that may reach the ground during the step (see [`Simulator::contact_candidates`]).
    contact_candidates: Vec<usize>,
}

/// Skew-symmetric cross-product matrix `[a]×`.
fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Left Jacobian of SO(3): `d(exp(θ) b)/dθ = −[exp(θ) b]× J_l(θ)`.
fn left_jacobian(theta: &Vector3<f64>) -> Matrix3<f64> {
    let t = theta.norm();
    let k = skew(theta);
    let (a, b) = if t < 1e-4 {
        (0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0)
    } else {
        ((1.0 - t.cos()) / (t * t), (t - t.sin()) / (t * t * t))
    };
    Matrix3::identity() + k * a + k * k * b
}

impl<'m> Simulator<'m> {
    /// Sets up a simulation of `model` at rest.
    pub fn new(model: &'m ReducedModel, opts: SimulationOptions) -> Result<Self, String> {
        if !(opts.dt.is_finite() && opts.dt > 0.0) {
            return Err(format!("time step {} is not a positive number", opts.dt));
        }
        let forces = ReducedForces::new(model, opts.material, opts.modes, opts.quadrature.clone())?;
        let r = forces.coordinates();
        let first = model.modes.rigid_modes;
        let free = first == 6;
        let k0 = forces
            .evaluate(&vec![0.0; r], true)
            .tangent
            .expect("tangent");
        let damping = DMatrix::identity(r, r) * opts.rayleigh.0 + &k0 * opts.rayleigh.1;
        let s = model.scale;
        let com = Vector3::from(model.rigid.center_of_mass);
        let offsets: Vec<Vector3<f64>> = model
            .ips
            .position
            .iter()
            .map(|p| (Vector3::from(*p) - com) * s)
            .collect();
        let rest_radius = offsets.iter().map(|o| o.norm()).fold(0.0, f64::max);
        let ground_stiffness = (0..model.ips.len())
            .map(|k| {
                let ips = &model.ips;
                GROUND_STIFFNESS * (2.0 * ips.mu[k] + ips.lambda[k]) * ips.volume[k].cbrt()
            })
            .collect();
        let mut sim = Simulator {
            model,
            forces,
            free,
            r,
            first,
            damping,
            z: DVector::zeros(r),
            v: DVector::zeros(r),
            a: DVector::zeros(r),
            rigid: Rigid {
                c: com * s,
                v: Vector3::zeros(),
                a: Vector3::zeros(),
                rotation: UnitQuaternion::identity(),
                momentum: Vector3::zeros(),
            },
            body_inertia: Matrix3::from_fn(|i, j| model.rigid.inertia[i][j]),
            offsets,
            ground_stiffness,
            rest_radius,
            mode_reach: Vec::new(),
            mass_moments: Vec::new(),
            elastic_energy: 0.0,
            pokes: Vec::new(),
            factor: None,
            time: 0.0,
            steps: 0,
            opts,
        };
        sim.mode_reach = (0..r)
            .map(|m| {
                (0..model.ips.len())
                    .map(|k| sim.mode_displacement(k, m).norm())
                    .fold(0.0, f64::max)
            })
            .collect();
        sim.pokes = sim.resolve_pokes()?;
        sim.mass_moments = (0..r)
            .map(|m| {
                (0..model.ips.len())
                    .map(|k| {
                        sim.mode_displacement(k, m) * (model.ips.density[k] * model.ips.volume[k])
                    })
                    .sum()
            })
            .collect();
        sim.a = sim.acceleration_now();
        if sim.free {
            sim.rigid.a = Vector3::from(sim.opts.gravity);
        }
        if sim.free && sim.model.rigid.mass <= 0.0 {
            return Err("free body with zero mass".into());
        }
        Ok(sim)
    }

    fn mode_displacement(&self, k: usize, m: usize) -> Vector3<f64> {
        let d = self.model.modes.displacement(k, self.first + m);
        Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64)
    }

    /// `U_k z` (m).
    fn displacement(&self, k: usize, z: &[f64]) -> Vector3<f64> {
        let d = self
            .model
            .modes
            .displacements(k, self.first..self.first + self.r);
        let mut u = Vector3::zeros();
        for (&zm, dm) in z.iter().zip(d.chunks_exact(3)) {
            u += Vector3::new(dm[0] as f64, dm[1] as f64, dm[2] as f64) * zm;
        }
        u
    }

    fn resolve_pokes(&self) -> Result<Vec<ResolvedPoke>, String> {
        let ips = &self.model.ips;
        self.opts
            .pokes
            .iter()
            .map(|p| {
                if p.t1 <= p.t0
                    || p.t0.is_nan()
                    || p.t1.is_nan()
                    || p.force.iter().chain(&p.point).any(|v| !v.is_finite())
                {
                    return Err(format!(
                        "poke at {:?}: needs finite values and T1 > T0",
                        p.point
                    ));
                }
                let target = Vector3::from(p.point);
                let mut order: Vec<(f64, usize)> = ips
                    .position
                    .iter()
                    .enumerate()
                    .map(|(k, x)| ((Vector3::from(*x) - target).norm_squared(), k))
                    .collect();
                order.sort_by(|a, b| a.0.total_cmp(&b.0));
                let chosen: Vec<usize> = order.iter().take(POKE_IPS).map(|&(_, k)| k).collect();
                let total: f64 = chosen.iter().map(|&k| ips.volume[k]).sum();
                Ok(ResolvedPoke {
                    ips: chosen.iter().map(|&k| (k, ips.volume[k] / total)).collect(),
                    force: Vector3::from(p.force),
                    t0: p.t0,
                    t1: p.t1,
                })
            })
            .collect()
    }

    /// Number of elastic coordinates.
    pub fn coordinates(&self) -> usize {
        self.r
    }

    /// Whether the body is free (has a rigid frame).
    pub fn is_free(&self) -> bool {
        self.free
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The current state (positions in scene units).
    pub fn state(&self) -> State {
        let mut frame = RigidFrame {
            translation: (self.rigid.c / self.model.scale).into(),
            rotation: [1.0, 0.0, 0.0, 0.0],
        };
        frame.set_rotation(&self.rigid.rotation);
        State {
            z: self.z.as_slice().to_vec(),
            frame,
        }
    }

    /// Sets the elastic coordinates and velocities (e.g. an initial excitation).
    pub fn set_elastic(&mut self, z: &[f64], v: &[f64]) {
        assert!(z.len() == self.r && v.len() == self.r);
        self.z = DVector::from_column_slice(z);
        self.v = DVector::from_column_slice(v);
        self.a = DVector::zeros(self.r);
        self.a = self.acceleration_now();
        self.elastic_energy = self.forces.energy(z);
    }

    /// Sets the rigid velocity (m/s) and angular velocity (rad/s), world axes; also places
    /// the centre of mass at `position` (scene units) when given.
    pub fn set_rigid(&mut self, position: Option<[f64; 3]>, velocity: [f64; 3], angular: [f64; 3]) {
        if !self.free {
            return;
        }
        if let Some(p) = position {
            self.rigid.c = Vector3::from(p) * self.model.scale;
        }
        self.rigid.v = Vector3::from(velocity);
        self.rigid.momentum = self.world_inertia() * Vector3::from(angular);
    }

    fn world_inertia(&self) -> Matrix3<f64> {
        let r = self.rigid.rotation.to_rotation_matrix().into_inner();
        r * self.body_inertia * r.transpose()
    }

    /// Elastic acceleration from the current z, v under gravity alone: `f_g − C v − f_int`.
    fn acceleration_now(&self) -> DVector<f64> {
        let f = self.forces.evaluate(self.z.as_slice(), false).force;
        self.gravity_load() - &self.damping * &self.v - f
    }

    /// Gravity load on the elastic modes in the current body frame, `Σ_k ρ V U_kᵀ Rᵀ g`.
    fn gravity_load(&self) -> DVector<f64> {
        let rt = self
            .rigid
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .transpose();
        let g_body = rt * Vector3::from(self.opts.gravity);
        let mut load = DVector::zeros(self.r);
        for (m, moment) in self.mass_moments.iter().enumerate() {
            load[m] = moment.dot(&g_body);
        }
        load
    }

    /// Elastic potential energy at the current state, J.
    pub fn elastic_energy(&self) -> f64 {
        self.elastic_energy
    }

    /// Kinetic energy of the elastic and rigid motion, J.
    pub fn kinetic_energy(&self) -> f64 {
        let mut e = 0.5 * self.v.norm_squared();
        if self.free {
            let inertia = self.world_inertia();
            let omega = inertia.try_inverse().unwrap_or_else(Matrix3::zeros) * self.rigid.momentum;
            e += 0.5 * self.model.rigid.mass * self.rigid.v.norm_squared()
                + 0.5 * omega.dot(&self.rigid.momentum);
        }
        e
    }

    /// Largest IP displacement from the rest shape in the body frame, m.
    pub fn max_elastic_displacement(&self) -> f64 {
        (0..self.model.ips.len())
            .map(|k| self.displacement(k, self.z.as_slice()).norm())
            .fold(0.0, f64::max)
    }

    /// The current state as step unknowns (θ = 0) with the frame it refers to.
    /// Only the frame rotation and (with `contacts`) the contact candidates of the returned
    /// frame are meaningful: it serves position and energy queries, not a step.
    fn current_unknowns(&self, contacts: bool) -> (DVector<f64>, StepFrame) {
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
        let positive = self.kinetic_energy() + self.elastic_energy() + ground;
        (positive + gravity, positive.max(f64::MIN_POSITIVE))
    }

    fn ground_energy(&self, y: &DVector<f64>, sf: &StepFrame) -> f64 {
        let Some(ground) = self.may_touch_ground(y) else {
            return 0.0;
        };
        sf.contact_candidates
            .iter()
            .map(|&k| {
                let depth = ground - self.ip_position(k, y, sf, false).0.y;
                if depth > 0.0 {
                    0.5 * self.ground_stiffness[k] * depth * depth
                } else {
                    0.0
                }
            })
            .sum()
    }

    /// World positions (m) of the IPs of every poke.
    fn poke_positions(&self) -> Vec<Vec<Vector3<f64>>> {
        let (y, sf) = self.current_unknowns(false);
        self.pokes
            .iter()
            .map(|p| {
                p.ips
                    .iter()
                    .map(|&(k, _)| self.ip_position(k, &y, &sf, false).0)
                    .collect()
            })
            .collect()
    }

    /// Work (J) of the pokes active at the current time since the positions `before`.
    fn poke_work(&self, before: &[Vec<Vector3<f64>>]) -> f64 {
        let after = self.poke_positions();
        let t = self.time;
        self.pokes
            .iter()
            .zip(before.iter().zip(&after))
            .filter(|(p, _)| p.t0 <= t && t < p.t1)
            .map(|(p, (x0, x1))| {
                p.ips
                    .iter()
                    .zip(x0.iter().zip(x1))
                    .map(|(&(_, w), (a, b))| (p.force * w).dot(&(b - a)))
                    .sum::<f64>()
            })
            .sum()
    }

    fn dims(&self) -> usize {
        if self.free { self.r + 6 } else { self.r }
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
        }
    }

    /// The IPs that can touch the ground within a step of `dt`: those whose current height
    /// above it is below a margin of [`CONTACT_MARGIN`] of the body's radius plus twice the
    /// distance the frame, the rotation, the elastic motion and gravity can carry a point in
    /// one step. The others are skipped for the step (a point that moves farther is caught at
    /// the next step).
    fn contact_candidates(&self, dt: f64) -> Vec<usize> {
        let Some(ground) = self.opts.ground else {
            return Vec::new();
        };
        let ground = ground * self.model.scale;
        let inertia = self.world_inertia();
        let omega = inertia.try_inverse().unwrap_or_else(Matrix3::zeros) * self.rigid.momentum;
        let elastic: f64 = (0..self.r)
            .map(|m| self.v[m].abs() * self.mode_reach[m])
            .sum();
        let reach = self.rigid.v.norm() + omega.norm() * self.rest_radius + elastic;
        let g = Vector3::from(self.opts.gravity).norm();
        let margin = CONTACT_MARGIN * self.rest_radius + 2.0 * (reach * dt + g * dt * dt);
        let rot = self.rigid.rotation.to_rotation_matrix().into_inner();
        (0..self.model.ips.len())
            .filter(|&k| {
                let local = self.offsets[k] + self.displacement(k, self.z.as_slice());
                let y = if self.free {
                    self.rigid.c.y + (rot * local).y
                } else {
                    self.rigid.c.y + local.y
                };
                y - ground < margin
            })
            .collect()
    }

    /// World position (m) of IP k and its Jacobian (3 × dims) at the unknowns `y`.
    fn ip_position(
        &self,
        k: usize,
        y: &DVector<f64>,
        sf: &StepFrame,
        jacobian: bool,
    ) -> (Vector3<f64>, Option<DMatrix<f64>>) {
        let u = self.displacement(k, &y.as_slice()[..self.r]);
        let n = self.dims();
        if !self.free {
            let x = self.rigid.c + self.offsets[k] + u;
            let jac = jacobian.then(|| {
                let mut j = DMatrix::zeros(3, n);
                for m in 0..self.r {
                    j.column_mut(m).copy_from(&self.mode_displacement(k, m));
                }
                j
            });
            return (x, jac);
        }
        let c = Vector3::new(y[self.r], y[self.r + 1], y[self.r + 2]);
        let theta = Vector3::new(y[self.r + 3], y[self.r + 4], y[self.r + 5]);
        let rot = (UnitQuaternion::from_scaled_axis(theta) * sf.r_n)
            .to_rotation_matrix()
            .into_inner();
        let arm = rot * (self.offsets[k] + u);
        let x = c + arm;
        let jac = jacobian.then(|| {
            let mut j = DMatrix::zeros(3, n);
            for m in 0..self.r {
                j.column_mut(m)
                    .copy_from(&(rot * self.mode_displacement(k, m)));
            }
            j.view_mut((0, self.r), (3, 3))
                .copy_from(&Matrix3::identity());
            j.view_mut((0, self.r + 3), (3, 3))
                .copy_from(&(-skew(&arm) * left_jacobian(&theta)));
            j
        });
        (x, jac)
    }

    /// Whether any IP can touch the ground at the unknowns y (a bounding-sphere test).
    fn may_touch_ground(&self, y: &DVector<f64>) -> Option<f64> {
        let ground = self.opts.ground? * self.model.scale;
        let reach: f64 = (0..self.r).map(|m| y[m].abs() * self.mode_reach[m]).sum();
        let cy = if self.free {
            y[self.r + 1]
        } else {
            self.rigid.c.y
        };
        (cy - self.rest_radius - reach <= ground).then_some(ground)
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
    pub fn step(&mut self) -> StepReport {
        let dt = self.opts.dt;
        let mut rep = self.step_adaptive(dt, 0);
        if self.opts.dt != dt {
            self.opts.dt = dt;
            self.factor = None;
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
            self.factor = None;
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
            sim.factor = None;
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
        let mut report = StepReport::default();
        let newton = self.opts.newton;
        let mut scale = None;
        let mut ev = self.forces.evaluate(y.rows(0, r).as_slice(), false);
        let mut prev_norm = f64::INFINITY;
        let mut refresh = !newton.reuse_tangent || self.factor.is_none();
        let mut stalled = false;
        for it in 0..=newton.max_iterations {
            let (phi_rest, mut grad, hess, contacts) = self.objective(&y, &sf, true);
            report.contacts = contacts;
            {
                let mut head = grad.rows_mut(0, r);
                head += &ev.force;
            }
            let gnorm = grad.norm();
            if !gnorm.is_finite() {
                break;
            }
            let s = *scale.get_or_insert_with(|| gnorm.max(self.force_scale()));
            report.relative_residual = gnorm / s;
            if gnorm > REUSE_CONTRACTION * prev_norm {
                refresh = true;
            }
            prev_norm = gnorm;
            if gnorm <= newton.tolerance * s {
                report.converged = true;
                break;
            }
            if it == newton.max_iterations {
                break;
            }
            if refresh || self.factor.is_none() {
                let mut a = hess;
                let t = self.forces.tangent(y.rows(0, r).as_slice());
                let mut block = a.view_mut((0, 0), (r, r));
                block += t;
                let inertia = 1.0 / (sf.beta * self.opts.dt * self.opts.dt);
                let (factor, regularized) = positive_factor(a, inertia);
                report.regularized |= regularized;
                report.tangent_evaluations += 1;
                self.factor = Some(factor);
                refresh = !newton.reuse_tangent;
            }
            let dir = -self.factor.as_ref().expect("factor").solve(&grad);
            let phi0 = phi_rest + ev.energy;
            report.newton_iterations += 1;
            match self.line_search(&y, &dir, phi0, grad.dot(&dir), &sf) {
                Some((trial, trial_ev, backtracked)) => {
                    refresh |= backtracked;
                    y = trial;
                    ev = trial_ev;
                    stalled = false;
                }
                // No decrease along a stale direction: retry once with a fresh tangent;
                // at a fresh tangent the iterate is as good as it gets (round-off floor).
                None if !stalled => {
                    stalled = true;
                    refresh = true;
                }
                None => break,
            }
        }
        if !newton.reuse_tangent {
            self.factor = None;
        }
        self.elastic_energy = ev.energy;
        self.finish_step(&y, &sf);
        report
    }

    /// A force scale for the convergence test when the initial residual is tiny: the inertial
    /// force of a 10⁻⁶ change of a coordinate within one step.
    fn force_scale(&self) -> f64 {
        let dt = self.opts.dt;
        1e-6 * (1.0 / (dt * dt)).max(1.0)
    }

    /// Backtracking line search on Φ from y along dir. Returns the accepted point, the elastic
    /// evaluation there (energy and force) and whether the full step was rejected; `None` when
    /// no step length decreases Φ.
    fn line_search(
        &self,
        y: &DVector<f64>,
        dir: &DVector<f64>,
        phi0: f64,
        slope: f64,
        sf: &StepFrame,
    ) -> Option<(DVector<f64>, Evaluation, bool)> {
        let r = self.r;
        if slope.is_nan() || slope >= 0.0 {
            return None;
        }
        let mut alpha = 1.0;
        for halvings in 0..MAX_HALVINGS {
            let trial = y + dir * alpha;
            let ev = self.forces.evaluate(trial.rows(0, r).as_slice(), false);
            let phi = self.objective(&trial, sf, false).0 + ev.energy;
            let noise = LINE_SEARCH_NOISE * phi0.abs();
            if phi.is_finite() && phi <= phi0 + ARMIJO * alpha * slope + noise {
                return Some((trial, ev, halvings > 0));
            }
            alpha *= 0.5;
        }
        None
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

    /// Number of steps taken.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The reduced internal forces in use.
    pub fn forces(&self) -> &ReducedForces<'m> {
        &self.forces
    }
}

/// Cholesky factor of a symmetric matrix made positive definite where needed: when the
/// factorisation of A fails, A is replaced by `V max(Λ, floor) Vᵀ` from its
/// eigen-decomposition, `floor = max(EIGEN_FLOOR·λ_max, min_floor)`. In a time step
/// `min_floor` is the inertia `1/(βdt²)`, so a direction of negative curvature moves no farther
/// than a free mass would. Returns the factor and whether the fallback was used.
pub fn positive_factor(a: DMatrix<f64>, min_floor: f64) -> (Cholesky<f64, Dyn>, bool) {
    if let Some(ch) = a.clone().cholesky() {
        return (ch, false);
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
    (ch, true)
}

/// Solves `A x = −g` with [`positive_factor`]. Returns x and whether the fallback was used.
pub fn solve_positive(a: DMatrix<f64>, g: &DVector<f64>) -> (DVector<f64>, bool) {
    let (ch, regularized) = positive_factor(a, 0.0);
    (-ch.solve(g), regularized)
}

/// Statics: the reduced equilibrium `f_int(z) = Σ_k ρ_k V_k U_kᵀ g` of a pinned body under
/// gravity `g` (m/s²), by [`static_solve`] in one load step. Returns z.
pub fn static_gravity_sag(
    forces: &ReducedForces,
    model: &ReducedModel,
    gravity: [f64; 3],
    tolerance: f64,
) -> Result<Vec<f64>, String> {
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

impl Simulator<'_> {
    /// The simulation options.
    pub fn options(&self) -> &SimulationOptions {
        &self.opts
    }
}

/// Statics under a general load: the reduced equilibrium `f_int(z) = f`, where `load` is the
/// generalised force on the elastic coordinates (`[r]`, N·m per unit coordinate; for point
/// forces `F_k` (N) at IPs, `f_m = Σ_k U_{k,m} · F_k` with the mode displacements U). Newton with
/// backtracking (Armijo) line search on `Π(z) = U(z) − fᵀz`, the tangent made positive definite
/// by [`solve_positive`]; the load is applied in `load_steps` equal increments, each solved
/// from the previous solution. Converged when `‖∇Π‖ ≤ tolerance · ‖f‖` at every increment.
pub fn static_solve(
    forces: &ReducedForces,
    load: &[f64],
    load_steps: usize,
    tolerance: f64,
) -> Result<Vec<f64>, String> {
    let r = forces.coordinates();
    if load.len() != r || load_steps == 0 || !load.iter().all(|v| v.is_finite()) {
        return Err(format!(
            "static solve: {} load values for {r} coordinates, {load_steps} load steps",
            load.len()
        ));
    }
    let full = DVector::from_column_slice(load);
    let fnorm = full.norm();
    let mut z = DVector::<f64>::zeros(r);
    if fnorm == 0.0 {
        return Ok(z.as_slice().to_vec());
    }
    for step in 1..=load_steps {
        let f = &full * (step as f64 / load_steps as f64);
        let mut converged = false;
        for _ in 0..STATIC_MAX_ITERATIONS {
            let ev = forces.evaluate(z.as_slice(), true);
            let grad = &ev.force - &f;
            if grad.norm() <= tolerance * fnorm {
                converged = true;
                break;
            }
            let (dir, _) = solve_positive(ev.tangent.expect("tangent"), &grad);
            let phi0 = ev.energy - f.dot(&z);
            let slope = grad.dot(&dir);
            let mut alpha = 1.0;
            loop {
                let trial = &z + &dir * alpha;
                let phi = forces.energy(trial.as_slice()) - f.dot(&trial);
                if phi <= phi0 + ARMIJO * alpha * slope + 1e-12 * phi0.abs() || alpha < 1e-10 {
                    z = trial;
                    break;
                }
                alpha *= 0.5;
            }
        }
        if !converged {
            return Err(format!(
                "static solve did not converge in {STATIC_MAX_ITERATIONS} Newton iterations at \
                 load step {step} of {load_steps}"
            ));
        }
    }
    Ok(z.as_slice().to_vec())
}

/// Newton iterations allowed per load increment of [`static_solve`].
const STATIC_MAX_ITERATIONS: usize = 100;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing;

    fn model() -> ReducedModel {
        let mut m = testing::synthetic(60, 10, 3);
        for v in m.modes.gradient.iter_mut() {
            *v *= 0.1;
        }
        for v in m.modes.displacement.iter_mut() {
            *v *= 0.01;
        }
        m
    }

    #[test]
    fn free_fall_is_exact_with_newmark() {
        let m = model();
        let opts = SimulationOptions {
            dt: 0.01,
            gravity: [0.0, -9.81, 0.0],
            ..Default::default()
        };
        let mut sim = Simulator::new(&m, opts).unwrap();
        assert!(sim.is_free());
        let y0 = sim.state().frame.translation[1];
        for _ in 0..100 {
            assert!(sim.step().converged);
        }
        let t = sim.time();
        let y = sim.state().frame.translation[1];
        let want = y0 - 0.5 * 9.81 * t * t / m.scale;
        assert!(
            (y - want).abs() < 1e-9 * want.abs().max(1.0),
            "{y} vs {want}"
        );
    }

    #[test]
    fn torque_free_rotation_conserves_angular_momentum() {
        let m = model();
        for integrator in [Integrator::Newmark, Integrator::BackwardEuler] {
            let opts = SimulationOptions {
                dt: 0.01,
                integrator,
                ..Default::default()
            };
            let mut sim = Simulator::new(&m, opts).unwrap();
            sim.set_rigid(None, [0.0; 3], [1.0, 3.0, -0.5]);
            let l0 = sim.rigid.momentum;
            for _ in 0..200 {
                sim.step();
            }
            assert!((sim.rigid.momentum - l0).norm() < 1e-10 * l0.norm());
            let q = sim.state().frame.unit_quaternion();
            assert!(q.angle() > 0.1, "the body turned");
        }
    }

    #[test]
    fn violent_pokes_and_ground_impact_stay_finite() {
        let m = model();
        let opts = SimulationOptions {
            dt: 1.0 / 30.0,
            gravity: [0.0, -9.81, 0.0],
            ground: Some(0.2),
            pokes: vec![Poke {
                point: [0.5, 0.5, 0.5],
                force: [1e5, -3e5, 2e4],
                t0: 0.0,
                t1: 0.2,
            }],
            ..Default::default()
        };
        let mut sim = Simulator::new(&m, opts).unwrap();
        sim.set_rigid(Some([0.5, 2.0, 0.5]), [0.0, -5.0, 0.0], [0.0; 3]);
        let mut touched = false;
        for _ in 0..60 {
            let rep = sim.step();
            touched |= rep.contacts > 0;
            let s = sim.state();
            assert!(
                s.z.iter()
                    .chain(&s.frame.translation)
                    .chain(&s.frame.rotation)
                    .all(|v| v.is_finite())
            );
        }
        assert!(touched, "the body reached the ground");
        assert!(
            sim.state().frame.translation[1] > 0.2 - 0.5,
            "did not fall through the ground"
        );
    }

    #[test]
    fn bad_options_are_rejected() {
        let m = model();
        let bad_dt = SimulationOptions {
            dt: 0.0,
            ..Default::default()
        };
        assert!(Simulator::new(&m, bad_dt).is_err());
        let bad_poke = SimulationOptions {
            pokes: vec![Poke {
                point: [0.0; 3],
                force: [1.0, 0.0, 0.0],
                t0: 1.0,
                t1: 0.5,
            }],
            ..Default::default()
        };
        assert!(Simulator::new(&m, bad_poke).is_err());
        let many = SimulationOptions {
            modes: Some(99),
            ..Default::default()
        };
        assert!(Simulator::new(&m, many).is_err());
    }
}
