//! Binding splats to the model once, and moving them per frame.
//!
//! **Bind** (at rest, once): splat s with rest centre X is bound to its [`NEIGHBOURS`] nearest
//! IPs k (rest space, scene units) with offsets `d_k = X − X_k` and weights
//! `w_k ∝ (1 − (|d_k|/ρ)²)²`, ρ the distance to the next-nearest IP, normalised to sum 1 (equal
//! weights if they all vanish): a weight fades to zero before its IP leaves the set, so the
//! binding is continuous in X.
//!
//! **Per frame**: each bound IP's local quadratic map `x_k + F_k d + ½(∇F_k·d)d` (the index
//! convention of [`crate::warp`]) is blended,
//!
//! ```text
//! x' = X + Σ_k w_k (u_k + (F_k − I) d_k + ½ G_k d_k),   F' = I + Σ_k w_k (F_k − I + G_k),
//! G_k[c][j] = Σ_l ∇F_k[c][j][l] d_kl,   u_k = x_k − X_k,
//! ```
//!
//! so a rest state gives back every splat exactly. Only the IPs some splat is bound to are
//! deformed ([`SplatBinding::ips`]). All per-splat data is f32.

use rayon::prelude::*;

use super::composite::Kernel;
use super::{DeformedSplats, SplatCloud};
use crate::error::{Error, Result};
use crate::math::cell_grid::{CellGrid, CellLayout, bounding_box, distance_squared};
use crate::model::ReducedModel;
use crate::model::state::State;
use crate::warp::deformer::{DeformedIp, Deformer};

/// IPs blended per splat.
pub const NEIGHBOURS: usize = 4;
/// Splats per parallel task.
const CHUNK: usize = 2048;
/// Upper bound on the cells of the nearest-IP search grid.
const MAX_SEARCH_CELLS: usize = 1 << 21;

/// One splat's bound IPs: slots in [`SplatBinding::ips`], weights, rest offsets (scene units).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Bound {
    slot: [u32; NEIGHBOURS],
    weight: [f32; NEIGHBOURS],
    offset: [[f32; 3]; NEIGHBOURS],
}

/// The splats' fixed binding to IPs, and the buffer of the deformed bound IPs.
#[derive(Clone, Debug)]
pub struct SplatBinding {
    /// Model indices of the bound IPs, ascending.
    pub ips: Vec<u32>,
    bound: Vec<Bound>,
    rest: Vec<[f32; 3]>,
    deformed_ips: Vec<DeformedIp>,
    /// The deformed bound IPs in the blend's layout (scratch, per frame).
    blend_ips: Vec<BlendIp>,
}

/// One deformed IP in the layout of the per-splat blend (f32, each term a contiguous run that
/// the compiler vectorises): `u = x_k − X_k`, `a = F_k − I` with `F[c][j]` at `3c + j`, and
/// `grad[l][3c + j] = ∂F_cj/∂X_l` (∇F split by its last index).
#[derive(Clone, Copy, Debug, Default)]
struct BlendIp {
    u: [f32; 3],
    a: [f32; 9],
    grad: [[f32; 9]; 3],
}

impl BlendIp {
    fn new(ip: &DeformedIp) -> Self {
        let eye = |k: usize| if k.is_multiple_of(4) { 1.0 } else { 0.0 };
        BlendIp {
            u: ip.displacement,
            a: std::array::from_fn(|k| ip.f[k] - eye(k)),
            grad: std::array::from_fn(|l| std::array::from_fn(|k| ip.grad_f[3 * k + l])),
        }
    }
}

impl SplatBinding {
    /// Binds the splats of `cloud` to the model's IPs.
    pub fn from_model(model: &ReducedModel, cloud: &SplatCloud) -> Result<Self> {
        Self::new(&model.ips.position, &cloud.position)
    }

    /// Binds splats with rest centres `splats` to IPs at rest positions `ips` (scene units).
    /// Errors without IPs or with a non-finite position.
    pub fn new(ips: &[[f64; 3]], splats: &[[f32; 3]]) -> Result<Self> {
        if ips.is_empty() {
            return Err(Error::Other("splat binding: the model has no IPs".into()));
        }
        let finite = ips.iter().flatten().all(|v| v.is_finite())
            && splats.iter().flatten().all(|v| v.is_finite());
        if !finite {
            return Err(Error::Other("splat binding: non-finite position".into()));
        }
        let grid = search_grid(ips);
        let nearest: Vec<Vec<(f64, u32)>> = splats
            .par_iter()
            .map(|s| nearest_ips(&grid, ips, s.map(f64::from), NEIGHBOURS + 1))
            .collect();
        let mut used = vec![false; ips.len()];
        nearest
            .iter()
            .flat_map(|n| n.iter().take(NEIGHBOURS))
            .for_each(|&(_, k)| used[k as usize] = true);
        let bound_ips: Vec<u32> = (0..ips.len() as u32)
            .filter(|&k| used[k as usize])
            .collect();
        let mut slot_of = vec![0u32; ips.len()];
        for (s, &k) in bound_ips.iter().enumerate() {
            slot_of[k as usize] = s as u32;
        }
        let bound = nearest
            .iter()
            .zip(splats)
            .map(|(n, s)| bind_one(n, s, ips, &slot_of))
            .collect();
        Ok(SplatBinding {
            ips: bound_ips,
            bound,
            rest: splats.to_vec(),
            deformed_ips: Vec::new(),
            blend_ips: Vec::new(),
        })
    }

    /// Number of bound splats.
    pub fn len(&self) -> usize {
        self.bound.len()
    }

    pub fn is_empty(&self) -> bool {
        self.bound.is_empty()
    }

    /// Deforms the bound IPs for `state` and moves the splats into `out` (reusing its buffers).
    pub fn deform(
        &mut self,
        deformer: &Deformer,
        state: &State,
        out: &mut DeformedSplats,
    ) -> Result<()> {
        let mut ips = std::mem::take(&mut self.deformed_ips);
        let r = deformer.deform_subset(state, &self.ips, &mut ips);
        if r.is_ok() {
            self.apply(&ips, out);
        }
        self.deformed_ips = ips;
        r
    }

    /// The bound IPs out of every IP of the model (`all[k]` for model IP k), in slot order.
    pub fn gather(&self, all: &[DeformedIp]) -> Vec<DeformedIp> {
        self.ips.iter().map(|&k| all[k as usize]).collect()
    }

    /// Moves the splats given the deformed bound IPs (`ips[slot]`, see [`SplatBinding::ips`]).
    pub fn apply(&mut self, ips: &[DeformedIp], out: &mut DeformedSplats) {
        assert_eq!(ips.len(), self.ips.len());
        self.blend_ips.clear();
        self.blend_ips.extend(ips.iter().map(BlendIp::new));
        let n = self.len();
        out.position.resize(n, [0.0; 3]);
        out.f.resize(n, [0.0; 9]);
        let kernel = Kernel::detect();
        out.position
            .par_chunks_mut(CHUNK)
            .zip(out.f.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(c, (pos, f))| {
                let first = c * CHUNK;
                match kernel {
                    Kernel::Scalar => self.apply_chunk(first, pos, f),
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: `Kernel::Avx2` is only detected on a CPU with AVX2 and FMA.
                    Kernel::Avx2 => unsafe { self.apply_chunk_avx2(first, pos, f) },
                }
            });
    }

    /// [`SplatBinding::apply_chunk`] with [`blend_avx2`] (AVX2+FMA).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn apply_chunk_avx2(&self, first: usize, pos: &mut [[f32; 3]], f: &mut [[f32; 9]]) {
        self.apply_chunk_with(first, pos, f, |b, r, ips| blend_avx2(b, r, ips));
    }

    /// Moves splats `first..first + pos.len()` into `pos` and `f` (from `blend_ips`).
    fn apply_chunk(&self, first: usize, pos: &mut [[f32; 3]], f: &mut [[f32; 9]]) {
        self.apply_chunk_with(first, pos, f, blend);
    }

    /// [`SplatBinding::apply_chunk`] with the given blend.
    #[inline(always)]
    fn apply_chunk_with(
        &self,
        first: usize,
        pos: &mut [[f32; 3]],
        f: &mut [[f32; 9]],
        blend: impl Fn(&Bound, [f32; 3], &[BlendIp]) -> ([f32; 3], [f32; 9]),
    ) {
        for (j, (p, fo)) in pos.iter_mut().zip(f).enumerate() {
            let i = first + j;
            (*p, *fo) = blend(&self.bound[i], self.rest[i], &self.blend_ips);
        }
    }
}

/// Centre and F of one splat from its bound IPs (see the module documentation): per IP,
/// `G = Σ_l d_l grad[l]`, `F' += w (a + G)` and `x' += w (u + (a + ½G) d)`.
#[inline(always)]
fn blend(b: &Bound, rest: [f32; 3], ips: &[BlendIp]) -> ([f32; 3], [f32; 9]) {
    let mut u = [0.0f32; 3];
    let mut f = [0.0f32; 9];
    for n in 0..NEIGHBOURS {
        let w = b.weight[n];
        if w == 0.0 {
            continue;
        }
        let ip = &ips[b.slot[n] as usize];
        let d = b.offset[n];
        let mut g = [0.0f32; 9];
        for (dl, grad) in d.iter().zip(&ip.grad) {
            for (gk, v) in g.iter_mut().zip(grad) {
                *gk += dl * v;
            }
        }
        let mut h = [0.0f32; 9];
        for k in 0..9 {
            f[k] += w * (ip.a[k] + g[k]);
            h[k] = ip.a[k] + 0.5 * g[k];
        }
        for c in 0..3 {
            u[c] += w * (ip.u[c] + h[3 * c] * d[0] + h[3 * c + 1] * d[1] + h[3 * c + 2] * d[2]);
        }
    }
    for c in 0..3 {
        f[4 * c] += 1.0;
    }
    (std::array::from_fn(|c| rest[c] + u[c]), f)
}

/// [`blend`] with AVX2+FMA: entries 0..8 of `a + G` and of `(a + ½G) ⊙ (d₀, d₁, d₂, d₀, …)`
/// as 8-lane vectors, entry 8 in scalar; the row sums of the second give `(a + ½G) d` at the
/// end. The same values as [`blend`] up to f32 rounding, exactly the rest centre and I at rest.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn blend_avx2(b: &Bound, rest: [f32; 3], ips: &[BlendIp]) -> ([f32; 3], [f32; 9]) {
    use std::arch::x86_64::*;
    let set = _mm256_set1_ps;
    let (mut f8, mut hd8) = (_mm256_setzero_ps(), _mm256_setzero_ps());
    let (mut f_last, mut hd_last) = (0.0f32, 0.0f32);
    let mut u = [0.0f32; 3];
    for n in 0..NEIGHBOURS {
        let w = b.weight[n];
        if w == 0.0 {
            continue;
        }
        let ip = &ips[b.slot[n] as usize];
        let d = b.offset[n];
        // SAFETY: each load reads the first 8 of 9 f32s.
        let (a, g0, g1, g2) = unsafe {
            (
                _mm256_loadu_ps(ip.a.as_ptr()),
                _mm256_loadu_ps(ip.grad[0].as_ptr()),
                _mm256_loadu_ps(ip.grad[1].as_ptr()),
                _mm256_loadu_ps(ip.grad[2].as_ptr()),
            )
        };
        let g = _mm256_fmadd_ps(
            set(d[2]),
            g2,
            _mm256_fmadd_ps(set(d[1]), g1, _mm256_mul_ps(set(d[0]), g0)),
        );
        let wv = set(w);
        f8 = _mm256_fmadd_ps(wv, _mm256_add_ps(a, g), f8);
        let h = _mm256_fmadd_ps(set(0.5), g, a);
        let dd = _mm256_setr_ps(d[0], d[1], d[2], d[0], d[1], d[2], d[0], d[1]);
        hd8 = _mm256_fmadd_ps(wv, _mm256_mul_ps(h, dd), hd8);
        let g_last = d[0] * ip.grad[0][8] + d[1] * ip.grad[1][8] + d[2] * ip.grad[2][8];
        f_last += w * (ip.a[8] + g_last);
        hd_last += w * ((ip.a[8] + 0.5 * g_last) * d[2]);
        for (uc, ipc) in u.iter_mut().zip(ip.u) {
            *uc += w * ipc;
        }
    }
    let mut f = [0.0f32; 9];
    let mut hd = [0.0f32; 8];
    // SAFETY: 8 f32s stored into each array (f has 9).
    unsafe {
        _mm256_storeu_ps(f.as_mut_ptr(), f8);
        _mm256_storeu_ps(hd.as_mut_ptr(), hd8);
    }
    f[8] = f_last;
    for c in 0..3 {
        f[4 * c] += 1.0;
    }
    let hd_row = [
        hd[0] + hd[1] + hd[2],
        hd[3] + hd[4] + hd[5],
        hd[6] + hd[7] + hd_last,
    ];
    (std::array::from_fn(|c| rest[c] + (u[c] + hd_row[c])), f)
}

/// The binding of one splat from its nearest IPs (ascending distance, up to NEIGHBOURS + 1).
fn bind_one(nearest: &[(f64, u32)], s: &[f32; 3], ips: &[[f64; 3]], slot_of: &[u32]) -> Bound {
    let used = nearest.len().min(NEIGHBOURS);
    let rho2 = nearest
        .get(NEIGHBOURS)
        .map_or(4.0 * nearest[used - 1].0 + f64::MIN_POSITIVE, |n| n.0);
    let mut w: Vec<f64> = nearest[..used]
        .iter()
        .map(|&(d2, _)| (1.0 - d2 / rho2).max(0.0).powi(2))
        .collect();
    let sum: f64 = w.iter().sum();
    if sum > 0.0 {
        w.iter_mut().for_each(|v| *v /= sum);
    } else {
        w.iter_mut().for_each(|v| *v = 1.0 / used as f64);
    }
    let mut b = Bound::default();
    for (n, &(_, k)) in nearest[..used].iter().enumerate() {
        b.slot[n] = slot_of[k as usize];
        b.weight[n] = w[n] as f32;
        let x = ips[k as usize];
        b.offset[n] = std::array::from_fn(|a| (f64::from(s[a]) - x[a]) as f32);
    }
    b
}

/// A grid over the IPs with about one IP per cell.
fn search_grid(ips: &[[f64; 3]]) -> CellGrid {
    let (lo, hi) = bounding_box(ips.iter().map(|&p| (p, p))).unwrap_or_default();
    let ext: [f64; 3] = std::array::from_fn(|a| (hi[a] - lo[a]).max(0.0));
    let longest = ext.iter().fold(f64::MIN_POSITIVE, |a, &b| a.max(b));
    let volume: f64 = ext.iter().map(|e| e.max(1e-3 * longest)).product();
    let cell = (volume / ips.len() as f64).cbrt();
    CellGrid::from_points(CellLayout::new(lo, hi, cell, MAX_SEARCH_CELLS), ips)
}

/// The `count` IPs nearest to x (fewer if there are fewer), as (squared distance, index) by
/// ascending distance, then index.
fn nearest_ips(grid: &CellGrid, ips: &[[f64; 3]], x: [f64; 3], count: usize) -> Vec<(f64, u32)> {
    let layout = grid.layout();
    let dims = layout.dims();
    // The nearest in-grid cell: a cell s + 1 shells from it is at least s cells from x, whether
    // x lies inside the grid or beyond one of its faces.
    let c = layout.coords(x);
    let home: [isize; 3] = std::array::from_fn(|a| c[a].clamp(0, dims[a] as isize - 1));
    let cell = layout.cell();
    let mut found: Vec<(f64, u32)> = Vec::new();
    let by_distance = |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    for s in 0..=grid.shell_reach(home) {
        grid.for_each_in_shell(home, s, |k| {
            found.push((distance_squared(x, ips[k as usize]), k));
        });
        if found.len() >= count {
            found.sort_unstable_by(by_distance);
            found.truncate(count);
            let bound = s as f64 * cell;
            if found[count - 1].0 <= bound * bound {
                break;
            }
        }
    }
    found.sort_unstable_by(by_distance);
    found
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::math::rng::SplitMix64;

    /// The AVX2 blend gives the portable blend's centre and F (where the CPU has it): random
    /// IPs, offsets and weights, some weights zero.
    #[test]
    fn the_avx2_blend_matches_the_portable_one() {
        if Kernel::detect() != Kernel::Avx2 {
            return;
        }
        let mut rng = SplitMix64::new(5);
        let mut u = |s: f64| (s * (2.0 * rng.uniform() - 1.0)) as f32;
        let ips: Vec<BlendIp> = (0..16)
            .map(|_| BlendIp {
                u: std::array::from_fn(|_| u(0.1)),
                a: std::array::from_fn(|_| u(0.3)),
                grad: std::array::from_fn(|_| std::array::from_fn(|_| u(2.0))),
            })
            .collect();
        let mut worst = 0.0f32;
        for case in 0..500 {
            let mut b = Bound::default();
            for n in 0..NEIGHBOURS {
                b.slot[n] = ((u(1.0) + 1.0) * 7.99) as u32;
                b.weight[n] = if n == case % 5 { 0.0 } else { u(0.5) + 0.5 };
                b.offset[n] = std::array::from_fn(|_| u(0.2));
            }
            let rest = std::array::from_fn(|_| u(1.0));
            let (x, f) = blend(&b, rest, &ips);
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            let (xv, fv) = unsafe { blend_avx2(&b, rest, &ips) };
            for (p, q) in x.iter().chain(&f).zip(xv.iter().chain(&fv)) {
                worst = worst.max((p - q).abs());
            }
        }
        assert!(worst < 1e-5, "{worst}");
    }
}
