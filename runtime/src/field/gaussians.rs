//! 3D Gaussian splatting scenes (Inria PLY layout, REFERENCE §4) as a [`RadianceField`].
//!
//! Each splat i has a mean μᵢ, a covariance `Σᵢ = R S Sᵀ Rᵀ` with `S = diag(exp(scale))` and
//! `R` the rotation of the normalised quaternion (w, x, y, z), an opacity `sigmoid(opacity)` and
//! a degree-0 colour `cᵢ = clamp(0.5 + C0·f_dc, 0, 1)`. The field is
//!
//! ```text
//! σ(x) = Σᵢ sigmoid(oᵢ) exp(−½ dᵢᵀ Σᵢ⁻¹ dᵢ),   dᵢ = x − μᵢ,
//! c(x) = Σᵢ wᵢ(x) cᵢ / Σᵢ wᵢ(x)                (wᵢ the i-th term of σ)
//! ```
//!
//! **Density unit.** σ is taken as given and read as a density per scene unit, as for every
//! [`RadianceField`]; the sampler's occupancy test `1 − exp(−σδ) > α` interprets it. A splat
//! sum rarely exceeds a few units, so with the grid default δ = 1/128 almost nothing would count
//! as occupied: sample Gaussian scenes with δ = [`SUGGESTED_ALPHA_STEP`] (then α = 0.05 means
//! σ > 0.051, i.e. about one splat's 2.4σ-ellipsoid at opacity 0.5).
//!
//! Each splat is truncated outside its [`CUTOFF_SIGMAS`] ellipsoid, so a query only visits the
//! splats listed in one cell of a uniform acceleration grid; the bounding box is the union of
//! the truncated ellipsoids' boxes. Higher SH bands (`f_rest_*`) are read ([`Splat::sh_rest`],
//! for the splat rasterizer, `render::splat`) but ignored here: the field's colour is
//! view-independent.

use std::path::Path;

use nalgebra::Point3;

use super::{Aabb, RadianceField};
use crate::error::{Error, Result};
use crate::io::ply::read::read_ply_filtered;
use crate::math::cell_grid::{CellGrid, CellLayout, bounding_box};

/// Degree-0 real spherical-harmonic constant, 1/(2√π).
pub const SH_C0: f64 = 0.282_094_791_773_878_14;

/// Splats are truncated at this Mahalanobis distance (standard deviations): beyond it they
/// contribute nothing (a 3σ cut drops ≤ 1.1% of a splat's peak, e^{−4.5}).
pub const CUTOFF_SIGMAS: f64 = 3.0;

/// Ray step δ to use in the sampler's `α = 1 − exp(−σδ)` for Gaussian scenes, scene units
/// (see the module documentation).
pub const SUGGESTED_ALPHA_STEP: f64 = 1.0;

/// Highest SH degree read from `f_rest_*`.
pub const MAX_SH_DEGREE: usize = 3;

/// Number of SH coefficients per channel above degree 0 at [`MAX_SH_DEGREE`]: (3 + 1)² − 1.
pub const SH_REST: usize = 15;

/// Largest |log standard deviation| accepted: e^±50 keeps every product in the quadratic form
/// finite for points inside a splat's box.
pub const MAX_ABS_LOG_SCALE: f64 = 50.0;

/// A quaternion with a norm below this is degenerate.
const MIN_QUATERNION_NORM: f64 = 1e-12;

/// Upper bound on the number of acceleration cells.
const MAX_ACCEL_CELLS: usize = 1 << 21;

/// Acceleration cell edge as a multiple of the median truncated-splat width: a query visits
/// the splats whose boxes overlap its cell, ≈ density × (width + cell)³, so smaller cells visit
/// fewer; each splat is stored in ≈ (1 + 1/ratio)³ cells (27 at 0.5: 108 bytes per splat).
const ACCEL_CELL_PER_WIDTH: f64 = 0.5;

/// A splat overlapping more acceleration cells than this is kept in a list tested by every
/// query instead of being copied into each cell (large background splats).
const MAX_CELLS_PER_SPLAT: usize = 4096;

/// The vertex properties a 3DGS file must have.
const REQUIRED: [&str; 14] = [
    "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
    "rot_0", "rot_1", "rot_2", "rot_3",
];

/// One splat as stored in the file (scene units; `log_scale` = ln of standard deviations).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Splat {
    pub position: [f64; 3],
    pub log_scale: [f64; 3],
    /// Quaternion (w, x, y, z), not necessarily normalised.
    pub rotation: [f64; 4],
    /// Opacity logit; the opacity is `sigmoid(opacity_logit)`.
    pub opacity_logit: f64,
    /// Degree-0 SH coefficients per channel (r, g, b).
    pub f_dc: [f64; 3],
    /// SH degree of the file, 0..=[`MAX_SH_DEGREE`].
    pub sh_degree: usize,
    /// Higher SH coefficients: `sh_rest[k − 1][c]` is coefficient k (1..16, in the standard
    /// real-SH order l = 1: y, z, x; l = 2; l = 3) of channel c; zero above `sh_degree`. The
    /// file stores them channel-major: `f_rest_{c·K + k − 1}` with K = (degree + 1)² − 1.
    pub sh_rest: [[f64; 3]; SH_REST],
}

impl Splat {
    /// Checks what [`GaussianField::new`] requires of one splat: finite values, a log scale
    /// within ±[`MAX_ABS_LOG_SCALE`], a non-degenerate quaternion.
    pub fn check(&self) -> std::result::Result<(), String> {
        Kernel::new(self).map(|_| ())
    }
}

/// A splat prepared for evaluation.
#[derive(Clone, Copy, Debug)]
struct Kernel {
    mean: [f64; 3],
    /// Σ⁻¹ as (xx, yy, zz, xy, xz, yz).
    inv_cov: [f64; 6],
    /// sigmoid(opacity).
    weight: f64,
    rgb: [f64; 3],
    /// Half-widths of the truncated ellipsoid's box, `CUTOFF_SIGMAS·√Σ_aa`.
    half: [f64; 3],
}

impl Kernel {
    fn new(s: &Splat) -> std::result::Result<Self, String> {
        let r = validate(s)?;
        let var = s.log_scale.map(|l| (2.0 * l).exp());
        let cov = |i: usize, j: usize| (0..3).map(|k| r[i][k] * var[k] * r[j][k]).sum::<f64>();
        let inv = |i: usize, j: usize| (0..3).map(|k| r[i][k] / var[k] * r[j][k]).sum::<f64>();
        Ok(Self {
            mean: s.position,
            inv_cov: [
                inv(0, 0),
                inv(1, 1),
                inv(2, 2),
                inv(0, 1),
                inv(0, 2),
                inv(1, 2),
            ],
            weight: 1.0 / (1.0 + (-s.opacity_logit).exp()),
            rgb: s.f_dc.map(|f| (0.5 + SH_C0 * f).clamp(0.0, 1.0)),
            half: [0, 1, 2].map(|a| CUTOFF_SIGMAS * cov(a, a).sqrt()),
        })
    }

    /// The truncated ellipsoid's box `(mean − half, mean + half)`, scene units.
    fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        (
            std::array::from_fn(|a| self.mean[a] - self.half[a]),
            std::array::from_fn(|a| self.mean[a] + self.half[a]),
        )
    }

    /// This splat's term of σ at `p`, zero beyond the cutoff.
    fn eval(&self, p: &Point3<f64>) -> f64 {
        let d = [p.x - self.mean[0], p.y - self.mean[1], p.z - self.mean[2]];
        let q = &self.inv_cov;
        let m2 = q[0] * d[0] * d[0]
            + q[1] * d[1] * d[1]
            + q[2] * d[2] * d[2]
            + 2.0 * (q[3] * d[0] * d[1] + q[4] * d[0] * d[2] + q[5] * d[1] * d[2]);
        // NaN fails the comparison and counts as outside.
        if m2 <= CUTOFF_SIGMAS * CUTOFF_SIGMAS {
            self.weight * (-0.5 * m2).exp()
        } else {
            0.0
        }
    }
}

/// Checks a splat's values (finite, |log scale| ≤ [`MAX_ABS_LOG_SCALE`], a non-degenerate
/// quaternion) and returns its rotation matrix (row-major).
fn validate(s: &Splat) -> std::result::Result<[[f64; 3]; 3], String> {
    let all = s
        .position
        .iter()
        .chain(&s.log_scale)
        .chain(&s.rotation)
        .chain(&s.f_dc)
        .chain(s.sh_rest.iter().flatten());
    if !all.chain([&s.opacity_logit]).all(|v| v.is_finite()) {
        return Err(format!("non-finite value in {s:?}"));
    }
    if let Some(v) = s.log_scale.iter().find(|v| v.abs() > MAX_ABS_LOG_SCALE) {
        return Err(format!("log scale {v} outside ±{MAX_ABS_LOG_SCALE}"));
    }
    rotation_matrix(s.rotation)
}

/// A splat's covariance `Σ = R S Sᵀ Rᵀ` (scene units²) as (xx, yy, zz, xy, xz, yz), after the
/// checks of [`GaussianField::new`] (the error says what is wrong).
pub fn covariance(s: &Splat) -> std::result::Result<[f64; 6], String> {
    let r = validate(s)?;
    let var = s.log_scale.map(|l| (2.0 * l).exp());
    let cov = |i: usize, j: usize| (0..3).map(|k| r[i][k] * var[k] * r[j][k]).sum::<f64>();
    Ok([
        cov(0, 0),
        cov(1, 1),
        cov(2, 2),
        cov(0, 1),
        cov(0, 2),
        cov(1, 2),
    ])
}

/// Rotation matrix of the normalised quaternion (w, x, y, z), row-major.
fn rotation_matrix(q: [f64; 4]) -> std::result::Result<[[f64; 3]; 3], String> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n < MIN_QUATERNION_NORM {
        return Err(format!("degenerate rotation quaternion {q:?}"));
    }
    let [w, x, y, z] = q.map(|v| v / n);
    Ok([
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ])
}

/// A uniform grid ([`CellGrid`]) over the bounding box listing, per cell, the splats whose
/// truncated box overlaps it, plus the splats too large to copy into their cells.
#[derive(Clone, Debug)]
struct AccelGrid {
    grid: CellGrid,
    /// Splats overlapping more than [`MAX_CELLS_PER_SPLAT`] cells, tested by every query.
    large: Vec<u32>,
}

impl AccelGrid {
    /// Cell edge [`ACCEL_CELL_PER_WIDTH`] × the median truncated-splat width, at most
    /// [`MAX_ACCEL_CELLS`] cells.
    fn build(kernels: &[Kernel], bbox: &Aabb) -> std::result::Result<Self, String> {
        let ext = bbox.extent();
        let mut widths: Vec<f64> = kernels
            .iter()
            .map(|k| 2.0 * k.half.iter().fold(0.0f64, |a, &b| a.max(b)))
            .collect();
        let mid = widths.len() / 2;
        let median = *widths.select_nth_unstable_by(mid, f64::total_cmp).1;
        let cell = (ACCEL_CELL_PER_WIDTH * median).max(ext.max() / MAX_ACCEL_CELLS as f64);
        let layout = CellLayout::new(bbox.min.into(), bbox.max.into(), cell, MAX_ACCEL_CELLS);
        let is_large: Vec<bool> = kernels
            .iter()
            .map(|k| {
                let (lo, hi) = k.bounds();
                layout.overlap_count(lo, hi) > MAX_CELLS_PER_SPLAT
            })
            .collect();
        let large = (0..kernels.len() as u32)
            .filter(|&i| is_large[i as usize])
            .collect();
        let grid = CellGrid::from_boxes(layout, kernels.len(), |i| {
            (!is_large[i]).then(|| kernels[i].bounds())
        })
        .map_err(|e| format!("too many splat-cell overlaps: {e}"))?;
        Ok(Self { grid, large })
    }

    /// Splats that may be non-zero at `p` (inside the box).
    fn candidates(&self, p: &Point3<f64>) -> impl Iterator<Item = usize> + '_ {
        let cell = self.grid.items_at([p.x, p.y, p.z]);
        cell.iter().chain(&self.large).map(|&i| i as usize)
    }
}

/// A Gaussian splatting scene as a radiance field (see the module documentation).
#[derive(Clone, Debug)]
pub struct GaussianField {
    kernels: Vec<Kernel>,
    bbox: Aabb,
    accel: AccelGrid,
}

impl GaussianField {
    /// Builds the field from splats; splats with zero opacity are dropped. Errors name the
    /// splat index (non-finite values, degenerate quaternion, out-of-range scale, no splats).
    pub fn new(splats: &[Splat]) -> Result<Self> {
        Self::build(splats).map_err(|r| Error::Other(format!("gaussians: {r}")))
    }

    /// Reads a 3DGS PLY file ([`read_splats`]) and builds the field.
    pub fn from_ply(path: &Path) -> Result<Self> {
        let splats = read_splats(path)?;
        Self::build(&splats).map_err(|r| Error::invalid(path, r))
    }

    fn build(splats: &[Splat]) -> std::result::Result<Self, String> {
        let mut kernels = Vec::with_capacity(splats.len());
        for (i, s) in splats.iter().enumerate() {
            let k = Kernel::new(s).map_err(|r| format!("vertex {i}: {r}"))?;
            if k.weight > 0.0 {
                kernels.push(k);
            }
        }
        if kernels.is_empty() {
            return Err(format!(
                "none of the {} splats has a non-zero opacity",
                splats.len()
            ));
        }
        let (lo, hi) = bounding_box(kernels.iter().map(Kernel::bounds)).unwrap_or_default();
        let bbox = Aabb::new(Point3::from(lo), Point3::from(hi));
        let accel = AccelGrid::build(&kernels, &bbox)?;
        Ok(Self {
            kernels,
            bbox,
            accel,
        })
    }

    /// Number of splats kept (non-zero opacity).
    pub fn len(&self) -> usize {
        self.kernels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.kernels.is_empty()
    }

    /// σ and the density-weighted colour at `p`.
    fn eval(&self, p: &Point3<f64>) -> (f64, [f64; 3]) {
        if !self.bbox.contains(p) {
            return (0.0, [0.0; 3]);
        }
        let mut sigma = 0.0;
        let mut c = [0.0; 3];
        for i in self.accel.candidates(p) {
            let k = &self.kernels[i];
            let w = k.eval(p);
            if w > 0.0 {
                sigma += w;
                for (ca, ka) in c.iter_mut().zip(k.rgb) {
                    *ca += w * ka;
                }
            }
        }
        if sigma > 0.0 {
            (sigma, c.map(|v| (v / sigma).clamp(0.0, 1.0)))
        } else {
            (0.0, [0.0; 3])
        }
    }
}

impl RadianceField for GaussianField {
    fn density(&self, x: &Point3<f64>) -> f64 {
        self.eval(x).0
    }

    /// Density-weighted mean splat colour; black where σ = 0.
    fn rgb(&self, x: &Point3<f64>) -> [f64; 3] {
        self.eval(x).1
    }

    fn bbox(&self) -> Aabb {
        self.bbox
    }

    fn query_batch(&self, xs: &[Point3<f64>], out: &mut [(f64, [f64; 3])]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = self.eval(x);
        }
    }
}

/// Reads the splats of a 3DGS PLY file: a `vertex` element with at least
/// `x y z f_dc_0..2 opacity scale_0..2 rot_0..3` (any scalar type; extra properties such as
/// normals are skipped) and optionally `f_rest_0..` with 3·((d + 1)² − 1) coefficients for an
/// SH degree d ≤ [`MAX_SH_DEGREE`] (see [`Splat::sh_rest`]). Values must be finite.
pub fn read_splats(path: &Path) -> Result<Vec<Splat>> {
    let ply = read_ply_filtered(path, &|e, p| {
        e == "vertex" && (REQUIRED.contains(&p) || p.starts_with("f_rest_"))
    })?;
    let cols: Vec<&[f64]> = REQUIRED
        .iter()
        .map(|name| ply.finite_scalar("vertex", name))
        .collect::<Result<_>>()?;
    let vertex = ply.element("vertex")?;
    let n = vertex.count;
    if n == 0 {
        return Err(Error::invalid(path, "the vertex element is empty"));
    }
    let rest_count = vertex
        .properties
        .iter()
        .filter(|p| p.name.starts_with("f_rest_"))
        .count();
    let degree = (0..=MAX_SH_DEGREE)
        .find(|d| 3 * ((d + 1) * (d + 1) - 1) == rest_count)
        .ok_or_else(|| {
            Error::invalid(
                path,
                format!("{rest_count} f_rest properties: expected 0, 9, 24 or 45 (SH degree ≤ 3)"),
            )
        })?;
    let per_channel = rest_count / 3;
    let rest: Vec<&[f64]> = (0..rest_count)
        .map(|j| ply.finite_scalar("vertex", &format!("f_rest_{j}")))
        .collect::<Result<_>>()?;
    Ok((0..n)
        .map(|i| {
            let v = |j: usize| cols[j][i];
            let mut sh_rest = [[0.0; 3]; SH_REST];
            for (k, coeff) in sh_rest.iter_mut().enumerate().take(per_channel) {
                *coeff = std::array::from_fn(|c| rest[c * per_channel + k][i]);
            }
            Splat {
                position: [v(0), v(1), v(2)],
                f_dc: [v(3), v(4), v(5)],
                opacity_logit: v(6),
                log_scale: [v(7), v(8), v(9)],
                rotation: [v(10), v(11), v(12), v(13)],
                sh_degree: degree,
                sh_rest,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::ply::write::write_ply;
    use crate::io::ply::{Element, PlyFormat, ScalarType};
    use crate::math::rng::SplitMix64;

    fn splat(
        position: [f64; 3],
        log_scale: [f64; 3],
        rotation: [f64; 4],
        opacity_logit: f64,
    ) -> Splat {
        Splat {
            position,
            log_scale,
            rotation,
            opacity_logit,
            f_dc: [0.0; 3],
            sh_degree: 0,
            sh_rest: [[0.0; 3]; SH_REST],
        }
    }

    fn sigmoid(x: f64) -> f64 {
        1.0 / (1.0 + (-x).exp())
    }

    #[test]
    fn single_isotropic_splat_has_the_expected_density() {
        let s = 0.1f64;
        let f = GaussianField::new(&[splat(
            [1.0, 2.0, 3.0],
            [s.ln(); 3],
            [1.0, 0.0, 0.0, 0.0],
            0.7,
        )])
        .unwrap();
        let c = Point3::new(1.0, 2.0, 3.0);
        assert!((f.density(&c) - sigmoid(0.7)).abs() < 1e-14);
        let off = Point3::new(1.0, 2.0 + s, 3.0);
        assert!((f.density(&off) - sigmoid(0.7) * (-0.5f64).exp()).abs() < 1e-14);
        // Truncated beyond the cutoff; the box is mean ± CUTOFF_SIGMAS·s.
        assert_eq!(f.density(&Point3::new(1.0 + 3.01 * s, 2.0, 3.0)), 0.0);
        let b = f.bbox();
        assert!((b.min.x - (1.0 - CUTOFF_SIGMAS * s)).abs() < 1e-12);
        assert!((b.max.z - (3.0 + CUTOFF_SIGMAS * s)).abs() < 1e-12);
    }

    #[test]
    fn rotation_turns_the_long_axis() {
        // 90° about z, given unnormalised: the splat's x axis (std 0.2) points along world y.
        let h = std::f64::consts::FRAC_1_SQRT_2 * 3.0;
        let g = splat(
            [0.0; 3],
            [0.2f64.ln(), 0.05f64.ln(), 0.05f64.ln()],
            [h, 0.0, 0.0, h],
            0.0,
        );
        let f = GaussianField::new(&[g]).unwrap();
        let along_y = f.density(&Point3::new(0.0, 0.2, 0.0));
        assert!((along_y - 0.5 * (-0.5f64).exp()).abs() < 1e-12, "{along_y}");
        assert!(f.density(&Point3::new(0.1, 0.0, 0.0)) < 0.5 * (-1.9f64).exp());
        assert!((f.bbox().max.y - 0.6).abs() < 1e-12 && (f.bbox().max.x - 0.15).abs() < 1e-12);
    }

    #[test]
    fn overlapping_splats_add_and_mix_colours() {
        let colour = |c: f64| (c - 0.5) / SH_C0;
        let mut a = splat([0.0; 3], [0.0; 3], [1.0, 0.0, 0.0, 0.0], 2.0);
        a.f_dc = [colour(1.0), colour(0.0), colour(0.25)];
        let mut b = splat([0.5, 0.0, 0.0], [0.0; 3], [1.0, 0.0, 0.0, 0.0], -1.0);
        b.f_dc = [colour(0.0), colour(1.0), 9.0];
        let f = GaussianField::new(&[a, b]).unwrap();
        let p = Point3::new(0.1, 0.0, 0.0);
        let wa = sigmoid(2.0) * (-0.5f64 * 0.01).exp();
        let wb = sigmoid(-1.0) * (-0.5f64 * 0.16).exp();
        assert!((f.density(&p) - (wa + wb)).abs() < 1e-14);
        let c = f.rgb(&p);
        let expect = [wa / (wa + wb), wb / (wa + wb), (0.25 * wa + wb) / (wa + wb)];
        for k in 0..3 {
            assert!((c[k] - expect[k]).abs() < 1e-12, "{c:?} {expect:?}");
        }
        assert_eq!(f.rgb(&Point3::new(50.0, 0.0, 0.0)), [0.0; 3]);
    }

    #[test]
    fn accelerated_queries_match_brute_force() {
        let mut rng = SplitMix64::new(7);
        let mut splats: Vec<Splat> = (0..600)
            .map(|_| {
                let mut r = || rng.uniform();
                splat(
                    [r() * 4.0, r() * 2.0, r()],
                    [
                        (0.01 + 0.1 * r()).ln(),
                        (0.01 + 0.1 * r()).ln(),
                        (0.01 + 0.05 * r()).ln(),
                    ],
                    [r() - 0.5, r() - 0.5, r() - 0.5, r() - 0.5],
                    4.0 * r() - 2.0,
                )
            })
            .collect();
        // Two huge splats land in the "large" list.
        splats.push(splat([2.0, 1.0, 0.5], [1.0; 3], [1.0, 0.0, 0.0, 0.0], -3.0));
        splats.push(splat(
            [0.0, 0.0, 0.0],
            [0.8, 0.5, 0.3],
            [0.3, 0.1, 0.9, 0.2],
            -2.0,
        ));
        let f = GaussianField::new(&splats).unwrap();
        assert_eq!(f.accel.large.len(), 2, "{:?}", f.accel.grid.layout());
        let b = f.bbox();
        for _ in 0..2000 {
            let p = Point3::new(
                b.min.x + rng.uniform() * b.extent().x,
                b.min.y + rng.uniform() * b.extent().y,
                b.min.z + rng.uniform() * b.extent().z,
            );
            let brute: f64 = f.kernels.iter().map(|k| k.eval(&p)).sum();
            assert!(
                (f.density(&p) - brute).abs() <= 1e-12 * brute.max(1.0),
                "{p:?}"
            );
        }
    }

    /// The Inria property list with `rest` f_rest coefficients.
    fn inria_names(rest: usize) -> Vec<String> {
        let mut names: Vec<String> = [
            "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
        ]
        .map(String::from)
        .to_vec();
        names.extend((0..rest).map(|i| format!("f_rest_{i}")));
        names.extend(
            [
                "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
            ]
            .map(String::from),
        );
        names
    }

    /// Writes a binary 3DGS file with `n` splats; property j of splat i is `value(i, j)`.
    fn write_inria(
        path: &Path,
        n: usize,
        rest: usize,
        value: impl Fn(usize, &str) -> f64,
    ) -> Vec<String> {
        let names = inria_names(rest);
        let mut vertex = Element::new("vertex", n);
        for name in &names {
            let v = (0..n).map(|i| value(i, name) as f32 as f64).collect();
            vertex = vertex.with_scalar(name, ScalarType::F32, v);
        }
        write_ply(
            path,
            PlyFormat::BinaryLittleEndian,
            &["3dgs test"],
            &[vertex],
        )
        .unwrap();
        names
    }

    fn inria_value(i: usize, name: &str) -> f64 {
        let t = i as f64;
        match name {
            "x" => 0.1 * t,
            "y" => -0.2 * t,
            "z" => 0.05 * t + 1.0,
            "scale_0" => -3.0 + 0.01 * t,
            "scale_1" => -2.5,
            "scale_2" => -4.0 - 0.02 * t,
            "rot_0" => 1.0 + t,
            "rot_1" => 0.25,
            "rot_2" => -0.5,
            "rot_3" => 0.125 * t,
            "opacity" => 1.5 - 0.1 * t,
            r if r.starts_with("f_rest_") => {
                0.01 * r["f_rest_".len()..].parse::<f64>().unwrap() - 0.001 * t
            }
            _ => 0.3,
        }
    }

    #[test]
    fn reads_full_inria_files_and_fewer_bands() {
        let dir = tempfile::tempdir().unwrap();
        for rest in [45, 24, 9, 0] {
            let path = dir.path().join(format!("splats_{rest}.ply"));
            let names = write_inria(&path, 20, rest, inria_value);
            assert_eq!(names.len(), 17 + rest);
            let splats = read_splats(&path).unwrap();
            assert_eq!(splats.len(), 20);
            for (i, s) in splats.iter().enumerate() {
                let v = |n: &str| inria_value(i, n) as f32 as f64;
                assert_eq!(s.position, [v("x"), v("y"), v("z")]);
                assert_eq!(s.log_scale, [v("scale_0"), v("scale_1"), v("scale_2")]);
                assert_eq!(s.rotation, [v("rot_0"), v("rot_1"), v("rot_2"), v("rot_3")]);
                assert_eq!(s.opacity_logit, v("opacity"));
                assert_eq!(s.f_dc, [v("f_dc_0"); 3]);
                let per_channel = rest / 3;
                assert_eq!((s.sh_degree + 1).pow(2) - 1, per_channel);
                for k in 0..SH_REST {
                    for c in 0..3 {
                        let expect = if k < per_channel {
                            v(&format!("f_rest_{}", c * per_channel + k))
                        } else {
                            0.0
                        };
                        assert_eq!(s.sh_rest[k][c], expect, "coefficient {k}, channel {c}");
                    }
                }
            }
            let f = GaussianField::from_ply(&path).unwrap();
            assert_eq!(f.len(), 20);
            let p = Point3::new(
                splats[3].position[0],
                splats[3].position[1],
                splats[3].position[2],
            );
            assert!(f.density(&p) >= sigmoid(splats[3].opacity_logit));
            let c = f.rgb(&p);
            assert!(
                (c[0] - (0.5 + SH_C0 * (0.3f32 as f64))).abs() < 1e-9,
                "{c:?}"
            );
        }
        assert_eq!(inria_names(45).len(), 62);
    }

    #[test]
    fn bad_splats_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let zero_rot = dir.path().join("zero_rot.ply");
        write_inria(&zero_rot, 5, 0, |i, n| {
            if i == 3 && n.starts_with("rot_") {
                0.0
            } else {
                inria_value(i, n)
            }
        });
        let msg = GaussianField::from_ply(&zero_rot).unwrap_err().to_string();
        assert!(
            msg.contains("zero_rot.ply") && msg.contains("vertex 3") && msg.contains("quaternion"),
            "{msg}"
        );
        let nan = dir.path().join("nan.ply");
        write_inria(&nan, 5, 9, |i, n| {
            if i == 2 && n == "opacity" {
                f64::NAN
            } else {
                inria_value(i, n)
            }
        });
        let msg = GaussianField::from_ply(&nan).unwrap_err().to_string();
        assert!(msg.contains("vertex 2") && msg.contains("opacity"), "{msg}");
        let inf = dir.path().join("inf.ply");
        write_inria(&inf, 5, 0, |i, n| {
            if i == 1 && n == "scale_1" {
                f64::INFINITY
            } else {
                inria_value(i, n)
            }
        });
        assert!(
            GaussianField::from_ply(&inf)
                .unwrap_err()
                .to_string()
                .contains("scale_1")
        );
        let odd = dir.path().join("odd_rest.ply");
        write_inria(&odd, 5, 12, inria_value);
        let msg = read_splats(&odd).unwrap_err().to_string();
        assert!(
            msg.contains("12 f_rest") && msg.contains("odd_rest.ply"),
            "{msg}"
        );
        let missing = dir.path().join("missing.ply");
        let vertex = Element::new("vertex", 1).with_scalar("x", ScalarType::F32, vec![0.0]);
        write_ply(&missing, PlyFormat::Ascii, &[], &[vertex]).unwrap();
        assert!(
            GaussianField::from_ply(&missing)
                .unwrap_err()
                .to_string()
                .contains("no property 'y'")
        );
        let huge = splat([0.0; 3], [60.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 0.0);
        assert!(GaussianField::new(&[huge]).is_err());
        let transparent = splat([0.0; 3], [0.0; 3], [1.0, 0.0, 0.0, 0.0], -1e4);
        assert!(
            GaussianField::new(&[transparent])
                .unwrap_err()
                .to_string()
                .contains("non-zero opacity")
        );
        assert!(GaussianField::new(&[]).is_err());
    }
}
