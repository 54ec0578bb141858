//! Material overrides of a scene object, applied to its loaded model.
//!
//! - `stiffness_scale` s_k multiplies every IP's μ and λ: the reduced forces, the rest tangent
//!   and the eigenvalues scale by s_k (the mode shapes, M-orthonormal, stay).
//! - `density_scale` s_ρ multiplies every IP's density, the body's mass and inertia; the modes
//!   stay M-orthonormal only if rescaled by `1/√s_ρ` (displacements, gradients and Hessians,
//!   f32), and the eigenvalues `ω²` divide by s_ρ.

use pienerf_runtime::ReducedModel;

/// Applies the overrides to `model` (both factors positive; 1 leaves it unchanged).
pub fn scale(model: &mut ReducedModel, stiffness: f64, density: f64) {
    if stiffness != 1.0 {
        model.ips.mu.iter_mut().for_each(|m| *m *= stiffness);
        model.ips.lambda.iter_mut().for_each(|l| *l *= stiffness);
        model
            .modes
            .eigenvalues
            .iter_mut()
            .for_each(|e| *e *= stiffness);
    }
    if density != 1.0 {
        model.ips.density.iter_mut().for_each(|d| *d *= density);
        model.rigid.mass *= density;
        model
            .rigid
            .inertia
            .iter_mut()
            .flatten()
            .for_each(|i| *i *= density);
        let s = (1.0 / density.sqrt()) as f32;
        let modes = &mut model.modes;
        for data in [
            &mut modes.displacement,
            &mut modes.gradient,
            &mut modes.hessian,
        ] {
            data.iter_mut().for_each(|v| *v *= s);
        }
        modes.eigenvalues.iter_mut().for_each(|e| *e /= density);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::model::testing::synthetic;

    #[test]
    fn stiffness_and_density_scale_the_frequencies_by_their_root_ratio() {
        let base = synthetic(40, 4, 7);
        let mut m = base.clone();
        scale(&mut m, 5.0, 2.0);
        for (a, b) in base.modes.eigenvalues.iter().zip(&m.modes.eigenvalues) {
            assert!((b - a * 2.5).abs() <= 1e-12 * a.abs().max(1.0));
        }
        assert!((m.rigid.mass - 2.0 * base.rigid.mass).abs() < 1e-12 * base.rigid.mass);
        let mass = |m: &ReducedModel, mode: usize| -> f64 {
            (0..m.ips.len())
                .map(|k| {
                    let d = m.modes.displacement(k, mode);
                    let n2: f64 = d.iter().map(|&x| (x as f64).powi(2)).sum();
                    m.ips.density[k] * m.ips.volume[k] * n2
                })
                .sum()
        };
        let last = m.modes.count() - 1;
        assert!((mass(&m, last) - mass(&base, last)).abs() <= 1e-5 * mass(&base, last));
    }
}
