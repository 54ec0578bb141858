//! Each IP's local map from deformed to rest space (linear and quadratic, see
//! [`crate::warp`]) and the small dense helpers it needs.

use nalgebra::{Matrix3, Vector3};

use super::MIN_DETERMINANT;
use super::deformer::DeformedIp;

/// Power iterations for the largest singular value of F (only bounds the search radius; 8
/// steps on FᵀF overestimate nothing and underestimate by < 1% for the stretches seen here).
const SINGULAR_VALUE_ITERATIONS: usize = 8;

/// An IP as the warp stores it: deformed data plus `F⁻¹` and the j↔l-symmetrised ∇F.
#[derive(Clone, Copy, Debug)]
pub(super) struct WarpIp {
    pub(super) position: [f32; 3],
    pub(super) displacement: [f32; 3],
    f: [f32; 9],
    /// F⁻¹ at `3c + j`; all zero when `det F ≤ MIN_DETERMINANT` (the IP explains nothing).
    f_inv: [f32; 9],
    /// `½(∇F[c][j][l] + ∇F[c][l][j])` at `9c + 3j + l`.
    grad_f: [f32; 27],
    pub(super) invertible: bool,
    /// `‖F⁻¹‖_F` of the stored `f_inv` (an upper bound on `‖F⁻¹‖₂`), rounded up; 0 when not
    /// invertible.
    inv_norm: f32,
    /// `‖∇F‖_F` of the symmetrised ∇F (bounds `|(∇F·q) q| ≤ ‖∇F‖_F |q|²`), rounded up.
    curvature: f32,
}

impl WarpIp {
    pub(super) fn new(ip: &DeformedIp) -> Self {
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
        let f_inv: [f32; 9] = inv.map_or([0.0; 9], |m| {
            std::array::from_fn(|i| m[(i / 3, i % 3)] as f32)
        });
        let frobenius = |v: &[f32]| v.iter().map(|&a| (a as f64).powi(2)).sum::<f64>().sqrt();
        WarpIp {
            position: ip.position,
            displacement: ip.displacement,
            f: ip.f,
            inv_norm: (frobenius(&f_inv) * (1.0 + 1e-6)) as f32,
            curvature: (frobenius(&grad_f) * (1.0 + 1e-6)) as f32,
            f_inv,
            grad_f,
            invertible: inv.is_some(),
        }
    }

    /// A bound on `|q − q_lin|` between the linear solution [`Self::linear`] of `d` and any
    /// solution q of the quadratic map that the warp accepts (`|q| ≤ trust`, `|g(q)| ≤ tol`,
    /// or the linear fallback): `q − F⁻¹d = F⁻¹(g − ½(∇F·q)q)`, so
    /// `|q − F⁻¹d| ≤ ‖F⁻¹‖ (tol + ½‖∇F‖_F trust²)`, plus the f32 rounding of the stored F⁻¹
    /// (relative 2⁻²⁴, bounded by 1e-7 |d|).
    pub(super) fn quadratic_deviation(&self, d_len: f64, trust: f64, tol: f64) -> f64 {
        let curvature = self.curvature as f64;
        self.inv_norm as f64 * (tol + 0.5 * curvature * trust * trust + 1e-7 * d_len)
    }

    pub(super) fn linear(&self, d: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|c| (0..3).map(|j| self.f_inv[3 * c + j] as f64 * d[j]).sum())
    }

    /// F and the symmetrised ∇F widened to f64 once per solve (each Newton step reads them).
    #[inline]
    fn expansion(&self) -> Expansion {
        Expansion {
            f: self.f.map(f64::from),
            grad_f: self.grad_f.map(f64::from),
        }
    }

    /// `g(q) = F q + ½ (∇F·q) q − d` and its Jacobian `J[c][m]` (see the module docs).
    #[cfg(test)]
    pub(super) fn residual_and_jacobian(
        &self,
        q: [f64; 3],
        d: [f64; 3],
    ) -> ([f64; 3], [[f64; 3]; 3]) {
        let e = self.expansion();
        let sq = e.grad_f_times(q);
        (e.residual(q, d, &sq), e.jacobian(&sq))
    }

    /// Newton from the linear solution; `None` when it does not converge (see the fallback).
    /// The Jacobian is formed only for the steps taken.
    /// `q_lin` is the linear solution [`Self::linear`] of `d`.
    pub(super) fn quadratic(
        &self,
        q_lin: [f64; 3],
        d: [f64; 3],
        tol: f64,
        iterations: usize,
    ) -> Option<[f64; 3]> {
        let e = self.expansion();
        let mut q = q_lin;
        for _ in 0..=iterations {
            let sq = e.grad_f_times(q);
            let g = e.residual(q, d, &sq);
            if norm(g) <= tol {
                return Some(q);
            }
            let step = solve3(&e.jacobian(&sq), g)?;
            (0..3).for_each(|c| q[c] -= step[c]);
            if !q.iter().all(|v| v.is_finite()) {
                return None;
            }
        }
        None
    }
}

/// An IP's `F` (`3c + j`) and symmetrised `∇F` (`9c + 3j + l`) in f64, for a Newton solve.
struct Expansion {
    f: [f64; 9],
    grad_f: [f64; 27],
}

impl Expansion {
    /// `(∇F·q)[c][j] = Σ_l ∇F[c][j][l] q_l` (symmetrised ∇F), shared by g and J.
    #[inline]
    fn grad_f_times(&self, q: [f64; 3]) -> [[f64; 3]; 3] {
        std::array::from_fn(|c| {
            std::array::from_fn(|j| {
                let s = &self.grad_f[9 * c + 3 * j..9 * c + 3 * j + 3];
                (0..3).map(|l| s[l] * q[l]).sum()
            })
        })
    }

    /// `g(q) = F q + ½ (∇F·q) q − d` from `sq = ∇F·q`.
    #[inline]
    fn residual(&self, q: [f64; 3], d: [f64; 3], sq: &[[f64; 3]; 3]) -> [f64; 3] {
        std::array::from_fn(|c| {
            let mut gc = -d[c];
            for j in 0..3 {
                gc += (self.f[3 * c + j] + 0.5 * sq[c][j]) * q[j];
            }
            gc
        })
    }

    /// `J[c][m] = F[c][m] + (∇F·q)[c][m]` from `sq = ∇F·q`.
    #[inline]
    fn jacobian(&self, sq: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
        std::array::from_fn(|c| std::array::from_fn(|j| self.f[3 * c + j] + sq[c][j]))
    }
}

pub(super) fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Solves `a s = b` by the adjugate; `None` when `|det a| ≤` [`MIN_DETERMINANT`].
pub(super) fn solve3(a: &[[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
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
pub(super) fn max_stretch(f: &[f32; 9]) -> f64 {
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
