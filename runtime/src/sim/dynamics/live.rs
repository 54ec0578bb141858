//! Loads a host changes while the simulation runs: persistent forces, grabs (the mouse drag),
//! gravity, the ground, damping, and a reset. Each takes effect at the next step.

use nalgebra::{DMatrix, DVector, Vector3};

use super::Simulator;
use super::loads::ResolvedPoke;
use super::rigid::{Pose, Rigid};
use super::step::StepFrame;
use super::workspace::Scratch;
use crate::error::{Error, Result};
use crate::sim::collider::Collider;

/// Handle of a grab, returned by [`Simulator::grab`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GrabId(pub u64);

/// A grab: a spring from a material point to a moving target.
#[derive(Clone, Debug)]
pub(super) struct Grab {
    id: GrabId,
    /// The material point: IPs and weights summing to 1 (see [`Simulator::material_point`]).
    pub(super) ips: Vec<(usize, f64)>,
    /// Target, m, world.
    target: Vector3<f64>,
}

fn finite(p: &[f64; 3]) -> Result<()> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::InvalidPoint(*p))
    }
}

impl Simulator {
    /// Applies `force` (N, world axes) at the material point nearest the rest point
    /// `rest_point` (scene units) from the next step on, until [`Simulator::clear_forces`].
    pub fn apply_force_at(&mut self, rest_point: [f64; 3], force: [f64; 3]) -> Result<()> {
        finite(&rest_point)?;
        finite(&force)?;
        self.pokes.push(ResolvedPoke {
            ips: self.material_point(rest_point),
            force: Vector3::from(force),
            t0: f64::NEG_INFINITY,
            t1: f64::INFINITY,
            live: true,
        });
        self.reserve_loads();
        Ok(())
    }

    /// Removes every force of [`Simulator::apply_force_at`] (the options' timed pokes stay).
    pub fn clear_forces(&mut self) {
        self.pokes.retain(|p| !p.live);
    }

    /// Grabs the material point nearest the rest point `rest_point` (scene units): a spring
    /// of stiffness [`SimulationOptions::grab_stiffness`](super::SimulationOptions) with a
    /// dashpot (module documentation) pulls it toward a target, initially where the point is
    /// now, so grabbing alone exerts no force. Move the target with [`Simulator::move_grab`].
    pub fn grab(&mut self, rest_point: [f64; 3]) -> Result<GrabId> {
        finite(&rest_point)?;
        let ips = self.material_point(rest_point);
        let target = self.centroid_now(&ips);
        let id = GrabId(self.next_grab);
        self.next_grab += 1;
        self.grabs.push(Grab { id, ips, target });
        self.reserve_loads();
        self.factor.clear();
        Ok(id)
    }

    /// Moves a grab's target to `world_target` (scene units, world axes).
    pub fn move_grab(&mut self, id: GrabId, world_target: [f64; 3]) -> Result<()> {
        finite(&world_target)?;
        let scale = self.model.scale;
        let grab = self.grab_mut(id)?;
        grab.target = Vector3::from(world_target) * scale;
        Ok(())
    }

    /// Lets go of a grab.
    pub fn release(&mut self, id: GrabId) -> Result<()> {
        let before = self.grabs.len();
        self.grabs.retain(|g| g.id != id);
        if self.grabs.len() == before {
            return Err(Error::UnknownGrab(id.0));
        }
        self.factor.clear();
        Ok(())
    }

    /// The grabbed material point's current world position and the grab's target, scene units.
    pub fn grab_point(&self, id: GrabId) -> Result<([f64; 3], [f64; 3])> {
        let g = self
            .grabs
            .iter()
            .find(|g| g.id == id)
            .ok_or(Error::UnknownGrab(id.0))?;
        let s = self.model.scale;
        Ok((
            (self.centroid_now(&g.ips) / s).into(),
            (g.target / s).into(),
        ))
    }

    /// Sets gravity, m/s², world axes.
    pub fn set_gravity(&mut self, gravity: [f64; 3]) -> Result<()> {
        finite(&gravity)?;
        self.opts.gravity = gravity;
        Ok(())
    }

    /// Sets or removes the ground plane `y = height` (scene units).
    pub fn set_ground(&mut self, height: Option<f64>) -> Result<()> {
        if height.is_some_and(|h| !h.is_finite()) {
            return Err(Error::InvalidOption(format!(
                "ground height {height:?} is not finite"
            )));
        }
        self.opts.ground = height;
        self.reserve_contacts();
        self.factor.clear();
        Ok(())
    }

    /// Replaces the static colliders (world frame, metres; the options' ground stays a plane
    /// of its own). Each is checked by [`Collider::validate`]; on error nothing changes.
    pub fn set_colliders(&mut self, colliders: &[Collider]) -> Result<()> {
        for c in colliders {
            c.validate()?;
        }
        self.colliders.clear();
        self.colliders.extend_from_slice(colliders);
        self.reserve_contacts();
        self.factor.clear();
        Ok(())
    }

    /// The static colliders of [`Simulator::set_colliders`].
    pub fn colliders(&self) -> &[Collider] {
        &self.colliders
    }

    /// Sets the regularised Coulomb friction coefficient μ ≥ 0 of every contact (docs of
    /// `contact.rs`: lagged normal force, smoothed below a slip of
    /// [`FRICTION_SLIP`](super::FRICTION_SLIP) `· dt`).
    pub fn set_friction(&mut self, coefficient: f64) -> Result<()> {
        if !(coefficient.is_finite() && coefficient >= 0.0) {
            return Err(Error::InvalidOption(format!(
                "friction coefficient {coefficient} must be finite and non-negative"
            )));
        }
        self.friction = coefficient;
        self.factor.clear();
        Ok(())
    }

    /// Sets the damping ratio ζ ≥ 0 of the normal dashpots of static contact (docs of
    /// `contact.rs`; 0 makes contact with the colliders elastic, 1 critically damps a body
    /// bouncing on its contact stiffness; default
    /// [`DEFAULT_CONTACT_DAMPING`](super::DEFAULT_CONTACT_DAMPING)).
    pub fn set_contact_damping(&mut self, ratio: f64) -> Result<()> {
        if !(ratio.is_finite() && ratio >= 0.0) {
            return Err(Error::InvalidOption(format!(
                "contact damping ratio {ratio} must be finite and non-negative"
            )));
        }
        self.contact_damping = ratio;
        self.factor.clear();
        Ok(())
    }

    /// The damping ratio of the normal dashpots of static contact.
    pub fn contact_damping(&self) -> f64 {
        self.contact_damping
    }

    /// The friction coefficient.
    pub fn friction(&self) -> f64 {
        self.friction
    }

    /// Makes room in the step's candidate list for every proxy against every static shape
    /// and the pair contacts.
    pub(super) fn reserve_contacts(&mut self) {
        let shapes = self.colliders.len() + usize::from(self.opts.ground.is_some());
        let room = self.proxies.len() * shapes.max(2);
        let c = &mut self.work.frame.contact_candidates;
        c.reserve(room.saturating_sub(c.len()));
    }

    /// Sets the Rayleigh damping `C = α M + β K₀` (α in 1/s, β in s; both ≥ 0).
    pub fn set_damping(&mut self, alpha: f64, beta: f64) -> Result<()> {
        if !(alpha.is_finite() && beta.is_finite() && alpha >= 0.0 && beta >= 0.0) {
            return Err(Error::InvalidOption(format!(
                "damping ({alpha}, {beta}) must be finite and non-negative"
            )));
        }
        self.opts.rayleigh = (alpha, beta);
        self.damping = DMatrix::identity(self.r, self.r) * alpha + &self.k0 * beta;
        self.factor.clear();
        Ok(())
    }

    /// Back to the rest state at t = 0: no deformation or motion, no live forces, no grabs
    /// (gravity, ground and damping keep their current settings).
    pub fn reset(&mut self) {
        self.z.fill(0.0);
        self.v.fill(0.0);
        self.rigid =
            Rigid::at_rest(Vector3::from(self.model.rigid.center_of_mass) * self.model.scale);
        self.time = 0.0;
        self.steps = 0;
        self.elastic_energy = 0.0;
        self.clear_forces();
        self.grabs.clear();
        self.restart();
    }

    fn grab_mut(&mut self, id: GrabId) -> Result<&mut Grab> {
        self.grabs
            .iter_mut()
            .find(|g| g.id == id)
            .ok_or(Error::UnknownGrab(id.0))
    }

    /// World position (m) of a weighted set of IPs at the current state.
    fn centroid_now(&self, ips: &[(usize, f64)]) -> Vector3<f64> {
        self.centroid(ips, self.z.as_slice(), &self.pose_now())
    }

    /// World position (m) of a weighted set of IPs for the elastic coordinates `z` at `pose`.
    pub(super) fn centroid(&self, ips: &[(usize, f64)], z: &[f64], pose: &Pose) -> Vector3<f64> {
        ips.iter()
            .map(|&(k, w)| self.ip_world(k, z, pose) * w)
            .sum()
    }

    /// The grab springs' energy at the current state, J.
    pub(super) fn grab_energy(&self) -> f64 {
        let pose = self.pose_now();
        self.grabs
            .iter()
            .map(|g| {
                let x = self.centroid(&g.ips, self.z.as_slice(), &pose);
                0.5 * self.grab_stiffness * (x - g.target).norm_squared()
            })
            .sum()
    }

    /// The grabs' part of Φ at the step unknowns `y` (at `pose`),
    /// `½ k |x̄ − T|² + ½ (c/dt) |x̄ − x̄_n|²`; adds its gradient to `grad` and its
    /// Gauss–Newton matrix to `hess` when given.
    pub(super) fn grab_terms(
        &self,
        y: &DVector<f64>,
        sf: &StepFrame,
        pose: &Pose,
        s: &mut Scratch,
        mut grad: Option<&mut DVector<f64>>,
        mut hess: Option<&mut DMatrix<f64>>,
    ) -> f64 {
        let (k, cdt) = (self.grab_stiffness, self.grab_damping / self.opts.dt);
        let z = &y.as_slice()[..self.r];
        let mut phi = 0.0;
        for (g, start) in self.grabs.iter().zip(&sf.grab_start) {
            let x = self.centroid(&g.ips, z, pose);
            let (stretch, moved) = (x - g.target, x - start);
            phi += 0.5 * k * stretch.norm_squared() + 0.5 * cdt * moved.norm_squared();
            if grad.is_none() && hess.is_none() {
                continue;
            }
            let jac = &mut s.grab_jac;
            jac.fill(0.0);
            for &(ip, w) in &g.ips {
                self.add_ip_jacobian(ip, z, pose, w, jac);
            }
            if let Some(gr) = grad.as_deref_mut() {
                let f = stretch * k + moved * cdt;
                gr.gemv_tr(1.0, jac, &f, 1.0);
            }
            if let Some(h) = hess.as_deref_mut() {
                h.gemm_tr(k + cdt, jac, jac, 1.0);
            }
        }
        phi
    }
}
