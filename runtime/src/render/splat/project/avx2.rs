//! The projection of [`super`] eight splats at a time (AVX2+FMA): the inputs are gathered
//! into registers one quantity per vector (lane l = splat `first + l`), every formula of
//! [`super::project`] runs on the 8 lanes with masks in place of its early returns, and the
//! results are scattered back into [`Projected`]s. The same quantities in f32 as the portable
//! code; the view depth (the sort key) is bit for bit the same, the rest differs from it by
//! FMA contractions (a few units in the last place), and the
//! logarithm of the opacity cut is a series (relative error below 1e-7) instead of the
//! library's. The colour's dot product with the SH coefficients is done per splat (the
//! coefficients are 48 contiguous floats per splat), after the basis is evaluated on 8 lanes.

use std::arch::x86_64::*;

use super::super::sh::{C0, C1, C2, C3, POLAR_ITERATIONS, POLAR_TOLERANCE};
use super::super::{
    CUTOFF_SIGMAS, DILATION, DeformedSplats, MIN_ALPHA, NEAR, SH_COEFFS, SplatCloud,
};
use super::{FRUSTUM_CLAMP, Projected, View, project};

/// Splats per vector.
const LANES: usize = 8;

/// Eight f32 lanes.
type V = __m256;

/// Splats `first..first + out.len()` into `out`: groups of [`LANES`] on vectors, the last
/// `out.len() % LANES` by the portable code.
#[target_feature(enable = "avx2,fma")]
pub(super) fn project_chunk(
    cloud: &SplatCloud,
    deformed: &DeformedSplats,
    first: usize,
    view: &View,
    out: &mut [Projected],
) {
    let start = first + out.len() / LANES * LANES;
    let mut groups = out.chunks_exact_mut(LANES);
    for (g, o) in groups.by_ref().enumerate() {
        project8(cloud, deformed, first + g * LANES, view, o);
    }
    let rest = groups.into_remainder();
    for (j, o) in rest.iter_mut().enumerate() {
        *o = project(cloud, deformed, start + j, view).unwrap_or_else(Projected::culled);
    }
}

/// Broadcast.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn set(v: f32) -> V {
    _mm256_set1_ps(v)
}

/// `a·b + c`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn fma(a: V, b: V, c: V) -> V {
    _mm256_fmadd_ps(a, b, c)
}

/// Member k of `N`-float records `rows[first..first + LANES]`, one lane per record.
///
/// # Safety
/// `first + LANES ≤ rows.len()` and k < N.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn gather<const N: usize>(rows: &[[f32; N]], first: usize, k: usize) -> V {
    debug_assert!(first + LANES <= rows.len() && k < N);
    let stride = N as i32;
    let idx = _mm256_setr_epi32(
        0,
        stride,
        2 * stride,
        3 * stride,
        4 * stride,
        5 * stride,
        6 * stride,
        7 * stride,
    );
    // SAFETY: records first..first + LANES lie in `rows` (the caller's contract), so every
    // lane's address `rows[first + l][k]` does.
    unsafe { _mm256_i32gather_ps::<4>(rows.as_ptr().add(first).cast::<f32>().add(k), idx) }
}

/// Each vector's lanes as an array (a loop, not a closure per vector: closures are not
/// compiled for AVX2 and would not be inlined).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store<const N: usize>(v: &[V; N]) -> [[f32; LANES]; N] {
    let mut a = [[0.0; LANES]; N];
    for (a, v) in a.iter_mut().zip(v) {
        // SAFETY: `a` holds 8 f32s (unaligned store).
        unsafe { _mm256_storeu_ps(a.as_mut_ptr(), *v) };
    }
    a
}

/// [`store`] for vectors of integral values, as i32s.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store_i32<const N: usize>(v: &[V; N]) -> [[i32; LANES]; N] {
    let mut a = [[0; LANES]; N];
    for (a, v) in a.iter_mut().zip(v) {
        // SAFETY: `a` holds 8 i32s (unaligned store).
        unsafe { _mm256_storeu_si256(a.as_mut_ptr().cast(), _mm256_cvttps_epi32(*v)) };
    }
    a
}

/// Splats `first..first + 8` into `out` (8 long).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn project8(
    cloud: &SplatCloud,
    deformed: &DeformedSplats,
    first: usize,
    v: &View,
    out: &mut [Projected],
) {
    assert!(out.len() == LANES && first + LANES <= cloud.len());
    assert!(deformed.position.len() == cloud.len() && deformed.f.len() == cloud.len());
    // SAFETY: the asserts above: 8 splats from `first` on in every array.
    let (opacity, p, f, cov) = unsafe {
        (
            _mm256_loadu_ps(cloud.opacity.as_ptr().add(first)),
            [0, 1, 2].map(|k| gather(&deformed.position, first, k)),
            std::array::from_fn::<V, 9, _>(|k| gather(&deformed.f, first, k)),
            std::array::from_fn::<V, 6, _>(|k| gather(&cloud.covariance, first, k)),
        )
    };
    // Lanes still drawn (all bits set) as the tests of `project` cull them.
    let mut live = _mm256_cmp_ps::<_CMP_NLT_UQ>(opacity, set(MIN_ALPHA));
    let rel: [V; 3] = std::array::from_fn(|a| _mm256_sub_ps(p[a], set(v.origin[a])));
    // Without contractions, in the portable code's order: the view depth, the sort key, comes
    // out bit for bit the same (near-equal depths of overlapping splats keep their order).
    let cs: [V; 3] = std::array::from_fn(|a| {
        let m = |b: usize| _mm256_mul_ps(set(v.w[a][b]), rel[b]);
        _mm256_add_ps(_mm256_add_ps(m(0), m(1)), m(2))
    });
    let t = _mm256_sub_ps(_mm256_setzero_ps(), cs[2]);
    live = _mm256_and_ps(live, _mm256_cmp_ps::<_CMP_GE_OQ>(t, set(NEAR)));
    let sigma = push_forward(&f, &cov);
    let ft = _mm256_div_ps(set(v.focal), t);
    let ft2 = _mm256_div_ps(set(v.focal), _mm256_mul_ps(t, t));
    let clamp = |x: V, half: f32| {
        let lim = FRUSTUM_CLAMP * half / v.focal;
        let r = _mm256_div_ps(x, t);
        _mm256_mul_ps(_mm256_min_ps(_mm256_max_ps(r, set(-lim)), set(lim)), t)
    };
    let (jx, jy) = (clamp(cs[0], v.half[0]), clamp(cs[1], v.half[1]));
    let (fx, fy) = (_mm256_mul_ps(ft2, jx), _mm256_mul_ps(ft2, jy));
    // Rows of J·W (2×3).
    let r0: [V; 3] =
        std::array::from_fn(|b| fma(ft, set(v.w[0][b]), _mm256_mul_ps(fx, set(v.w[2][b]))));
    let r1: [V; 3] = std::array::from_fn(|b| {
        let s = fma(ft, set(v.w[1][b]), _mm256_mul_ps(fy, set(v.w[2][b])));
        _mm256_sub_ps(_mm256_setzero_ps(), s)
    });
    let s0 = sym_times(&sigma, &r0);
    let s1 = sym_times(&sigma, &r1);
    let a = _mm256_add_ps(dot3(&r0, &s0), set(DILATION));
    let b = dot3(&r0, &s1);
    let c = _mm256_add_ps(dot3(&r1, &s1), set(DILATION));
    let det = _mm256_fmsub_ps(a, c, _mm256_mul_ps(b, b));
    live = _mm256_and_ps(
        live,
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(det, _mm256_setzero_ps()),
            _mm256_cmp_ps::<_CMP_LT_OQ>(det, set(f32::INFINITY)),
        ),
    );
    let mean = [
        fma(ft, cs[0], set(v.half[0])),
        _mm256_sub_ps(set(v.half[1]), _mm256_mul_ps(ft, cs[1])),
    ];
    let cut = _mm256_min_ps(
        _mm256_mul_ps(set(2.0), ln(_mm256_div_ps(opacity, set(MIN_ALPHA)))),
        set(CUTOFF_SIGMAS * CUTOFF_SIGMAS),
    );
    let ext = [
        _mm256_sqrt_ps(_mm256_mul_ps(cut, a)),
        _mm256_sqrt_ps(_mm256_mul_ps(cut, c)),
    ];
    // Pixel k has its centre at k + ½; NaN goes to the second operand, as in `project`.
    let lo: [V; 2] = std::array::from_fn(|k| {
        let e = _mm256_sub_ps(_mm256_sub_ps(mean[k], ext[k]), set(0.5));
        let e = _mm256_max_ps(_mm256_round_ps::<_MM_FROUND_TO_POS_INF>(e), set(0.0));
        _mm256_min_ps(e, set(v.size[k] as f32))
    });
    let hi: [V; 2] = std::array::from_fn(|k| {
        let e = _mm256_sub_ps(_mm256_add_ps(mean[k], ext[k]), set(0.5));
        let e = _mm256_min_ps(
            _mm256_round_ps::<_MM_FROUND_TO_NEG_INF>(e),
            set((v.size[k] - 1) as f32),
        );
        _mm256_max_ps(e, set(-1.0))
    });
    live = _mm256_and_ps(
        live,
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_LE_OQ>(lo[0], hi[0]),
            _mm256_cmp_ps::<_CMP_LE_OQ>(lo[1], hi[1]),
        ),
    );
    let norm = _mm256_sqrt_ps(dot3(&rel, &rel));
    let mut dir = rel.map(|x| _mm256_div_ps(x, norm));
    if cloud.sh_degree > 0 {
        let (r, ok) = polar_rotation(&f);
        live = _mm256_and_ps(live, ok);
        dir = std::array::from_fn(|j| {
            fma(
                r[j],
                dir[0],
                fma(r[3 + j], dir[1], _mm256_mul_ps(r[6 + j], dir[2])),
            )
        });
    }
    let live = _mm256_movemask_ps(live) as u32;
    if live == 0 {
        out.fill(Projected::culled());
        return;
    }
    let inv_det = _mm256_div_ps(set(1.0), det);
    let ca = _mm256_mul_ps(c, inv_det);
    let cb = _mm256_sub_ps(_mm256_setzero_ps(), _mm256_mul_ps(b, inv_det));
    let cc = _mm256_mul_ps(a, inv_det);
    let basis = store(&basis(dir));
    let (mean, conic) = (store(&mean), store(&[ca, cb, cc]));
    let [opacity, cut, depth] = store(&[opacity, cut, t]);
    let (lo, hi) = (store_i32(&lo), store_i32(&hi));
    let n = (cloud.sh_degree + 1) * (cloud.sh_degree + 1);
    for (l, o) in out.iter_mut().enumerate() {
        if live & (1 << l) == 0 {
            *o = Projected::culled();
            continue;
        }
        let b: [f32; SH_COEFFS] = std::array::from_fn(|k| basis[k][l]);
        *o = Projected {
            mean: [mean[0][l], mean[1][l]],
            conic: [conic[0][l], conic[1][l], conic[2][l]],
            opacity: opacity[l],
            cut: cut[l],
            colour: colour(&cloud.sh[first + l], &b, n),
            depth: depth[l],
            x0: lo[0][l],
            x1: hi[0][l],
            y0: lo[1][l],
            y1: hi[1][l],
        };
    }
}

/// `max(0, 0.5 + Σ_{k<n} b_k sh_k)` per channel (one splat).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn colour(sh: &[[f32; 3]; SH_COEFFS], b: &[f32; SH_COEFFS], n: usize) -> [f32; 3] {
    let mut c = [0.5f32; 3];
    for (bk, shk) in b.iter().zip(sh).take(n) {
        for ch in 0..3 {
            c[ch] += bk * shk[ch];
        }
    }
    c.map(|v| v.max(0.0))
}

/// `Σ = F Σ₀ Fᵀ` as (xx, yy, zz, xy, xz, yz) for F row-major and Σ₀ as (xx, yy, zz, xy, xz, yz).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn push_forward(f: &[V; 9], s: &[V; 6]) -> [V; 6] {
    let m = [[s[0], s[3], s[4]], [s[3], s[1], s[5]], [s[4], s[5], s[2]]];
    // (F Σ₀)[i][j].
    let fs: [[V; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            fma(
                f[3 * i],
                m[0][j],
                fma(f[3 * i + 1], m[1][j], _mm256_mul_ps(f[3 * i + 2], m[2][j])),
            )
        })
    });
    let e = |i: usize, j: usize| {
        fma(
            fs[i][0],
            f[3 * j],
            fma(
                fs[i][1],
                f[3 * j + 1],
                _mm256_mul_ps(fs[i][2], f[3 * j + 2]),
            ),
        )
    };
    [e(0, 0), e(1, 1), e(2, 2), e(0, 1), e(0, 2), e(1, 2)]
}

/// `Σ r` for Σ symmetric as (xx, yy, zz, xy, xz, yz).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn sym_times(s: &[V; 6], r: &[V; 3]) -> [V; 3] {
    let row = |d: V, e: V, g: V| fma(d, r[0], fma(e, r[1], _mm256_mul_ps(g, r[2])));
    [
        row(s[0], s[3], s[4]),
        row(s[3], s[1], s[5]),
        row(s[4], s[5], s[2]),
    ]
}

/// `a · b`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn dot3(a: &[V; 3], b: &[V; 3]) -> V {
    fma(a[0], b[0], fma(a[1], b[1], _mm256_mul_ps(a[2], b[2])))
}

/// ln x for finite x > 0: x = 2ᵉ m with m ∈ [√½, √2), ln m = 2 atanh s with
/// s = (m − 1)/(m + 1) (|s| ≤ 0.172) by its series to s⁹ (truncation below 1e-9).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn ln(x: V) -> V {
    let bits = _mm256_castps_si256(x);
    let mant = _mm256_castsi256_ps(_mm256_or_si256(
        _mm256_and_si256(bits, _mm256_set1_epi32(0x007f_ffff)),
        _mm256_set1_epi32(0x3f80_0000),
    ));
    let e = _mm256_sub_epi32(_mm256_srli_epi32::<23>(bits), _mm256_set1_epi32(127));
    let big = _mm256_cmp_ps::<_CMP_GE_OQ>(mant, set(std::f32::consts::SQRT_2));
    let m = _mm256_blendv_ps(mant, _mm256_mul_ps(mant, set(0.5)), big);
    let e = _mm256_add_ps(_mm256_cvtepi32_ps(e), _mm256_and_ps(big, set(1.0)));
    let s = _mm256_div_ps(_mm256_sub_ps(m, set(1.0)), _mm256_add_ps(m, set(1.0)));
    let s2 = _mm256_mul_ps(s, s);
    let series = [1.0 / 9.0, 1.0 / 7.0, 1.0 / 5.0, 1.0 / 3.0, 1.0]
        .iter()
        .fold(_mm256_setzero_ps(), |acc, &k| fma(acc, s2, set(k)));
    fma(
        e,
        set(std::f32::consts::LN_2),
        _mm256_mul_ps(set(2.0), _mm256_mul_ps(s, series)),
    )
}

/// [`super::sh::polar_rotation`] on 8 lanes: each lane iterates until its own change falls
/// below the tolerance (then it is frozen) or the iterations run out. Also returns the lanes
/// (all bits set) where the scalar code would not have failed (singular or non-finite).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn polar_rotation(f: &[V; 9]) -> ([V; 9], V) {
    let all = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
    let (mut x, mut active, mut ok) = (*f, all, all);
    let abs = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    for _ in 0..POLAR_ITERATIONS {
        if _mm256_movemask_ps(active) == 0 {
            break;
        }
        let c = cofactors(&x);
        let det = fma(x[0], c[0], fma(x[1], c[1], _mm256_mul_ps(x[2], c[2])));
        let inv = _mm256_div_ps(set(1.0), det);
        let det_ok = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(det, abs), set(f32::INFINITY)),
            _mm256_cmp_ps::<_CMP_NEQ_OQ>(det, _mm256_setzero_ps()),
        );
        let mut change = _mm256_setzero_ps();
        let next: [V; 9] = std::array::from_fn(|i| {
            let n = _mm256_mul_ps(set(0.5), fma(c[i], inv, x[i]));
            let d = _mm256_sub_ps(n, x[i]);
            change = fma(d, d, change);
            n
        });
        let good = _mm256_and_ps(
            det_ok,
            _mm256_cmp_ps::<_CMP_LT_OQ>(change, set(f32::INFINITY)),
        );
        ok = _mm256_andnot_ps(_mm256_andnot_ps(good, active), ok);
        let step = _mm256_and_ps(active, good);
        x = std::array::from_fn(|i| _mm256_blendv_ps(x[i], next[i], step));
        let converged = _mm256_cmp_ps::<_CMP_LT_OQ>(change, set(POLAR_TOLERANCE * POLAR_TOLERANCE));
        active = _mm256_andnot_ps(converged, step);
    }
    (x, ok)
}

/// The cofactor matrix of a row-major 3×3 (`A⁻ᵀ = C / det A`).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn cofactors(a: &[V; 9]) -> [V; 9] {
    let m = |p: usize, q: usize, r: usize, s: usize| {
        _mm256_fmsub_ps(a[p], a[q], _mm256_mul_ps(a[r], a[s]))
    };
    [
        m(4, 8, 5, 7),
        m(5, 6, 3, 8),
        m(3, 7, 4, 6),
        m(2, 7, 1, 8),
        m(0, 8, 2, 6),
        m(1, 6, 0, 7),
        m(1, 5, 2, 4),
        m(2, 3, 0, 5),
        m(0, 4, 1, 3),
    ]
}

/// [`super::sh::basis`] at degree 3 on 8 lanes (d unit).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn basis(d: [V; 3]) -> [V; SH_COEFFS] {
    let [x, y, z] = d;
    let mul = |a: V, b: V| _mm256_mul_ps(a, b);
    let k = set;
    let (xx, yy, zz) = (mul(x, x), mul(y, y), mul(z, z));
    let xx_yy = _mm256_add_ps(xx, yy);
    // 4zz − xx − yy, 2zz − xx − yy.
    let z4 = fma(k(4.0), zz, _mm256_sub_ps(_mm256_setzero_ps(), xx_yy));
    let z2 = fma(k(2.0), zz, _mm256_sub_ps(_mm256_setzero_ps(), xx_yy));
    [
        k(C0),
        mul(k(-C1), y),
        mul(k(C1), z),
        mul(k(-C1), x),
        mul(k(C2[0]), mul(x, y)),
        mul(k(C2[1]), mul(y, z)),
        mul(k(C2[2]), z2),
        mul(k(C2[3]), mul(x, z)),
        mul(k(C2[4]), _mm256_sub_ps(xx, yy)),
        mul(
            k(C3[0]),
            mul(y, fma(k(3.0), xx, _mm256_sub_ps(_mm256_setzero_ps(), yy))),
        ),
        mul(k(C3[1]), mul(mul(x, y), z)),
        mul(k(C3[2]), mul(y, z4)),
        mul(k(C3[3]), mul(z, fma(k(-3.0), xx_yy, mul(k(2.0), zz)))),
        mul(k(C3[4]), mul(x, z4)),
        mul(k(C3[5]), mul(z, _mm256_sub_ps(xx, yy))),
        mul(k(C3[6]), mul(x, fma(k(-3.0), yy, xx))),
    ]
}
