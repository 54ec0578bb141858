//! External loads of a step: pokes resolved to IPs (contact is in `contact.rs`).

use nalgebra::Vector3;

use super::{POKE_IPS, Simulator};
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
}
