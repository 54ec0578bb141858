//! The simulation state that the dynamics produce and the deformer, warp and renderer consume.
//!
//! # Conventions
//! - `z` holds the coordinates of the model's **elastic** modes, in model order, starting
//!   right after the rigid modes: `z[i]` multiplies mode `rigid_modes + i`. It may be shorter
//!   than the number of elastic modes (a truncated basis); the missing coordinates are zero.
//! - The rigid frame maps body (rest) space to world space, both in **scene units**:
//!   `x = t + R (X + u(X)/scale − c)`, where `X` is a rest position, `u` the elastic
//!   displacement in metres, `scale` the model's metres per scene unit, `c` the rest centre of
//!   mass and `t` the frame's translation (the current centre of mass). At rest `t = c` and
//!   `R = I`, so `x = X`.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Position and orientation of a free body's rigid frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigidFrame {
    /// World position of the centre of mass, scene units.
    pub translation: [f64; 3],
    /// Orientation as a unit quaternion `[w, x, y, z]`.
    pub rotation: [f64; 4],
}

impl RigidFrame {
    /// The frame of the rest pose of a body whose rest centre of mass is `center_of_mass`.
    pub fn at_rest(center_of_mass: [f64; 3]) -> Self {
        RigidFrame {
            translation: center_of_mass,
            rotation: [1.0, 0.0, 0.0, 0.0],
        }
    }

    /// The rotation as a matrix (the quaternion is normalised first).
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.unit_quaternion().to_rotation_matrix().into_inner()
    }

    /// The rotation as a nalgebra unit quaternion.
    pub fn unit_quaternion(&self) -> UnitQuaternion<f64> {
        let [w, x, y, z] = self.rotation;
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
    }

    /// Sets the rotation from a nalgebra unit quaternion.
    pub fn set_rotation(&mut self, q: &UnitQuaternion<f64>) {
        self.rotation = [q.w, q.i, q.j, q.k];
    }

    pub fn translation_vector(&self) -> Vector3<f64> {
        Vector3::from(self.translation)
    }
}

/// The configuration of a reduced model at one instant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Elastic modal coordinates (see the module docs), dimensionless multipliers of the modes.
    pub z: Vec<f64>,
    /// The rigid frame. For a pinned body it stays at rest.
    pub frame: RigidFrame,
}

impl State {
    /// The rest state with `elastic_modes` zero coordinates.
    pub fn at_rest(elastic_modes: usize, center_of_mass: [f64; 3]) -> Self {
        State {
            z: vec![0.0; elastic_modes],
            frame: RigidFrame::at_rest(center_of_mass),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rest_frame_is_identity_and_quaternion_round_trips() {
        let f = RigidFrame::at_rest([1.0, 2.0, 3.0]);
        assert!((f.rotation_matrix() - Matrix3::identity()).norm() < 1e-15);
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let mut g = f;
        g.set_rotation(&q);
        assert!((g.rotation_matrix() - q.to_rotation_matrix().into_inner()).norm() < 1e-14);
    }
}
