//! Front-to-back compositing of one splat into one row of a tile (the conventions are in the
//! module documentation of [`super`]): a portable scalar kernel, and an AVX2+FMA kernel that
//! does 8 pixels of the row per instruction with masks instead of branches, chosen at run time
//! ([`Kernel::detect`]). Both give the same pixels up to f32 rounding (FMA contractions).

use super::{MAX_ALPHA, MIN_ALPHA, MIN_TRANSMITTANCE, TILE};

// The vector kernel covers a tile row with two 8-lane halves.
const _: () = assert!(TILE == 16);

/// One tile's accumulators (structure of arrays): pixel (lx, ly) at `ly·TILE + lx`.
#[derive(Clone, Debug)]
pub struct TilePixels {
    /// Transmittance T, starting at 1.
    pub trans: [f32; TILE * TILE],
    /// Composited colour per channel, starting at 0.
    pub rgb: [[f32; TILE * TILE]; 3],
}

impl Default for TilePixels {
    fn default() -> Self {
        TilePixels {
            trans: [1.0; TILE * TILE],
            rgb: [[0.0; TILE * TILE]; 3],
        }
    }
}

/// One splat along one tile row: at pixel lx of the row, `dx = lx + dx0` and the footprint's
/// quadratic form is `q = (a·dx + by)·dx + qy` (pixels, see [`super::raster`]).
#[derive(Clone, Copy, Debug)]
pub struct RowSplat {
    pub dx0: f32,
    pub a: f32,
    pub by: f32,
    pub qy: f32,
    /// The cut on q (9 for the 3σ ellipse).
    pub cut: f32,
    pub opacity: f32,
    pub colour: [f32; 3],
}

/// Which code the hot loops run (the row kernel here; projection and the per-splat
/// deformation are the same code compiled for the instruction set): AVX2+FMA where the CPU
/// has both, else the portable one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Kernel {
    /// The fastest one this CPU runs.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return Kernel::Avx2;
        }
        Kernel::Scalar
    }
}

/// Composites `s` into pixels `lo..=hi` (< TILE) of row `ly` of `px`: where `q ≤ cut`,
/// `α = min(MAX_ALPHA, o·e^(−q/2)) ≥ MIN_ALPHA` and `T ≥ MIN_TRANSMITTANCE`, `C += T α c` and
/// `T ← T (1 − α)`. Returns the bits lx of the pixels of the row left with T below
/// [`MIN_TRANSMITTANCE`].
#[inline(always)]
pub fn row_scalar(px: &mut TilePixels, ly: usize, lo: usize, hi: usize, s: &RowSplat) -> u32 {
    let mut done = 0u32;
    for lx in lo..=hi {
        let k = ly * TILE + lx;
        let t = px.trans[k];
        if t < MIN_TRANSMITTANCE {
            done |= 1 << lx;
            continue;
        }
        let dx = lx as f32 + s.dx0;
        let q = (s.a * dx + s.by) * dx + s.qy;
        if q > s.cut {
            continue;
        }
        let alpha = (s.opacity * exp_neg(-0.5 * q)).min(MAX_ALPHA);
        if alpha < MIN_ALPHA {
            continue;
        }
        let w = t * alpha;
        for (acc, col) in px.rgb.iter_mut().zip(s.colour) {
            acc[k] += w * col;
        }
        let next = t * (1.0 - alpha);
        px.trans[k] = next;
        if next < MIN_TRANSMITTANCE {
            done |= 1 << lx;
        }
    }
    done
}

/// [`row_scalar`] 8 pixels at a time (AVX2+FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub fn row_avx2(px: &mut TilePixels, ly: usize, lo: usize, hi: usize, s: &RowSplat) -> u32 {
    use std::arch::x86_64::*;
    debug_assert!(lo <= hi && hi < TILE);
    let set = _mm256_set1_ps;
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let (lo_f, hi_f) = (set(lo as f32), set(hi as f32));
    let mut done = 0u32;
    for half in lo / 8..=hi / 8 {
        let base = ly * TILE + 8 * half;
        let lx = _mm256_add_ps(lanes, set((8 * half) as f32));
        let in_span = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(lx, lo_f),
            _mm256_cmp_ps::<_CMP_LE_OQ>(lx, hi_f),
        );
        let trans: &mut [f32; 8] = (&mut px.trans[base..base + 8]).try_into().unwrap();
        // SAFETY: `trans` is 8 f32s (unaligned loads and stores).
        let t = unsafe { _mm256_loadu_ps(trans.as_ptr()) };
        let stopped = _mm256_cmp_ps::<_CMP_LT_OQ>(t, set(MIN_TRANSMITTANCE));
        // Every pixel of this half's span has stopped: nothing to composite.
        if _mm256_testc_ps(stopped, in_span) != 0 {
            done |= (_mm256_movemask_ps(stopped) as u32) << (8 * half);
            continue;
        }
        let dx = _mm256_add_ps(lx, set(s.dx0));
        let q = _mm256_fmadd_ps(_mm256_fmadd_ps(set(s.a), dx, set(s.by)), dx, set(s.qy));
        // The span's pixels inside the ellipse that have not stopped; none: nothing to do.
        let live = _mm256_andnot_ps(
            stopped,
            _mm256_and_ps(in_span, _mm256_cmp_ps::<_CMP_LE_OQ>(q, set(s.cut))),
        );
        if _mm256_testz_ps(live, live) != 0 {
            done |= (_mm256_movemask_ps(stopped) as u32) << (8 * half);
            continue;
        }
        let alpha = _mm256_min_ps(
            _mm256_mul_ps(set(s.opacity), exp_neg_avx2(_mm256_mul_ps(set(-0.5), q))),
            set(MAX_ALPHA),
        );
        let mask = _mm256_and_ps(live, _mm256_cmp_ps::<_CMP_GE_OQ>(alpha, set(MIN_ALPHA)));
        let w = _mm256_and_ps(mask, _mm256_mul_ps(t, alpha));
        for (acc, col) in px.rgb.iter_mut().zip(s.colour) {
            let acc: &mut [f32; 8] = (&mut acc[base..base + 8]).try_into().unwrap();
            // SAFETY: `acc` is 8 f32s.
            unsafe {
                let c = _mm256_loadu_ps(acc.as_ptr());
                _mm256_storeu_ps(acc.as_mut_ptr(), _mm256_fmadd_ps(w, set(col), c));
            }
        }
        let next = _mm256_mul_ps(t, _mm256_sub_ps(set(1.0), alpha));
        let t = _mm256_blendv_ps(t, next, mask);
        // SAFETY: as the load above.
        unsafe { _mm256_storeu_ps(trans.as_mut_ptr(), t) };
        let stopped = _mm256_cmp_ps::<_CMP_LT_OQ>(t, set(MIN_TRANSMITTANCE));
        done |= (_mm256_movemask_ps(stopped) as u32) << (8 * half);
    }
    done
}

/// `eˣ` for x ≤ 0 (any x below −87 is taken as −87) to a relative error of about 2e-7: x·log₂e is
/// split into an integer n and f ∈ [−½, ½], 2ᶠ by its degree-6 Taylor polynomial, 2ⁿ through
/// the exponent bits. Faster than the library `expf`, which would dominate the compositing.
#[inline]
pub fn exp_neg(x: f32) -> f32 {
    let y = x.max(-87.0) * std::f32::consts::LOG2_E;
    // Round half away from zero for y ≤ 0 (a cast, not the library `roundf`).
    let n = (y - 0.5) as i32;
    let f = (y - n as f32) * std::f32::consts::LN_2;
    let p = EXP_TAYLOR
        .iter()
        .rev()
        .fold(0.0, |acc, &coef| acc * f + coef);
    p * f32::from_bits(((n + 127).max(0) as u32) << 23)
}

/// The Taylor coefficients of eᶠ up to degree 6, constant first.
const EXP_TAYLOR: [f32; 7] = [
    1.0,
    1.0,
    0.5,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
];

/// [`exp_neg`] on 8 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn exp_neg_avx2(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let set = _mm256_set1_ps;
    let y = _mm256_mul_ps(_mm256_max_ps(x, set(-87.0)), set(std::f32::consts::LOG2_E));
    let n = _mm256_cvttps_epi32(_mm256_sub_ps(y, set(0.5)));
    let f = _mm256_mul_ps(
        _mm256_sub_ps(y, _mm256_cvtepi32_ps(n)),
        set(std::f32::consts::LN_2),
    );
    let p = EXP_TAYLOR
        .iter()
        .rev()
        .fold(_mm256_setzero_ps(), |acc, &coef| {
            _mm256_fmadd_ps(acc, f, set(coef))
        });
    let bits = _mm256_slli_epi32::<23>(_mm256_max_epi32(
        _mm256_add_epi32(n, _mm256_set1_epi32(127)),
        _mm256_setzero_si256(),
    ));
    _mm256_mul_ps(p, _mm256_castsi256_ps(bits))
}
