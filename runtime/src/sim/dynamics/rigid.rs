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

/// The frame at some step unknowns: centre of mass c (m, world), rotation R, and for free
/// bodies the left Jacobian `J_l(θ)` of the rotation increment (identity otherwise). IP k is at
/// `c + R b_k(z)` (see the module docs of [`super`]).
#[derive(Clone, Copy, Debug)]
pub(super) struct Pose {
    pub(super) c: Vector3<f64>,
    pub(super) rot: Matrix3<f64>,
    pub(super) left_jacobian: Matrix3<f64>,
}

impl Simulator {
    pub(super) fn world_inertia(&self) -> Matrix3<f64> {
        let r = self.rigid.rotation.to_rotation_matrix().into_inner();
        r * self.body_inertia * r.transpose()
    }

    /// The pose at the step unknowns `y` of the step `sf` (pinned bodies: at rest).
    pub(super) fn pose_at(&self, y: &DVector<f64>, sf: &StepFrame) -> Pose {
        if !self.free {
            return self.pose_now();
        }
        let r = self.r;
        let theta = Vector3::new(y[r + 3], y[r + 4], y[r + 5]);
        Pose {
            c: Vector3::new(y[r], y[r + 1], y[r + 2]),
            rot: (UnitQuaternion::from_scaled_axis(theta) * sf.r_n)
                .to_rotation_matrix()
                .into_inner(),
            left_jacobian: left_jacobian(&theta),
        }
    }

    /// The pose of the current state.
    pub(super) fn pose_now(&self) -> Pose {
        let rot = if self.free {
            self.rigid.rotation.to_rotation_matrix().into_inner()
        } else {
            Matrix3::identity()
        };
        Pose {
            c: self.rigid.c,
            rot,
            left_jacobian: Matrix3::identity(),
        }
    }

    /// `R b_k(z)`: IP k's arm from the centre of mass (m, world) for the elastic coordinates
    /// `z` (`[r]`).
    pub(super) fn ip_arm(&self, k: usize, z: &[f64], pose: &Pose) -> Vector3<f64> {
        pose.rot * (self.offsets[k] + self.displacement(k, z))
    }

    /// World position (m) of IP k for the elastic coordinates `z` at `pose`.
    pub(super) fn ip_world(&self, k: usize, z: &[f64], pose: &Pose) -> Vector3<f64> {
        pose.c + self.ip_arm(k, z, pose)
    }

    /// Adds `w ∂x_k/∂y` (3 × dims) to `out` (3 × dims) at the elastic coordinates `z`: the
    /// columns `R U_km`, then for free bodies `I` for c and `−[R b_k]× J_l(θ)` for θ.
    pub(super) fn add_ip_jacobian(
        &self,
        k: usize,
        z: &[f64],
        pose: &Pose,
        w: f64,
        out: &mut DMatrix<f64>,
    ) {
        for m in 0..self.r {
            let col = pose.rot * self.mode_displacement(k, m) * w;
            let mut o = out.column_mut(m);
            o += col;
        }
        if self.free {
            let arm = self.ip_arm(k, z, pose);
            let theta = -skew(&arm) * pose.left_jacobian * w;
            let mut c = out.fixed_view_mut::<3, 3>(0, self.r);
            c += Matrix3::identity() * w;
            let mut t = out.fixed_view_mut::<3, 3>(0, self.r + 3);
            t += theta;
        }
    }

    /// Subtracts `(∂x_k/∂y)ᵀ f` (dims) from `grad`: the work gradient of a force `f` (N, world)
    /// at IP k.
    pub(super) fn sub_ip_force(
        &self,
        k: usize,
        z: &[f64],
        pose: &Pose,
        f: &Vector3<f64>,
        grad: &mut DVector<f64>,
    ) {
        let body = pose.rot.transpose() * f;
        for m in 0..self.r {
            grad[m] -= self.mode_displacement(k, m).dot(&body);
        }
        if self.free {
            let arm = self.ip_arm(k, z, pose);
            let tf = (-skew(&arm) * pose.left_jacobian).transpose() * f;
            for j in 0..3 {
                grad[self.r + j] -= f[j];
                grad[self.r + 3 + j] -= tf[j];
            }
        }
    }
}
