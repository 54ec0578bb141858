//! The viewer's camera: an orbit about the scene's centre (azimuth, elevation, distance), and
//! the screen geometry shared by picking and drawing: projecting points and casting the ray
//! under the cursor.
//!
//! Screen coordinates are continuous pixels of the displayed image, `(x, y)` from its top-left
//! corner, x right and y **down**; pixel (i, j) covers `[i, i + 1) × [j, j + 1)`, so its centre
//! is `(i + ½, j + ½)` as in [`Camera::ray`].

use nalgebra::{Point3, Vector3};
use pienerf_runtime::render::camera::Camera;

/// Elevation limit, radians (just short of the poles, where the orbit's up vector degenerates).
const MAX_ELEVATION: f64 = 1.5;
/// Orbit angle per pixel of mouse motion, radians.
pub const RADIANS_PER_PIXEL: f64 = 0.01;
/// Distance factor per wheel step (< 1: closer).
pub const ZOOM_PER_STEP: f64 = 0.9;

/// An orbit camera: `target + distance · (cos e sin a, sin e, cos e cos a)`, looking at the
/// target with +y up. Starts as a given camera (kept exactly until the user orbits or zooms).
#[derive(Clone, Copy, Debug)]
pub struct Orbit {
    target: Point3<f64>,
    azimuth: f64,
    elevation: f64,
    distance: f64,
    fov_x: f64,
    /// The initial camera, used as it is until the orbit moves.
    initial: Option<Camera>,
}

impl Orbit {
    /// The orbit about `target` (scene units) through the camera `start`'s position.
    pub fn new(start: Camera, target: Point3<f64>) -> Self {
        let d = start.position - target;
        let distance = d.norm().max(1e-9);
        Orbit {
            target,
            azimuth: d.x.atan2(d.z),
            elevation: (d.y / distance).clamp(-1.0, 1.0).asin(),
            distance,
            fov_x: start.fov_x,
            initial: Some(start),
        }
    }

    /// The camera at `width × height` pixels (the same view at any size).
    pub fn camera(&self, width: usize, height: usize) -> Camera {
        if let Some(c) = self.initial {
            return Camera { width, height, ..c };
        }
        let (a, e) = (self.azimuth, self.elevation);
        let dir = Vector3::new(e.cos() * a.sin(), e.sin(), e.cos() * a.cos());
        Camera::look_at(
            self.target + self.distance * dir,
            self.target,
            Vector3::y(),
            self.fov_x,
            width,
            height,
        )
    }

    /// Turns the orbit by a mouse motion of `(dx, dy)` pixels (drag right: the camera moves
    /// left around the object, the object turns right).
    pub fn rotate(&mut self, dx: f64, dy: f64) {
        self.initial = None;
        self.azimuth -= dx * RADIANS_PER_PIXEL;
        self.elevation =
            (self.elevation + dy * RADIANS_PER_PIXEL).clamp(-MAX_ELEVATION, MAX_ELEVATION);
    }

    /// Zooms by `steps` wheel steps (positive: closer).
    pub fn zoom(&mut self, steps: f64) {
        self.initial = None;
        self.distance *= ZOOM_PER_STEP.powf(steps);
    }
}

/// Screen position `(x, y)` and depth (distance along the view axis, scene units) of the
/// world point `p`, or `None` behind the camera.
pub fn project(camera: &Camera, p: [f64; 3]) -> Option<(f64, f64, f64)> {
    let q = camera.rotation.transpose() * (Point3::from(p) - camera.position);
    let depth = -q.z;
    if depth <= 1e-12 {
        return None;
    }
    let f = camera.focal();
    Some((
        0.5 * camera.width as f64 + f * q.x / depth,
        0.5 * camera.height as f64 - f * q.y / depth,
        depth,
    ))
}

/// Origin and unit direction of the ray through the screen point `(x, y)`.
pub fn ray(camera: &Camera, x: f64, y: f64) -> (Point3<f64>, Vector3<f64>) {
    let f = camera.focal();
    let d = Vector3::new(
        (x - 0.5 * camera.width as f64) / f,
        -(y - 0.5 * camera.height as f64) / f,
        -1.0,
    );
    (camera.position, (camera.rotation * d).normalize())
}

/// Where the ray through `(x, y)` meets the plane through `point` facing the camera (normal
/// the camera's back axis), or `None` when the ray is parallel to it or points away.
pub fn on_facing_plane(camera: &Camera, point: [f64; 3], x: f64, y: f64) -> Option<[f64; 3]> {
    let (o, d) = ray(camera, x, y);
    let n = camera.rotation.column(2).into_owned();
    let denom = d.dot(&n);
    if denom.abs() < 1e-12 {
        return None;
    }
    let t = (Point3::from(point) - o).dot(&n) / denom;
    (t > 0.0).then(|| (o + t * d).into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::field::Aabb;
    use pienerf_runtime::render::camera;

    fn box_camera() -> (Camera, Point3<f64>) {
        let b = Aabb::new(Point3::new(-1.0, 0.0, -0.5), Point3::new(1.0, 2.0, 0.5));
        (camera::orbit(&b, 1, 64, 48)[0], b.center())
    }

    #[test]
    fn a_point_projects_back_onto_its_ray() {
        let (cam, _) = box_camera();
        let p = [0.3, 1.2, -0.2];
        let (x, y, depth) = project(&cam, p).unwrap();
        let (o, d) = ray(&cam, x, y);
        let back = o + d * (Point3::from(p) - o).norm();
        assert!((back - Point3::from(p)).norm() < 1e-9, "{back:?}");
        let along = (Point3::from(p) - cam.position).dot(&-cam.rotation.column(2));
        assert!((depth - along).abs() < 1e-9);
    }

    #[test]
    fn pixel_centres_match_the_camera_rays() {
        let (cam, _) = box_camera();
        let (o, d) = ray(&cam, 10.5, 7.5);
        let (o2, d2) = cam.ray(10, 7);
        assert!((o - o2).norm() < 1e-12 && (d - d2).norm() < 1e-12);
    }

    #[test]
    fn the_orbit_reproduces_its_start_after_a_round_trip() {
        let (cam, target) = box_camera();
        let mut orbit = Orbit::new(cam, target);
        assert_eq!(orbit.camera(64, 48), cam);
        orbit.rotate(30.0, -12.0);
        let moved = orbit.camera(64, 48);
        assert!((moved.position - cam.position).norm() > 1e-3);
        orbit.rotate(-30.0, 12.0);
        let back = orbit.camera(64, 48);
        assert!((back.position - cam.position).norm() < 1e-9);
        assert!((back.rotation - cam.rotation).norm() < 1e-9);
    }

    #[test]
    fn the_facing_plane_holds_the_point_under_the_cursor() {
        let (cam, target) = box_camera();
        let p = [target.x, target.y, target.z];
        let (x, y, _) = project(&cam, p).unwrap();
        let q = on_facing_plane(&cam, p, x, y).unwrap();
        assert!((Point3::from(q) - target).norm() < 1e-9);
        let up = on_facing_plane(&cam, p, x, y - 10.0).unwrap();
        assert!(
            up[1] > p[1],
            "moving the cursor up raises the target: {up:?}"
        );
    }
}
