//! Picking the surface point under the cursor, independently of the renderer: the deformed IPs
//! are projected to the screen and the front-most one within a small radius of the cursor
//! wins; with none that close the radius widens a few times before the pick fails (the
//! cursor is off the object).

use pienerf_runtime::render::camera::Camera;

use super::orbit::project;

/// First pick radius, pixels of a [`REFERENCE_EDGE`]-pixel image (scaled with the image).
pub const PICK_RADIUS_PX: f64 = 4.0;
/// Image edge at which [`PICK_RADIUS_PX`] applies, pixels.
pub const REFERENCE_EDGE: f64 = 512.0;
/// Radius doublings tried before giving up.
pub const WIDENINGS: usize = 2;

/// A picked IP.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pick {
    /// Index of the IP.
    pub ip: usize,
    /// Its deformed world position, scene units.
    pub world: [f64; 3],
}

/// The front-most IP of `ips` (world positions, scene units) whose projection lies within the
/// pick radius of the screen point `(x, y)` of `camera`'s image.
pub fn pick(camera: &Camera, ips: &[[f64; 3]], x: f64, y: f64) -> Option<Pick> {
    let edge = camera.width.min(camera.height) as f64;
    let mut radius = PICK_RADIUS_PX * edge / REFERENCE_EDGE;
    let projected: Vec<Option<(f64, f64, f64)>> = ips.iter().map(|p| project(camera, *p)).collect();
    for _ in 0..=WIDENINGS {
        let r2 = radius * radius;
        let best = projected
            .iter()
            .enumerate()
            .filter_map(|(k, q)| {
                let (u, v, depth) = (*q)?;
                ((u - x).powi(2) + (v - y).powi(2) <= r2).then_some((k, depth))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((ip, _)) = best {
            return Some(Pick { ip, world: ips[ip] });
        }
        radius *= 2.0;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    fn camera() -> Camera {
        Camera::look_at(
            Point3::new(0.0, 0.0, 5.0),
            Point3::origin(),
            Vector3::y(),
            0.7,
            100,
            100,
        )
    }

    #[test]
    fn the_nearest_of_overlapping_points_is_picked() {
        let ips = [[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]];
        let p = pick(&camera(), &ips, 50.0, 50.0).unwrap();
        assert_eq!(p.ip, 1);
        assert_eq!(p.world, ips[1]);
    }

    #[test]
    fn empty_space_picks_nothing_and_near_misses_widen() {
        let ips = [[0.0, 0.0, 0.0]];
        assert!(pick(&camera(), &ips, 5.0, 5.0).is_none());
        // 1.5 px off at 100 px: outside the first radius (0.78 px), inside a widened one.
        assert_eq!(pick(&camera(), &ips, 51.5, 50.0).map(|p| p.ip), Some(0));
    }
}
