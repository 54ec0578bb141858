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
//! elastic modes). Φ is minimised by the Newton method with a backtracking (Armijo) line search
//! of [`crate::sim::newton`].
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
//! positive definite by [`positive_factor`] (eigenvalues clamped to at least [`EIGEN_FLOOR`]
//! times the largest, and to the inertia `1/(βdt²)`). By default
//! ([`NewtonOptions::reuse_tangent`]) the factorised matrix is kept across iterations and steps
//! and rebuilt at the current iterate only when an iteration reduced the residual by less than
//! [`REUSE_CONTRACTION`] or the line search had to backtrack (a modified Newton method: same
//! converged answer, far fewer tangents). Without reuse every iteration is a full Newton
//! iteration.
//!
//! [`positive_factor`]: crate::sim::newton::positive_factor
//! [`EIGEN_FLOOR`]: crate::sim::newton::EIGEN_FLOOR
//! [`REUSE_CONTRACTION`]: crate::sim::newton::REUSE_CONTRACTION
//!
//! # Live loads
//! Between steps a host may change the loads ([`Simulator::apply_force_at`],
//! [`Simulator::grab`] / [`Simulator::move_grab`] / [`Simulator::release`],
//! [`Simulator::set_gravity`], [`Simulator::set_ground`], [`Simulator::set_damping`]); each
//! takes effect at the next step. A grab is a stiff, damped spring from a material point (the
//! volume-weighted centroid `x̄` of the [`POKE_IPS`] IPs nearest to the grabbed rest point) to
//! a target: it adds `½ k |x̄ − T|² + ½ (c/dt) |x̄ − x̄_n|²` to Φ (`x̄_n` at the step's start;
//! the second term is the implicit form of a dashpot `c ẋ̄`).
//!
//! # Allocation
//! After [`Simulator::new`], [`Simulator::step`] allocates nothing: every buffer a step writes
//! (the step frame, the unknowns, the Newton minimiser's vectors, the per-chunk partial sums of
//! the reduced forces and tangent, the Newton matrix and its Cholesky factor, the Jacobian of a
//! grab point, the sub-step rollback states of every level) is owned by the simulator, sized at
//! setup; the load lists grow in [`Simulator::apply_force_at`] and [`Simulator::grab`] (which
//! may allocate), not in the step. The per-frame queries [`Simulator::state_into`],
//! [`Simulator::ip_positions`], [`Simulator::deform_points`] and
//! [`crate::warp::deformer::Deformer::deform_into`] write into the caller's buffers and allocate
//! nothing either (`runtime/tests/no_alloc.rs` counts allocations with a global allocator over
//! warm steps of both integrators, both quadratures, threads `None`, 1 and 2, free flight and
//! ground contact with a live force and a moving grab).
//!
//! What may still allocate:
//! - the positive-definite fallback of the Newton matrix (an eigen-decomposition; only when the
//!   Cholesky factorisation fails, which the step reports as `regularized`);
//! - a factorisation failure's message (the minimiser then stops; not reached by the step);
//! - the hand-over to a rayon pool from outside it: with more than one thread, a step called
//!   from a thread outside the pool it runs in is handed over as one job, and rayon's job
//!   injector (crossbeam-deque) allocates one block per 63 injected jobs, so such a caller sees
//!   one small allocation per 63 steps (the test measures 6 for 400 hand-overs). Steps called
//!   from a thread of that pool ([`Simulator::in_pool`], or the caller's own pool for
//!   `threads: None`) hand nothing over. With one thread (`threads: Some(1)`, or `None` in a
//!   one-thread pool) the step runs on the calling thread without rayon.
//!
//! Sub-steps (the retry path) reuse the per-level buffers and so allocate nothing either.
//!
//! # Layout
//! The step (Φ, its minimisation, sub-steps) is in `step.rs`, its buffers in `workspace.rs`, the
//! rigid frame and the IP positions in `rigid.rs`, pokes and ground contact in `loads.rs`, the
//! live loads in `live.rs`, position queries in `query.rs`; [`statics`] solves the reduced
//! equilibrium under a load.

use std::sync::Arc;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::error::{Error, Result};
use crate::model::ReducedModel;
use crate::model::state::{RigidFrame, State};
use crate::sim::collider::Collider;
use crate::sim::forces::{Quadrature, ReducedForces};
use crate::sim::material::MaterialModel;
use crate::sim::newton::{DenseFactor, NewtonOptions};

use contact::Proxy;
use live::Grab;
use loads::ResolvedPoke;
use rigid::Rigid;
use workspace::Workspace;

pub use contact::{ContactReport, FRICTION_SLIP, MAX_PROXIES};
pub use live::GrabId;
pub use placement::ORTHONORMAL_TOLERANCE;
pub use query::{DeformedPoint, PointBinding};

pub(crate) mod contact;
pub(crate) mod group;
mod live;
mod loads;
mod placement;
mod query;
mod rigid;
pub mod statics;
mod step;
#[cfg(test)]
mod tests;
mod workspace;

/// Contact stiffness per surface IP relative to its own cell's stiffness `(2μ + λ) V^{1/3}`
/// (a contact proxy carries the sum over the surface IPs it stands for).
pub const GROUND_STIFFNESS: f64 = 1.0;
/// Fraction of the body's radius always kept as the contact candidates' height margin.
pub const CONTACT_MARGIN: f64 = 0.05;
/// Default damping ratio ζ of the normal dashpots of static contact (`contact.rs`).
pub const DEFAULT_CONTACT_DAMPING: f64 = 0.5;
/// Number of nearest IPs that share a poke's force (by volume).
pub const POKE_IPS: usize = 8;
/// Largest relative growth of the mechanical energy (kinetic + elastic + gravity + ground,
/// less the work of the pokes) that a Newmark step may show before it is retried as two half
/// steps. The trapezoidal rule conserves energy for linear problems but can gain energy on
/// stiff nonlinear ones at large steps (impacts, inversions); halving the step restores it.
pub const ENERGY_GROWTH_LIMIT: f64 = 0.01;
/// Most halvings of a time step whose Newton iteration fails (2⁴ = 16 sub-steps).
pub const MAX_SUBSTEP_DEPTH: usize = 4;
/// Default grab stiffness as a multiple of `m ω₁²` (m the body's mass, ω₁ its lowest elastic
/// angular frequency): 100 makes the spring's own frequency with the whole mass 10 ω₁, so the
/// grabbed point follows the target closely while the body deforms.
pub const GRAB_STIFFNESS: f64 = 100.0;
/// Damping ratio of a grab's dashpot relative to the spring and the body's mass,
/// `c = 2 ζ √(k m)`.
pub const GRAB_DAMPING_RATIO: f64 = 1.0;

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
    /// Newton settings of the step's minimisation (tolerance relative to
    /// `max(‖∇Φ(predictor)‖, force scale)`).
    pub newton: NewtonOptions,
    /// Worker threads of the simulator's own pool; `None` runs in the caller's rayon pool
    /// (the global one unless the caller installs another).
    pub threads: Option<usize>,
    /// Grab spring stiffness, N/m (`None`: [`GRAB_STIFFNESS`] `· m ω₁²`).
    pub grab_stiffness: Option<f64>,
}

impl SimulationOptions {
    /// Checks every setting ([`Error::InvalidOption`] naming the first bad one). Pokes are
    /// checked against the model by [`Simulator::new`].
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::InvalidOption(what));
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad(format!("time step {} is not a positive number", self.dt));
        }
        if !self.gravity.iter().all(|g| g.is_finite()) {
            return bad(format!("gravity {:?} is not finite", self.gravity));
        }
        if self.ground.is_some_and(|g| !g.is_finite()) {
            return bad(format!("ground height {:?} is not finite", self.ground));
        }
        let (alpha, beta) = self.rayleigh;
        if !(alpha.is_finite() && beta.is_finite() && alpha >= 0.0 && beta >= 0.0) {
            return bad(format!(
                "damping ({alpha}, {beta}) must be finite and non-negative"
            ));
        }
        if self.modes == Some(0) {
            return bad("at least one elastic mode is needed".into());
        }
        if self.threads == Some(0) {
            return bad("the thread count must be at least 1".into());
        }
        if let Some(k) = self.grab_stiffness
            && !(k.is_finite() && k > 0.0)
        {
            return bad(format!("grab stiffness {k} is not a positive number"));
        }
        let n = &self.newton;
        if !(n.tolerance.is_finite() && n.tolerance > 0.0) || n.max_iterations == 0 {
            return bad("Newton tolerance must be positive and iterations at least 1".into());
        }
        Ok(())
    }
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
            threads: None,
            grab_stiffness: None,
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

impl StepReport {
    /// The report of one attempt's Newton solve with `contacts` at its end (no sub-steps and
    /// no energy rejections yet: the caller's adaptive loop counts those).
    fn from_newton(result: &crate::sim::newton::NewtonSummary, contacts: usize) -> Self {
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
}

/// The simulator: owns the dynamic state of one model, shared through an [`Arc`] so that a
/// host can keep the model and the simulator side by side (or several simulators of one model).
pub struct Simulator {
    model: Arc<ReducedModel>,
    forces: ReducedForces,
    opts: SimulationOptions,
    /// The simulator's own worker pool when [`SimulationOptions::threads`] is set.
    pool: Option<rayon::ThreadPool>,
    free: bool,
    r: usize,
    first: usize,
    /// Reduced rest tangent K₀ (r×r), kept to rebuild the damping matrix.
    k0: DMatrix<f64>,
    /// The damping matrix C = α I + β K₀.
    damping: DMatrix<f64>,
    z: DVector<f64>,
    v: DVector<f64>,
    a: DVector<f64>,
    rigid: Rigid,
    body_inertia: Matrix3<f64>,
    /// Rest IP offsets from the centre of mass, m.
    offsets: Vec<Vector3<f64>>,
    /// The contact proxies (see `contact.rs`).
    proxies: Vec<Proxy>,
    /// Static colliders besides the options' ground, m, world.
    colliders: Vec<Collider>,
    /// Regularised Coulomb friction coefficient.
    friction: f64,
    /// Damping ratio ζ of the normal dashpots of static contact (`contact.rs`).
    contact_damping: f64,
    /// The contact at the end of the last step.
    contact: ContactReport,
    /// Radius of the rest shape about the centre of mass, m, and the largest IP displacement of
    /// each mode, m per unit coordinate (a bound for the contact broad phase).
    rest_radius: f64,
    mode_reach: Vec<f64>,
    /// `Σ_k ρ_k V_k U_k,m` per mode (kg·m per unit coordinate): the gravity load is its dot
    /// product with the body-frame gravity.
    mass_moments: Vec<Vector3<f64>>,
    /// Elastic energy at the current z (J), kept from the last evaluation.
    elastic_energy: f64,
    /// The options' pokes, then the live forces of [`Simulator::apply_force_at`].
    pokes: Vec<ResolvedPoke>,
    grabs: Vec<Grab>,
    next_grab: u64,
    /// Grab spring stiffness (N/m) and dashpot (N·s/m).
    grab_stiffness: f64,
    grab_damping: f64,
    /// The factorised Newton matrix, kept across iterations and steps when reusing tangents.
    factor: DenseFactor,
    /// The step's buffers.
    work: Workspace,
    time: f64,
    steps: usize,
}

impl Simulator {
    /// Sets up a simulation of `model` at rest. Validates the options
    /// ([`SimulationOptions::validate`]) and the pokes against the model; with
    /// [`SimulationOptions::threads`] set, builds the simulator's own thread pool.
    pub fn new(model: Arc<ReducedModel>, opts: SimulationOptions) -> Result<Self> {
        opts.validate()?;
        let pool = match opts.threads {
            Some(n) => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| Error::Other(format!("cannot start {n} threads: {e}")))?,
            ),
            None => None,
        };
        let setup = || Self::setup(model, opts);
        let mut sim = match &pool {
            Some(p) => p.install(setup)?,
            None => setup()?,
        };
        sim.pool = pool;
        Ok(sim)
    }

    fn setup(model: Arc<ReducedModel>, opts: SimulationOptions) -> Result<Self> {
        let forces =
            ReducedForces::new(&model, opts.material, opts.modes, opts.quadrature.clone())?;
        let r = forces.coordinates();
        let first = model.modes.rigid_modes;
        let free = first == 6;
        if free && model.rigid.mass <= 0.0 {
            return Err(Error::InvalidModel("free body with zero mass".into()));
        }
        let k0 = forces.tangent(&vec![0.0; r]);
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
        let proxies = contact::select_proxies(&model, &offsets);
        let (grab_stiffness, grab_damping) = grab_spring(&model, &k0, opts.grab_stiffness);
        let mut sim = Simulator {
            forces,
            pool: None,
            free,
            r,
            first,
            k0,
            damping,
            z: DVector::zeros(r),
            v: DVector::zeros(r),
            a: DVector::zeros(r),
            rigid: Rigid::at_rest(com * s),
            body_inertia: Matrix3::from_fn(|i, j| model.rigid.inertia[i][j]),
            offsets,
            proxies,
            colliders: Vec::new(),
            friction: 0.0,
            contact_damping: DEFAULT_CONTACT_DAMPING,
            contact: ContactReport::default(),
            rest_radius,
            mode_reach: Vec::new(),
            mass_moments: Vec::new(),
            elastic_energy: 0.0,
            pokes: Vec::new(),
            grabs: Vec::new(),
            next_grab: 0,
            grab_stiffness,
            grab_damping,
            factor: DenseFactor::default(),
            work: Workspace::default(),
            time: 0.0,
            steps: 0,
            opts,
            model,
        };
        sim.mode_reach = (0..r)
            .map(|m| {
                (0..sim.model.ips.len())
                    .map(|k| sim.mode_displacement(k, m).norm())
                    .fold(0.0, f64::max)
            })
            .collect();
        sim.pokes = sim.resolve_pokes()?;
        sim.work = Workspace::new(
            sim.dims(),
            &sim.forces,
            2 * sim.proxies.len(),
            sim.opts.newton.max_iterations,
            &sim.rigid,
        );
        sim.reserve_loads();
        sim.reserve_contacts();
        sim.mass_moments = (0..r)
            .map(|m| {
                let ips = &sim.model.ips;
                (0..ips.len())
                    .map(|k| sim.mode_displacement(k, m) * (ips.density[k] * ips.volume[k]))
                    .sum()
            })
            .collect();
        sim.restart();
        Ok(sim)
    }

    /// Makes room in the step's buffers for the current pokes and grabs.
    fn reserve_loads(&mut self) {
        let poke_ips = self.pokes.iter().map(|p| p.ips.len()).sum();
        self.work
            .reserve_loads(self.pokes.len(), poke_ips, self.grabs.len());
    }

    /// Sets the accelerations consistent with the current state (after setup or a reset).
    fn restart(&mut self) {
        self.a = DVector::zeros(self.r);
        self.a = self.acceleration_now();
        self.rigid.a = if self.free {
            Vector3::from(self.opts.gravity)
        } else {
            Vector3::zeros()
        };
        self.factor.clear();
    }

    /// The model being simulated.
    pub fn model(&self) -> &Arc<ReducedModel> {
        &self.model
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
        let mut state = State {
            z: Vec::with_capacity(self.r),
            frame: RigidFrame::at_rest([0.0; 3]),
        };
        self.state_into(&mut state);
        state
    }

    /// Writes the current state into `out` (allocates nothing once `out.z` has room for
    /// [`Simulator::coordinates`] values).
    pub fn state_into(&self, out: &mut State) {
        out.frame = RigidFrame {
            translation: (self.rigid.c / self.model.scale).into(),
            rotation: [1.0, 0.0, 0.0, 0.0],
        };
        out.frame.set_rotation(&self.rigid.rotation);
        out.z.clear();
        out.z.extend_from_slice(self.z.as_slice());
    }

    /// Sets the elastic coordinates and velocities (e.g. an initial excitation); both must
    /// have [`Simulator::coordinates`] finite values.
    pub fn set_elastic(&mut self, z: &[f64], v: &[f64]) -> Result<()> {
        if z.len() != self.r || v.len() != self.r {
            return Err(Error::InvalidOption(format!(
                "{} and {} elastic values given, the simulation has {} coordinates",
                z.len(),
                v.len(),
                self.r
            )));
        }
        if !z.iter().chain(v).all(|x| x.is_finite()) {
            return Err(Error::InvalidOption("elastic state is not finite".into()));
        }
        self.z = DVector::from_column_slice(z);
        self.v = DVector::from_column_slice(v);
        self.a = DVector::zeros(self.r);
        self.a = self.acceleration_now();
        self.elastic_energy = self.forces.energy(z);
        self.factor.clear();
        Ok(())
    }

    /// Sets the rigid velocity (m/s) and angular velocity (rad/s), world axes; also places
    /// the centre of mass at `position` (scene units) when given.
    /// Ignored for a pinned body; values must be finite.
    pub fn set_rigid(
        &mut self,
        position: Option<[f64; 3]>,
        velocity: [f64; 3],
        angular: [f64; 3],
    ) -> Result<()> {
        let values = position.iter().flatten().chain(&velocity).chain(&angular);
        if !values.copied().all(f64::is_finite) {
            return Err(Error::InvalidOption("rigid state is not finite".into()));
        }
        if !self.free {
            return Ok(());
        }
        if let Some(p) = position {
            self.rigid.c = Vector3::from(p) * self.model.scale;
        }
        self.rigid.v = Vector3::from(velocity);
        self.rigid.momentum = self.world_inertia() * Vector3::from(angular);
        self.factor.clear();
        Ok(())
    }

    /// Elastic acceleration from the current z, v under gravity alone: `f_g − C v − f_int`.
    fn acceleration_now(&self) -> DVector<f64> {
        let f = self.forces.evaluate(self.z.as_slice(), false).force;
        let mut load = DVector::zeros(self.r);
        self.gravity_load_into(&mut load);
        load - &self.damping * &self.v - f
    }

    /// Gravity in the current body frame, m/s².
    fn body_gravity(&self) -> Vector3<f64> {
        let rt = self
            .rigid
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .transpose();
        rt * Vector3::from(self.opts.gravity)
    }

    /// Writes the gravity load on the elastic modes in the current body frame,
    /// `Σ_k ρ V U_kᵀ Rᵀ g` (`[r]`), into `load`.
    fn gravity_load_into(&self, load: &mut DVector<f64>) {
        let g_body = self.body_gravity();
        for (m, moment) in self.mass_moments.iter().enumerate() {
            load[m] = moment.dot(&g_body);
        }
    }

    /// `f_gᵀ z`: the work of the elastic gravity load over the coordinates `z` (J).
    fn gravity_work(&self, z: &[f64]) -> f64 {
        let g_body = self.body_gravity();
        self.mass_moments
            .iter()
            .zip(z)
            .map(|(moment, zm)| moment.dot(&g_body) * zm)
            .sum()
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

    /// Linear momentum of the body, kg·m/s, world axes (the elastic modes, mass-orthogonal to
    /// the rigid ones, carry none; zero for a pinned body).
    pub fn linear_momentum(&self) -> [f64; 3] {
        if self.free {
            (self.rigid.v * self.model.rigid.mass).into()
        } else {
            [0.0; 3]
        }
    }

    /// Largest IP displacement from the rest shape in the body frame, m.
    pub fn max_elastic_displacement(&self) -> f64 {
        (0..self.model.ips.len())
            .map(|k| self.displacement(k, self.z.as_slice()).norm())
            .fold(0.0, f64::max)
    }

    fn dims(&self) -> usize {
        if self.free { self.r + 6 } else { self.r }
    }

    /// The simulation options.
    pub fn options(&self) -> &SimulationOptions {
        &self.opts
    }

    /// Number of steps taken.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The reduced internal forces in use.
    pub fn forces(&self) -> &ReducedForces {
        &self.forces
    }
}

/// The default grab spring `(k, c)`: `k` = [`GRAB_STIFFNESS`] `· m ω₁²` (or the one given),
/// `c = 2` [`GRAB_DAMPING_RATIO`] `√(k m)`. ω₁² is the smallest diagonal entry of the reduced
/// rest tangent (the modes are mass-orthonormal); m is the body's mass.
fn grab_spring(model: &ReducedModel, k0: &DMatrix<f64>, given: Option<f64>) -> (f64, f64) {
    let mass = model.rigid.mass.max(f64::MIN_POSITIVE);
    let omega2 = (0..k0.nrows())
        .map(|i| k0[(i, i)])
        .filter(|v| *v > 0.0)
        .fold(f64::INFINITY, f64::min);
    let omega2 = if omega2.is_finite() { omega2 } else { 1.0 };
    let k = given.unwrap_or(GRAB_STIFFNESS * mass * omega2);
    (k, 2.0 * GRAB_DAMPING_RATIO * (k * mass).sqrt())
}
