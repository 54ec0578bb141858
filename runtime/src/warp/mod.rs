//! Ray warping (DESIGN §4): maps a point of deformed (world) space back to the rest space of
//! the radiance field, or reports that no integration point explains it (empty space).
//!
//! # Pipeline
//! 1. [`Deformer`]: from a [`State`], every IP's deformed position `x_k`, deformation gradient
//!    `F_k` and its gradient `∇F_k` ([`DeformedIp`], compact `f32`).
//! 2. [`Warp::new`]: a uniform grid ("spatial hash") over the deformed IPs, rebuilt per frame;
//!    the IPs are stored cell-sorted together with the per-IP data the warp needs.
//! 3. [`Warp::warp`]: for a deformed sample `x`, the (up to) [`WarpOptions::neighbours`] IPs
//!    nearest to `x` **in deformed space**, among those within their radius `r_k`, each give a rest point
//!    `X_k + q_k` by solving their local map for `q_k`; the accepted ones are blended with
//!    weights of their **deformed-space** distance. A sample that no IP explains is `None`.
//!
//! # The ∇F index convention (the only one in the code base)
//! `F[c][j] = ∂x_c/∂X_j` is stored at `3c + j`, and
//! `∇F[c][j][l] = ∂F_cj/∂X_l = ∂²x_c/∂X_j∂X_l` at `9c + 3j + l`: the first index is the
//! deformed-space component, the last the direction of differentiation. This is the model's
//! Hessian layout (`crate::model`), and the local maps read it as
//! `(∇F·q)[c][j] = Σ_l ∇F[c][j][l] q_l`. Here X is in **scene units**, so `∇F` is per scene
//! unit (the model's per-metre Hessians times `scale`).
//!
//! # Local maps, with `d = x − x_k` (scene units)
//! - [`WarpKind::Nearest`]: `q = d` (translation only).
//! - [`WarpKind::Linear`]: `q = F_k⁻¹ d`.
//! - [`WarpKind::Quadratic`]: Newton on `g(q) = F_k q + ½ (∇F_k·q) q − d = 0` from the linear
//!   solution, Jacobian `J[c][m] = F[c][m] + Σ_l ½(∇F[c][m][l] + ∇F[c][l][m]) q_l`, until
//!   `|g| ≤ newton_tolerance · h` (h the rest IP spacing) within `max_newton_iterations`.
//!   **Fallback:** if Newton does not converge, or meets a singular or non-finite step, the IP
//!   uses its linear solution `F_k⁻¹ d`, under the same acceptance test.
//!
//! An IP's solution is accepted when `F_k` is invertible (`det F_k >` [`MIN_DETERMINANT`]) and
//! `|q_k| ≤ reach · h`: its Taylor expansion is trusted only that far from the IP. Blending
//! weights are `w_k = (1 − (|x − x_k|/r_k)²)²` with `r_k = reach · h · σ_max(F_k)` the IP's
//! deformed-space radius (σ_max the largest singular value of F_k).

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::field::Aabb;
use crate::math::cell_grid::{CellGrid, CellLayout, bounding_box};
use crate::model::ReducedModel;
use crate::model::state::State;

/// Default number of nearest IPs blended per sample.
pub const DEFAULT_NEIGHBOURS: usize = 3;
/// Most IPs that can be blended per sample.
pub const MAX_NEIGHBOURS: usize = 3;
/// Default trust radius of an IP's local map, in rest IP spacings: a sample whose rest offset
/// `|q|` from every nearby IP exceeds it is empty. It covers the farthest interior point of a
/// lattice cell (√3/2 ≈ 0.87) with margin, and the field's falloff just outside the outermost
/// IPs: on Spot's grid and 3DGS scenes a rest render through the warp equals the unwarped one
/// exactly. Smaller values shorten the candidate lists (∝ reach³).
pub const DEFAULT_REACH: f64 = 1.2;
/// Default Newton convergence tolerance on `|g(q)|`, in rest IP spacings.
pub const DEFAULT_NEWTON_TOLERANCE: f64 = 1e-6;
/// Default bound on Newton iterations of the quadratic warp (it converges quadratically from
/// the linear solution; 2–3 steps are typical).
pub const DEFAULT_MAX_NEWTON_ITERATIONS: usize = 8;
/// An IP whose `det F` is at or below this (inverted or crushed material) explains nothing.
pub const MIN_DETERMINANT: f64 = 1e-6;
/// Upper bound on the number of grid cells of the spatial hash (the cell edge grows past the
/// search radius when the deformed IPs are spread too far apart).
pub const MAX_HASH_CELLS: usize = 1 << 22;
/// Power iterations for the largest singular value of F (only bounds the search radius; 8
/// steps on FᵀF overestimate nothing and underestimate by < 1% for the stretches seen here).
const SINGULAR_VALUE_ITERATIONS: usize = 8;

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
    pub fn deform(&self, state: &State) -> Result<Vec<DeformedIp>> {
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
        let com = Vector3::from(m.rigid.center_of_mass);
        let first = m.modes.rigid_modes;
        Ok((0..m.ips.len())
            .into_par_iter()
            .map(|k| {
                let (u, g, h) = self.modal_sum(k, first, &state.z);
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
            })
            .collect())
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
    let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let zero = [[[0.0; 3]; 3]; 3];
    model
        .ips
        .position
        .iter()
        .map(|&p| DeformedIp::new(p, p, &eye, &zero))
        .collect()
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

/// Which local map each IP applies (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum WarpKind {
    /// Translation only: `X = X_k + (x − x_k)`.
    Nearest,
    /// `X = X_k + F_k⁻¹ (x − x_k)`.
    Linear,
    /// Newton on the second-order expansion with `∇F_k`.
    #[default]
    Quadratic,
}

impl WarpKind {
    pub const ALL: [WarpKind; 3] = [WarpKind::Nearest, WarpKind::Linear, WarpKind::Quadratic];

    pub fn name(self) -> &'static str {
        match self {
            WarpKind::Nearest => "nearest",
            WarpKind::Linear => "linear",
            WarpKind::Quadratic => "quadratic",
        }
    }
}

impl std::str::FromStr for WarpKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        WarpKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown warp {s:?} (nearest, linear or quadratic)"))
    }
}

/// Every numerical knob of the warp, with documented defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpOptions {
    pub kind: WarpKind,
    /// IPs blended per sample, 1..=[`MAX_NEIGHBOURS`].
    pub neighbours: usize,
    /// Trust radius of each IP's local map, rest IP spacings ([`DEFAULT_REACH`]).
    pub reach: f64,
    /// Newton tolerance on the residual, rest IP spacings.
    pub newton_tolerance: f64,
    /// Newton iteration bound of the quadratic warp.
    pub max_newton_iterations: usize,
}

impl Default for WarpOptions {
    fn default() -> Self {
        WarpOptions {
            kind: WarpKind::Quadratic,
            neighbours: DEFAULT_NEIGHBOURS,
            reach: DEFAULT_REACH,
            newton_tolerance: DEFAULT_NEWTON_TOLERANCE,
            max_newton_iterations: DEFAULT_MAX_NEWTON_ITERATIONS,
        }
    }
}

impl WarpOptions {
    pub fn with_kind(kind: WarpKind) -> Self {
        WarpOptions {
            kind,
            ..Self::default()
        }
    }
}

/// An IP as the warp stores it: deformed data plus `F⁻¹` and the j↔l-symmetrised ∇F.
#[derive(Clone, Copy, Debug)]
struct WarpIp {
    position: [f32; 3],
    displacement: [f32; 3],
    f: [f32; 9],
    /// F⁻¹ at `3c + j`; all zero when `det F ≤ MIN_DETERMINANT` (the IP explains nothing).
    f_inv: [f32; 9],
    /// `½(∇F[c][j][l] + ∇F[c][l][j])` at `9c + 3j + l`.
    grad_f: [f32; 27],
    invertible: bool,
}

impl WarpIp {
    fn new(ip: &DeformedIp) -> Self {
        let f = Matrix3::from_fn(|c, j| ip.f[3 * c + j] as f64);
        let det = f.determinant();
        let inv = (det > MIN_DETERMINANT).then(|| f.try_inverse()).flatten();
        let mut grad_f = [0.0f32; 27];
        for c in 0..3 {
            for j in 0..3 {
                for l in 0..3 {
                    let a = ip.grad_f[9 * c + 3 * j + l] as f64;
                    let b = ip.grad_f[9 * c + 3 * l + j] as f64;
                    grad_f[9 * c + 3 * j + l] = (0.5 * (a + b)) as f32;
                }
            }
        }
        WarpIp {
            position: ip.position,
            displacement: ip.displacement,
            f: ip.f,
            f_inv: inv.map_or([0.0; 9], |m| {
                std::array::from_fn(|i| m[(i / 3, i % 3)] as f32)
            }),
            grad_f,
            invertible: inv.is_some(),
        }
    }

    fn linear(&self, d: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|c| (0..3).map(|j| self.f_inv[3 * c + j] as f64 * d[j]).sum())
    }

    /// `g(q) = F q + ½ (∇F·q) q − d` and its Jacobian `J[c][m]` (see the module docs).
    fn residual_and_jacobian(&self, q: [f64; 3], d: [f64; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
        let mut g = [0.0; 3];
        let mut jac = [[0.0; 3]; 3];
        for c in 0..3 {
            let mut gc = -d[c];
            for j in 0..3 {
                let s = &self.grad_f[9 * c + 3 * j..9 * c + 3 * j + 3];
                let sq: f64 = (0..3).map(|l| s[l] as f64 * q[l]).sum();
                let fcj = self.f[3 * c + j] as f64;
                gc += (fcj + 0.5 * sq) * q[j];
                jac[c][j] = fcj + sq;
            }
            g[c] = gc;
        }
        (g, jac)
    }

    /// Newton from the linear solution; `None` when it does not converge (see the fallback).
    fn quadratic(&self, d: [f64; 3], tol: f64, iterations: usize) -> Option<[f64; 3]> {
        let mut q = self.linear(d);
        for _ in 0..=iterations {
            let (g, jac) = self.residual_and_jacobian(q, d);
            if norm(g) <= tol {
                return Some(q);
            }
            let step = solve3(&jac, g)?;
            (0..3).for_each(|c| q[c] -= step[c]);
            if !q.iter().all(|v| v.is_finite()) {
                return None;
            }
        }
        None
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Solves `a s = b` by the adjugate; `None` when `|det a| ≤` [`MIN_DETERMINANT`].
fn solve3(a: &[[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let c0 = [
        a[1][1] * a[2][2] - a[1][2] * a[2][1],
        a[1][2] * a[2][0] - a[1][0] * a[2][2],
        a[1][0] * a[2][1] - a[1][1] * a[2][0],
    ];
    let det = a[0][0] * c0[0] + a[0][1] * c0[1] + a[0][2] * c0[2];
    if det.is_nan() || det.abs() <= MIN_DETERMINANT {
        return None;
    }
    let inv = 1.0 / det;
    let c1 = [
        a[0][2] * a[2][1] - a[0][1] * a[2][2],
        a[0][0] * a[2][2] - a[0][2] * a[2][0],
        a[0][1] * a[2][0] - a[0][0] * a[2][1],
    ];
    let c2 = [
        a[0][1] * a[1][2] - a[0][2] * a[1][1],
        a[0][2] * a[1][0] - a[0][0] * a[1][2],
        a[0][0] * a[1][1] - a[0][1] * a[1][0],
    ];
    // (a⁻¹)[i][j] = cofactor[j][i] / det.
    Some(std::array::from_fn(|i| {
        (c0[i] * b[0] + c1[i] * b[1] + c2[i] * b[2]) * inv
    }))
}

/// Largest singular value of F by power iteration on FᵀF.
fn max_stretch(f: &[f32; 9]) -> f64 {
    let m = Matrix3::from_fn(|c, j| f[3 * c + j] as f64);
    let mtm = m.transpose() * m;
    let mut v = Vector3::new(1.0, 0.7, 0.4).normalize();
    let mut lambda = 0.0;
    for _ in 0..SINGULAR_VALUE_ITERATIONS {
        let w = mtm * v;
        lambda = w.norm();
        if lambda == 0.0 {
            return 0.0;
        }
        v = w / lambda;
    }
    // The Frobenius norm bounds σ_max from above; never report less than a sure lower bound.
    lambda
        .sqrt()
        .max(m.column_iter().map(|c| c.norm()).fold(0.0, f64::max))
}

/// Cells per search radius along each axis: smaller cells give shorter candidate lists (a
/// query scans the IPs within R of its cell, ≈ (1/n + 2)³·(π/6)… of the R-ball's volume) but
/// list each IP in more cells (≈ (2n + 1)³ at most).
const CELLS_PER_RADIUS: f64 = 2.0;

/// One entry of a cell's candidate list: an IP's deformed position and radius (copied, so
/// that a query streams one contiguous list) and its index into the IP array.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C)]
struct Candidate {
    position: [f32; 3],
    index: u32,
    /// The IP's own squared search radius `r_k²`.
    radius2: f32,
}

/// Uniform grid over the deformed IPs ([`CellGrid`] from their search balls). Cell c lists
/// every IP k whose own radius `r_k` reaches some point of the cell; `candidates` holds, per
/// grid entry, that IP's position and radius, so a query scans one contiguous list.
#[derive(Clone, Debug)]
struct SpatialHash {
    grid: CellGrid,
    /// One per entry of `grid.items()`, in the same order.
    candidates: Vec<Candidate>,
    /// Deformed positions, the same order as `ips` (compact, for the candidate scan).
    position: Vec<[f32; 3]>,
    /// Per-IP deformed-space radii `r_k`, scene units.
    radius: Vec<f64>,
    ips: Vec<WarpIp>,
}

impl SpatialHash {
    /// `radius[k]` is IP k's deformed-space radius; the cells are sized by the largest
    /// ([`CELLS_PER_RADIUS`] per radius, at most [`MAX_HASH_CELLS`]) over the IPs' box grown
    /// by it.
    fn build(ips: &[DeformedIp], radii: Vec<f64>) -> Result<Self> {
        let radius = radii.iter().copied().fold(f64::MIN_POSITIVE, f64::max);
        let centres: Vec<[f64; 3]> = ips.iter().map(|ip| ip.position.map(f64::from)).collect();
        let balls = centres
            .iter()
            .map(|p| (p.map(|v| v - radius), p.map(|v| v + radius)));
        let (lo, hi) = bounding_box(balls).unwrap_or_default();
        let layout = CellLayout::new(lo, hi, radius / CELLS_PER_RADIUS, MAX_HASH_CELLS);
        let grid = CellGrid::from_balls(layout, &centres, &radii)?;
        let candidates = grid
            .items()
            .iter()
            .map(|&k| Candidate {
                position: ips[k as usize].position,
                index: k,
                radius2: (radii[k as usize] * radii[k as usize]) as f32,
            })
            .collect();
        Ok(SpatialHash {
            grid,
            candidates,
            position: ips.iter().map(|ip| ip.position).collect(),
            radius: radii,
            ips: ips.par_iter().map(WarpIp::new).collect(),
        })
    }

    /// The (up to) `k` IPs nearest to `p` strictly within their own radius, nearest first, as
    /// (index into `ips`, squared distance); returns how many were found.
    fn nearest(&self, p: [f64; 3], k: usize, out: &mut [(u32, f64); 3]) -> usize {
        let Some(c) = self.grid.layout().flat_of(p) else {
            return 0;
        };
        let list = &self.candidates[self.grid.entries(c)];
        // Select in f32 (the candidates' precision), then report exact f64 distances.
        let mut found = 0;
        let mut best = [(0u32, 0.0f32); MAX_NEIGHBOURS];
        let mut worst = f32::INFINITY;
        let pf = p.map(|v| v as f32);
        for cand in list {
            let q = cand.position;
            let (dx, dy, dz) = (pf[0] - q[0], pf[1] - q[1], pf[2] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            if d2 < worst && d2 < cand.radius2 {
                insert_sorted(&mut best, &mut found, k, (cand.index, d2));
                if found == k {
                    worst = best[k - 1].1;
                }
            }
        }
        for (o, &(i, _)) in out.iter_mut().zip(&best[..found]) {
            let q = self.position[i as usize];
            *o = (i, (0..3).map(|a| (p[a] - q[a] as f64).powi(2)).sum());
        }
        found
    }
}

/// Inserts `item` into the first `found` sorted entries of `out`, keeping at most `k`.
fn insert_sorted<T: PartialOrd + Copy>(
    out: &mut [(u32, T); MAX_NEIGHBOURS],
    found: &mut usize,
    k: usize,
    item: (u32, T),
) {
    let mut i = (*found).min(k - 1);
    if *found < k {
        *found += 1;
    }
    while i > 0 && out[i - 1].1 > item.1 {
        out[i] = out[i - 1];
        i -= 1;
    }
    out[i] = item;
}

/// The deformed-to-rest map of one frame (see the module documentation).
#[derive(Clone, Debug)]
pub struct Warp {
    options: WarpOptions,
    hash: SpatialHash,
    /// Largest deformed-space search radius `max_k r_k`, scene units.
    radius: f64,
    /// Rest-space trust radius `reach · h`, scene units.
    trust: f64,
    /// Newton tolerance, scene units.
    tolerance: f64,
    bounds: Aabb,
}

impl Warp {
    /// Builds the frame's spatial hash. `spacing` is the rest IP spacing h (scene units, e.g.
    /// [`ip_spacing`]). IP k's deformed-space radius is `r_k = reach · h · σ_max(F_k)`, the
    /// image of its rest-space trust ball's radius under its stretch, so every IP whose trust
    /// region can contain a sample is found.
    pub fn new(ips: &[DeformedIp], spacing: f64, options: WarpOptions) -> Result<Self> {
        if ips.is_empty() {
            return Err(Error::Other("warp: no integration points".into()));
        }
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(Error::Other(format!(
                "warp: IP spacing {spacing} must be positive"
            )));
        }
        if !(1..=MAX_NEIGHBOURS).contains(&options.neighbours) {
            return Err(Error::Other(format!(
                "warp: {} neighbours, need 1..={MAX_NEIGHBOURS}",
                options.neighbours
            )));
        }
        let finite = ips.iter().all(|ip| {
            ip.position
                .iter()
                .chain(&ip.displacement)
                .chain(&ip.f)
                .chain(&ip.grad_f)
                .all(|v| v.is_finite())
        });
        if !finite {
            return Err(Error::Other("warp: non-finite deformed IP data".into()));
        }
        let trust = options.reach * spacing;
        let radii: Vec<f64> = ips
            .par_iter()
            .map(|ip| trust * max_stretch(&ip.f).max(f64::MIN_POSITIVE))
            .collect();
        let hash = SpatialHash::build(ips, radii)?;
        let radius = hash.radius.iter().copied().fold(0.0, f64::max);
        let layout = hash.grid.layout();
        let bounds = Aabb::new(Point3::from(layout.origin()), Point3::from(layout.upper()));
        Ok(Warp {
            options,
            hash,
            radius,
            trust,
            tolerance: options.newton_tolerance * spacing,
            bounds,
        })
    }

    pub fn options(&self) -> &WarpOptions {
        &self.options
    }

    /// The largest deformed-space IP radius `max_k r_k`, scene units.
    pub fn search_radius(&self) -> f64 {
        self.radius
    }

    /// A box outside which every sample is empty (the deformed IPs' box grown by R).
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }

    /// The rest point of deformed sample `x`, or `None` if no IP explains it.
    pub fn warp(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        let p = [x.x, x.y, x.z];
        let mut near = [(0u32, 0.0f64); 3];
        let found = self.hash.nearest(p, self.options.neighbours, &mut near);
        let mut sum_w = 0.0;
        let mut sum = [0.0; 3];
        for &(i, d2) in &near[..found] {
            let ip = &self.hash.ips[i as usize];
            let Some(delta) = self.rest_offset(ip, p) else {
                continue;
            };
            let r = self.hash.radius[i as usize];
            let w = (1.0 - d2 / (r * r)).max(0.0).powi(2);
            sum_w += w;
            (0..3).for_each(|a| sum[a] += w * delta[a]);
        }
        (sum_w > 0.0).then(|| {
            Point3::new(
                x.x + sum[0] / sum_w,
                x.y + sum[1] / sum_w,
                x.z + sum[2] / sum_w,
            )
        })
    }

    /// Warps many points (sequentially; parallelise over batches).
    pub fn warp_batch(&self, xs: &[Point3<f64>], out: &mut [Option<Point3<f64>>]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = self.warp(x);
        }
    }

    /// `X_k + q − x` for IP `ip`, i.e. `q − d − u_k`, or `None` when the IP rejects x.
    fn rest_offset(&self, ip: &WarpIp, p: [f64; 3]) -> Option<[f64; 3]> {
        let d: [f64; 3] = std::array::from_fn(|a| p[a] - ip.position[a] as f64);
        let q = match self.options.kind {
            WarpKind::Nearest => d,
            WarpKind::Linear if ip.invertible => ip.linear(d),
            WarpKind::Quadratic if ip.invertible => ip
                .quadratic(d, self.tolerance, self.options.max_newton_iterations)
                .unwrap_or_else(|| ip.linear(d)),
            _ => return None,
        };
        let len = norm(q);
        if len.is_nan() || len > self.trust {
            return None;
        }
        Some(std::array::from_fn(|a| {
            (q[a] - d[a]) - ip.displacement[a] as f64
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::fd::{approximate_jacobian, relative_error};
    use crate::model::testing::synthetic;

    /// Position, F[c][j] and ∇F[c][j][l] of a deformation at one rest point.
    type Jet = ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]);
    /// An analytic deformation: its jet at rest point X.
    type Map = dyn Fn([f64; 3]) -> Jet;

    /// IPs on a regular lattice of spacing h filling the unit ball.
    fn ball_lattice(h: f64) -> Vec<[f64; 3]> {
        let n = (1.0 / h).ceil() as i32;
        let mut out = Vec::new();
        for i in -n..=n {
            for j in -n..=n {
                for k in -n..=n {
                    let p = [i as f64 * h, j as f64 * h, k as f64 * h];
                    if p.iter().map(|v| v * v).sum::<f64>() <= 1.0 {
                        out.push(p);
                    }
                }
            }
        }
        out
    }

    fn deform(points: &[[f64; 3]], map: &Map) -> Vec<DeformedIp> {
        points
            .iter()
            .map(|&p| {
                let (x, f, gf) = map(p);
                DeformedIp::new(x, p, &f, &gf)
            })
            .collect()
    }

    /// Twist about the y axis by `rate` radians per unit height: smooth, not polynomial.
    fn twist(rate: f64) -> impl Fn([f64; 3]) -> Jet {
        move |p: [f64; 3]| {
            let [x, y, z] = p;
            let (s, c) = (rate * y).sin_cos();
            let pos = [c * x + s * z, y, -s * x + c * z];
            // ∂/∂y of (c, s) = rate (−s, c).
            let f = [
                [c, rate * (-s * x + c * z), s],
                [0.0, 1.0, 0.0],
                [-s, rate * (-c * x - s * z), c],
            ];
            let r2 = rate * rate;
            let mut g = [[[0.0; 3]; 3]; 3];
            // Row 0: F00 = c, F01 = rate(−s x + c z), F02 = s.
            g[0][0][1] = -rate * s;
            g[0][1][0] = -rate * s;
            g[0][1][1] = r2 * (-c * x - s * z);
            g[0][1][2] = rate * c;
            g[0][2][1] = rate * c;
            // Row 2: F20 = −s, F21 = rate(−c x − s z), F22 = c.
            g[2][0][1] = -rate * c;
            g[2][1][0] = -rate * c;
            g[2][1][1] = r2 * (s * x - c * z);
            g[2][1][2] = -rate * s;
            g[2][2][1] = -rate * s;
            (pos, f, g)
        }
    }

    /// A quadratic map x = X + A X + ½ B(X, X), with a B not symmetric in (c, j).
    fn quadratic_map(p: [f64; 3]) -> Jet {
        let a = [[0.1, 0.05, 0.0], [0.0, -0.1, 0.08], [0.03, 0.0, 0.12]];
        let mut b = [[[0.0; 3]; 3]; 3];
        b[0][1][1] = 0.4; // x bends with y²
        b[1][0][2] = 0.3; // y gains x·z
        b[1][2][0] = 0.3;
        b[2][0][0] = -0.25;
        let mut x = p;
        let mut f = [[0.0; 3]; 3];
        for c in 0..3 {
            for j in 0..3 {
                x[c] += a[c][j] * p[j];
                f[c][j] = if c == j { 1.0 } else { 0.0 } + a[c][j];
                for l in 0..3 {
                    x[c] += 0.5 * b[c][j][l] * p[j] * p[l];
                    f[c][j] += b[c][j][l] * p[l];
                }
            }
        }
        (x, f, b)
    }

    /// Largest |warp(map(X)) − X| over quasi-random X inside the ball, with IP spacing 0.08
    /// (25 IPs across, about Spot's density).
    fn round_trip_error(
        map: &Map,
        kind: WarpKind,
        grad_transform: Option<fn(&mut DeformedIp)>,
    ) -> f64 {
        let h = 0.08;
        let pts = ball_lattice(h);
        let mut ips = deform(&pts, map);
        if let Some(t) = grad_transform {
            ips.iter_mut().for_each(t);
        }
        let warp = Warp::new(&ips, h, WarpOptions::with_kind(kind)).unwrap();
        let mut worst: f64 = 0.0;
        let mut checked = 0;
        for i in 0..400 {
            // Quasi-random rest points inside the radius-0.8 ball.
            let t = i as f64;
            let rest = [
                0.8 * (t * 0.618_034).fract() - 0.4,
                0.8 * (t * 0.414_214).fract() - 0.4,
                0.8 * (t * 0.732_051).fract() - 0.4,
            ];
            let x = map(rest).0;
            let back = warp
                .warp(&Point3::from(x))
                .expect("interior point explained");
            worst = worst.max((back - Point3::from(rest)).norm());
            checked += 1;
        }
        assert_eq!(checked, 400);
        worst
    }

    #[test]
    fn quadratic_round_trip_is_within_1e_5_of_the_object_size() {
        // Object size: the unit ball's diameter, 2; the benchmark's twist, 60° over the height.
        let size = 2.0;
        let tw = twist(std::f64::consts::FRAC_PI_3 / size);
        let quad = round_trip_error(&tw, WarpKind::Quadratic, None);
        let lin = round_trip_error(&tw, WarpKind::Linear, None);
        assert!(quad < 1e-5 * size, "quadratic twist round trip {quad}");
        assert!(
            lin > 10.0 * quad,
            "linear {lin} should be much worse than {quad}"
        );
        let exact = round_trip_error(&quadratic_map, WarpKind::Quadratic, None);
        assert!(exact < 1e-6 * size, "quadratic map round trip {exact}");
    }

    #[test]
    fn transposing_the_grad_f_slices_breaks_the_round_trip() {
        // Swap the first two indices, ∇F[c][j][l] ↔ ∇F[j][c][l]: a producer that wrote the
        // gradient of Fᵀ. The quadratic map's B is not symmetric in (c, j), so it must show.
        fn transpose(ip: &mut DeformedIp) {
            let g = ip.grad_f;
            for c in 0..3 {
                for j in 0..3 {
                    for l in 0..3 {
                        ip.grad_f[9 * c + 3 * j + l] = g[9 * j + 3 * c + l];
                    }
                }
            }
        }
        let good = round_trip_error(&quadratic_map, WarpKind::Quadratic, None);
        let bad = round_trip_error(&quadratic_map, WarpKind::Quadratic, Some(transpose));
        assert!(good < 1e-6, "{good}");
        assert!(
            bad > 1e3 * good && bad > 1e-4,
            "transposed slices gave {bad}"
        );
    }

    #[test]
    fn solve3_inverts_and_refuses_singular_matrices() {
        let a = [[2.0, 0.3, -1.0], [0.1, 1.5, 0.4], [0.7, -0.2, 3.0]];
        let x = [0.3, -1.2, 0.8];
        let b: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| a[i][j] * x[j]).sum());
        let s = solve3(&a, b).unwrap();
        assert!((0..3).all(|i| (s[i] - x[i]).abs() < 1e-14), "{s:?}");
        assert!(solve3(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 0.0]], b).is_none());
    }

    #[test]
    fn newton_jacobian_matches_finite_differences() {
        let (x, f, g) = quadratic_map([0.3, -0.2, 0.5]);
        let ip = WarpIp::new(&DeformedIp::new(x, [0.3, -0.2, 0.5], &f, &g));
        let d = [0.05, -0.03, 0.02];
        let q = [0.04, 0.01, -0.06];
        let (_, jac) = ip.residual_and_jacobian(q, d);
        let fd = approximate_jacobian(
            |q| ip.residual_and_jacobian([q[0], q[1], q[2]], d).0.to_vec(),
            &q,
            1e-5,
        );
        let exact: Vec<f64> = jac.iter().flatten().copied().collect();
        assert!(relative_error(&exact, &fd, 1e-12) < 1e-8);
    }

    #[test]
    fn rest_state_maps_every_kind_to_the_identity_and_far_points_to_empty() {
        let pts = ball_lattice(0.1);
        let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let ips = deform(&pts, &move |p| (p, eye, [[[0.0; 3]; 3]; 3]));
        for kind in WarpKind::ALL {
            let warp = Warp::new(&ips, 0.1, WarpOptions::with_kind(kind)).unwrap();
            for p in [[0.1234, -0.5, 0.3], [0.0, 0.0, 0.0], [0.7, 0.1, 0.66]] {
                let x = Point3::from(p);
                assert_eq!(warp.warp(&x), Some(x), "{kind:?}");
            }
            // Beyond reach of every IP: empty, never the origin.
            assert_eq!(warp.warp(&Point3::new(1.3, 0.0, 0.0)), None);
            assert_eq!(warp.warp(&Point3::new(50.0, 0.0, 0.0)), None);
        }
    }

    #[test]
    fn nearest_search_agrees_with_brute_force() {
        let pts = ball_lattice(0.13);
        let tw = twist(1.0);
        let ips = deform(&pts, &tw);
        let warp = Warp::new(&ips, 0.13, WarpOptions::default()).unwrap();
        let hash = &warp.hash;
        for i in 0..200 {
            let t = i as f64;
            let p = [
                2.4 * (t * 0.618_034).fract() - 1.2,
                2.4 * (t * 0.414_214).fract() - 1.2,
                2.4 * (t * 0.732_051).fract() - 1.2,
            ];
            let mut near = [(0u32, 0.0); 3];
            let n = hash.nearest(p, 3, &mut near);
            let mut brute: Vec<f64> = hash
                .position
                .iter()
                .zip(&hash.radius)
                .map(|(q, &r)| ((0..3).map(|a| (p[a] - q[a] as f64).powi(2)).sum::<f64>(), r))
                .filter(|&(d2, r)| d2 < r * r)
                .map(|(d2, _)| d2)
                .collect();
            let r = warp.search_radius();
            brute.sort_by(f64::total_cmp);
            brute.truncate(3);
            let got: Vec<f64> = near[..n].iter().map(|v| v.1).collect();
            // Selection runs in f32: equal up to f32 rounding of the squared distances.
            assert_eq!(got.len(), brute.len(), "at {p:?}");
            for (g, b) in got.iter().zip(&brute) {
                assert!(
                    (g - b).abs() <= 1e-6 * r * r,
                    "at {p:?}: {got:?} vs {brute:?}"
                );
            }
        }
    }

    #[test]
    fn deformer_matches_the_model_layout_and_the_rigid_frame() {
        let model = synthetic(30, 10, 4);
        let elastic = 10 - model.modes.rigid_modes;
        let mut state = State::at_rest(elastic, model.rigid.center_of_mass);
        state.z = vec![0.3, -0.2, 0.0, 0.5];
        state.frame.translation = [1.0, 2.0, 3.0];
        let q = nalgebra::UnitQuaternion::from_euler_angles(0.2, -0.4, 0.9);
        state.frame.set_rotation(&q);
        let ips = Deformer::new(&model).deform(&state).unwrap();
        let rot = q.to_rotation_matrix().into_inner();
        let k = 7;
        let first = model.modes.rigid_modes;
        let zs = &state.z;
        let u: Vector3<f64> = Vector3::from_fn(|c, _| {
            (0..zs.len())
                .map(|m| zs[m] * model.modes.displacement(k, first + m)[c] as f64)
                .sum()
        });
        let com = Vector3::from(model.rigid.center_of_mass);
        let x = Vector3::new(1.0, 2.0, 3.0)
            + rot * (Vector3::from(model.ips.position[k]) + u / model.scale - com);
        for a in 0..3 {
            assert!((ips[k].position[a] as f64 - x[a]).abs() < 1e-5);
        }
        // ∇F[c][j][l] = scale Σ_a R[c][a] Σ_m z_m H[a][j][l], index 9c + 3j + l.
        let (c, j, l) = (2, 0, 1);
        let want: f64 = (0..3)
            .map(|a| {
                rot[(c, a)]
                    * (0..zs.len())
                        .map(|m| {
                            zs[m] * model.modes.hessian(k, first + m)[9 * a + 3 * j + l] as f64
                        })
                        .sum::<f64>()
            })
            .sum::<f64>()
            * model.scale;
        assert!((ips[k].grad_f[9 * c + 3 * j + l] as f64 - want).abs() < 1e-5);
        // Too many coordinates is an error, not a panic.
        state.z = vec![0.0; elastic + 1];
        assert!(Deformer::new(&model).deform(&state).is_err());
    }

    /// Throughput of each warp on a Spot-sized problem (≈14k IPs in a ball, twist 60° over the
    /// height, samples inside the object), all threads. Run with
    /// `cargo test --release -p pienerf-runtime --lib bench_warp_throughput -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn bench_warp_throughput() {
        let h = 0.066;
        let pts = ball_lattice(h);
        let tw = twist(std::f64::consts::FRAC_PI_3 / 2.0);
        let ips = deform(&pts, &tw);
        // Samples along parallel rays through the deformed ball, as a renderer takes them
        // (step h/8, ray spacing h/2), kept where they are inside the object.
        let mut samples: Vec<Point3<f64>> = Vec::new();
        let n = (2.0 / (0.5 * h)) as i32;
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (
                    -1.0 + (i as f64 + 0.5) * 0.5 * h,
                    -1.0 + (j as f64 + 0.5) * 0.5 * h,
                );
                let mut z = -1.0;
                while z < 1.0 {
                    if x * x + y * y + z * z < 0.95 {
                        samples.push(Point3::new(x, y, z));
                    }
                    z += h / 8.0;
                }
            }
        }
        for kind in WarpKind::ALL {
            let t = std::time::Instant::now();
            let warp = Warp::new(&ips, h, WarpOptions::with_kind(kind)).unwrap();
            let build = t.elapsed().as_secs_f64();
            let t = std::time::Instant::now();
            let hits: usize = samples
                .par_chunks(4096)
                .map(|c| c.iter().filter(|x| warp.warp(x).is_some()).count())
                .sum();
            let secs = t.elapsed().as_secs_f64();
            let hash = &warp.hash;
            let scanned: usize = samples[..10_000]
                .iter()
                .filter_map(|x| hash.grid.layout().flat_of([x.x, x.y, x.z]))
                .map(|c| hash.grid.entries(c).len())
                .sum();
            eprintln!(
                "{:9} {} IPs, {:.1} candidates/query: build {:.1} ms, {:.2} M points/s on {} threads ({hits} explained)",
                kind.name(),
                ips.len(),
                scanned as f64 / 1e4,
                build * 1e3,
                samples.len() as f64 / secs / 1e6,
                rayon::current_num_threads()
            );
        }
    }

    #[test]
    fn warp_options_are_validated() {
        let ips = rest_ips(&synthetic(10, 6, 1));
        assert!(Warp::new(&ips, 0.0, WarpOptions::default()).is_err());
        let bad = WarpOptions {
            neighbours: 4,
            ..WarpOptions::default()
        };
        assert!(Warp::new(&ips, 0.1, bad).is_err());
        assert!(Warp::new(&[], 0.1, WarpOptions::default()).is_err());
        assert_eq!("linear".parse::<WarpKind>(), Ok(WarpKind::Linear));
        assert!("cubic".parse::<WarpKind>().is_err());
    }
}
