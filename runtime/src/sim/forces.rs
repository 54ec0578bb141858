//! Reduced internal forces: the IP energies of [`crate::sim::material`] projected onto the modal
//! basis, with the exact reduced force and tangent.
//!
//! # Reduced kinematics
//! With elastic coordinates z (see [`crate::model::state`]), at IP k: `F = I + Σ_m z_m G_m` and
//! `D_l = Σ_m z_m H_m[·][·][l]` from the model's per-IP mode data. The mode data stay in the
//! model's **f32** storage and are widened to f64 as they are read; all arithmetic is f64.
//!
//! # Structure used for speed
//! The energy of an IP is `W(F, g, e) + ½ c_D Σ_l h_l² ‖D_l‖²` with `g_l = cof F : D_l` and
//! `e_l = F : cof D_l` ([`crate::sim::material::LocalResponse`]). The second term is quadratic in
//! z: its reduced matrix `K_D` is summed once over **all** IPs when the forces are set up
//! (exact, also under cubature). For `W`, with `c_l = ∂W/∂g_l`, `d_l = ∂W/∂e_l`,
//! `D̂ = Σ_l c_l D_l` and `Y_l = dcof(F)[D_l]`:
//! - force `f_m = P : G_m + Σ_l Q_l : H_{m,l}` with `P = ∂W/∂F + dcof(F)[D̂] + Σ_l d_l cof D_l`
//!   and `Q_l = c_l cof F + d_l Y_l`;
//! - tangent `K_mn = b_mᵀ T b_n` over 42 per-IP variables `b_m = (G_m, γ_m, ε_m, H_m)`, where
//!   `γ_{l,m} = Y_l : G_m + cof F : H_{m,l}` and `ε_{l,m} = cof D_l : G_m + Y_l : H_{m,l}` (the
//!   derivatives of g and e), and T holds `W_FF + Z(D̂)`, `W_Fg`, `W_gg`, `W_Fe`, the blocks
//!   `c_l Z(F) + d_l Z(D_l)` between G and `H_l`, and `d_l Z(F)` on each `H_l`: the second
//!   derivatives of g and e exactly. The r×r accumulation runs as a matrix product over chunks
//!   of IPs.
//!
//! Cubature (a weighted subset of IPs) scales each selected IP's `W` by its weight; the
//! quadratic `K_D` part is always exact.

use nalgebra::{Const, DMatrix, DVector, Dyn, Matrix3, OMatrix, SMatrix};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::model::{ModeData, ReducedModel};
use crate::sim::material::{
    CuboidPoint, LocalKinematics, MaterialModel, cofactor_derivative, flatten, local_response,
    quadratic_gradient_coefficient, triple_product_matrix, unflatten,
};

/// Per-IP variables of the tangent's quadratic form (F: 9, g: 3, e: 3, D: 27).
const LOCAL_VARS: usize = 42;
/// Packed f32 values per point and mode (9 gradient + 27 Hessian).
const PACKED: usize = 36;
/// IPs per chunk of the tangent's matrix product.
const TANGENT_CHUNK: usize = 64;
/// IPs per parallel task of the force evaluation.
const FORCE_CHUNK: usize = 256;

/// The ranges `[c·len, min((c+1)·len, n))` as a parallel iterator in order: sums over them
/// collected and added in order are deterministic whatever the thread count.
fn chunks(n: usize, len: usize) -> impl IndexedParallelIterator<Item = std::ops::Range<usize>> {
    (0..n.div_ceil(len))
        .into_par_iter()
        .map(move |c| c * len..((c + 1) * len).min(n))
}

/// Which IPs carry the nonlinear energy.
#[derive(Clone, Debug, PartialEq)]
pub enum Quadrature {
    /// Every IP with weight 1.
    AllIps,
    /// The given IPs with the given non-negative weights.
    Weighted { ips: Vec<u32>, weights: Vec<f64> },
}

/// The reduced internal-force evaluator of one model and material.
pub struct ReducedForces {
    /// Number of IPs of the model.
    ips: usize,
    /// Whether the quadrature points are all the model's IPs in order (weight 1).
    all_ips: bool,
    material: MaterialModel,
    /// Number of elastic coordinates r.
    r: usize,
    /// Index of the first elastic mode in the model's modes.
    first: usize,
    points: Vec<u32>,
    weights: Vec<f64>,
    cuboids: Vec<CuboidPoint>,
    /// Mode data of the quadrature points for the used modes, packed `[point][mode][36]`
    /// (9 gradient then 27 Hessian entries, the model's order): one contiguous f32 stream per
    /// point, so a force evaluation reads only what it needs.
    packed: Vec<f32>,
    /// The reduced matrix of the quadratic `D` term, r×r.
    k_d: DMatrix<f64>,
}

/// Energy, force and (optionally) tangent at one z.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// Elastic energy, J.
    pub energy: f64,
    /// `∂U/∂z`, J per unit coordinate. `[r]`.
    pub force: DVector<f64>,
    /// `∂²U/∂z²`, r×r, when requested.
    pub tangent: Option<DMatrix<f64>>,
}

/// Per-IP mode data widened to f64 for one IP: `g[m]` (9) and `h[m]` (27).
struct IpModes<'a> {
    g: &'a [f32],
    h: &'a [f32],
}

impl ReducedForces {
    /// Sets up the forces on the first `r` elastic modes of `model` (all of them when `None`).
    /// The evaluator copies what it needs (the quadrature points' mode data, packed) and keeps
    /// no reference to the model.
    pub fn new(
        model: &ReducedModel,
        material: MaterialModel,
        r: Option<usize>,
        quadrature: Quadrature,
    ) -> Result<Self> {
        let first = model.modes.rigid_modes;
        let elastic = model.modes.count() - first;
        let r = r.unwrap_or(elastic);
        if r == 0 || r > elastic {
            return Err(Error::InvalidOption(format!(
                "{r} elastic modes requested, the model has {elastic}"
            )));
        }
        let n = model.ips.len();
        let all_ips = matches!(quadrature, Quadrature::AllIps);
        let (points, weights) = match quadrature {
            Quadrature::AllIps => ((0..n as u32).collect(), vec![1.0; n]),
            Quadrature::Weighted { ips, weights } => {
                let valid = weights.iter().all(|w| w.is_finite() && *w >= 0.0);
                if ips.len() != weights.len() || ips.iter().any(|&i| i as usize >= n) || !valid {
                    return Err(Error::InvalidOption(
                        "cubature indices and weights do not match the model".into(),
                    ));
                }
                (ips, weights)
            }
        };
        let ipd = &model.ips;
        let cuboids = (0..n)
            .map(|k| CuboidPoint {
                volume: ipd.volume[k],
                extent_sq: ipd.extent[k].map(|h| h * h),
                mu: ipd.mu[k],
                lambda: ipd.lambda[k],
            })
            .collect();
        let mut forces = ReducedForces {
            ips: n,
            all_ips,
            material,
            r,
            first,
            points,
            weights,
            cuboids,
            packed: Vec::new(),
            k_d: DMatrix::zeros(r, r),
        };
        forces.k_d = forces.quadratic_part(&model.modes);
        forces.packed = forces.pack(&model.modes);
        Ok(forces)
    }

    /// Number of elastic coordinates.
    pub fn coordinates(&self) -> usize {
        self.r
    }

    /// Number of IPs that carry the nonlinear energy.
    pub fn point_count(&self) -> usize {
        self.points.len()
    }

    /// The material model.
    pub fn material(&self) -> MaterialModel {
        self.material
    }

    fn modes_of<'a>(&self, modes: &'a ModeData, k: usize) -> IpModes<'a> {
        let used = self.first..self.first + self.r;
        IpModes {
            g: modes.gradients(k, used.clone()),
            h: modes.hessians(k, used),
        }
    }

    fn pack(&self, modes: &ModeData) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.points.len() * self.r * PACKED);
        for &k in &self.points {
            let m = self.modes_of(modes, k as usize);
            for (g, h) in m.g.chunks_exact(9).zip(m.h.chunks_exact(27)) {
                out.extend_from_slice(g);
                out.extend_from_slice(h);
            }
        }
        out
    }

    /// Packed mode data of quadrature point i (`r × 36`).
    fn packed_of(&self, i: usize) -> &[f32] {
        let len = self.r * PACKED;
        &self.packed[i * len..(i + 1) * len]
    }

    /// `K_D = Σ_k c_D Σ_l h_l² H_{·,l}ᵀ H_{·,l}` over all IPs.
    fn quadratic_part(&self, modes: &ModeData) -> DMatrix<f64> {
        let r = self.r;
        let partial: Vec<DMatrix<f64>> = chunks(self.ips, FORCE_CHUNK)
            .map(|chunk| {
                let mut acc = DMatrix::<f64>::zeros(r, r);
                // Rows: the 9 entries D_l[c][j] of every mode.
                let mut hl = DMatrix::<f64>::zeros(9, r);
                for k in chunk {
                    let p = &self.cuboids[k];
                    let cd = quadratic_gradient_coefficient(self.material, p);
                    let m = self.modes_of(modes, k);
                    for l in 0..3 {
                        for mode in 0..r {
                            for cj in 0..9 {
                                hl[(cj, mode)] = m.h[mode * 27 + 3 * cj + l] as f64;
                            }
                        }
                        acc.gemm_tr(cd * p.extent_sq[l], &hl, &hl, 1.0);
                    }
                }
                acc
            })
            .collect();
        partial.iter().fold(DMatrix::zeros(r, r), |a, b| a + b)
    }

    /// `H = F − I` and the D_l at quadrature point i.
    fn kinematics(&self, i: usize, z: &[f64]) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
        let mut acc = [0.0f64; PACKED];
        simd::combine_rows(z, self.packed_of(i), &mut acc);
        let hm = Matrix3::from_fn(|c, j| acc[3 * c + j]);
        let d = [0, 1, 2].map(|l| Matrix3::from_fn(|c, j| acc[9 + 9 * c + 3 * j + l]));
        (hm, d)
    }

    /// Energy only (for line searches).
    pub fn energy(&self, z: &[f64]) -> f64 {
        self.check(z);
        let partial: Vec<f64> = chunks(self.points.len(), FORCE_CHUNK)
            .map(|chunk| {
                chunk
                    .map(|i| {
                        let (k, w) = (self.points[i] as usize, self.weights[i]);
                        let (h, d) = self.kinematics(i, z);
                        let kin = LocalKinematics::from_displacement_gradient(&h, &d, false);
                        w * local_response(self.material, &self.cuboids[k], &kin, false).energy
                    })
                    .sum()
            })
            .collect();
        let nonlinear: f64 = partial.iter().sum();
        let zv = DVector::from_column_slice(z);
        nonlinear + 0.5 * zv.dot(&(&self.k_d * &zv))
    }

    fn check(&self, z: &[f64]) {
        assert_eq!(z.len(), self.r, "reduced coordinate count");
    }

    /// Energy, force and, when `tangent` is set, the tangent at z.
    pub fn evaluate(&self, z: &[f64], tangent: bool) -> Evaluation {
        self.check(z);
        let zv = DVector::from_column_slice(z);
        let kdz = &self.k_d * &zv;
        let (energy, force) = self.nonlinear_force(z);
        let tangent = tangent.then(|| self.nonlinear_tangent(z) + &self.k_d);
        Evaluation {
            energy: energy + 0.5 * zv.dot(&kdz),
            force: DVector::from_vec(force) + kdz,
            tangent,
        }
    }

    /// The tangent `∂²U/∂z²` at z (r×r).
    pub fn tangent(&self, z: &[f64]) -> DMatrix<f64> {
        self.check(z);
        self.nonlinear_tangent(z) + &self.k_d
    }

    fn nonlinear_force(&self, z: &[f64]) -> (f64, Vec<f64>) {
        let r = self.r;
        let partial: Vec<(f64, Vec<f64>)> = chunks(self.points.len(), FORCE_CHUNK)
            .map(|chunk| {
                let mut force = vec![0.0; r];
                let mut energy = 0.0;
                for i in chunk {
                    let w = self.weights[i];
                    energy += w * self.accumulate_force(i, z, w, &mut force);
                }
                (energy, force)
            })
            .collect();
        let mut total = (0.0, vec![0.0; r]);
        for (e, f) in &partial {
            total.0 += e;
            total.1.iter_mut().zip(f).for_each(|(a, b)| *a += b);
        }
        total
    }

    /// Adds quadrature point i's weighted force to `force`, returns its (unweighted) energy W.
    fn accumulate_force(&self, i: usize, z: &[f64], w: f64, force: &mut [f64]) -> f64 {
        let k = self.points[i] as usize;
        let (h, d) = self.kinematics(i, z);
        let kin = LocalKinematics::from_displacement_gradient(&h, &d, false);
        let resp = local_response(self.material, &self.cuboids[k], &kin, false);
        // P = ∂W/∂F + Σ_l (c_l Y_l + d_l cof D_l), Q_l = c_l cof F + d_l Y_l.
        let mut p = unflatten(resp.d_f.as_slice());
        let mut q = [Matrix3::zeros(); 3];
        for l in 0..3 {
            let y = cofactor_derivative(&kin.f, &d[l]);
            p += y * resp.d_g[l] + kin.cof_d[l] * resp.d_e[l];
            q[l] = kin.cof * resp.d_g[l] + y * resp.d_e[l];
        }
        // The force per mode is one dot product with (P, Q), Q laid out as the packed D data.
        let mut dual = [0.0f64; PACKED];
        for c in 0..3 {
            for j in 0..3 {
                dual[3 * c + j] = p[(c, j)];
                for (l, ql) in q.iter().enumerate() {
                    dual[9 + 9 * c + 3 * j + l] = ql[(c, j)];
                }
            }
        }
        simd::project_rows(&dual, self.packed_of(i), w, force);
        resp.energy
    }

    /// IP k's own (unweighted) nonlinear energy `W_k` (J) and its force `∂W_k/∂z` (`[r]`), for
    /// any model IP `k < n`; the quadratic `K_D` part is not included. Summed over all IPs and
    /// added to [`ReducedForces::quadratic_force`] it gives the all-IP force (the per-IP
    /// columns a cubature is fitted to). Needs an evaluator set up with
    /// [`Quadrature::AllIps`] (the only one holding every IP's mode data); panics otherwise.
    pub fn ip_force(&self, k: usize, z: &[f64]) -> (f64, DVector<f64>) {
        self.check(z);
        assert!(self.all_ips, "ip_force needs an all-IP evaluator");
        assert!(k < self.ips, "IP index {k} out of range");
        let mut force = vec![0.0; self.r];
        let energy = self.accumulate_force(k, z, 1.0, &mut force);
        (energy, DVector::from_vec(force))
    }

    /// The exact quadratic part of the force, `K_D z` (`[r]`).
    pub fn quadratic_force(&self, z: &[f64]) -> DVector<f64> {
        self.check(z);
        &self.k_d * DVector::from_column_slice(z)
    }

    /// The reduced matrix `K_D` of the quadratic `D` term (r×r, summed over all IPs).
    pub fn quadratic_matrix(&self) -> &DMatrix<f64> {
        &self.k_d
    }

    fn nonlinear_tangent(&self, z: &[f64]) -> DMatrix<f64> {
        let r = self.r;
        let partial: Vec<DMatrix<f64>> = chunks(self.points.len(), TANGENT_CHUNK)
            .map(|chunk| {
                let rows = LOCAL_VARS * chunk.len();
                // bt: r × rows (column = one local variable of one IP, over modes);
                // tb: rows × r (T·B of each IP, weighted).
                let mut bt = DMatrix::<f64>::zeros(r, rows);
                let mut tb = DMatrix::<f64>::zeros(rows, r);
                for (slot, i) in chunk.enumerate() {
                    self.local_tangent(i, z, self.weights[i], slot * LOCAL_VARS, &mut bt, &mut tb);
                }
                let mut acc = DMatrix::<f64>::zeros(r, r);
                acc.gemm(1.0, &bt, &tb, 0.0);
                acc
            })
            .collect();
        partial.iter().fold(DMatrix::zeros(r, r), |a, b| a + b)
    }

    /// Writes quadrature point i's `B` (transposed, into columns `col..col+LOCAL_VARS` of `bt`)
    /// and `w·T·B` (rows `col..col+LOCAL_VARS` of `tb`).
    fn local_tangent(
        &self,
        i: usize,
        z: &[f64],
        w: f64,
        col: usize,
        bt: &mut DMatrix<f64>,
        tb: &mut DMatrix<f64>,
    ) {
        let k = self.points[i] as usize;
        let (h, d) = self.kinematics(i, z);
        let kin = LocalKinematics::from_displacement_gradient(&h, &d, true);
        let f = kin.f;
        let resp = local_response(self.material, &self.cuboids[k], &kin, true);
        let d_hat = d[0] * resp.d_g[0] + d[1] * resp.d_g[1] + d[2] * resp.d_g[2];
        let t = local_hessian(&kin, &resp, &d, &d_hat);
        let y = [0, 1, 2].map(|l| flatten(&cofactor_derivative(&f, &d[l])));
        let cof_d = kin.cof_d.each_ref().map(flatten);
        let cof = flatten(&kin.cof);
        // B: one column of local variables per mode; T·B as one small matrix product.
        let mut b = OMatrix::<f64, Const<LOCAL_VARS>, Dyn>::zeros(self.r);
        for (mode, gh) in self.packed_of(i).chunks_exact(PACKED).enumerate() {
            let (g, h) = gh.split_at(9);
            let mut bm = b.column_mut(mode);
            for cj in 0..9 {
                bm[cj] = g[cj] as f64;
                for l in 0..3 {
                    bm[15 + 9 * l + cj] = h[3 * cj + l] as f64;
                }
            }
            for l in 0..3 {
                let (mut gamma, mut eps) = (0.0, 0.0);
                for cj in 0..9 {
                    let hl = bm[15 + 9 * l + cj];
                    gamma += y[l][cj] * bm[cj] + cof[cj] * hl;
                    eps += cof_d[l][cj] * bm[cj] + y[l][cj] * hl;
                }
                bm[9 + l] = gamma;
                bm[12 + l] = eps;
            }
        }
        let tbm = t * &b * w;
        for mode in 0..self.r {
            for v in 0..LOCAL_VARS {
                bt[(mode, col + v)] = b[(v, mode)];
                tb[(col + v, mode)] = tbm[(v, mode)];
            }
        }
    }
}

/// The symmetric `T` of one IP over the local variables `(F, g, e, D_0, D_1, D_2)` (module
/// docs): `W`'s own second derivatives plus `W_g`, `W_e` times the second derivatives of g, e.
fn local_hessian(
    kin: &LocalKinematics,
    resp: &crate::sim::material::LocalResponse,
    d: &[Matrix3<f64>; 3],
    d_hat: &Matrix3<f64>,
) -> SMatrix<f64, LOCAL_VARS, LOCAL_VARS> {
    let mut t = SMatrix::<f64, LOCAL_VARS, LOCAL_VARS>::zeros();
    t.fixed_view_mut::<9, 9>(0, 0)
        .copy_from(&(resp.d_ff + triple_product_matrix(d_hat)));
    t.fixed_view_mut::<9, 3>(0, 9).copy_from(&resp.d_fg);
    t.fixed_view_mut::<3, 9>(9, 0)
        .copy_from(&resp.d_fg.transpose());
    t.fixed_view_mut::<9, 3>(0, 12).copy_from(&resp.d_fe);
    t.fixed_view_mut::<3, 9>(12, 0)
        .copy_from(&resp.d_fe.transpose());
    for l in 0..3 {
        t[(9 + l, 9 + l)] = resp.d_gg[l];
        let fd = kin.det_hessian * resp.d_g[l] + triple_product_matrix(&d[l]) * resp.d_e[l];
        let at = 15 + 9 * l;
        t.fixed_view_mut::<9, 9>(0, at).copy_from(&fd);
        t.fixed_view_mut::<9, 9>(at, 0).copy_from(&fd.transpose());
        t.fixed_view_mut::<9, 9>(at, at)
            .copy_from(&(kin.det_hessian * resp.d_e[l]));
    }
    t
}

/// The two streaming loops over packed mode data, compiled twice: for the baseline target and,
/// on x86-64 CPUs that have them (checked at run time), with AVX2 and FMA, which lets the
/// compiler vectorise the f32 → f64 widening and the multiply-adds.
mod simd {
    use super::PACKED;

    /// `acc += Σ_m z_m row_m` over the rows (`r × 36` f32).
    #[inline(always)]
    fn combine_generic(z: &[f64], rows: &[f32], acc: &mut [f64; PACKED]) {
        for (&zm, gh) in z.iter().zip(rows.chunks_exact(PACKED)) {
            let gh: &[f32; PACKED] = gh.try_into().expect("packed row");
            for j in 0..PACKED {
                acc[j] += zm * gh[j] as f64;
            }
        }
    }

    /// `force_m += w · dual · row_m` for every row.
    #[inline(always)]
    fn project_generic(dual: &[f64; PACKED], rows: &[f32], w: f64, force: &mut [f64]) {
        // Four rows at a time with four lanes each: sixteen independent multiply-add chains.
        let mut quads = force.chunks_exact_mut(4);
        let mut row_quads = rows.chunks_exact(4 * PACKED);
        for (out, gh) in (&mut quads).zip(&mut row_quads) {
            let gh: &[f32; 4 * PACKED] = gh.try_into().expect("packed rows");
            let mut s = [[0.0f64; 4]; 4];
            for c in 0..PACKED / 4 {
                for (row, acc) in s.iter_mut().enumerate() {
                    for (l, a) in acc.iter_mut().enumerate() {
                        let j = 4 * c + l;
                        *a += dual[j] * gh[row * PACKED + j] as f64;
                    }
                }
            }
            for (o, acc) in out.iter_mut().zip(&s) {
                *o += w * ((acc[0] + acc[1]) + (acc[2] + acc[3]));
            }
        }
        for (out, gh) in quads
            .into_remainder()
            .iter_mut()
            .zip(row_quads.remainder().chunks_exact(PACKED))
        {
            let gh: &[f32; PACKED] = gh.try_into().expect("packed row");
            let mut s = [0.0f64; 4];
            for c in 0..PACKED / 4 {
                for l in 0..4 {
                    s[l] += dual[4 * c + l] * gh[4 * c + l] as f64;
                }
            }
            *out += w * ((s[0] + s[1]) + (s[2] + s[3]));
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn combine_avx2(z: &[f64], rows: &[f32], acc: &mut [f64; PACKED]) {
        combine_generic(z, rows, acc)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn project_avx2(dual: &[f64; PACKED], rows: &[f32], w: f64, force: &mut [f64]) {
        project_generic(dual, rows, w, force)
    }

    #[cfg(target_arch = "x86_64")]
    fn has_avx2() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    pub fn combine_rows(z: &[f64], rows: &[f32], acc: &mut [f64; PACKED]) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { combine_avx2(z, rows, acc) };
        }
        combine_generic(z, rows, acc)
    }

    pub fn project_rows(dual: &[f64; PACKED], rows: &[f32], w: f64, force: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { project_avx2(dual, rows, w, force) };
        }
        project_generic(dual, rows, w, force)
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn dispatched_loops_match_the_generic_ones() {
            for r in [6, 7, 9] {
                let rows: Vec<f32> = (0..r * PACKED)
                    .map(|i| ((i * 37 % 101) as f32) * 0.01 - 0.5)
                    .collect();
                let z: Vec<f64> = (0..r).map(|i| i as f64 * 0.3 - 1.0).collect();
                let (mut a, mut b) = ([0.0; PACKED], [0.0; PACKED]);
                combine_rows(&z, &rows, &mut a);
                combine_generic(&z, &rows, &mut b);
                assert!(
                    a.iter()
                        .zip(&b)
                        .all(|(x, y)| (x - y).abs() <= 1e-12 * (1.0 + y.abs()))
                );
                let (mut fa, mut fb) = (vec![0.0; r], vec![0.0; r]);
                project_rows(&a, &rows, 0.7, &mut fa);
                project_generic(&a, &rows, 0.7, &mut fb);
                assert!(
                    fa.iter()
                        .zip(&fb)
                        .all(|(x, y)| (x - y).abs() <= 1e-12 * (1.0 + y.abs()))
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::fd::{approximate_gradient, approximate_jacobian, relative_error};
    use crate::model::testing;
    use crate::sim::material::{self, unflatten};

    /// A synthetic model scaled to physical magnitudes: modes of size ~0.05 per unit z.
    fn model() -> ReducedModel {
        let mut m = testing::synthetic(40, 10, 7);
        for v in m.modes.gradient.iter_mut() {
            *v *= 0.1;
        }
        for v in m.modes.hessian.iter_mut() {
            *v *= 2.0;
        }
        m
    }

    fn z0(r: usize, s: f64) -> Vec<f64> {
        (0..r)
            .map(|i| s * ((i * 7 % 5) as f64 - 2.0) * 0.3)
            .collect()
    }

    #[test]
    fn force_and_tangent_match_finite_differences() {
        let m = model();
        for material in [MaterialModel::NeoHookean, MaterialModel::Arap] {
            let f = ReducedForces::new(&m, material, None, Quadrature::AllIps).unwrap();
            let z = z0(f.coordinates(), 1.0);
            let ev = f.evaluate(&z, true);
            assert!((ev.energy - f.energy(&z)).abs() <= 1e-12 * ev.energy.abs());
            let g_fd = approximate_gradient(|x| f.energy(x), &z, 1e-6);
            let e = relative_error(ev.force.as_slice(), &g_fd, 1e-9);
            assert!(e < 1e-6, "{material:?} force error {e}");
            let h_fd =
                approximate_jacobian(|x| f.evaluate(x, false).force.as_slice().to_vec(), &z, 1e-6);
            let t = ev.tangent.unwrap();
            let t_rows: Vec<f64> = (0..t.nrows())
                .flat_map(|i| (0..t.ncols()).map(move |j| (i, j)))
                .map(|(i, j)| t[(i, j)])
                .collect();
            let e = relative_error(&t_rows, &h_fd, 1e-6);
            assert!(e < 1e-5, "{material:?} tangent error {e}");
        }
    }

    #[test]
    fn reduced_tangent_equals_projected_dense_hessian() {
        let m = model();
        let f =
            ReducedForces::new(&m, MaterialModel::NeoHookean, None, Quadrature::AllIps).unwrap();
        let r = f.coordinates();
        let z = z0(r, 0.8);
        let t = f.evaluate(&z, true).tangent.unwrap();
        let mut want = DMatrix::<f64>::zeros(r, r);
        for k in 0..m.ips.len() {
            let (hm, d) = f.kinematics(k, &z);
            let fm = hm + Matrix3::identity();
            let h36 = material::hessian(MaterialModel::NeoHookean, &f.cuboids[k], &fm, &d);
            let modes = f.modes_of(&m.modes, k);
            let mut b = DMatrix::<f64>::zeros(36, r);
            for mode in 0..r {
                for i in 0..9 {
                    b[(i, mode)] = modes.g[mode * 9 + i] as f64;
                }
                for l in 0..3 {
                    for cj in 0..9 {
                        b[(9 + 9 * l + cj, mode)] = modes.h[mode * 27 + 3 * cj + l] as f64;
                    }
                }
            }
            let h = DMatrix::from_column_slice(36, 36, h36.as_slice());
            want += b.transpose() * h * b;
        }
        assert!(
            (&t - &want).norm() <= 1e-10 * want.norm(),
            "{}",
            (&t - &want).norm() / want.norm()
        );
        let _ = unflatten;
    }

    #[test]
    fn per_ip_forces_sum_to_the_all_ip_force() {
        let m = model();
        let f =
            ReducedForces::new(&m, MaterialModel::NeoHookean, Some(4), Quadrature::AllIps).unwrap();
        let z = z0(4, 0.7);
        let ev = f.evaluate(&z, false);
        let mut sum = f.quadratic_force(&z);
        let mut energy = 0.5 * DVector::from_column_slice(&z).dot(&sum);
        for k in 0..m.ips.len() {
            let (e, g) = f.ip_force(k, &z);
            sum += g;
            energy += e;
        }
        assert!((&sum - &ev.force).norm() <= 1e-12 * ev.force.norm());
        assert!((energy - ev.energy).abs() <= 1e-12 * ev.energy.abs());
        let (e3, g3) = f.ip_force(3, &z);
        let g_fd = approximate_gradient(
            |x| {
                let one = ReducedForces::new(
                    &m,
                    MaterialModel::NeoHookean,
                    Some(4),
                    Quadrature::Weighted {
                        ips: vec![3],
                        weights: vec![1.0],
                    },
                )
                .unwrap();
                one.energy(x) - 0.5 * DVector::from_column_slice(x).dot(&one.quadratic_force(x))
            },
            &z,
            1e-6,
        );
        assert!(e3 > 0.0 && relative_error(g3.as_slice(), &g_fd, 1e-9) < 1e-6);
        assert_eq!(f.quadratic_matrix().nrows(), 4);
    }

    #[test]
    fn zero_force_at_rest_and_weights_scale_the_nonlinear_part() {
        let m = model();
        let f =
            ReducedForces::new(&m, MaterialModel::NeoHookean, Some(3), Quadrature::AllIps).unwrap();
        let ev = f.evaluate(&[0.0; 3], false);
        assert!(ev.energy.abs() < 1e-12 && ev.force.norm() < 1e-9);
        let n = m.ips.len() as u32;
        let doubled = Quadrature::Weighted {
            ips: (0..n).collect(),
            weights: vec![2.0; n as usize],
        };
        let g = ReducedForces::new(&m, MaterialModel::NeoHookean, Some(3), doubled).unwrap();
        let z = [0.3, -0.2, 0.1];
        let kd = &f.k_d;
        let zq = 0.5 * DVector::from_column_slice(&z).dot(&(kd * DVector::from_column_slice(&z)));
        let (e1, e2) = (f.energy(&z), g.energy(&z));
        assert!(((e2 - zq) - 2.0 * (e1 - zq)).abs() < 1e-10 * e1.abs());
        assert!(
            ReducedForces::new(&m, MaterialModel::NeoHookean, Some(5), Quadrature::AllIps).is_err()
        );
    }
}
