//! Placing a free body: its orientation (the centre of mass and the velocities are set by
//! [`Simulator::set_rigid`]).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use super::Simulator;
use crate::error::{Error, Result};

/// Largest deviation of `RᵀR` from the identity (entry-wise) and of det R from 1 accepted as a
/// rotation.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

impl Simulator {
    /// Sets the rotation of the body frame, `rotation[i][j]` = world axis i of body axis j
    /// (a proper orthonormal matrix within [`ORTHONORMAL_TOLERANCE`]); the angular velocity is
    /// kept. The body turns about its centre of mass. Ignored for a pinned body.
    pub fn set_orientation(&mut self, rotation: [[f64; 3]; 3]) -> Result<()> {
        let r = Matrix3::from_fn(|i, j| rotation[i][j]);
        let off = (r.transpose() * r - Matrix3::identity()).abs().max();
        if !(off <= ORTHONORMAL_TOLERANCE && (r.determinant() - 1.0).abs() <= ORTHONORMAL_TOLERANCE)
        {
            return Err(Error::InvalidOption(format!(
                "orientation {rotation:?} is not a rotation (orthonormal, determinant 1)"
            )));
        }
        if !self.free {
            return Ok(());
        }
        let inertia = self.world_inertia();
        let omega = inertia.try_inverse().unwrap_or_else(Matrix3::zeros) * self.rigid.momentum;
        self.rigid.rotation =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        self.rigid.momentum = self.world_inertia() * omega;
        self.a = nalgebra::DVector::zeros(self.r);
        self.a = self.acceleration_now();
        self.factor.clear();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use nalgebra::{Rotation3, Vector3};

    use crate::model::testing::synthetic;
    use crate::sim::dynamics::{SimulationOptions, Simulator};

    #[test]
    fn orientation_is_validated_and_sets_the_frame() {
        let model = Arc::new(synthetic(60, 8, 3));
        let mut sim = Simulator::new(model, SimulationOptions::default()).unwrap();
        let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.7).into_inner();
        let arr = std::array::from_fn(|i| std::array::from_fn(|j| rot[(i, j)]));
        sim.set_orientation(arr).unwrap();
        let got = sim.state().frame.rotation_matrix();
        assert!((got - rot).abs().max() < 1e-12);
        let mut skew = arr;
        skew[0][1] += 0.01;
        assert!(sim.set_orientation(skew).is_err());
        let mirror = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(sim.set_orientation(mirror).is_err());
        assert!(sim.set_orientation([[f64::NAN; 3]; 3]).is_err());
    }
}
