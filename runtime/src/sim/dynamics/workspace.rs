//! The simulator's step buffers: everything a step writes, sized when the simulator is set up
//! (and the load lists when loads are added), so that a step allocates nothing.

use nalgebra::{DMatrix, DVector, Vector3};

use super::rigid::Rigid;
use super::step::StepFrame;
use super::{MAX_SUBSTEP_DEPTH, Simulator};
use crate::sim::forces::{ForceWorkspace, ReducedForces};
use crate::sim::newton::NewtonWorkspace;

/// The buffers of [`Simulator::step`] for n = dims unknowns and r elastic coordinates.
#[derive(Clone, Debug, Default)]
pub(super) struct Workspace {
    pub(super) frame: StepFrame,
    /// The step unknowns (n).
    pub(super) y: DVector<f64>,
    pub(super) newton: NewtonWorkspace,
    pub(super) eval: EvalBuffers,
    /// The state at the start of each sub-step level, for its rollback.
    pub(super) saved: Vec<Saved>,
    /// Every poke IP's world position (m) at the start of a step, pokes in order.
    pub(super) poke_start: Vec<Vector3<f64>>,
}

/// What the step's objective evaluates into.
#[derive(Clone, Debug, Default)]
pub(super) struct EvalBuffers {
    pub(super) forces: ForceWorkspace,
    /// The elastic evaluation at the last value's point, and at the last gradient's point.
    pub(super) trial: Elastic,
    pub(super) current: Elastic,
    /// The Newton matrix (n × n) and the elastic tangent (r × r).
    pub(super) hess: DMatrix<f64>,
    pub(super) tangent: DMatrix<f64>,
    pub(super) scratch: Scratch,
}

/// An elastic evaluation (energy J, force `[r]`) and the unknowns (n) it was made at.
#[derive(Clone, Debug, Default)]
pub(super) struct Elastic {
    pub(super) at: DVector<f64>,
    pub(super) energy: f64,
    pub(super) force: DVector<f64>,
    pub(super) valid: bool,
}

/// Temporaries of one evaluation of Φ.
#[derive(Clone, Debug, Default)]
pub(super) struct Scratch {
    /// `z − z̃` and `C (z − z̃)` (r).
    pub(super) dz: DVector<f64>,
    pub(super) c_dz: DVector<f64>,
    /// One row of an IP's Jacobian (n).
    pub(super) jy: DVector<f64>,
    /// A grab point's Jacobian (3 × n).
    pub(super) grab_jac: DMatrix<f64>,
    /// A contact proxy's Jacobian and its tangential projection (3 × n each).
    pub(super) contact_jac: DMatrix<f64>,
    pub(super) slip_jac: DMatrix<f64>,
}

/// The dynamic state a sub-step restores.
#[derive(Clone, Debug)]
pub(super) struct Saved {
    z: DVector<f64>,
    v: DVector<f64>,
    a: DVector<f64>,
    rigid: Rigid,
    time: f64,
    elastic_energy: f64,
}

impl Saved {
    pub(super) fn save(&mut self, sim: &Simulator) {
        self.z.copy_from(&sim.z);
        self.v.copy_from(&sim.v);
        self.a.copy_from(&sim.a);
        self.rigid = sim.rigid.clone();
        self.time = sim.time;
        self.elastic_energy = sim.elastic_energy;
    }

    /// Puts the saved state back and drops the held factorisation.
    pub(super) fn restore(&self, sim: &mut Simulator) {
        sim.z.copy_from(&self.z);
        sim.v.copy_from(&self.v);
        sim.a.copy_from(&self.a);
        sim.rigid = self.rigid.clone();
        sim.time = self.time;
        sim.elastic_energy = self.elastic_energy;
        sim.factor.clear();
    }
}

impl Elastic {
    fn new(n: usize, r: usize) -> Self {
        Elastic {
            at: DVector::zeros(n),
            energy: 0.0,
            force: DVector::zeros(r),
            valid: false,
        }
    }
}

impl Workspace {
    /// Buffers for `n` unknowns, the forces' r coordinates, `candidates` contact candidates
    /// and up to `max_iterations` Newton iterations.
    pub(super) fn new(
        n: usize,
        forces: &ReducedForces,
        candidates: usize,
        max_iterations: usize,
        rigid: &Rigid,
    ) -> Self {
        let r = forces.coordinates();
        let frame = StepFrame {
            z_pred: DVector::zeros(r),
            v_pred: DVector::zeros(r),
            linear_load: DVector::zeros(r),
            contact_candidates: Vec::with_capacity(candidates),
            ..StepFrame::default()
        };
        let saved = Saved {
            z: DVector::zeros(r),
            v: DVector::zeros(r),
            a: DVector::zeros(r),
            rigid: rigid.clone(),
            time: 0.0,
            elastic_energy: 0.0,
        };
        Workspace {
            frame,
            y: DVector::zeros(n),
            newton: NewtonWorkspace::new(n, max_iterations),
            eval: EvalBuffers {
                forces: forces.workspace(),
                trial: Elastic::new(n, r),
                current: Elastic::new(n, r),
                hess: DMatrix::zeros(n, n),
                tangent: DMatrix::zeros(r, r),
                scratch: Scratch {
                    dz: DVector::zeros(r),
                    c_dz: DVector::zeros(r),
                    jy: DVector::zeros(n),
                    grab_jac: DMatrix::zeros(3, n),
                    contact_jac: DMatrix::zeros(3, n),
                    slip_jac: DMatrix::zeros(3, n),
                },
            },
            saved: vec![saved; MAX_SUBSTEP_DEPTH + 1],
            poke_start: Vec::new(),
        }
    }

    /// Makes room in the load lists for `pokes` pokes on `poke_ips` IPs in all and `grabs`
    /// grabs (allocates only when a list grows past its room).
    pub(super) fn reserve_loads(&mut self, pokes: usize, poke_ips: usize, grabs: usize) {
        room(&mut self.frame.pokes, pokes);
        room(&mut self.poke_start, poke_ips);
        room(&mut self.frame.grab_start, grabs);
    }
}

/// Makes the capacity of `v` at least `n`.
fn room<T>(v: &mut Vec<T>, n: usize) {
    v.reserve(n.saturating_sub(v.len()));
}
