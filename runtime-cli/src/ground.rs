//! The floor of `simulate` and `view`: `--ground HEIGHT` (scene units, +y), `--ground none`,
//! or by default the model's capture record's ground plane.
//!
//! A capture ground within [`MAX_TILT_DEG`] of +y is the simulator's +y ground (its height at
//! the body's centre of mass); a more tilted one becomes a plane collider of that normal
//! ([`Floor::colliders`]).

use pienerf_runtime::ReducedModel;
use pienerf_runtime::model::capture::GroundPlane;
use pienerf_runtime::sim::collider::Collider;

/// Largest angle between a capture ground's normal and +y that is taken as a +y floor, degrees.
pub const MAX_TILT_DEG: f64 = 1.0;

/// `--ground`: a height, or none.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GroundArg {
    /// The plane y = height, scene units.
    Height(f64),
    /// No floor, whatever the model records.
    None,
}

/// Parses `none` or a finite number.
pub fn parse(s: &str) -> Result<GroundArg, String> {
    if s == "none" {
        return Ok(GroundArg::None);
    }
    match s.parse::<f64>() {
        Ok(y) if y.is_finite() => Ok(GroundArg::Height(y)),
        _ => Err(format!("{s:?} is neither a finite height nor `none`")),
    }
}

/// Where the floor came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Floor {
    /// The +y plane's height, scene units (`None`: no +y floor).
    pub height: Option<f64>,
    /// A tilted capture ground (scene units), simulated as a plane collider.
    pub plane: Option<GroundPlane>,
    /// `flag`, `capture`, `default` or `none`.
    pub source: &'static str,
}

impl Floor {
    /// The tilted ground as a collider (metres; `scale` metres per scene unit), if any.
    pub fn colliders(&self, scale: f64) -> Vec<Collider> {
        self.plane
            .iter()
            .map(|g| Collider::Plane {
                point: g.normal.map(|n| n * g.height * scale),
                normal: g.normal,
            })
            .collect()
    }
}

/// The floor for `arg`, else the capture record's ground (its height along +y at the body's
/// centre of mass when its normal is within [`MAX_TILT_DEG`] of +y), else `fallback`.
pub fn floor(arg: Option<GroundArg>, model: &ReducedModel, fallback: Option<f64>) -> Floor {
    match arg {
        Some(GroundArg::Height(y)) => {
            return Floor {
                height: Some(y),
                plane: None,
                source: "flag",
            };
        }
        Some(GroundArg::None) => {
            return Floor {
                height: None,
                plane: None,
                source: "none",
            };
        }
        None => {}
    }
    let Some(g) = model.capture.as_ref().and_then(|c| c.ground) else {
        return Floor {
            height: fallback,
            plane: None,
            source: if fallback.is_some() {
                "default"
            } else {
                "none"
            },
        };
    };
    let n = g.normal;
    let tilt = n[1].clamp(-1.0, 1.0).acos().to_degrees();
    if tilt > MAX_TILT_DEG {
        return Floor {
            height: None,
            plane: Some(g),
            source: "capture",
        };
    }
    let c = model.rigid.center_of_mass;
    Floor {
        height: Some((g.height - n[0] * c[0] - n[2] * c[2]) / n[1]),
        plane: None,
        source: "capture",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::model::capture::{Capture, GroundPlane, VoxelMask};
    use pienerf_runtime::model::testing::synthetic;

    fn with_ground(normal: [f64; 3]) -> ReducedModel {
        let mut m = synthetic(8, 8, 2);
        m.capture = Some(Capture {
            up: [0.0, 1.0, 0.0],
            ground: Some(GroundPlane {
                height: -0.25,
                normal,
            }),
            region: VoxelMask {
                origin: [0.0; 3],
                cell: 1.0,
                dims: [1, 1, 1],
                inside: vec![true],
            },
            selected_splats: None,
            summary: Vec::new(),
        });
        m
    }

    #[test]
    fn the_flag_overrides_the_capture_which_overrides_the_default() {
        let m = with_ground([0.0, 1.0, 0.0]);
        assert_eq!(floor(None, &m, Some(3.0)).height, Some(-0.25));
        assert_eq!(
            floor(Some(GroundArg::Height(1.0)), &m, None).height,
            Some(1.0)
        );
        assert_eq!(floor(Some(GroundArg::None), &m, Some(3.0)).height, None);
        assert_eq!(parse("none"), Ok(GroundArg::None));
        assert!(parse("inf").is_err() && parse("low").is_err());
    }

    #[test]
    fn a_tilted_ground_becomes_a_plane_collider_through_the_recorded_plane() {
        let s = 10f64.to_radians().sin();
        let normal = [s, (1.0 - s * s).sqrt(), 0.0];
        let m = with_ground(normal);
        let f = floor(None, &m, Some(3.0));
        assert_eq!((f.height, f.source), (None, "capture"));
        let [Collider::Plane { point, normal: n }] = f.colliders(2.0)[..] else {
            panic!("one plane expected");
        };
        assert_eq!(n, normal);
        // The point lies on the plane n·x = h, in metres (h = −0.25 scene units, scale 2).
        let d: f64 = (0..3).map(|a| n[a] * point[a]).sum();
        assert!((d - (-0.5)).abs() < 1e-12, "{d}");
        assert!(
            floor(Some(GroundArg::None), &m, None)
                .colliders(2.0)
                .is_empty()
        );
    }
}
