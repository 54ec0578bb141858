//! External loads of a step: pokes resolved to IPs and the penalty contact with the ground plane
//! (its energy and the IPs that may reach it).

use nalgebra::{DVector, Matrix3, Vector3};

use super::step::StepFrame;
use super::{CONTACT_MARGIN, POKE_IPS, Simulator};
use crate::error::{Error, Result};

/// A poke resolved to IPs.
#[derive(Clone, Debug)]
pub(super) struct ResolvedPoke {
    pub(super) ips: Vec<(usize, f64)>,
    pub(super) force: Vector3<f64>,
    pub(super) t0: f64,
    pub(super) t1: f64,
    /// A live force of [`Simulator::apply_force_at`] (always active, removed by
    /// [`Simulator::clear_forces`]) rather than a poke of the options.
    pub(super) live: bool,
}

impl Simulator {
    pub(super) fn resolve_pokes(&self) -> Result<Vec<ResolvedPoke>> {
        self.opts
            .pokes
            .iter()
            .map(|p| {
                if p.t1 <= p.t0
                    || p.t0.is_nan()
                    || p.t1.is_nan()
                    || p.force.iter().chain(&p.point).any(|v| !v.is_finite())
                {
                    return Err(Error::InvalidOption(format!(
                        "poke at {:?}: needs finite values and T1 > T0",
                        p.point
                    )));
                }
                Ok(ResolvedPoke {
                    ips: self.material_point(p.point),
                    force: Vector3::from(p.force),
                    t0: p.t0,
                    t1: p.t1,
                    live: false,
                })
            })
            .collect()
    }

    /// The [`POKE_IPS`] IPs nearest to the rest point `point` (scene units) with weights
    /// proportional to their volumes, summing to 1: the material point a load acts on.
    /// O(n) in the IPs (a selection, not a sort).
    pub(super) fn material_point(&self, point: [f64; 3]) -> Vec<(usize, f64)> {
        let ips = &self.model.ips;
        let target = Vector3::from(point);
        let mut order: Vec<(f64, usize)> = ips
            .position
            .iter()
            .enumerate()
            .map(|(k, x)| ((Vector3::from(*x) - target).norm_squared(), k))
            .collect();
        let take = POKE_IPS.min(order.len());
        if take < order.len() {
            order.select_nth_unstable_by(take, |a, b| a.0.total_cmp(&b.0));
        }
        order.truncate(take);
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let total: f64 = order.iter().map(|&(_, k)| ips.volume[k]).sum();
        order
            .iter()
            .map(|&(_, k)| (k, ips.volume[k] / total))
            .collect()
    }

    /// World positions (m) of the IPs of every poke.
    pub(super) fn poke_positions(&self) -> Vec<Vec<Vector3<f64>>> {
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
    pub(super) fn poke_work(&self, before: &[Vec<Vector3<f64>>]) -> f64 {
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

    pub(super) fn ground_energy(&self, y: &DVector<f64>, sf: &StepFrame) -> f64 {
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

    /// The IPs that can touch the ground within a step of `dt`: those whose current height
    /// above it is below a margin of [`CONTACT_MARGIN`] of the body's radius plus twice the
    /// distance the frame, the rotation, the elastic motion and gravity can carry a point in
    /// one step. The others are skipped for the step (a point that moves farther is caught at
    /// the next step).
    pub(super) fn contact_candidates(&self, dt: f64) -> Vec<usize> {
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

    /// Whether any IP can touch the ground at the unknowns y (a bounding-sphere test).
    pub(super) fn may_touch_ground(&self, y: &DVector<f64>) -> Option<f64> {
        let ground = self.opts.ground? * self.model.scale;
        let reach: f64 = (0..self.r).map(|m| y[m].abs() * self.mode_reach[m]).sum();
        let cy = if self.free {
            y[self.r + 1]
        } else {
            self.rigid.c.y
        };
        (cy - self.rest_radius - reach <= ground).then_some(ground)
    }
}
