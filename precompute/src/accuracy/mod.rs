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
//! The order p is not observed (that needs a third level); it is [`ASSUMED_ORDER`], calibrated
//! on the validation set (`tests/data/validation`, docs/BENCHMARKS.md "Accuracy"). Modes are
//! matched by sorting: the i-th frequency of one level against the i-th of the other, so a
//! near-degenerate pair is compared as a sorted pair. Rigid modes get 0.

/// K / K_c of the coarse level: 2 (h_c / h = 2^(1/3) ≈ 1.26).
pub const COARSE_RATIO: f64 = 2.0;

/// Convergence order p in h of the frequencies, f − f_∞ ∝ h^p, assumed by the extrapolation
/// (calibrated on the validation set: see the module doc).
pub const ASSUMED_ORDER: f64 = 2.0;

/// Kernel count of the coarse level for a build with `kernels` kernels (at least 1).
pub fn coarse_kernel_count(kernels: usize) -> usize {
    ((kernels as f64 / COARSE_RATIO).round() as usize).max(1)
}

/// Relative error estimate per mode.
///
/// `fine_hz` and `coarse_hz` are the frequencies (Hz) of the two levels (any order; both are
/// sorted), `fine_kernels` and `coarse_kernels` their kernel counts, `rigid` the number of
/// rigid modes (the lowest `rigid` sorted entries, estimate 0), `order` the assumed p.
/// Returns one estimate per entry of `fine_hz`, aligned with `fine_hz` as given; entries with
/// no coarse counterpart (the coarse level found fewer modes) are `f64::NAN`.
pub fn relative_error(
    fine_hz: &[f64],
    coarse_hz: &[f64],
    fine_kernels: usize,
    coarse_kernels: usize,
    rigid: usize,
    order: f64,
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
            extrapolated_error(fine_hz[i], fc, gain)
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
        let est = relative_error(&fine, &coarse, 800, 400, 1, p);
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
        let est = relative_error(&fine, &coarse, 800, 400, 1, 2.0);
        assert_eq!(est[1], 0.0);
        assert!(est[0] > est[2] && est[2] > 0.0, "{est:?}");
    }

    #[test]
    fn missing_coarse_modes_are_nan_and_worst_is_infinite() {
        let est = relative_error(&[0.0, 1.0, 2.0], &[0.0, 1.1], 800, 400, 1, 2.0);
        assert!(est[2].is_nan());
        assert_eq!(worst(&est), f64::INFINITY);
        assert_eq!(coarse_kernel_count(801), 401);
    }
}
