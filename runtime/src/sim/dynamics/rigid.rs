//! The rigid frame of a free body: its state in SI units, the rotation maps of SO(3) and the
//! world positions of IPs (with their Jacobians) at the step unknowns.

use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3};

use super::Simulator;
use super::step::StepFrame;

/// Rigid-body state in SI units.
#[derive(Clone, Debug)]
pub(super) struct Rigid {
    /// Centre of mass, m.
    pub(super) c: Vector3<f64>,
    pub(super) v: Vector3<f64>,
    pub(super) a: Vector3<f64>,
    pub(super) rotation: UnitQuaternion<f64>,
    /// Angular momentum, kg·m²/s, world axes.
    pub(super) momentum: Vector3<f64>,
}

impl Rigid {
    /// At rest with the centre of mass at `c` (m).
    pub(super) fn at_rest(c: Vector3<f64>) -> Self {
        Rigid {
            c,
            v: Vector3::zeros(),
            a: Vector3::zeros(),
            rotation: UnitQuaternion::identity(),
            momentum: Vector3::zeros(),
        }
    }
}

/// Skew-symmetric cross-product matrix `[a]×`.
fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Left Jacobian of SO(3): `d(exp(θ) b)/dθ = −[exp(θ) b]× J_l(θ)`.
fn left_jacobian(theta: &Vector3<f64>) -> Matrix3<f64> {
    let t = theta.norm();
    let k = skew(theta);
    let (a, b) = if t < 1e-4 {
        (0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0)
    } else {
        ((1.0 - t.cos()) / (t * t), (t - t.sin()) / (t * t * t))
    };
    Matrix3::identity() + k * a + k * k * b
}

impl Simulator {
    pub(super) fn world_inertia(&self) -> Matrix3<f64> {
        let r = self.rigid.rotation.to_rotation_matrix().into_inner();
        r * self.body_inertia * r.transpose()
    }

    /// World position (m) of IP k and its Jacobian (3 × dims) at the unknowns `y`.
    pub(super) fn ip_position(
        &self,
        k: usize,
        y: &DVector<f64>,
        sf: &StepFrame,
        jacobian: bool,
    ) -> (Vector3<f64>, Option<DMatrix<f64>>) {
        let u = self.displacement(k, &y.as_slice()[..self.r]);
        let n = self.dims();
        if !self.free {
            let x = self.rigid.c + self.offsets[k] + u;
            let jac = jacobian.then(|| {
                let mut j = DMatrix::zeros(3, n);
                for m in 0..self.r {
                    j.column_mut(m).copy_from(&self.mode_displacement(k, m));
                }
                j
            });
            return (x, jac);
        }
        let c = Vector3::new(y[self.r], y[self.r + 1], y[self.r + 2]);
        let theta = Vector3::new(y[self.r + 3], y[self.r + 4], y[self.r + 5]);
        let rot = (UnitQuaternion::from_scaled_axis(theta) * sf.r_n)
            .to_rotation_matrix()
            .into_inner();
        let arm = rot * (self.offsets[k] + u);
        let x = c + arm;
        let jac = jacobian.then(|| {
            let mut j = DMatrix::zeros(3, n);
            for m in 0..self.r {
                j.column_mut(m)
                    .copy_from(&(rot * self.mode_displacement(k, m)));
            }
            j.view_mut((0, self.r), (3, 3))
                .copy_from(&Matrix3::identity());
            j.view_mut((0, self.r + 3), (3, 3))
                .copy_from(&(-skew(&arm) * left_jacobian(&theta)));
            j
        });
        (x, jac)
    }
}
