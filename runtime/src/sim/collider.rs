//! Static collision shapes: planes, spheres and oriented boxes, in world axes and metres, with
//! their signed distance (negative inside the solid) and outward normal.
//!
//! The simulator's contact ([`crate::sim::dynamics`], docs/CONTACT.md) penalises a contact
//! proxy by `½ κ d²` while its signed distance d to a collider is negative; the normal points
//! out of the collider's solid, so the contact force on the proxy is `−κ d n`.

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};

/// A static collider (world frame, metres; the normal points out of the solid).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Collider {
    /// The half-space below the plane through `point` with normal `normal` (any length > 0;
    /// the solid is on the side opposite to the normal).
    Plane { point: [f64; 3], normal: [f64; 3] },
    /// A solid ball.
    Sphere { center: [f64; 3], radius: f64 },
    /// A solid box: `half_extents` along the columns of `rotation` (a rotation matrix, rows
    /// of the outer array, body axes to world axes).
    Box {
        center: [f64; 3],
        half_extents: [f64; 3],
        rotation: [[f64; 3]; 3],
    },
}

/// Tolerance on the orthonormality of a box's rotation.
const ROTATION_TOLERANCE: f64 = 1e-6;

impl Collider {
    /// Checks that every value is finite, the plane's normal is not zero, the sphere's radius
    /// and the box's half extents are positive, and the box's rotation is a rotation matrix
    /// (orthonormal within 10⁻⁶, determinant +1).
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::InvalidOption(what));
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        match self {
            Collider::Plane { point, normal } => {
                if !finite(point) || !finite(normal) {
                    return bad(format!("plane {point:?} {normal:?} is not finite"));
                }
                if Vector3::from(*normal).norm() == 0.0 {
                    return bad("plane normal is zero".into());
                }
            }
            Collider::Sphere { center, radius } => {
                if !(finite(center) && radius.is_finite() && *radius > 0.0) {
                    return bad(format!(
                        "sphere at {center:?} needs a finite centre and a positive radius ({radius})"
                    ));
                }
            }
            Collider::Box {
                center,
                half_extents,
                rotation,
            } => {
                let r = rotation.as_flattened();
                if !finite(center) || !finite(r) {
                    return bad(format!("box at {center:?} is not finite"));
                }
                if !half_extents.iter().all(|h| h.is_finite() && *h > 0.0) {
                    return bad(format!(
                        "box half extents {half_extents:?} must be positive"
                    ));
                }
                let m = rotation_matrix(rotation);
                let err = (m.transpose() * m - Matrix3::identity()).abs().max();
                if err > ROTATION_TOLERANCE || m.determinant() < 0.0 {
                    return bad(format!("box rotation {rotation:?} is not a rotation"));
                }
            }
        }
        Ok(())
    }

    /// Signed distance (m, negative inside) of the world point `x` (m) from the collider's
    /// surface, and the outward unit normal of the nearest surface point (for a point inside a
    /// box, of the nearest face; at a sphere's centre, +y).
    pub fn distance(&self, x: &Vector3<f64>) -> (f64, Vector3<f64>) {
        match self {
            Collider::Plane { point, normal } => {
                let n = Vector3::from(*normal).normalize();
                ((x - Vector3::from(*point)).dot(&n), n)
            }
            Collider::Sphere { center, radius } => {
                let d = x - Vector3::from(*center);
                let len = d.norm();
                let n = if len > 0.0 { d / len } else { Vector3::y() };
                (len - radius, n)
            }
            Collider::Box {
                center,
                half_extents,
                rotation,
            } => box_distance(x, center, half_extents, rotation),
        }
    }

    /// Whether a ball of `radius` (m) about `center` (m) comes within `margin` (m) of the
    /// collider: the broad phase of a body's bounding sphere.
    pub fn near_ball(&self, center: &Vector3<f64>, radius: f64, margin: f64) -> bool {
        self.distance(center).0 - radius <= margin
    }
}

fn rotation_matrix(rows: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| rows[i][j])
}

/// The signed distance and outward normal of an oriented box.
fn box_distance(
    x: &Vector3<f64>,
    center: &[f64; 3],
    half: &[f64; 3],
    rotation: &[[f64; 3]; 3],
) -> (f64, Vector3<f64>) {
    let rot = rotation_matrix(rotation);
    let local = rot.transpose() * (x - Vector3::from(*center));
    let q = Vector3::from_fn(|i, _| local[i].abs() - half[i]);
    let outside = q.map(|v| v.max(0.0));
    let len = outside.norm();
    let sign = Vector3::from_fn(|i, _| if local[i] < 0.0 { -1.0 } else { 1.0 });
    if len > 0.0 {
        let n = outside.component_mul(&sign) / len;
        return (len, rot * n);
    }
    let axis = q.imax();
    let mut n = Vector3::zeros();
    n[axis] = sign[axis];
    (q[axis], rot * n)
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    /// Central differences of the distance agree with the normal away from edges.
    fn check_gradient(c: &Collider, x: Vector3<f64>) {
        let (_, n) = c.distance(&x);
        let h = 1e-6;
        for i in 0..3 {
            let mut e = Vector3::zeros();
            e[i] = h;
            let g = (c.distance(&(x + e)).0 - c.distance(&(x - e)).0) / (2.0 * h);
            assert!((g - n[i]).abs() < 1e-6, "{c:?} at {x:?}: {g} vs {}", n[i]);
        }
    }

    #[test]
    fn distances_of_the_three_shapes() {
        let plane = Collider::Plane {
            point: [0.0, 1.0, 0.0],
            normal: [0.0, 2.0, 0.0],
        };
        assert!((plane.distance(&Vector3::new(3.0, 0.5, 1.0)).0 + 0.5).abs() < 1e-15);
        let ball = Collider::Sphere {
            center: [1.0, 0.0, 0.0],
            radius: 0.5,
        };
        let (d, n) = ball.distance(&Vector3::new(1.0, 0.0, 2.0));
        assert!((d - 1.5).abs() < 1e-15 && (n - Vector3::z()).norm() < 1e-15);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let turned = Collider::Box {
            center: [0.0, 0.0, 0.0],
            half_extents: [1.0, 0.5, 0.25],
            rotation: [[s, -s, 0.0], [s, s, 0.0], [0.0, 0.0, 1.0]],
        };
        // The box's local x axis is the world diagonal (1, 1, 0)/√2.
        let (d, n) = turned.distance(&Vector3::new(2.0 * s, 2.0 * s, 0.0));
        assert!((d - 1.0).abs() < 1e-12, "{d}");
        assert!((n - Vector3::new(s, s, 0.0)).norm() < 1e-12);
        let (d, _) = turned.distance(&Vector3::new(0.1, 0.0, 0.0));
        assert!(d < 0.0 && d > -0.5);
        for c in [plane, ball, turned] {
            c.validate().unwrap();
            check_gradient(&c, Vector3::new(0.3, 1.7, 0.2));
            check_gradient(&c, Vector3::new(0.05, 0.1, 0.02));
        }
    }

    #[test]
    fn bad_colliders_are_refused() {
        let bad = [
            Collider::Plane {
                point: [0.0; 3],
                normal: [0.0; 3],
            },
            Collider::Sphere {
                center: [0.0; 3],
                radius: -1.0,
            },
            Collider::Box {
                center: [0.0; 3],
                half_extents: [1.0, 0.0, 1.0],
                rotation: IDENTITY,
            },
            Collider::Box {
                center: [0.0; 3],
                half_extents: [1.0; 3],
                rotation: [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            },
            Collider::Sphere {
                center: [f64::NAN, 0.0, 0.0],
                radius: 1.0,
            },
        ];
        for c in bad {
            assert!(c.validate().is_err(), "{c:?}");
        }
    }
}
