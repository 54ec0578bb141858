//! Screening 3D Gaussian splats against the scene they belong to, before sampling.
//!
//! A splat far outside the scene or wider than the scene inflates the sampled bounding box, and
//! with it the lattice, the IP count and every later stage (a corrupted 100 KB file once gave
//! 60,000 IPs and 1.4 GB instead of 7,000 IPs). The scene's **robust box** is, per axis, the
//! [`LOW_PERCENTILE`]–[`HIGH_PERCENTILE`] range of the splat centres; its size L is the box's
//! longest edge, at least twice the median truncated half-width (so a scene of one or a few
//! splats keeps them). A splat is dropped (and counted) when
//!
//! - its centre lies more than [`FAR_FACTOR`]·L outside the robust box on some axis, or
//! - its truncated half-width `CUTOFF_SIGMAS · exp(max log scale)` exceeds [`WIDE_FACTOR`]·L.
//!
//! More than [`MAX_REJECTED_FRACTION`] dropped refuses the file ([`ScreenReport::check`]).
//! Non-finite values are not screened here: the reader rejects such a file as corrupt.
//! Positions are in scene units.

use pienerf_runtime::field::gaussians::{CUTOFF_SIGMAS, Splat};

/// Lower percentile of the splat centres that bounds the robust box, per axis (the box is
/// robust to a tenth of the splats being garbage on either side: a fuzzed 40-splat file with
/// 3 shifted splats passed a 2–98% box and gave 39,000 IPs instead of 3,000).
pub const LOW_PERCENTILE: f64 = 0.10;
/// Upper percentile of the splat centres that bounds the robust box, per axis.
pub const HIGH_PERCENTILE: f64 = 0.90;
/// A centre farther than this × L outside the robust box is absurd.
pub const FAR_FACTOR: f64 = 1.0;
/// A truncated half-width above this × L is absurd.
pub const WIDE_FACTOR: f64 = 1.0;

/// A file in which more than this fraction of the splats is absurd is refused as corrupt: the
/// robust box itself is then made of garbage (a fuzzed 40-splat file with 22 such splats gave
/// 60,000 IPs).
pub const MAX_REJECTED_FRACTION: f64 = 0.25;

/// What [`screen`] dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ScreenReport {
    /// Splats whose centre lies far outside the robust box.
    pub far: usize,
    /// Splats wider than the scene.
    pub wide: usize,
}

impl ScreenReport {
    /// Splats dropped for either reason.
    pub fn rejected(&self) -> usize {
        self.far + self.wide
    }

    /// Refuses a file of `total` splats in which more than [`MAX_REJECTED_FRACTION`] were
    /// dropped (the reason names the counts).
    pub fn check(&self, total: usize) -> Result<(), String> {
        let fraction = self.rejected() as f64 / total.max(1) as f64;
        if fraction > MAX_REJECTED_FRACTION {
            return Err(format!(
                "{} of {total} splats ({:.0}%) lie far outside the scene ({}) or are wider than \
                 it ({}): more than {:.0}%, the file looks corrupt",
                self.rejected(),
                100.0 * fraction,
                self.far,
                self.wide,
                100.0 * MAX_REJECTED_FRACTION
            ));
        }
        Ok(())
    }
}

/// The `q`-quantile (0 ≤ q ≤ 1) of `values` by nearest rank; `values` is reordered.
fn quantile(values: &mut [f64], q: f64) -> f64 {
    let i = ((values.len() - 1) as f64 * q).round() as usize;
    *values.select_nth_unstable_by(i, f64::total_cmp).1
}

/// Truncated half-width of a splat along its widest axis, scene units.
fn half_width(s: &Splat) -> f64 {
    CUTOFF_SIGMAS * s.log_scale.iter().fold(f64::MIN, |a, &b| a.max(b)).exp()
}

/// The robust box `(low, high)` per axis and its size L (see the module documentation).
fn robust_box(splats: &[Splat]) -> ([f64; 3], [f64; 3], f64) {
    let mut low = [0.0; 3];
    let mut high = [0.0; 3];
    let mut column = Vec::with_capacity(splats.len());
    for a in 0..3 {
        column.clear();
        column.extend(splats.iter().map(|s| s.position[a]));
        low[a] = quantile(&mut column, LOW_PERCENTILE);
        high[a] = quantile(&mut column, HIGH_PERCENTILE);
    }
    let mut widths: Vec<f64> = splats.iter().map(half_width).collect();
    let median = quantile(&mut widths, 0.5);
    let longest = (0..3).map(|a| high[a] - low[a]).fold(0.0, f64::max);
    (low, high, longest.max(2.0 * median))
}

/// Keeps the splats that are neither far outside the scene nor wider than it. Splat values
/// must be finite (as [`pienerf_runtime::field::gaussians::read_splats`] guarantees).
pub fn screen(splats: Vec<Splat>) -> (Vec<Splat>, ScreenReport) {
    let (keep, report) = screen_mask(&splats);
    let kept = splats
        .into_iter()
        .zip(keep)
        .filter_map(|(s, k)| k.then_some(s))
        .collect();
    (kept, report)
}

/// [`screen`] as one flag per splat, `true` for the splats kept.
pub fn screen_mask(splats: &[Splat]) -> (Vec<bool>, ScreenReport) {
    let mut report = ScreenReport::default();
    if splats.is_empty() {
        return (Vec::new(), report);
    }
    let (low, high, size) = robust_box(splats);
    let keep = splats
        .iter()
        .map(|s| {
            let far = (0..3).any(|a| {
                s.position[a] < low[a] - FAR_FACTOR * size
                    || s.position[a] > high[a] + FAR_FACTOR * size
            });
            let wide = half_width(s) > WIDE_FACTOR * size;
            report.far += far as usize;
            report.wide += (wide && !far) as usize;
            !(far || wide)
        })
        .collect();
    (keep, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::math::rng::SplitMix64;

    fn splat(position: [f64; 3], sigma: f64) -> Splat {
        Splat {
            position,
            log_scale: [sigma.ln(); 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
            opacity_logit: 2.0,
            f_dc: [0.0; 3],
            sh_degree: 0,
            sh_rest: [[0.0; 3]; pienerf_runtime::field::gaussians::SH_REST],
        }
    }

    fn ball(n: usize, seed: u64) -> Vec<Splat> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| {
                let p = [0; 3].map(|_| 2.0 * rng.uniform() - 1.0);
                splat(p, 0.05 + 0.05 * rng.uniform())
            })
            .collect()
    }

    #[test]
    fn a_clean_scene_keeps_every_splat() {
        let splats = ball(500, 3);
        let (kept, report) = screen(splats.clone());
        assert_eq!(report, ScreenReport::default());
        assert_eq!(kept, splats);
    }

    #[test]
    fn far_and_wide_splats_are_dropped_and_counted() {
        let mut splats = ball(500, 4);
        splats.push(splat([0.0, 0.0, -5.9], 0.08));
        splats.push(splat([1e6, 0.0, 0.0], 1e-3));
        splats.push(splat([0.1, 0.2, 0.3], 1.0));
        // Just inside both limits: kept.
        splats.push(splat([0.0, 2.3, 0.0], 0.3));
        let (kept, report) = screen(splats);
        assert_eq!(report, ScreenReport { far: 2, wide: 1 });
        assert_eq!(report.rejected(), 3);
        assert_eq!(kept.len(), 501);
        assert!(kept.iter().any(|s| s.position == [0.0, 2.3, 0.0]));
    }

    #[test]
    fn a_file_of_mostly_absurd_splats_is_refused() {
        let report = ScreenReport { far: 8, wide: 3 };
        assert!(report.check(100).is_ok());
        let msg = report.check(40).unwrap_err();
        assert!(msg.contains("11 of 40") && msg.contains("corrupt"), "{msg}");
    }

    #[test]
    fn a_single_splat_is_kept() {
        let one = vec![splat([3.0, 4.0, 5.0], 2.0)];
        let (kept, report) = screen(one.clone());
        assert_eq!((kept, report.rejected()), (one, 0));
    }
}
