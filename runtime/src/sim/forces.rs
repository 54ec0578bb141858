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
//!
//! # Buffers and determinism
//! The `*_in` evaluations ([`ReducedForces::energy_in`], [`ReducedForces::force_in`],
//! [`ReducedForces::tangent_in`]) write into a [`ForceWorkspace`] made once per evaluator: one
//! partial sum per fixed chunk of quadrature points (the tangent: per fixed group of chunks, with
//! its own scratch), filled in parallel or serially and then added in chunk order, so the result
//! does not depend on the thread count, and nothing is allocated. [`ReducedForces::energy`],
//! [`ReducedForces::evaluate`] and [`ReducedForces::tangent`] make a workspace per call.

use nalgebra::{Const, DMatrix, DVector, DVectorView, Dyn, Matrix3, OMatrix, SMatrix};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::model::{ModeData, ReducedModel};
use crate::sim::material::{
    CuboidPoint, LocalKinematics, LocalResponse, LocalSecondOrder, MaterialModel,
    cofactor_derivative, flatten, local_response, local_response_with_hessian,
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
/// Most groups of tangent chunks (each group has its own `r × 42·TANGENT_CHUNK` scratch).
const TANGENT_GROUPS: usize = 8;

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

/// The buffers of one evaluator's in-place evaluations (module docs), made by
/// [`ReducedForces::workspace`]. Whether the chunks run in parallel (in the current rayon
/// pool) or serially on the calling thread is [`ForceWorkspace::set_parallel`]; the results
/// are the same either way.
#[derive(Clone, Debug, Default)]
pub struct ForceWorkspace {
    parallel: bool,
    /// Quadrature points and coordinates the buffers are sized for.
    points: usize,
    r: usize,
    /// Per force chunk: the weighted energy and force `[r]`.
    force: Vec<(f64, Vec<f64>)>,
    /// Per force chunk: the weighted energy.
    energy: Vec<f64>,
    tangent: Vec<TangentGroup>,
    /// `K_D z`.
    kdz: DVector<f64>,
}

/// A group of consecutive tangent chunks with the scratch of its IPs' products.
#[derive(Clone, Debug)]
struct TangentGroup {
    /// Chunk indices (chunks of [`TANGENT_CHUNK`] quadrature points).
    chunks: std::ops::Range<usize>,
    /// One IP's B and `w T B` (`42 × r`), and `Bᵀ` (`r × 42`).
    b: OMatrix<f64, Const<LOCAL_VARS>, Dyn>,
    t_b: OMatrix<f64, Const<LOCAL_VARS>, Dyn>,
    bt: DMatrix<f64>,
    /// The group's sum `Σ Bᵀ (w T B)` (r × r, upper triangle only).
    acc: DMatrix<f64>,
}

impl ForceWorkspace {
    /// Runs the chunks in parallel (true, the default) or serially on the calling thread.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    fn check(&self, forces: &ReducedForces) {
        assert!(
            self.points == forces.points.len() && self.r == forces.r,
            "a workspace made for another evaluator"
        );
    }
}

/// Calls `f(i, item)` on every item, in parallel (in the current pool) or in order.
fn for_each_item<T: Send>(parallel: bool, items: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
    if parallel {
        items.par_iter_mut().enumerate().for_each(|(i, t)| f(i, t));
    } else {
        items.iter_mut().enumerate().for_each(|(i, t)| f(i, t));
    }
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
        // acc: 9 gradient entries (row-major), then D as `[c][j][l]` (row-major c, j per l).
        let hm = Matrix3::from_row_slice(&acc[..9]);
        let dl = |l: usize| {
            let v = |c: usize, j: usize| acc[9 + 9 * c + 3 * j + l];
            Matrix3::new(
                v(0, 0),
                v(0, 1),
                v(0, 2),
                v(1, 0),
                v(1, 1),
                v(1, 2),
                v(2, 0),
                v(2, 1),
                v(2, 2),
            )
        };
        (hm, [dl(0), dl(1), dl(2)])
    }

    /// The buffers of [`ReducedForces::energy_in`], [`ReducedForces::force_in`] and
    /// [`ReducedForces::tangent_in`] for this evaluator (parallel chunks).
    pub fn workspace(&self) -> ForceWorkspace {
        let (n, r) = (self.points.len(), self.r);
        let tangent_chunks = n.div_ceil(TANGENT_CHUNK);
        let groups = tangent_chunks.min(TANGENT_GROUPS);
        ForceWorkspace {
            parallel: true,
            points: n,
            r,
            force: vec![(0.0, vec![0.0; r]); n.div_ceil(FORCE_CHUNK)],
            energy: vec![0.0; n.div_ceil(FORCE_CHUNK)],
            tangent: (0..groups)
                .map(|g| TangentGroup {
                    chunks: g * tangent_chunks / groups..(g + 1) * tangent_chunks / groups,
                    b: OMatrix::<f64, Const<LOCAL_VARS>, Dyn>::zeros(r),
                    t_b: OMatrix::<f64, Const<LOCAL_VARS>, Dyn>::zeros(r),
                    bt: DMatrix::zeros(r, LOCAL_VARS),
                    acc: DMatrix::zeros(r, r),
                })
                .collect(),
            kdz: DVector::zeros(r),
        }
    }

    /// The quadrature points of force chunk c.
    fn force_chunk(&self, c: usize) -> std::ops::Range<usize> {
        c * FORCE_CHUNK..((c + 1) * FORCE_CHUNK).min(self.points.len())
    }

    /// Energy only (for line searches). Allocates its workspace; see
    /// [`ReducedForces::energy_in`].
    pub fn energy(&self, z: &[f64]) -> f64 {
        self.energy_in(z, &mut self.workspace())
    }

    /// The energy at z (J) in the buffers of `ws` (allocates nothing).
    pub fn energy_in(&self, z: &[f64], ws: &mut ForceWorkspace) -> f64 {
        self.check(z);
        ws.check(self);
        for_each_item(ws.parallel, &mut ws.energy, |c, e| {
            *e = self
                .force_chunk(c)
                .map(|i| {
                    let (k, w) = (self.points[i] as usize, self.weights[i]);
                    let (h, d) = self.kinematics(i, z);
                    let kin = LocalKinematics::from_displacement_gradient(&h, &d);
                    w * local_response(self.material, &self.cuboids[k], &kin).energy
                })
                .sum();
        });
        let nonlinear: f64 = ws.energy.iter().sum();
        let zv = DVectorView::from_slice(z, self.r);
        ws.kdz.gemv(1.0, &self.k_d, &zv, 0.0);
        nonlinear + 0.5 * zv.dot(&ws.kdz)
    }

    fn check(&self, z: &[f64]) {
        assert_eq!(z.len(), self.r, "reduced coordinate count");
    }

    /// Energy, force and, when `tangent` is set, the tangent at z. Allocates; see
    /// [`ReducedForces::force_in`] and [`ReducedForces::tangent_in`].
    pub fn evaluate(&self, z: &[f64], tangent: bool) -> Evaluation {
        let mut ws = self.workspace();
        let mut force = DVector::zeros(self.r);
        let energy = self.force_in(z, &mut ws, &mut force);
        let tangent = tangent.then(|| {
            let mut t = DMatrix::zeros(self.r, self.r);
            self.tangent_in(z, &mut ws, &mut t);
            t
        });
        Evaluation {
            energy,
            force,
            tangent,
        }
    }

    /// The energy (J, returned) and the force `∂U/∂z` (written into `force`, `[r]`) at z, in
    /// the buffers of `ws` (allocates nothing).
    pub fn force_in(&self, z: &[f64], ws: &mut ForceWorkspace, force: &mut DVector<f64>) -> f64 {
        self.check(z);
        ws.check(self);
        for_each_item(ws.parallel, &mut ws.force, |c, (energy, f)| {
            f.fill(0.0);
            *energy = 0.0;
            for i in self.force_chunk(c) {
                let w = self.weights[i];
                *energy += w * self.accumulate_force(i, z, w, f);
            }
        });
        let zv = DVectorView::from_slice(z, self.r);
        ws.kdz.gemv(1.0, &self.k_d, &zv, 0.0);
        force.fill(0.0);
        let mut energy = 0.0;
        for (e, f) in &ws.force {
            energy += e;
            force.iter_mut().zip(f).for_each(|(a, b)| *a += b);
        }
        *force += &ws.kdz;
        energy + 0.5 * zv.dot(&ws.kdz)
    }

    /// The tangent `∂²U/∂z²` at z (r×r). Allocates; see [`ReducedForces::tangent_in`].
    pub fn tangent(&self, z: &[f64]) -> DMatrix<f64> {
        let mut t = DMatrix::zeros(self.r, self.r);
        self.tangent_in(z, &mut self.workspace(), &mut t);
        t
    }

    /// Writes the tangent `∂²U/∂z²` at z into `out` (r×r), in the buffers of `ws` (allocates
    /// nothing).
    pub fn tangent_in(&self, z: &[f64], ws: &mut ForceWorkspace, out: &mut DMatrix<f64>) {
        self.check(z);
        ws.check(self);
        let n = self.points.len();
        for_each_item(ws.parallel, &mut ws.tangent, |_, g| {
            g.acc.fill(0.0);
            for c in g.chunks.clone() {
                for i in c * TANGENT_CHUNK..((c + 1) * TANGENT_CHUNK).min(n) {
                    self.local_tangent(i, z, self.weights[i], g);
                }
            }
        });
        out.copy_from(&self.k_d);
        for g in &ws.tangent {
            for j in 0..self.r {
                for i in 0..=j {
                    out[(i, j)] += g.acc[(i, j)];
                }
            }
        }
        for j in 0..self.r {
            for i in j + 1..self.r {
                out[(i, j)] = out[(j, i)];
            }
        }
    }

    /// Adds quadrature point i's weighted force to `force`, returns its (unweighted) energy W.
    fn accumulate_force(&self, i: usize, z: &[f64], w: f64, force: &mut [f64]) -> f64 {
        let k = self.points[i] as usize;
        let (h, d) = self.kinematics(i, z);
        let kin = LocalKinematics::from_displacement_gradient(&h, &d);
        let resp = local_response(self.material, &self.cuboids[k], &kin);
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

    /// Adds quadrature point i's `Bᵀ (w T B)` to the upper triangle of the group's sum.
    fn local_tangent(&self, i: usize, z: &[f64], w: f64, g: &mut TangentGroup) {
        let k = self.points[i] as usize;
        let (h, d) = self.kinematics(i, z);
        let kin = LocalKinematics::from_displacement_gradient(&h, &d);
        let f = kin.f;
        let (resp, second) = local_response_with_hessian(self.material, &self.cuboids[k], &kin);
        let d_hat = d[0] * resp.d_g[0] + d[1] * resp.d_g[1] + d[2] * resp.d_g[2];
        let t = local_hessian(&kin, &resp, &second, &d, &d_hat);
        let y = [0, 1, 2].map(|l| flatten(&cofactor_derivative(&f, &d[l])));
        let cof_d = kin.cof_d.each_ref().map(flatten);
        let cof = flatten(&kin.cof);
        // B: one column of local variables per mode; T·B as one small matrix product.
        for (mode, gh) in self.packed_of(i).chunks_exact(PACKED).enumerate() {
            let (gm, hm) = gh.split_at(9);
            let mut bm = g.b.column_mut(mode);
            for cj in 0..9 {
                bm[cj] = gm[cj] as f64;
                for l in 0..3 {
                    bm[15 + 9 * l + cj] = hm[3 * cj + l] as f64;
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
        simd::weighted_product(t.as_slice(), g.b.as_slice(), w, g.t_b.as_mut_slice());
        g.bt.tr_copy_from(&g.b);
        simd::add_upper_product(
            g.acc.as_mut_slice(),
            g.bt.as_slice(),
            g.t_b.as_slice(),
            self.r,
        );
    }
}

/// The symmetric `T` of one IP over the local variables `(F, g, e, D_0, D_1, D_2)` (module
/// docs): `W`'s own second derivatives plus `W_g`, `W_e` times the second derivatives of g, e.
fn local_hessian(
    kin: &LocalKinematics,
    resp: &LocalResponse,
    second: &LocalSecondOrder,
    d: &[Matrix3<f64>; 3],
    d_hat: &Matrix3<f64>,
) -> SMatrix<f64, LOCAL_VARS, LOCAL_VARS> {
    let det_hessian = kin.det_hessian();
    let mut t = SMatrix::<f64, LOCAL_VARS, LOCAL_VARS>::zeros();
    t.fixed_view_mut::<9, 9>(0, 0)
        .copy_from(&(second.d_ff + triple_product_matrix(d_hat)));
    t.fixed_view_mut::<9, 3>(0, 9).copy_from(&second.d_fg);
    t.fixed_view_mut::<3, 9>(9, 0)
        .copy_from(&second.d_fg.transpose());
    t.fixed_view_mut::<9, 3>(0, 12).copy_from(&second.d_fe);
    t.fixed_view_mut::<3, 9>(12, 0)
        .copy_from(&second.d_fe.transpose());
    for l in 0..3 {
        t[(9 + l, 9 + l)] = second.d_gg[l];
        let fd = det_hessian * resp.d_g[l] + triple_product_matrix(&d[l]) * resp.d_e[l];
        let at = 15 + 9 * l;
        t.fixed_view_mut::<9, 9>(0, at).copy_from(&fd);
        t.fixed_view_mut::<9, 9>(at, 0).copy_from(&fd.transpose());
        t.fixed_view_mut::<9, 9>(at, at)
            .copy_from(&(det_hessian * resp.d_e[l]));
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

    /// `acc[i][j] += Σ_v bt[v][i] tb[j][v]` for `i ≤ j`: the upper triangle of `Bᵀ (T B)` with
    /// `bt` = Bᵀ (`r × 42`, column-major: column v is B's row v) and `tb` = T B (`42 × r`,
    /// column-major), `acc` r × r column-major. Four rows of B per pass over a column of acc.
    #[inline(always)]
    fn upper_product_generic(acc: &mut [f64], bt: &[f64], tb: &[f64], r: usize) {
        const V: usize = super::LOCAL_VARS;
        for (j, (out, tbj)) in acc.chunks_exact_mut(r).zip(tb.chunks_exact(V)).enumerate() {
            let out = &mut out[..=j];
            let (quads, rest) = tbj.split_at(V - V % 4);
            for (q, c) in quads.chunks_exact(4).enumerate() {
                let x = &bt[4 * q * r..];
                let (x0, x1, x2, x3) = (
                    &x[..=j],
                    &x[r..r + j + 1],
                    &x[2 * r..2 * r + j + 1],
                    &x[3 * r..3 * r + j + 1],
                );
                for i in 0..=j {
                    out[i] += x0[i] * c[0] + x1[i] * c[1] + x2[i] * c[2] + x3[i] * c[3];
                }
            }
            for (v, c) in rest.iter().enumerate() {
                let x = &bt[(V - V % 4 + v) * r..][..=j];
                for (o, xi) in out.iter_mut().zip(x) {
                    *o += xi * c;
                }
            }
        }
    }

    /// `tb[:, m] = w T b[:, m]` for every column m: T `42 × 42`, b and tb `42 × r`, all
    /// column-major. The column of tb is accumulated in registers.
    #[inline(always)]
    fn weighted_product_generic(t: &[f64], b: &[f64], w: f64, tb: &mut [f64]) {
        const V: usize = super::LOCAL_VARS;
        for (bm, out) in b.chunks_exact(V).zip(tb.chunks_exact_mut(V)) {
            let mut acc = [0.0f64; V];
            for (tu, &bu) in t.chunks_exact(V).zip(bm) {
                let c = w * bu;
                for (a, x) in acc.iter_mut().zip(tu) {
                    *a += x * c;
                }
            }
            out.copy_from_slice(&acc);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn weighted_product_avx2(t: &[f64], b: &[f64], w: f64, tb: &mut [f64]) {
        weighted_product_generic(t, b, w, tb)
    }

    pub fn weighted_product(t: &[f64], b: &[f64], w: f64, tb: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { weighted_product_avx2(t, b, w, tb) };
        }
        weighted_product_generic(t, b, w, tb)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn upper_product_avx2(acc: &mut [f64], bt: &[f64], tb: &[f64], r: usize) {
        upper_product_generic(acc, bt, tb, r)
    }

    pub fn add_upper_product(acc: &mut [f64], bt: &[f64], tb: &[f64], r: usize) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { upper_product_avx2(acc, bt, tb, r) };
        }
        upper_product_generic(acc, bt, tb, r)
    }

    /// Lanes of 4 f64 per packed row (PACKED = 36 = 9 × 4).
    #[cfg(target_arch = "x86_64")]
    const QUADS: usize = PACKED / 4;

    /// [`combine_generic`] with AVX2 intrinsics: the 36 sums live in 9 registers, and each
    /// row is widened 4 floats at a time and multiply-added with `z_m` broadcast.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn combine_avx2(z: &[f64], rows: &[f32], acc: &mut [f64; PACKED]) {
        use std::arch::x86_64::*;
        assert!(rows.len() >= z.len() * PACKED);
        // SAFETY: every load reads `rows[m·36 + 4q .. +4]` with m < z.len() and q < 9, inside
        // `rows` (asserted); the stores write `acc[4q .. +4]`, q < 9, inside the 36-array.
        unsafe {
            let mut a: [__m256d; QUADS] = [_mm256_setzero_pd(); QUADS];
            for (q, aq) in a.iter_mut().enumerate() {
                *aq = _mm256_loadu_pd(acc.as_ptr().add(4 * q));
            }
            for (m, &zm) in z.iter().enumerate() {
                let zv = _mm256_set1_pd(zm);
                let row = rows.as_ptr().add(m * PACKED);
                for (q, aq) in a.iter_mut().enumerate() {
                    let x = _mm256_cvtps_pd(_mm_loadu_ps(row.add(4 * q)));
                    *aq = _mm256_fmadd_pd(zv, x, *aq);
                }
            }
            for (q, aq) in a.iter().enumerate() {
                _mm256_storeu_pd(acc.as_mut_ptr().add(4 * q), *aq);
            }
        }
    }

    /// [`project_generic`] with AVX2 intrinsics: the dual held in 9 registers, four rows per
    /// pass with two partial sums each (eight independent multiply-add chains), the four
    /// rows' sums reduced together into one register and added to `force` scaled by w.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn project_avx2(dual: &[f64; PACKED], rows: &[f32], w: f64, force: &mut [f64]) {
        use std::arch::x86_64::*;
        let r = force.len();
        assert!(rows.len() >= r * PACKED);
        let full = r - r % 4;
        // SAFETY: loads read `dual[4q .. +4]` (q < 9, inside the 36-array) and
        // `rows[m·36 + 4q .. +4]` with m < r (asserted inside `rows`); the stores write
        // `force[m .. m + 4]` with m + 4 ≤ full ≤ r.
        unsafe {
            let mut d: [__m256d; QUADS] = [_mm256_setzero_pd(); QUADS];
            for (q, dq) in d.iter_mut().enumerate() {
                *dq = _mm256_loadu_pd(dual.as_ptr().add(4 * q));
            }
            let wv = _mm256_set1_pd(w);
            for m in (0..full).step_by(4) {
                let base = rows.as_ptr().add(m * PACKED);
                let s0 = row_dot_avx2(&d, base);
                let s1 = row_dot_avx2(&d, base.add(PACKED));
                let s2 = row_dot_avx2(&d, base.add(2 * PACKED));
                let s3 = row_dot_avx2(&d, base.add(3 * PACKED));
                // [s0₀+s0₁, s1₀+s1₁, s0₂+s0₃, s1₂+s1₃] and the same for rows 2, 3.
                let h01 = _mm256_hadd_pd(s0, s1);
                let h23 = _mm256_hadd_pd(s2, s3);
                let lo = _mm256_permute2f128_pd(h01, h23, 0x20);
                let hi = _mm256_permute2f128_pd(h01, h23, 0x31);
                let sums = _mm256_add_pd(lo, hi);
                let out = force.as_mut_ptr().add(m);
                _mm256_storeu_pd(out, _mm256_fmadd_pd(wv, sums, _mm256_loadu_pd(out)));
            }
        }
        project_generic(dual, &rows[full * PACKED..], w, &mut force[full..]);
    }

    /// The 4-lane partial sums of `dual · row` (one packed row of 36 floats at `row`), as two
    /// independent chains.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA, and `row` points to 36 readable floats.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn row_dot_avx2(
        d: &[std::arch::x86_64::__m256d; QUADS],
        row: *const f32,
    ) -> std::arch::x86_64::__m256d {
        use std::arch::x86_64::*;
        // SAFETY: the caller guarantees 36 floats at `row`; q + 1 < 9 and 4·8 + 4 = 36.
        unsafe {
            let (mut s0, mut s1) = (_mm256_setzero_pd(), _mm256_setzero_pd());
            for q in (0..QUADS - 1).step_by(2) {
                let x0 = _mm256_cvtps_pd(_mm_loadu_ps(row.add(4 * q)));
                let x1 = _mm256_cvtps_pd(_mm_loadu_ps(row.add(4 * q + 4)));
                s0 = _mm256_fmadd_pd(d[q], x0, s0);
                s1 = _mm256_fmadd_pd(d[q + 1], x1, s1);
            }
            let last = _mm256_cvtps_pd(_mm_loadu_ps(row.add(4 * (QUADS - 1))));
            _mm256_add_pd(_mm256_fmadd_pd(d[QUADS - 1], last, s0), s1)
        }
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
            for r in [1, 4, 6, 7, 9, 24, 30] {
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
