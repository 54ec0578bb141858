//! The ground plane under a captured object: RANSAC over points (splat centres or occupied
//! cell centres, scene units), refined by least squares over the inliers.
//!
//! Candidate planes through three random points are kept when their normal lies within
//! [`MAX_TILT_DEGREES`] of the up axis; the one with the most points within the tolerance
//! wins, and is refitted to its inliers (the normal is the covariance's smallest eigenvector,
//! oriented up). A fit is accepted when at least [`MIN_INLIER_FRACTION`] of the points are
//! inliers.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::model::capture::GroundPlane;

/// Largest angle between a ground normal and the up axis, degrees.
pub const MAX_TILT_DEGREES: f64 = 20.0;
/// Fewest inliers, as a fraction of the points, for a plane to count as the ground.
pub const MIN_INLIER_FRACTION: f64 = 0.05;
/// Candidate planes tried.
pub const ITERATIONS: usize = 400;
/// Points scored per candidate (a random subset when there are more).
pub const SCORED_POINTS: usize = 20_000;

/// A fitted ground plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundFit {
    pub plane: GroundPlane,
    /// Points within the tolerance of the refined plane.
    pub inliers: usize,
    /// Inlier tolerance used, scene units.
    pub tolerance: f64,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The plane through three points with its normal oriented along `up`, if they are not
/// collinear.
fn plane_through(p: [[f64; 3]; 3], up: [f64; 3]) -> Option<GroundPlane> {
    let [a, b, c] = p.map(Vector3::from);
    let n = (b - a).cross(&(c - a));
    let norm = n.norm();
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    let mut n = n / norm;
    if n.dot(&Vector3::from(up)) < 0.0 {
        n = -n;
    }
    Some(GroundPlane {
        height: n.dot(&a),
        normal: n.into(),
    })
}

fn count_inliers(plane: &GroundPlane, points: &[[f64; 3]], tolerance: f64) -> usize {
    points
        .iter()
        .filter(|&&p| plane.distance(p).abs() <= tolerance)
        .count()
}

/// The least-squares plane of `points` with its normal oriented along `up`.
fn least_squares(points: &[[f64; 3]], up: [f64; 3]) -> Option<GroundPlane> {
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold(Vector3::zeros(), |s, p| s + Vector3::from(*p))
        / n;
    let cov = points.iter().fold(Matrix3::zeros(), |s, p| {
        let d = Vector3::from(*p) - mean;
        s + d * d.transpose()
    });
    let eig = SymmetricEigen::new(cov);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut normal: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
    if normal.dot(&Vector3::from(up)) < 0.0 {
        normal = -normal;
    }
    normal.iter().all(|v| v.is_finite()).then(|| GroundPlane {
        height: normal.dot(&mean),
        normal: normal.into(),
    })
}

/// Fits the ground plane to `points` (scene units) with inlier `tolerance` (scene units) and
/// unit `up` axis; `None` when no plane near horizontal holds [`MIN_INLIER_FRACTION`] of the
/// points. Deterministic for a given `seed`.
pub fn fit(points: &[[f64; 3]], up: [f64; 3], tolerance: f64, seed: u64) -> Option<GroundFit> {
    if points.len() < 3 {
        return None;
    }
    let mut rng = SplitMix64::new(seed);
    let mut pick = |n: usize| ((rng.uniform() * n as f64) as usize).min(n - 1);
    let scored: Vec<[f64; 3]> = if points.len() > SCORED_POINTS {
        (0..SCORED_POINTS)
            .map(|_| points[pick(points.len())])
            .collect()
    } else {
        points.to_vec()
    };
    let min_cos = MAX_TILT_DEGREES.to_radians().cos();
    let mut best: Option<(usize, GroundPlane)> = None;
    for _ in 0..ITERATIONS {
        let triple = [0; 3].map(|_| scored[pick(scored.len())]);
        let Some(plane) = plane_through(triple, up) else {
            continue;
        };
        if dot(plane.normal, up) < min_cos {
            continue;
        }
        let score = count_inliers(&plane, &scored, tolerance);
        if best.is_none_or(|(s, _)| score > s) {
            best = Some((score, plane));
        }
    }
    let (_, rough) = best?;
    let inliers: Vec<[f64; 3]> = points
        .iter()
        .copied()
        .filter(|&p| rough.distance(p).abs() <= tolerance)
        .collect();
    let plane = least_squares(&inliers, up).filter(|p| dot(p.normal, up) >= min_cos)?;
    let count = count_inliers(&plane, points, tolerance);
    (count as f64 >= MIN_INLIER_FRACTION * points.len() as f64).then_some(GroundFit {
        plane,
        inliers: count,
        tolerance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tilted_plane_is_found_among_thirty_percent_outliers() {
        let mut rng = SplitMix64::new(11);
        let normal = Vector3::new(0.05, 1.0, -0.08).normalize();
        let height = -0.37;
        let (t1, t2) = (
            normal.cross(&Vector3::x()).normalize(),
            normal.cross(&Vector3::z()).normalize(),
        );
        let mut points = Vec::new();
        for i in 0..3000 {
            if i % 10 < 3 {
                points.push([0; 3].map(|_| 2.0 * rng.symmetric()));
            } else {
                let p = normal * height
                    + t1 * (2.0 * rng.symmetric())
                    + t2 * (2.0 * rng.symmetric())
                    + normal * (0.002 * rng.symmetric());
                points.push(p.into());
            }
        }
        let fit = fit(&points, [0.0, 1.0, 0.0], 0.01, 5).expect("a ground");
        assert!((fit.plane.height - height).abs() < 1e-3, "{fit:?}");
        let n = Vector3::from(fit.plane.normal);
        assert!(n.dot(&normal) > 0.9999, "{fit:?}");
        assert!(fit.inliers >= 2100 && fit.inliers < 2300, "{fit:?}");
    }

    #[test]
    fn no_ground_in_a_cloud_or_a_wall() {
        let mut rng = SplitMix64::new(12);
        let cloud: Vec<[f64; 3]> = (0..2000).map(|_| [0; 3].map(|_| rng.symmetric())).collect();
        assert!(fit(&cloud, [0.0, 1.0, 0.0], 0.002, 1).is_none());
        let wall: Vec<[f64; 3]> = (0..2000)
            .map(|_| [0.5, rng.symmetric(), rng.symmetric()])
            .collect();
        assert!(fit(&wall, [0.0, 1.0, 0.0], 0.01, 1).is_none());
    }
}
