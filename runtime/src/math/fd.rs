//! Central finite differences, the one helper that every derivative test calls.
//!
//! Step: `h = step · max(1, |x_i|)` per coordinate; the truncation error is O(h²), the
//! round-off error O(ε/h), so `step ≈ 1e-5` balances them for smooth f64 functions.

/// Gradient of a scalar function by central differences: `g_i ≈ (f(x + h e_i) − f(x − h e_i)) / 2h`.
pub fn approximate_gradient(f: impl Fn(&[f64]) -> f64, x: &[f64], step: f64) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|i| {
            let h = step * x[i].abs().max(1.0);
            xp[i] = x[i] + h;
            let fp = f(&xp);
            xp[i] = x[i] - h;
            let fm = f(&xp);
            xp[i] = x[i];
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

/// Jacobian of a vector function by central differences, row-major `m × n` with
/// `J[i·n + j] ≈ ∂f_i/∂x_j` (m = output length, n = `x.len()`).
pub fn approximate_jacobian(f: impl Fn(&[f64]) -> Vec<f64>, x: &[f64], step: f64) -> Vec<f64> {
    let n = x.len();
    let mut xp = x.to_vec();
    let mut columns = Vec::with_capacity(n);
    for j in 0..n {
        let h = step * x[j].abs().max(1.0);
        xp[j] = x[j] + h;
        let fp = f(&xp);
        xp[j] = x[j] - h;
        let fm = f(&xp);
        xp[j] = x[j];
        columns.push(
            fp.iter()
                .zip(&fm)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect::<Vec<_>>(),
        );
    }
    let m = columns.first().map_or(0, Vec::len);
    let mut jac = vec![0.0; m * n];
    for (j, col) in columns.iter().enumerate() {
        for i in 0..m {
            jac[i * n + j] = col[i];
        }
    }
    jac
}

/// Largest entry-wise error relative to the largest magnitude of `reference`
/// (with a floor of `tiny` to allow all-zero references).
pub fn relative_error(value: &[f64], reference: &[f64], tiny: f64) -> f64 {
    assert_eq!(value.len(), reference.len());
    let scale = reference.iter().fold(tiny, |m, v| m.max(v.abs()));
    value
        .iter()
        .zip(reference)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
        / scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_and_jacobian_of_known_functions() {
        let f = |x: &[f64]| x[0] * x[0] * x[1] + x[1].sin();
        let x = [0.7, -1.3];
        let g = approximate_gradient(f, &x, 1e-5);
        let exact = [2.0 * x[0] * x[1], x[0] * x[0] + x[1].cos()];
        assert!(relative_error(&g, &exact, 1e-12) < 1e-8);
        let v = |x: &[f64]| vec![x[0] * x[1], x[0] + 3.0 * x[1]];
        let j = approximate_jacobian(v, &x, 1e-5);
        assert!(relative_error(&j, &[x[1], x[0], 1.0, 3.0], 1e-12) < 1e-8);
    }
}
