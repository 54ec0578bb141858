//! Selecting part of a capture by position and opacity, before the occupancy is built.
//!
//! `--crop X0 Y0 Z0 X1 Y1 Z1` keeps the splats whose centre lies in the box (a grid's cells
//! whose centre does), `--opacity-min A` the splats of opacity sigmoid(logit) ≥ A. Positions
//! are scene units.

use pienerf_runtime::field::gaussians::Splat;

use crate::error::{Error, Result};

/// An axis-aligned box in scene units (`--crop`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl CropBox {
    /// The box spanned by two opposite corners in any order.
    pub fn from_corners(a: [f64; 3], b: [f64; 3]) -> Self {
        Self {
            min: [0, 1, 2].map(|i| a[i].min(b[i])),
            max: [0, 1, 2].map(|i| a[i].max(b[i])),
        }
    }

    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }

    /// `X0 Y0 Z0 X1 Y1 Z1`, for messages.
    pub fn describe(&self) -> String {
        let v: Vec<String> = self
            .min
            .iter()
            .chain(&self.max)
            .map(|x| format!("{x}"))
            .collect();
        v.join(" ")
    }

    /// Refuses a box that is not finite or has no volume.
    pub fn validate(&self) -> Result<()> {
        let ok = (0..3).all(|a| {
            self.min[a].is_finite() && self.max[a].is_finite() && self.max[a] > self.min[a]
        });
        if ok {
            Ok(())
        } else {
            Err(Error::Invalid(format!(
                "--crop {} is not a finite box with volume",
                self.describe()
            )))
        }
    }
}

/// Why a splat (or a grid cell) is not part of the body.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Dropped {
    /// Centre outside `--crop`.
    Crop,
    /// Opacity below `--opacity-min`, or too transparent to occupy anything at the sampling
    /// threshold.
    Opacity,
    /// Absurd relative to the selected scene ([`crate::import::splats`]).
    Screening,
    /// On or below the ground plane.
    Ground,
    /// Outside the kept connected component (floaters, stray pieces, the background).
    Component,
}

impl Dropped {
    /// Every reason, in report order.
    pub const ALL: [Dropped; 5] = [
        Dropped::Crop,
        Dropped::Opacity,
        Dropped::Screening,
        Dropped::Ground,
        Dropped::Component,
    ];

    /// The reason's name in `--json` and the summary.
    pub fn name(self) -> &'static str {
        match self {
            Dropped::Crop => "crop",
            Dropped::Opacity => "opacity",
            Dropped::Screening => "screening",
            Dropped::Ground => "ground",
            Dropped::Component => "component",
        }
    }
}

/// sigmoid(opacity logit).
pub fn opacity(s: &Splat) -> f64 {
    1.0 / (1.0 + (-s.opacity_logit).exp())
}

/// Applies `crop` and `opacity_min` to `splats`: one entry per splat, `None` for the kept
/// ones. Errors (naming the option) when either keeps no splat.
pub fn crop_and_opacity(
    splats: &[Splat],
    crop: Option<&CropBox>,
    opacity_min: Option<f64>,
) -> Result<Vec<Option<Dropped>>> {
    let mut reasons: Vec<Option<Dropped>> = splats
        .iter()
        .map(|s| {
            crop.is_some_and(|c| !c.contains(s.position))
                .then_some(Dropped::Crop)
        })
        .collect();
    if let Some(c) = crop
        && reasons.iter().all(Option::is_some)
    {
        return Err(Error::Invalid(format!(
            "--crop {} keeps no splat of the {} (their centres span {:?}..{:?})",
            c.describe(),
            splats.len(),
            span(splats, |_| true).0,
            span(splats, |_| true).1
        )));
    }
    if let Some(a) = opacity_min {
        for (r, s) in reasons.iter_mut().zip(splats) {
            if r.is_none() && opacity(s) < a {
                *r = Some(Dropped::Opacity);
            }
        }
        if reasons.iter().all(Option::is_some) {
            let best = splats.iter().map(opacity).fold(0.0, f64::max);
            return Err(Error::Invalid(format!(
                "--opacity-min {a} keeps no splat{} (the largest opacity is {best:.4})",
                if crop.is_some() { " in the crop" } else { "" }
            )));
        }
    }
    Ok(reasons)
}

/// The box of the centres of the splats with `keep(i)`, scene units.
pub fn span(splats: &[Splat], keep: impl Fn(usize) -> bool) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (i, s) in splats.iter().enumerate() {
        if keep(i) {
            for a in 0..3 {
                lo[a] = lo[a].min(s.position[a]);
                hi[a] = hi[a].max(s.position[a]);
            }
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn splat(x: f64, logit: f64) -> Splat {
        Splat {
            position: [x, 0.0, 0.0],
            log_scale: [-3.0; 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
            opacity_logit: logit,
            f_dc: [0.0; 3],
            sh_degree: 0,
            sh_rest: [[0.0; 3]; pienerf_runtime::field::gaussians::SH_REST],
        }
    }

    #[test]
    fn crop_then_opacity_and_empty_selections_name_the_option() {
        let splats = vec![splat(0.0, 2.0), splat(1.0, -2.0), splat(5.0, 2.0)];
        let crop = CropBox::from_corners([2.0, 1.0, 1.0], [-1.0, -1.0, -1.0]);
        let r = crop_and_opacity(&splats, Some(&crop), Some(0.5)).unwrap();
        assert_eq!(r, vec![None, Some(Dropped::Opacity), Some(Dropped::Crop)]);
        let far = CropBox::from_corners([10.0; 3], [11.0; 3]);
        let e = crop_and_opacity(&splats, Some(&far), None).unwrap_err();
        assert!(e.to_string().contains("--crop"), "{e}");
        let e = crop_and_opacity(&splats, None, Some(0.99)).unwrap_err();
        assert!(e.to_string().contains("--opacity-min 0.99"), "{e}");
    }
}
