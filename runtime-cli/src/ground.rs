//! The floor of `simulate` and `view`: `--ground HEIGHT` (scene units, +y), `--ground none`,
//! or by default the model's capture record's ground plane.
//!
//! The simulator's ground is a +y plane; a capture ground whose normal is more than
//! [`MAX_TILT_DEG`] from +y is not used (a warning says so) until planes of any normal are.

use pienerf_runtime::ReducedModel;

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
    /// The +y plane's height, scene units (`None`: no floor).
    pub height: Option<f64>,
    /// `flag`, `capture`, `default` or `none`.
    pub source: &'static str,
    /// Why the capture record's ground was not used, if it was not.
    pub warning: Option<String>,
}

/// The floor for `arg`, else the capture record's ground (its height along +y at the body's
/// centre of mass when its normal is within [`MAX_TILT_DEG`] of +y), else `fallback`.
pub fn floor(arg: Option<GroundArg>, model: &ReducedModel, fallback: Option<f64>) -> Floor {
    match arg {
        Some(GroundArg::Height(y)) => {
            return Floor {
                height: Some(y),
                source: "flag",
                warning: None,
            };
        }
        Some(GroundArg::None) => {
            return Floor {
                height: None,
                source: "none",
                warning: None,
            };
        }
        None => {}
    }
    let default = |warning| Floor {
        height: fallback,
        source: if fallback.is_some() {
            "default"
        } else {
            "none"
        },
        warning,
    };
    let Some(g) = model.capture.as_ref().and_then(|c| c.ground) else {
        return default(None);
    };
    let n = g.normal;
    let tilt = n[1].clamp(-1.0, 1.0).acos().to_degrees();
    if tilt > MAX_TILT_DEG {
        return default(Some(format!(
            "the capture's ground normal {n:?} is {tilt:.1}° from +y; the simulator's floor is a \
             +y plane, so it is not used (give --ground HEIGHT)"
        )));
    }
    let c = model.rigid.center_of_mass;
    Floor {
        height: Some((g.height - n[0] * c[0] - n[2] * c[2]) / n[1]),
        source: "capture",
        warning: None,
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
    fn a_tilted_ground_is_not_used_and_says_why() {
        let s = 10f64.to_radians().sin();
        let m = with_ground([s, (1.0 - s * s).sqrt(), 0.0]);
        let f = floor(None, &m, Some(3.0));
        assert_eq!((f.height, f.source), (Some(3.0), "default"));
        assert!(f.warning.unwrap().contains("10.0°"));
    }
}
