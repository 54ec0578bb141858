//! External loads of a step: pokes resolved to IPs and the penalty contact with the ground plane
//! (its energy and the IPs that may reach it).

use nalgebra::{Matrix3, Vector3};

use super::rigid::Pose;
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

    /// Writes the world position (m) of every poke's IPs, pokes in order, into `out`.
    pub(super) fn poke_positions(&self, out: &mut Vec<Vector3<f64>>) {
        let pose = self.pose_now();
        let z = self.z.as_slice();
        out.clear();
        for p in &self.pokes {
            out.extend(p.ips.iter().map(|&(k, _)| self.ip_world(k, z, &pose)));
        }
    }

    /// Work (J) of the pokes active at the current time since the positions `before` (of
    /// [`Simulator::poke_positions`]).
    pub(super) fn poke_work(&self, before: &[Vector3<f64>]) -> f64 {
        let pose = self.pose_now();
        let z = self.z.as_slice();
        let t = self.time;
        let mut start = before.iter();
        let mut work = 0.0;
        for p in &self.pokes {
            let active = p.t0 <= t && t < p.t1;
            for (&(k, w), x0) in p.ips.iter().zip(&mut start) {
                if active {
                    work += (p.force * w).dot(&(self.ip_world(k, z, &pose) - x0));
                }
            }
        }
        work
    }

    /// The ground penalty energy (J) of the IPs `candidates` at the current state (`pose`).
    pub(super) fn ground_energy_now(&self, pose: &Pose, candidates: &[usize]) -> f64 {
        let z = self.z.as_slice();
        let Some(ground) = self.may_touch_ground(z, pose.c.y) else {
            return 0.0;
        };
        candidates
            .iter()
            .map(|&k| {
                let depth = ground - self.ip_world(k, z, pose).y;
                if depth > 0.0 {
                    0.5 * self.ground_stiffness[k] * depth * depth
                } else {
                    0.0
                }
            })
            .sum()
    }

    /// Writes into `out` the IPs that can touch the ground within a step of `dt`: those whose
    /// current height above it is below a margin of [`CONTACT_MARGIN`] of the body's radius
    /// plus twice the distance the frame, the rotation, the elastic motion and gravity can carry
    /// a point in one step. The others are skipped for the step (a point that moves farther is
    /// caught at the next step).
    pub(super) fn contact_candidates(&self, dt: f64, out: &mut Vec<usize>) {
        out.clear();
        let Some(ground) = self.opts.ground else {
            return;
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
        let pose = self.pose_now();
        let z = self.z.as_slice();
        out.extend(
            (0..self.model.ips.len()).filter(|&k| self.ip_world(k, z, &pose).y - ground < margin),
        );
    }

    /// The ground height (m) when any IP can touch the ground with the elastic coordinates `z`
    /// and the centre of mass at height `cy` (m): a bounding-sphere test.
    pub(super) fn may_touch_ground(&self, z: &[f64], cy: f64) -> Option<f64> {
        let ground = self.opts.ground? * self.model.scale;
        let reach: f64 = (0..self.r).map(|m| z[m].abs() * self.mode_reach[m]).sum();
        (cy - self.rest_radius - reach <= ground).then_some(ground)
    }
}
