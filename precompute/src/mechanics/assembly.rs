//! Assembly of the full-space stiffness K and mass M in kernel-DOF space.
//!
//! # Energy at rest (seed §B, linearised)
//! At every IP k (volume V, cuboid edges h_l, Lamé μ, λ) with displacement gradient
//! `H = ∇u` and its spatial derivatives `∂_l H`, the cuboid-integrated Neo-Hookean energy
//! (seed eq. 11–14, with the second-order term of `log J` that the seed drops, see
//! `pienerf_runtime::sim::material`) expands to second order about the rest state as
//!
//! ```text
//! E_k = V [ μ |sym H|² + λ/2 (tr H)² ]  +  V/12 Σ_l h_l² [ μ |sym ∂_l H|² + λ/2 (tr ∂_l H)² ]
//! ```
//!
//! i.e. exactly the integral of linear elasticity over the cuboid when H varies linearly in it.
//! (The seed's expansion lacks the `μ ∂_l H : ∂_l Hᵀ` half of the second bracket, so a spatially
//! varying rotation — bending — costs spurious energy: with n IPs across a beam its bending
//! stiffness comes out `1 + 0.385/n²` too high for ν = 0.3.)
//! K is its Hessian. For two scalar shape functions α, β (slots of covering kernels) with
//! gradients g and Hessian columns `G^l = ∂_l ∇N`, the 3×3 block is
//!
//! ```text
//! K_αβ = V [ μ (g_α·g_β) I + μ g_β g_αᵀ + λ g_α g_βᵀ ]
//!      + Σ_l V h_l²/12 [ μ (G^l_α·G^l_β) I + μ G^l_β G^l_αᵀ + λ G^l_α G^l_βᵀ ]
//! ```
//!
//! The mass is `M_αβ = ρ V [ N_α N_β + Σ_l h_l²/12 ∂_l N_α ∂_l N_β ] I` (the cuboid's second
//! moment with the first-order expansion of u inside it).
//!
//! # Pins
//! Pinned IPs add a penalty `κ_k |u(X_k)|²/2` with `κ_k = PIN_PENALTY · (2μ_k + λ_k) V_k / ℓ_k²`
//! (ℓ_k the IP's smallest cuboid edge), i.e. `PIN_PENALTY` times the stiffness of the IP's own
//! material cell, so the penalty scales with K and the discretisation. The constraint error
//! relative to the elastic stiffness is O(1/PIN_PENALTY); see docs/PHYSICS.md for its effect on
//! frequencies.
//!
//! # Storage
//! Both matrices are assembled row-block by row-block (one kernel's 3S rows at a time, in
//! parallel over kernels, no locks, no COO duplicates) directly into full symmetric CSR in
//! SciPy's layout; the DOF order is the one documented in [`crate::meshless::qgmls`].

use pienerf_runtime::math::sparse::CsrMatrix;
use rayon::prelude::*;

use crate::meshless::kernels::Kernels;
use crate::meshless::qgmls::ShapeFunctions;
use crate::sampling::IntegrationPoints;

/// Pin penalty relative to the stiffness of the pinned IP's own cell (dimensionless).
pub const PIN_PENALTY: f64 = 1.0e3;

/// The pin penalty `κ_k` of IP k (N/m): `PIN_PENALTY · (2μ_k + λ_k) V_k / ℓ_k²` with ℓ_k the
/// smallest cuboid edge when IP k is pinned (module docs), 0 otherwise.
pub fn pin_penalty(ips: &IntegrationPoints, k: usize) -> f64 {
    if !ips.pinned[k] {
        return 0.0;
    }
    let h = ips.extent[k];
    let ell = h[0].min(h[1]).min(h[2]);
    PIN_PENALTY * (2.0 * ips.mu[k] + ips.lambda[k]) * ips.volume[k] / (ell * ell)
}

/// Which matrix to assemble.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Operator {
    /// Tangent stiffness at rest, N/m (with the pin penalty).
    Stiffness,
    /// Consistent mass with the cuboid second moment, kg.
    Mass,
}

/// Per-IP shape data laid out for the inner loops: for each local scalar function β (entry e,
/// slot b in entry order) its value, gradient and the three Hessian columns.
struct LocalShapes {
    value: Vec<f64>,
    grad: [Vec<f64>; 3],
    /// `hess[l][j][β]` = ∂_j ∂_l N_β.
    hess: [[Vec<f64>; 3]; 3],
}

impl LocalShapes {
    /// The shape data of IP k's entries from local entry `first` on.
    fn gather(sf: &ShapeFunctions, k: usize, first: usize) -> Self {
        let s = sf.basis.slots();
        let range = sf.entries(k).start + first..sf.entries(k).end;
        let count = range.len() * s;
        let mut out = LocalShapes {
            value: Vec::with_capacity(count),
            grad: Default::default(),
            hess: Default::default(),
        };
        for e in range {
            for a in 0..s {
                let idx = e * s + a;
                out.value.push(sf.value[idx]);
                for j in 0..3 {
                    out.grad[j].push(sf.gradient[idx * 3 + j]);
                    for l in 0..3 {
                        out.hess[l][j].push(sf.hessian[idx * 9 + 3 * j + l]);
                    }
                }
            }
        }
        out
    }
}

/// IP material and geometry factors used by the block formulas.
struct IpFactors {
    /// V μ and V λ (N·m).
    v_mu: f64,
    v_lambda: f64,
    /// μ V h_l²/12 and λ V h_l²/12 (N·m³).
    w_mu: [f64; 3],
    w_lambda: [f64; 3],
    /// ρ V (kg) and ρ V h_l²/12 (kg·m²).
    rho_v: f64,
    rho_w: [f64; 3],
    /// Pin penalty κ_k (N/m), 0 when not pinned.
    pin: f64,
}

impl IpFactors {
    fn new(ips: &IntegrationPoints, k: usize) -> Self {
        let v = ips.volume[k];
        let h = ips.extent[k];
        let (mu, lambda, rho) = (ips.mu[k], ips.lambda[k], ips.density[k]);
        let second_moment = h.map(|hl| v * hl * hl / 12.0);
        IpFactors {
            v_mu: v * mu,
            v_lambda: v * lambda,
            w_mu: second_moment.map(|m| mu * m),
            w_lambda: second_moment.map(|m| lambda * m),
            rho_v: rho * v,
            rho_w: second_moment.map(|m| rho * m),
            pin: pin_penalty(ips, k),
        }
    }
}

/// Assembles K or M (full symmetric CSR, `dofs × dofs`, dofs = 3·S·kernels).
pub fn assemble(
    op: Operator,
    ips: &IntegrationPoints,
    kernels: &Kernels,
    sf: &ShapeFunctions,
) -> CsrMatrix {
    let s = sf.basis.slots();
    let n_kernels = kernels.len();
    let by_kernel = ips_by_kernel(sf, n_kernels);
    let rows: Vec<(Vec<usize>, Vec<f64>)> = (0..n_kernels)
        .into_par_iter()
        .map(|i| assemble_row_block(op, ips, sf, &by_kernel[i], i, s))
        .collect();
    let dofs = n_kernels * 3 * s;
    stitch_rows(rows, dofs, 3 * s)
}

/// For each kernel, the (IP, local position of the kernel among the IP's entries) pairs.
fn ips_by_kernel(sf: &ShapeFunctions, n_kernels: usize) -> Vec<Vec<(u32, u32)>> {
    let mut by_kernel = vec![Vec::new(); n_kernels];
    for k in 0..sf.ip_count() {
        for (local, e) in sf.entries(k).enumerate() {
            by_kernel[sf.kernel_index[e] as usize].push((k as u32, local as u32));
        }
    }
    by_kernel
}

/// The 3S rows of kernel i: returns the sorted neighbour kernels' column structure and the
/// dense row-block values, as (neighbour kernels, values `[3S][neighbours·3S]`).
fn assemble_row_block(
    op: Operator,
    ips: &IntegrationPoints,
    sf: &ShapeFunctions,
    covered: &[(u32, u32)],
    i: usize,
    s: usize,
) -> (Vec<usize>, Vec<f64>) {
    let mut nbrs: Vec<usize> = covered
        .iter()
        .flat_map(|&(k, _)| sf.entries(k as usize).map(|e| sf.kernel_index[e] as usize))
        .collect();
    nbrs.sort_unstable();
    nbrs.dedup();
    let width = nbrs.len() * 3 * s;
    let mut block = vec![0.0; 3 * s * width];
    let mut columns = Vec::new();
    for &(k, local) in covered {
        // Entries are sorted by kernel, so those with kernel ≥ i start at i's own entry: only
        // the upper blocks (j ≥ i) are computed; `stitch_rows` mirrors the lower ones.
        let k = k as usize;
        let local = local as usize;
        let shapes = LocalShapes::gather(sf, k, local);
        let f = IpFactors::new(ips, k);
        columns.clear();
        for e in sf.entries(k).skip(local) {
            let j = sf.kernel_index[e] as usize;
            let col0 = nbrs.binary_search(&j).expect("neighbour listed") * 3 * s;
            columns.extend((0..s).map(|b| col0 + 3 * b));
        }
        for a in 0..s {
            let alpha = a;
            let rows = &mut block[(3 * a) * width..(3 * a + 3) * width];
            match op {
                Operator::Stiffness => add_stiffness_row(rows, width, &shapes, &f, alpha, &columns),
                Operator::Mass => add_mass_row(rows, width, &shapes, &f, alpha, &columns),
            }
        }
    }
    debug_assert!(nbrs.contains(&i));
    (nbrs, block)
}

/// Adds `K_αβ` for all β of one IP into the three rows of α (`rows` is `[3][width]`).
///
/// With `X_0 = ∇N_β` and `X_{1+l} = ∂_l ∇N_β`, entry (c, d) of the block is
/// `Σ_t A_t[c] X_t[d] + Σ_t B_t[d] X_t[c] + δ_cd iso`, where `A_0 = Vλ g_α`,
/// `A_{1+l} = λVh_l²/12 G^l_α`, `B_0 = Vμ g_α`, `B_{1+l} = μVh_l²/12 G^l_α` and
/// `iso = Vμ g_α·g_β + Σ_l μVh_l²/12 G^l_α·G^l_β + κ N_α N_β` (module docs); the nine entries
/// are formed in registers per β and added straight into the row block.
fn add_stiffness_row(
    rows: &mut [f64],
    width: usize,
    sh: &LocalShapes,
    f: &IpFactors,
    alpha: usize,
    columns: &[usize],
) {
    let ga: [f64; 3] = std::array::from_fn(|j| sh.grad[j][alpha]);
    let gla: [[f64; 3]; 3] = std::array::from_fn(|l| std::array::from_fn(|j| sh.hess[l][j][alpha]));
    let a: [[f64; 3]; 4] = std::array::from_fn(|t| match t {
        0 => ga.map(|g| f.v_lambda * g),
        _ => gla[t - 1].map(|g| f.w_lambda[t - 1] * g),
    });
    let b: [[f64; 3]; 4] = std::array::from_fn(|t| match t {
        0 => ga.map(|g| f.v_mu * g),
        _ => gla[t - 1].map(|g| f.w_mu[t - 1] * g),
    });
    let pin = f.pin * sh.value[alpha];
    for (p, &col) in columns.iter().enumerate() {
        let x: [[f64; 3]; 4] = std::array::from_fn(|t| match t {
            0 => std::array::from_fn(|d| sh.grad[d][p]),
            _ => std::array::from_fn(|d| sh.hess[t - 1][d][p]),
        });
        let mut iso = pin * sh.value[p];
        for t in 0..4 {
            for d in 0..3 {
                iso += b[t][d] * x[t][d];
            }
        }
        for c in 0..3 {
            let row = &mut rows[c * width + col..c * width + col + 3];
            for (d, out) in row.iter_mut().enumerate() {
                let mut v = if c == d { iso } else { 0.0 };
                for t in 0..4 {
                    v += a[t][c] * x[t][d] + b[t][d] * x[t][c];
                }
                *out += v;
            }
        }
    }
}

/// Adds `M_αβ` for all β of one IP into the three rows of α.
fn add_mass_row(
    rows: &mut [f64],
    width: usize,
    sh: &LocalShapes,
    f: &IpFactors,
    alpha: usize,
    columns: &[usize],
) {
    let na = f.rho_v * sh.value[alpha];
    let ga: [f64; 3] = std::array::from_fn(|l| f.rho_w[l] * sh.grad[l][alpha]);
    for (p, &col) in columns.iter().enumerate() {
        let v = na * sh.value[p]
            + ga[0] * sh.grad[0][p]
            + ga[1] * sh.grad[1][p]
            + ga[2] * sh.grad[2][p];
        for c in 0..3 {
            rows[c * width + col + c] += v;
        }
    }
}

/// Turns per-kernel upper row blocks into one full symmetric CSR matrix: block (i, j) for
/// j ≥ i comes from kernel i's row block, for j < i it is the transpose of block (j, i).
/// Structural zeros of a kernel pair's block are kept so that K and M share one pattern.
fn stitch_rows(rows: Vec<(Vec<usize>, Vec<f64>)>, dofs: usize, block: usize) -> CsrMatrix {
    let position = |j: usize, i: usize| rows[j].0.binary_search(&i).expect("symmetric pattern");
    let parts: Vec<(Vec<usize>, Vec<f64>)> = (0..rows.len())
        .into_par_iter()
        .map(|i| {
            let (nbrs, values) = &rows[i];
            let width = nbrs.len() * block;
            let mut indices = Vec::with_capacity(block * width);
            let mut data = Vec::with_capacity(block * width);
            for r in 0..block {
                for (slot, &j) in nbrs.iter().enumerate() {
                    indices.extend(j * block..(j + 1) * block);
                    if j >= i {
                        let start = r * width + slot * block;
                        data.extend_from_slice(&values[start..start + block]);
                    } else {
                        let (other, other_values) = (&rows[j].0, &rows[j].1);
                        let other_width = other.len() * block;
                        let col = position(j, i) * block + r;
                        data.extend((0..block).map(|c| other_values[c * other_width + col]));
                    }
                }
            }
            (indices, data)
        })
        .collect();
    let nnz: usize = parts.iter().map(|(i, _)| i.len()).sum();
    let mut a = CsrMatrix {
        nrows: dofs,
        ncols: dofs,
        indptr: Vec::with_capacity(dofs + 1),
        indices: Vec::with_capacity(nnz),
        data: Vec::with_capacity(nnz),
    };
    a.indptr.push(0);
    for ((indices, data), (nbrs, _)) in parts.into_iter().zip(&rows) {
        let row_len = nbrs.len() * block;
        for r in 0..block {
            a.indptr.push(a.indices.len() + (r + 1) * row_len);
        }
        a.indices.extend(indices);
        a.data.extend(data);
    }
    a
}

/// The six rigid-body motions in kernel-DOF space, column-major `dofs × 6`: translations along
/// x, y, z, then infinitesimal rotations about x, y, z through `center` (metres).
///
/// A translation t sets every kernel's slot 0 to t; a rotation ω × (x − c) sets slot 0 to
/// ω × (x_i − c) and the first-derivative slots to r_i ω × e_j; second derivatives vanish.
pub fn rigid_modes(kernels: &Kernels, slots: usize, center: [f64; 3]) -> Vec<f64> {
    let dofs = kernels.len() * 3 * slots;
    let mut modes = vec![0.0; dofs * 6];
    for (i, (x, &r)) in kernels.position.iter().zip(&kernels.radius).enumerate() {
        let base = i * 3 * slots;
        let rel = [x[0] - center[0], x[1] - center[1], x[2] - center[2]];
        for axis in 0..3 {
            modes[axis * dofs + base + axis] = 1.0;
            let w = unit(axis);
            let col = &mut modes[(3 + axis) * dofs..(4 + axis) * dofs];
            col[base..base + 3].copy_from_slice(&cross(w, rel));
            for j in 0..3 {
                let d = cross(w, unit(j)).map(|v| v * r);
                col[base + 3 * (1 + j)..base + 3 * (2 + j)].copy_from_slice(&d);
            }
        }
    }
    modes
}

fn unit(i: usize) -> [f64; 3] {
    let mut e = [0.0; 3];
    e[i] = 1.0;
    e
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
