//! Pinhole cameras: from a NeRF `transforms.json` (REFERENCE §4) or on an orbit around an
//! object.
//!
//! # Convention (OpenGL, as NeRF's `transform_matrix`)
//! The camera-to-world rotation's columns are the camera's right (+x), up (+y) and back (+z)
//! axes in world space; the camera looks along −z. Pixel (i, j) has its centre at
//! `(i + ½, j + ½)`, i to the right, j **down** from the top row, and the ray through it has
//! camera-space direction `((i + ½ − W/2)/f, −(j + ½ − H/2)/f, −1)` with the focal length
//! `f = W / (2 tan(fov_x / 2))` in pixels (square pixels). World space is the scene's, in scene
//! units, with +y up for orbits.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::error::{Error, Result};
use crate::field::Aabb;

/// Horizontal field of view of the orbit cameras, radians (the NeRF Blender scenes' 0.6911).
pub const DEFAULT_FOV_X: f64 = 0.691_111_207;
/// Elevation of the orbit cameras above the horizontal plane through the target, degrees.
pub const ORBIT_ELEVATION_DEG: f64 = 20.0;
/// Orbit distance as a multiple of the distance at which the box's bounding sphere just fits
/// the narrower field of view.
pub const ORBIT_MARGIN: f64 = 1.05;
/// Azimuth of the first orbit view, degrees from +z towards +x (a front three-quarter view of Spot).
pub const ORBIT_FIRST_AZIMUTH_DEG: f64 = 210.0;

/// A pinhole camera (see the module documentation for the convention).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Centre of projection, scene units.
    pub position: Point3<f64>,
    /// Camera-to-world rotation: columns right, up, back.
    pub rotation: Matrix3<f64>,
    /// Horizontal field of view, radians.
    pub fov_x: f64,
    /// Image size in pixels.
    pub width: usize,
    pub height: usize,
}

impl Camera {
    /// A camera at `eye` looking at `target`, with `up` roughly up (not parallel to the view).
    pub fn look_at(
        eye: Point3<f64>,
        target: Point3<f64>,
        up: Vector3<f64>,
        fov_x: f64,
        width: usize,
        height: usize,
    ) -> Self {
        let back = (eye - target).normalize();
        let right = up.cross(&back).normalize();
        let true_up = back.cross(&right);
        Camera {
            position: eye,
            rotation: Matrix3::from_columns(&[right, true_up, back]),
            fov_x,
            width,
            height,
        }
    }

    /// Focal length in pixels.
    pub fn focal(&self) -> f64 {
        self.width as f64 / (2.0 * (0.5 * self.fov_x).tan())
    }

    /// Origin and unit direction of the ray through the centre of pixel (i, j).
    pub fn ray(&self, i: usize, j: usize) -> (Point3<f64>, Vector3<f64>) {
        let f = self.focal();
        let d = Vector3::new(
            (i as f64 + 0.5 - 0.5 * self.width as f64) / f,
            -(j as f64 + 0.5 - 0.5 * self.height as f64) / f,
            -1.0,
        );
        (self.position, (self.rotation * d).normalize())
    }

    /// The camera-to-world 4×4 matrix, row-major (as `transform_matrix`).
    pub fn transform_matrix(&self) -> [[f64; 4]; 4] {
        let r = &self.rotation;
        let p = &self.position;
        [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)], p.x],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)], p.y],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)], p.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

/// `n` cameras evenly spaced in azimuth around the vertical (+y) axis through the centre of
/// `bbox`, at [`ORBIT_ELEVATION_DEG`], far enough that the box's bounding sphere fits.
pub fn orbit(bbox: &Aabb, n: usize, width: usize, height: usize) -> Vec<Camera> {
    let target = bbox.center();
    let radius = 0.5 * bbox.extent().norm();
    let fov_y = 2.0 * ((0.5 * DEFAULT_FOV_X).tan() * height as f64 / width as f64).atan();
    let half = 0.5 * DEFAULT_FOV_X.min(fov_y);
    let distance = ORBIT_MARGIN * radius / half.sin();
    let elev = ORBIT_ELEVATION_DEG.to_radians();
    (0..n)
        .map(|k| {
            let az = ORBIT_FIRST_AZIMUTH_DEG.to_radians()
                + 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            let dir = Vector3::new(elev.cos() * az.sin(), elev.sin(), elev.cos() * az.cos());
            Camera::look_at(
                target + distance * dir,
                target,
                Vector3::y(),
                DEFAULT_FOV_X,
                width,
                height,
            )
        })
        .collect()
}

/// The box default cameras frame: a captured body's region grown by [`FRAMING_MARGIN`] of its
/// size on every side (so the ground under it shows), else the scene's box (scene units).
pub fn framing(model: &crate::ReducedModel, scene: Aabb) -> Aabb {
    let Some((lo, hi)) = model
        .capture
        .as_ref()
        .and_then(|c| c.region.inside_bounds())
    else {
        return scene;
    };
    let size = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let m = FRAMING_MARGIN * size;
    Aabb::new(
        Point3::new(lo[0] - m, lo[1] - m, lo[2] - m),
        Point3::new(hi[0] + m, hi[1] + m, hi[2] + m),
    )
}

/// Margin around a captured body in [`framing`], as a fraction of its largest extent.
pub const FRAMING_MARGIN: f64 = 0.25;

/// Cameras of a NeRF `transforms.json` text (`camera_angle_x`, `frames[].transform_matrix`),
/// rendered at `width × height`; `path` only names the file in errors.
pub fn from_transforms_json(
    text: &str,
    path: &std::path::Path,
    width: usize,
    height: usize,
) -> Result<Vec<Camera>> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| Error::format(path, format!("JSON: {e}")))?;
    let fov_x = v["camera_angle_x"]
        .as_f64()
        .filter(|f| f.is_finite() && *f > 0.0 && *f < std::f64::consts::PI)
        .ok_or_else(|| Error::invalid(path, "camera_angle_x must be a number in (0, π)"))?;
    let frames = v["frames"]
        .as_array()
        .filter(|f| !f.is_empty())
        .ok_or_else(|| Error::invalid(path, "frames must be a non-empty array"))?;
    frames
        .iter()
        .enumerate()
        .map(|(i, fr)| {
            let m = matrix4(&fr["transform_matrix"]).ok_or_else(|| {
                Error::invalid(
                    path,
                    format!("frames[{i}].transform_matrix must be a finite 4×4 array"),
                )
            })?;
            camera_from_matrix(&m, fov_x, width, height)
                .map_err(|r| Error::invalid(path, format!("frames[{i}]: {r}")))
        })
        .collect()
}

fn matrix4(v: &serde_json::Value) -> Option<[[f64; 4]; 4]> {
    let rows = v.as_array().filter(|r| r.len() == 4)?;
    let mut m = [[0.0; 4]; 4];
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|r| r.len() == 4)?;
        for (j, x) in row.iter().enumerate() {
            m[i][j] = x.as_f64().filter(|x| x.is_finite())?;
        }
    }
    Some(m)
}

/// Largest deviation of RᵀR from I accepted for a camera rotation (Blender exports are
/// orthonormal to ~1e-7; scaled matrices are refused rather than silently renormalised).
pub const MAX_ROTATION_ERROR: f64 = 1e-3;

/// A camera from a camera-to-world matrix (row-major 4×4, OpenGL convention).
pub fn camera_from_matrix(
    m: &[[f64; 4]; 4],
    fov_x: f64,
    width: usize,
    height: usize,
) -> std::result::Result<Camera, String> {
    let rotation = Matrix3::from_fn(|i, j| m[i][j]);
    let err = (rotation.transpose() * rotation - Matrix3::identity())
        .abs()
        .max();
    if err.is_nan() || err > MAX_ROTATION_ERROR || rotation.determinant() <= 0.0 {
        return Err(format!(
            "the upper 3×3 block is not a rotation (|RᵀR − I| = {err:.2e})"
        ));
    }
    Ok(Camera {
        position: Point3::new(m[0][3], m[1][3], m[2][3]),
        rotation,
        fov_x,
        width,
        height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_follow_the_opengl_convention() {
        let cam = Camera::look_at(
            Point3::new(0.0, 0.0, 5.0),
            Point3::origin(),
            Vector3::y(),
            DEFAULT_FOV_X,
            64,
            48,
        );
        // Looks along −z; the top-left pixel's ray goes left (−x) and up (+y).
        assert!((cam.rotation.column(2) - Vector3::z()).norm() < 1e-12);
        let (o, d) = cam.ray(0, 0);
        assert_eq!(o, cam.position);
        assert!(d.x < 0.0 && d.y > 0.0 && d.z < 0.0);
        // The edge pixel's ray is half a pixel inside the half field of view.
        let (_, d) = cam.ray(63, 24);
        let angle = (d.x / -d.z).atan();
        let half_pixel = 0.5 * 2.0 * (0.5 * DEFAULT_FOV_X).tan() / 64.0;
        assert!(((0.5 * DEFAULT_FOV_X).tan() - half_pixel - angle.tan()).abs() < 1e-12);
        let back = camera_from_matrix(&cam.transform_matrix(), cam.fov_x, 64, 48).unwrap();
        assert_eq!(back.ray(5, 7), cam.ray(5, 7));
    }

    #[test]
    fn orbit_cameras_see_the_whole_box() {
        let b = Aabb::new(Point3::new(-0.5, -0.7, -0.7), Point3::new(0.5, 1.0, 1.0));
        let cams = orbit(&b, 4, 32, 32);
        assert_eq!(cams.len(), 4);
        for c in &cams {
            // Every box corner projects inside the image.
            for k in 0..8 {
                let p = Point3::new(
                    if k & 1 == 0 { b.min.x } else { b.max.x },
                    if k & 2 == 0 { b.min.y } else { b.max.y },
                    if k & 4 == 0 { b.min.z } else { b.max.z },
                );
                let v = c.rotation.transpose() * (p - c.position);
                assert!(v.z < 0.0);
                let (u, w) = (c.focal() * v.x / -v.z, c.focal() * v.y / -v.z);
                assert!(u.abs() < 16.0 && w.abs() < 16.0, "{u} {w}");
            }
        }
    }

    #[test]
    fn scaled_matrices_are_refused() {
        let mut m = [[0.0; 4]; 4];
        (0..4).for_each(|i| m[i][i] = 2.0);
        assert!(camera_from_matrix(&m, 0.7, 8, 8).is_err());
    }

    #[test]
    fn transforms_json_is_parsed_and_checked() {
        let p = std::path::Path::new("t.json");
        let ok = r#"{"camera_angle_x": 0.69, "frames": [{"file_path": "a",
            "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;
        let cams = from_transforms_json(ok, p, 16, 16).unwrap();
        assert_eq!(cams[0].position, Point3::new(0.0, 0.0, 4.0));
        assert_eq!(cams[0].fov_x, 0.69);
        for bad in [
            "not json",
            r#"{"frames": []}"#,
            r#"{"camera_angle_x": 0.7, "frames": []}"#,
            r#"{"camera_angle_x": 0.7, "frames": [{"transform_matrix": [[1,0,0]]}]}"#,
        ] {
            let e = from_transforms_json(bad, p, 16, 16)
                .unwrap_err()
                .to_string();
            assert!(e.contains("t.json") && !e.contains('\n'), "{e}");
        }
    }
}
