//! Real spherical harmonics up to degree 3 (the constants and signs of the Inria 3DGS code),
//! and the rotation of a deformation gradient that carries view directions back to rest space.

use super::SH_COEFFS;

pub(super) const C0: f32 = 0.282_094_8;
pub(super) const C1: f32 = 0.488_602_5;
pub(super) const C2: [f32; 5] = [
    1.092_548_4,
    -1.092_548_4,
    0.315_391_57,
    -1.092_548_4,
    0.546_274_2,
];
pub(super) const C3: [f32; 7] = [
    -0.590_043_6,
    2.890_611_4,
    -0.457_045_8,
    0.373_176_3,
    -0.457_045_8,
    1.445_305_7,
    -0.590_043_6,
];

/// Polar-decomposition iterations at most, and the change (Frobenius) below which they stop.
pub(super) const POLAR_ITERATIONS: usize = 8;
pub(super) const POLAR_TOLERANCE: f32 = 1e-5;

/// The SH basis `Y_k(d)` for k < (degree + 1)² at the unit direction d; higher entries 0.
#[inline(always)]
pub fn basis(d: [f32; 3], degree: usize) -> [f32; SH_COEFFS] {
    let [x, y, z] = d;
    let mut b = [0.0; SH_COEFFS];
    b[0] = C0;
    if degree >= 1 {
        b[1] = -C1 * y;
        b[2] = C1 * z;
        b[3] = -C1 * x;
    }
    if degree >= 2 {
        let (xx, yy, zz) = (x * x, y * y, z * z);
        b[4] = C2[0] * x * y;
        b[5] = C2[1] * y * z;
        b[6] = C2[2] * (2.0 * zz - xx - yy);
        b[7] = C2[3] * x * z;
        b[8] = C2[4] * (xx - yy);
        if degree >= 3 {
            b[9] = C3[0] * y * (3.0 * xx - yy);
            b[10] = C3[1] * x * y * z;
            b[11] = C3[2] * y * (4.0 * zz - xx - yy);
            b[12] = C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
            b[13] = C3[4] * x * (4.0 * zz - xx - yy);
            b[14] = C3[5] * z * (xx - yy);
            b[15] = C3[6] * x * (xx - 3.0 * yy);
        }
    }
    b
}

/// The colour `max(0, 0.5 + Σ_k sh[k] Y_k(d))` per channel, d a unit direction.
#[inline(always)]
pub fn colour(sh: &[[f32; 3]; SH_COEFFS], d: [f32; 3], degree: usize) -> [f32; 3] {
    let b = basis(d, degree);
    let n = (degree + 1) * (degree + 1);
    let mut c = [0.5f32; 3];
    for (bk, shk) in b.iter().zip(sh).take(n) {
        for ch in 0..3 {
            c[ch] += bk * shk[ch];
        }
    }
    c.map(|v| v.max(0.0))
}

/// The rotation R of the polar decomposition `F = R U` (F row-major, `det F > 0`), by Newton's
/// iteration `X ← ½(X + X⁻ᵀ)` (quadratic convergence; a few steps for the stretches of elastic
/// objects); `None` when F is singular or the iteration meets a non-finite value.
#[inline(always)]
pub fn polar_rotation(f: &[f32; 9]) -> Option<[f32; 9]> {
    let mut x = *f;
    for _ in 0..POLAR_ITERATIONS {
        let inv_t = inverse_transpose(&x)?;
        let mut change = 0.0f32;
        let next: [f32; 9] = std::array::from_fn(|i| {
            let v = 0.5 * (x[i] + inv_t[i]);
            change += (v - x[i]) * (v - x[i]);
            v
        });
        x = next;
        if !change.is_finite() {
            return None;
        }
        if change < POLAR_TOLERANCE * POLAR_TOLERANCE {
            break;
        }
    }
    Some(x)
}

/// `A⁻ᵀ` of a row-major 3×3, `None` when singular.
#[inline(always)]
fn inverse_transpose(a: &[f32; 9]) -> Option<[f32; 9]> {
    // Cofactor matrix C: A⁻ᵀ = C / det.
    let c = [
        a[4] * a[8] - a[5] * a[7],
        a[5] * a[6] - a[3] * a[8],
        a[3] * a[7] - a[4] * a[6],
        a[2] * a[7] - a[1] * a[8],
        a[0] * a[8] - a[2] * a[6],
        a[1] * a[6] - a[0] * a[7],
        a[1] * a[5] - a[2] * a[4],
        a[2] * a[3] - a[0] * a[5],
        a[0] * a[4] - a[1] * a[3],
    ];
    let det = a[0] * c[0] + a[1] * c[1] + a[2] * c[2];
    let inv = 1.0 / det;
    (det.is_finite() && det != 0.0).then(|| c.map(|v| v * inv))
}

/// `Rᵀ d` for a row-major rotation R.
#[inline(always)]
pub fn rotate_back(r: &[f32; 9], d: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|j| r[j] * d[0] + r[3 + j] * d[1] + r[6 + j] * d[2])
}
