//! Per-mode discretisation error estimate: two kernel counts on the same IPs, Richardson
//! extrapolation.
//!
//! # Method
//! The build's kernel count K (kernel spacing h ∝ K^(−1/3)) is solved again at the coarser
//! count K_c = K / [`COARSE_RATIO`] on the same integration points (same volume, same
//! quadrature). Meshless Galerkin frequencies converge from above (the discrete space is a
//! subspace: too stiff), f_K − f_∞ ≈ C h^p, so with r = h_c / h = (K / K_c)^(1/3)
//!
//! f_∞ ≈ f_K − (f_c − f_K) / (r^p − 1),  estimate = |f_K − f_∞| / f_∞.
//!
//! The coarse level coarsens the whole spacing field: K_c = K / [`COARSE_RATIO`] and the
//! kernels across thin parts κ_c = κ / [`COARSE_RATIO`]^(1/3) (thin parts are placed by κ, not
//! by K, so without this a neck or limb has the same kernels at both levels and its error is
//! invisible to the difference).
//!
//! A second, geometric term covers what the kernels cannot see: the IP sampling of the shape.
//! For a mesh scene the enclosed volume V is known; the IPs' total volume V_ip differs from it
//! where the IP grid resolves a thin part badly (a plate 3.4 IP spacings thick loses 4% of its
//! volume and its bending frequencies drop by about as much: f ∝ thickness). The estimate of
//! every elastic mode is √(e_K² + g²) with g = |V_ip − V| / V ([`geometric_error`]).
//!
//! The order p is not observed (that needs a third level); it is [`ASSUMED_ORDER`], calibrated
//! on the validation set (`tests/data/validation`, docs/BENCHMARKS.md §17). Modes are
//! matched by sorting: the i-th frequency of one level against the i-th of the other, so a
//! near-degenerate pair is compared as a sorted pair. Rigid modes get 0.

/// K / K_c of the coarse level: 2 (h_c / h = 2^(1/3) ≈ 1.26).
pub const COARSE_RATIO: f64 = 2.0;

/// Convergence order p in h of the frequencies, f − f_∞ ∝ h^p, assumed by the extrapolation:
/// 1, calibrated on the validation set (observed between 400 and 800 kernels: p ≈ 0.9 on the
/// dumbbell, 1.3 on the quadruped; docs/BENCHMARKS.md §17).
pub const ASSUMED_ORDER: f64 = 1.0;

/// Kernel count of the coarse level for a build with `kernels` kernels (at least 1).
pub fn coarse_kernel_count(kernels: usize) -> usize {
    ((kernels as f64 / COARSE_RATIO).round() as usize).max(1)
}

/// κ of the coarse level for a build with κ = `kappa` kernels across thin parts.
pub fn coarse_kernels_across_thickness(kappa: f64) -> f64 {
    kappa / COARSE_RATIO.cbrt()
}

/// The geometric term g = |V_ip − V| / V: `ip_volume` the IPs' total volume, `shape_volume`
/// the shape's exact volume (same units), `None` where the scene has no exact volume (then 0).
pub fn geometric_error(ip_volume: f64, shape_volume: Option<f64>) -> f64 {
    match shape_volume {
        Some(v) if v > 0.0 => (ip_volume - v).abs() / v,
        _ => 0.0,
    }
}

/// Relative error estimate per mode.
///
/// `fine_hz` and `coarse_hz` are the frequencies (Hz) of the two levels (any order; both are
/// sorted), `fine_kernels` and `coarse_kernels` their kernel counts, `rigid` the number of
/// rigid modes (the lowest `rigid` sorted entries, estimate 0), `order` the assumed p,
/// `geometric` the geometric term g (combined as √(e² + g²) on the elastic modes).
/// Returns one estimate per entry of `fine_hz`, aligned with `fine_hz` as given; entries with
/// no coarse counterpart (the coarse level found fewer modes) are `f64::NAN`.
pub fn relative_error(
    fine_hz: &[f64],
    coarse_hz: &[f64],
    fine_kernels: usize,
    coarse_kernels: usize,
    rigid: usize,
    order: f64,
    geometric: f64,
) -> Vec<f64> {
    let ratio = (fine_kernels as f64 / coarse_kernels.max(1) as f64).cbrt();
    let gain = ratio.powf(order) - 1.0;
    let mut rank: Vec<usize> = (0..fine_hz.len()).collect();
    rank.sort_by(|&a, &b| fine_hz[a].total_cmp(&fine_hz[b]));
    let mut coarse = coarse_hz.to_vec();
    coarse.sort_by(f64::total_cmp);
    let mut out = vec![f64::NAN; fine_hz.len()];
    for (sorted, &i) in rank.iter().enumerate() {
        out[i] = if sorted < rigid {
            0.0
        } else if let Some(&fc) = coarse.get(sorted) {
            extrapolated_error(fine_hz[i], fc, gain).hypot(geometric)
        } else {
            f64::NAN
        };
    }
    out
}

/// |f − f_∞| / f_∞ with f_∞ = f − (f_c − f) / gain, `gain` = r^p − 1 > 0.
fn extrapolated_error(fine: f64, coarse: f64, gain: f64) -> f64 {
    let correction = (coarse - fine) / gain;
    let limit = fine - correction;
    if limit > 0.0 {
        correction.abs() / limit
    } else {
        f64::INFINITY
    }
}

/// Largest estimate over the elastic modes (NaN entries count as infinite), 0 when there are
/// none.
pub fn worst(estimates: &[f64]) -> f64 {
    estimates
        .iter()
        .map(|&e| if e.is_nan() { f64::INFINITY } else { e })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sequence f(h) = f∞ (1 + c h^p) is extrapolated exactly when the assumed order is p.
    #[test]
    fn exact_on_a_power_law() {
        let (f_inf, c, p) = (3.0, 0.8, 2.0);
        let f = |k: f64| f_inf * (1.0 + c * k.powf(-1.0 / 3.0).powf(p));
        let fine = [0.0, f(800.0), 2.0 * f(800.0)];
        let coarse = [0.0, f(400.0), 2.0 * f(400.0)];
        let est = relative_error(&fine, &coarse, 800, 400, 1, p, 0.0);
        let truth = (f(800.0) - f_inf) / f_inf;
        assert_eq!(est[0], 0.0);
        for e in &est[1..] {
            assert!((e - truth).abs() < 1e-12 * truth.max(1.0), "{e} vs {truth}");
        }
    }

    /// Estimates stay aligned with the caller's order and rigid modes are the lowest ones.
    #[test]
    fn aligned_with_unsorted_input() {
        let fine = [5.0, 0.0, 2.0];
        let coarse = [2.1, 0.0, 5.5];
        let est = relative_error(&fine, &coarse, 800, 400, 1, 2.0, 0.0);
        assert_eq!(est[1], 0.0);
        assert!(est[0] > est[2] && est[2] > 0.0, "{est:?}");
    }

    /// The geometric term adds in quadrature to the elastic modes only.
    #[test]
    fn geometric_term_in_quadrature() {
        let g = geometric_error(0.96, Some(1.0));
        assert!((g - 0.04).abs() < 1e-12);
        assert_eq!(geometric_error(0.96, None), 0.0);
        let est = relative_error(&[0.0, 1.0], &[0.0, 1.0], 800, 400, 1, 2.0, g);
        assert_eq!(est[0], 0.0);
        assert!((est[1] - 0.04).abs() < 1e-12, "{est:?}");
        assert!(coarse_kernels_across_thickness(2.0) < 2.0);
    }

    #[test]
    fn missing_coarse_modes_are_nan_and_worst_is_infinite() {
        let est = relative_error(&[0.0, 1.0, 2.0], &[0.0, 1.1], 800, 400, 1, 2.0, 0.0);
        assert!(est[2].is_nan());
        assert_eq!(worst(&est), f64::INFINITY);
        assert_eq!(coarse_kernel_count(801), 401);
    }
}
