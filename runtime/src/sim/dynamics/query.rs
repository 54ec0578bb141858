//! Where the body is now: the IPs' world positions, and the deformed position and deformation
//! gradient of any rest point.
//!
//! A rest point X (scene units) is bound to its nearest IP k and follows that IP's second-order
//! expansion, the forward form of the warp's local map: with `d = s (X − X_k)` (m) and the
//! elastic coordinates z,
//!
//! `u(X) = Σ_m z_m (U_km + G_km d + ½ H_km : d d)`, `F(X) = R (I + Σ_m z_m (G_km + H_km · d))`,
//!
//! and the world position `x = c + R (s (X − X_cm) + u(X))` (c the centre of mass, R the
//! frame's rotation; pinned bodies have c, R at rest). Positions are returned in scene units.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::Simulator;
use crate::error::{Error, Result};
use crate::math::cell_grid::{CellGrid, CellLayout, bounding_box, distance_squared};

/// Cells of the nearest-IP grid per IP (about one IP per cell).
const IPS_PER_CELL: f64 = 1.0;

/// A rest point's current world position (scene units) and deformation gradient `F[c][j]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeformedPoint {
    pub position: [f64; 3],
    pub f: [[f64; 3]; 3],
}

/// Rest points bound to their nearest IPs once ([`Simulator::bind_points`]), to be deformed
/// every frame without allocating ([`Simulator::deform_points`]).
#[derive(Clone, Debug, Default)]
pub struct PointBinding {
    /// Nearest IP of each point.
    ip: Vec<u32>,
    /// `X − X_k`, scene units.
    offset: Vec<[f64; 3]>,
}

impl PointBinding {
    /// Number of bound points.
    pub fn len(&self) -> usize {
        self.ip.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ip.is_empty()
    }
}

impl Simulator {
    /// Number of IPs of the model.
    pub fn ip_count(&self) -> usize {
        self.model.ips.len()
    }

    /// Writes every IP's current world position (scene units) into `out` (one per IP).
    /// Allocates nothing (but see the module docs of [`super`] on calls from outside a pool).
    pub fn ip_positions(&self, out: &mut [[f64; 3]]) -> Result<()> {
        if out.len() != self.ip_count() {
            return Err(Error::InvalidOption(format!(
                "room for {} positions, the model has {} IPs",
                out.len(),
                self.ip_count()
            )));
        }
        let (rot, c) = self.frame_now();
        let s = self.model.scale;
        for_each_out(out, |k, x| {
            let b = self.offsets[k] + self.displacement(k, self.z.as_slice());
            *x = ((c + rot * b) / s).into();
        });
        Ok(())
    }

    /// The current position and F of the rest point `rest` (scene units). Finds the nearest
    /// IP by a scan over all IPs (O(n)); bind points once with [`Simulator::bind_points`] to
    /// query many every frame.
    pub fn point(&self, rest: [f64; 3]) -> Result<DeformedPoint> {
        if !rest.iter().all(|v| v.is_finite()) {
            return Err(Error::InvalidPoint(rest));
        }
        let ips = &self.model.ips.position;
        let k = (0..ips.len())
            .min_by(|&a, &b| {
                distance_squared(ips[a], rest).total_cmp(&distance_squared(ips[b], rest))
            })
            .ok_or_else(|| Error::InvalidModel("the model has no IPs".into()))?;
        let (rot, c) = self.frame_now();
        Ok(self.expand(k, sub(rest, ips[k]), &rot, &c))
    }

    /// Binds rest points (scene units) to their nearest IPs (a grid search, O(n + points)).
    pub fn bind_points(&self, rest: &[[f64; 3]]) -> Result<PointBinding> {
        if let Some(p) = rest.iter().find(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(Error::InvalidPoint(*p));
        }
        let ips = &self.model.ips.position;
        if ips.is_empty() {
            return Err(Error::InvalidModel("the model has no IPs".into()));
        }
        let grid = nearest_grid(ips);
        let ip: Vec<u32> = rest.par_iter().map(|x| nearest(&grid, ips, *x)).collect();
        let offset = rest
            .iter()
            .zip(&ip)
            .map(|(x, &k)| sub(*x, ips[k as usize]))
            .collect();
        Ok(PointBinding { ip, offset })
    }

    /// Writes the current position and F of every bound point into `out` (one per point).
    /// Allocates nothing (but see the module docs of [`super`] on calls from outside a pool).
    pub fn deform_points(&self, binding: &PointBinding, out: &mut [DeformedPoint]) -> Result<()> {
        if out.len() != binding.len() {
            return Err(Error::InvalidOption(format!(
                "room for {} points, the binding has {}",
                out.len(),
                binding.len()
            )));
        }
        let (rot, c) = self.frame_now();
        for_each_out(out, |i, p| {
            *p = self.expand(binding.ip[i] as usize, binding.offset[i], &rot, &c);
        });
        Ok(())
    }

    /// The frame now: rotation and centre of mass (m).
    fn frame_now(&self) -> (Matrix3<f64>, Vector3<f64>) {
        let pose = self.pose_now();
        (pose.rot, pose.c)
    }

    /// The second-order expansion of IP k at the rest offset `offset` (scene units).
    fn expand(
        &self,
        k: usize,
        offset: [f64; 3],
        rot: &Matrix3<f64>,
        c: &Vector3<f64>,
    ) -> DeformedPoint {
        let s = self.model.scale;
        let d = Vector3::from(offset) * s;
        let modes = &self.model.modes;
        let used = self.first..self.first + self.r;
        let du = modes.displacements(k, used.clone()).chunks_exact(3);
        let dg = modes.gradients(k, used.clone()).chunks_exact(9);
        let dh = modes.hessians(k, used).chunks_exact(27);
        let mut u = Vector3::zeros();
        let mut g = Matrix3::zeros();
        for (((&zm, um), gm), hm) in self.z.iter().zip(du).zip(dg).zip(dh) {
            for a in 0..3 {
                let mut ua = um[a] as f64;
                for j in 0..3 {
                    let mut gaj = gm[3 * a + j] as f64;
                    for l in 0..3 {
                        gaj += hm[9 * a + 3 * j + l] as f64 * d[l];
                        ua += 0.5 * hm[9 * a + 3 * j + l] as f64 * d[j] * d[l];
                    }
                    ua += gm[3 * a + j] as f64 * d[j];
                    g[(a, j)] += zm * gaj;
                }
                u[a] += zm * ua;
            }
        }
        let x = c + rot * (self.offsets[k] + d + u);
        let f = rot * (Matrix3::identity() + g);
        DeformedPoint {
            position: (x / s).into(),
            f: std::array::from_fn(|a| std::array::from_fn(|j| f[(a, j)])),
        }
    }
}

/// Calls `f(i, item)` on every output item: split over the current rayon pool when it has more
/// than one thread, in order on the calling thread otherwise.
fn for_each_out<T: Send>(out: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
    if rayon::current_num_threads() > 1 {
        out.par_iter_mut().enumerate().for_each(|(i, t)| f(i, t));
    } else {
        out.iter_mut().enumerate().for_each(|(i, t)| f(i, t));
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// A point grid over the IPs with about [`IPS_PER_CELL`] per cell.
fn nearest_grid(ips: &[[f64; 3]]) -> CellGrid {
    let (lo, hi) = bounding_box(ips.iter().map(|p| (*p, *p))).unwrap_or_default();
    let volume: f64 = (0..3).map(|a| (hi[a] - lo[a]).max(1e-9)).product();
    let cell = (volume * IPS_PER_CELL / ips.len() as f64).cbrt();
    CellGrid::from_points(CellLayout::new(lo, hi, cell, 4 * ips.len() + 64), ips)
}

/// The IP nearest to x (ties: the lowest index), by shells of cells around x's cell: after
/// shell s every unvisited IP is at least `s · cell` away.
fn nearest(grid: &CellGrid, ips: &[[f64; 3]], x: [f64; 3]) -> u32 {
    let layout = grid.layout();
    let home = layout.coords(x);
    let mut best = (f64::INFINITY, u32::MAX);
    for s in 0..=grid.shell_reach(home) {
        grid.for_each_in_shell(home, s, |k| {
            let d = distance_squared(ips[k as usize], x);
            if d < best.0 || (d == best.0 && k < best.1) {
                best = (d, k);
            }
        });
        let reach = s as f64 * layout.cell();
        if best.1 != u32::MAX && best.0 <= reach * reach {
            break;
        }
    }
    best.1
}
