//! The per-frame deformer: from a [`State`], every IP's deformed position, deformation
//! gradient and its gradient ([`DeformedIp`]), in the index convention of [`crate::warp`].

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::model::ReducedModel;
use crate::model::state::State;

/// One IP after deformation, in the compact `f32` layout the warp streams.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeformedIp {
    /// Deformed position x_k, scene units.
    pub position: [f32; 3],
    /// `x_k − X_k`, scene units (kept separately so that a rest state maps back exactly).
    pub displacement: [f32; 3],
    /// `F[c][j]` at `3c + j` (dimensionless).
    pub f: [f32; 9],
    /// `∇F[c][j][l] = ∂F_cj/∂X_l` at `9c + 3j + l`, per scene unit.
    pub grad_f: [f32; 27],
}

impl DeformedIp {
    /// From f64 data: deformed position `x` and rest position `rest` (scene units), `f[c][j]`,
    /// `grad_f[c][j][l]` (per scene unit).
    pub fn new(
        x: [f64; 3],
        rest: [f64; 3],
        f: &[[f64; 3]; 3],
        grad_f: &[[[f64; 3]; 3]; 3],
    ) -> Self {
        DeformedIp {
            position: x.map(|v| v as f32),
            displacement: std::array::from_fn(|c| (x[c] - rest[c]) as f32),
            f: std::array::from_fn(|i| f[i / 3][i % 3] as f32),
            grad_f: std::array::from_fn(|i| grad_f[i / 9][(i / 3) % 3][i % 3] as f32),
        }
    }
}

/// A placeholder entry of an output buffer before [`Deformer::deform_into`] fills it.
const UNSET: DeformedIp = DeformedIp {
    position: [0.0; 3],
    displacement: [0.0; 3],
    f: [0.0; 9],
    grad_f: [0.0; 27],
};

/// Computes the deformed IPs of a model for any state (see [`crate::model::state`] for the frame).
#[derive(Clone, Copy, Debug)]
pub struct Deformer<'a> {
    model: &'a ReducedModel,
}

impl<'a> Deformer<'a> {
    pub fn new(model: &'a ReducedModel) -> Self {
        Deformer { model }
    }

    /// Every IP's `x_k`, `F_k`, `∇F_k` in world space (parallel over IPs). The world F is
    /// `R (I + Σ_m z_m G_m)` and `∇F[c][j][l] = scale · Σ_a R[c][a] Σ_m z_m H_m[a][j][l]`.
    /// Errors if `z` has more coordinates than the model has elastic modes, or is non-finite.
    /// Allocates the result; see [`Deformer::deform_into`].
    pub fn deform(&self, state: &State) -> Result<Vec<DeformedIp>> {
        let mut out = vec![UNSET; self.model.ips.len()];
        self.deform_into(state, &mut out)?;
        Ok(out)
    }

    /// [`Deformer::deform`] into `out` (one entry per IP, in IP order), allocating nothing.
    /// With more than one thread in the current rayon pool the IPs are split over it (a call
    /// from outside any pool hands the work to the global pool as one job); with one thread
    /// they are computed on the calling thread. Errors as [`Deformer::deform`], and when `out`
    /// does not have one entry per IP.
    pub fn deform_into(&self, state: &State, out: &mut [DeformedIp]) -> Result<()> {
        if out.len() != self.model.ips.len() {
            return Err(Error::Other(format!(
                "room for {} deformed IPs, the model has {}",
                out.len(),
                self.model.ips.len()
            )));
        }
        let frame = self.frame(state)?;
        let one = |(k, ip): (usize, &mut DeformedIp)| *ip = self.deform_ip(k, &frame, &state.z);
        if rayon::current_num_threads() > 1 {
            out.par_iter_mut().enumerate().for_each(one);
        } else {
            out.iter_mut().enumerate().for_each(one);
        }
        Ok(())
    }

    /// Like [`Deformer::deform`] for the IPs `indices` only: `out[i]` is IP `indices[i]`
    /// (`out` is resized; no allocation once it has grown). Panics on an index out of range.
    pub fn deform_subset(
        &self,
        state: &State,
        indices: &[u32],
        out: &mut Vec<DeformedIp>,
    ) -> Result<()> {
        let frame = self.frame(state)?;
        out.resize(indices.len(), rest_ip([0.0; 3]));
        out.par_iter_mut()
            .zip(indices)
            .for_each(|(o, &k)| *o = self.deform_ip(k as usize, &frame, &state.z));
        Ok(())
    }

    /// Checks the state and returns its rigid frame (rotation, translation, centre of mass).
    fn frame(&self, state: &State) -> Result<(Matrix3<f64>, Vector3<f64>, Vector3<f64>)> {
        let m = self.model;
        let r = m.modes.count();
        let elastic = r - m.modes.rigid_modes;
        if state.z.len() > elastic {
            return Err(Error::Other(format!(
                "state has {} elastic coordinates, the model {elastic}",
                state.z.len()
            )));
        }
        let frame_ok = state.frame.translation.iter().all(|v| v.is_finite())
            && state.frame.rotation.iter().all(|v| v.is_finite())
            && state.frame.rotation.iter().any(|&v| v != 0.0);
        if !state.z.iter().all(|v| v.is_finite()) || !frame_ok {
            return Err(Error::Other("state has non-finite values".into()));
        }
        let rot = state.frame.rotation_matrix();
        let t = state.frame.translation_vector();
        Ok((rot, t, Vector3::from(m.rigid.center_of_mass)))
    }

    /// IP k deformed by elastic coordinates `z` in the rigid frame `(rot, t, com)`.
    fn deform_ip(
        &self,
        k: usize,
        &(rot, t, com): &(Matrix3<f64>, Vector3<f64>, Vector3<f64>),
        z: &[f64],
    ) -> DeformedIp {
        let m = self.model;
        let (u, g, h) = self.modal_sum(k, m.modes.rigid_modes, z);
        let rest = m.ips.position[k];
        let body = Vector3::from(rest) + Vector3::from(u) / m.scale - com;
        let x = t + rot * body;
        let fb = Matrix3::from_fn(|c, j| g[c][j] + if c == j { 1.0 } else { 0.0 });
        let fw = rot * fb;
        let f: [[f64; 3]; 3] = std::array::from_fn(|c| std::array::from_fn(|j| fw[(c, j)]));
        let grad_f = std::array::from_fn(|c| {
            std::array::from_fn(|j| {
                std::array::from_fn(|l| {
                    m.scale * (0..3).map(|a| rot[(c, a)] * h[a][j][l]).sum::<f64>()
                })
            })
        });
        DeformedIp::new(x.into(), rest, &f, &grad_f)
    }

    /// `u` (m), `G[c][j]` and `H[c][j][l]` (1/m) of IP k for elastic coordinates `z`.
    #[allow(clippy::type_complexity)]
    fn modal_sum(
        &self,
        k: usize,
        first: usize,
        z: &[f64],
    ) -> ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]) {
        let modes = &self.model.modes;
        let used = first..first + z.len();
        let du = modes.displacements(k, used.clone()).chunks_exact(3);
        let dg = modes.gradients(k, used.clone()).chunks_exact(9);
        let dh = modes.hessians(k, used).chunks_exact(27);
        let mut u = [0.0; 3];
        let mut g = [[0.0; 3]; 3];
        let mut h = [[[0.0; 3]; 3]; 3];
        for (((&zi, du), dg), dh) in z.iter().zip(du).zip(dg).zip(dh) {
            for c in 0..3 {
                u[c] += zi * du[c] as f64;
                for j in 0..3 {
                    g[c][j] += zi * dg[3 * c + j] as f64;
                    for l in 0..3 {
                        h[c][j][l] += zi * dh[9 * c + 3 * j + l] as f64;
                    }
                }
            }
        }
        (u, g, h)
    }
}

/// The rest-state IPs of a model as [`DeformedIp`]s (F = I, ∇F = 0), without a state.
pub fn rest_ips(model: &ReducedModel) -> Vec<DeformedIp> {
    model.ips.position.iter().map(|&p| rest_ip(p)).collect()
}

/// An IP at rest at `p` (F = I, ∇F = 0).
fn rest_ip(p: [f64; 3]) -> DeformedIp {
    let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    DeformedIp::new(p, p, &eye, &[[[0.0; 3]; 3]; 3])
}

/// A typical rest distance between neighbouring IPs, scene units: the median of each IP's
/// largest cuboid edge (metres) divided by `scale`.
pub fn ip_spacing(model: &ReducedModel) -> f64 {
    let mut e: Vec<f64> = model
        .ips
        .extent
        .iter()
        .map(|x| x[0].max(x[1]).max(x[2]) / model.scale)
        .collect();
    if e.is_empty() {
        return 0.0;
    }
    let mid = e.len() / 2;
    *e.select_nth_unstable_by(mid, f64::total_cmp).1
}
