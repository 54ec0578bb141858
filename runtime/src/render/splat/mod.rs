//! Real-time 3DGS rendering: forward splat deformation and a tile rasterizer (the path of
//! 3DGS viewers and PhysGaussian), as opposed to the volume ray march of [`crate::render`].
//!
//! # Pipeline (per frame, no allocation once the buffers have grown)
//! 1. **Deform** ([`bind::SplatBinding`]): each splat is bound once, at rest, to its
//!    [`bind::NEIGHBOURS`] nearest IPs with fixed weights; per frame the bound IPs are deformed
//!    and each splat gets its centre `x' = φ(X)` and its `F` from the blended local quadratic
//!    maps ([`DeformedSplats`]). The rest state maps every splat to itself exactly.
//! 2. **Project** (`project`): `Σ' = F Σ Fᵀ`, EWA projection to a 2D covariance, its conic,
//!    the 3σ ellipse's pixel box, and the view-dependent colour (SH up to degree 3) evaluated
//!    at the view direction rotated back by the rotation of F (polar decomposition `F = R U`),
//!    so highlights follow the object; with AVX2+FMA 8 splats at a time.
//! 3. **Sort and bin** (`raster`): the visible splats are sorted once by view depth (a stable
//!    radix sort), then listed in that order in every 16×16 tile their ellipse box overlaps,
//!    so each tile's list is front to back; the listing runs in parallel over depth bands
//!    (counts per band and tile, a prefix sum, fills).
//! 4. **Shade** (`raster`, `composite`): one tile per task (in parallel, rayon, whatever pool
//!    the caller runs in; the longest tile lists first), front-to-back alpha compositing with
//!    early termination, one splat's box row at a time: with AVX2+FMA (run-time detection)
//!    8 pixels per instruction, else a portable scalar loop (the same pixels up to f32
//!    rounding).
//!
//! # Conventions (the same in `tests/scripts/splat_reference.py`)
//! - **Camera**: [`Camera`]'s OpenGL convention. Camera space `v = Rᵀ(p − o)`, view depth
//!   `t = −v_z`; splats with `t <` [`NEAR`] are dropped. Pixel coordinates are continuous,
//!   `u = W/2 + f v_x / t`, `w = H/2 − f v_y / t` (pixel (i, j) has its centre at
//!   `(i + ½, j + ½)`), f the focal length in pixels.
//! - **EWA**: `Σ₂ = J Rᵀ Σ' R Jᵀ + 0.3·I` (pixels²) with the Jacobian of (u, w) at the centre,
//!   `J = [[f/t, 0, f v_x/t²], [0, −f/t, −f v_y/t²]]` with `v_x/t`, `v_y/t` clamped to
//!   `FRUSTUM_CLAMP` = 1.3 half fields of view in J only (as 3DGS does: a splat far outside
//!   the view cone, e.g. a background shell around the camera, would otherwise be linearised
//!   into an ellipse over the whole image); the 0.3 px²
//!   dilation is added to the diagonal, the opacity is not rescaled.
//! - **Footprint**: a splat covers the pixels inside its 3σ ellipse, `dᵀΣ₂⁻¹d ≤ 9` with d the
//!   pixel centre minus the projected centre; its box is `±√(cut·Σ₂_aa)` per axis with
//!   `cut = min(9, 2 ln(o / MIN_ALPHA))` (outside that smaller ellipse α < [`MIN_ALPHA`]
//!   anyway), so the result does not depend on the tiling.
//! - **Tiles**: [`TILE`]×[`TILE`] pixels. **Sort key**: view depth t of the centre (f32), ties
//!   by splat index.
//! - **Alpha**: `α = min(0.99, o·exp(−½ dᵀΣ₂⁻¹d))` with `o = sigmoid(opacity)`; a splat with
//!   `α <` [`MIN_ALPHA`] at a pixel is skipped there.
//! - **Compositing**: front to back, `C += T α c`, `T ← T (1 − α)`, starting at T = 1; a pixel
//!   stops after the splat that brings T below [`MIN_TRANSMITTANCE`] (that splat counts). The
//!   pixel is `C + T·background` ([`SplatOptions::background`], white by default).
//! - **Colour**: `c = max(0, 0.5 + Σ_k sh_k Y_k(d))` per channel, d the unit direction from the
//!   camera centre to the splat centre (rotated back into rest space by Rᵀ), Inria's real-SH
//!   constants and signs (module `sh`). Colours are composited as stored (sRGB, as 3DGS does);
//!   the image is not clamped.
//! - **Precision**: f32 for every per-splat and per-pixel quantity; the camera in f64.
//!
//! Files: `bind` (binding and per-frame deformation), `scene` (a captured scene: the selected
//! body bound and moved, the static background passed through in the same cloud), `sh` (spherical harmonics, polar
//! rotation), `project` (EWA projection; `project/avx2` its 8-lane path), `raster` (sorting, binning, the tile loop),
//! `composite` (the row kernels), `tests`.

pub mod bind;
mod composite;
mod project;
mod raster;
pub mod scene;
mod sh;
#[cfg(test)]
mod tests;

use std::time::Instant;

use crate::error::{Error, Result};
use crate::field::Aabb;
use crate::field::gaussians::{SH_REST, Splat};
use crate::render::Image;
use crate::render::camera::Camera;

pub use project::Projected;

/// Tile edge, pixels.
pub const TILE: usize = 16;
/// Splats nearer than this view depth (scene units) are not drawn.
pub const NEAR: f32 = 0.01;
/// Smallest alpha composited.
pub const MIN_ALPHA: f32 = 1.0 / 255.0;
/// Largest alpha of one splat at one pixel.
pub const MAX_ALPHA: f32 = 0.99;
/// A pixel stops compositing once its transmittance falls below this.
pub const MIN_TRANSMITTANCE: f32 = 1e-4;
/// Screen-space dilation added to the projected covariance's diagonal, pixels².
pub const DILATION: f32 = 0.3;
/// The footprint's cut, in standard deviations of the projected Gaussian.
pub const CUTOFF_SIGMAS: f32 = 3.0;
/// Coefficients per channel at SH degree 3 (the DC term included).
pub const SH_COEFFS: usize = SH_REST + 1;

/// The rest splats in the rasterizer's layout (f32, structure of arrays).
#[derive(Clone, Debug, Default)]
pub struct SplatCloud {
    /// Rest centres, scene units.
    pub position: Vec<[f32; 3]>,
    /// Rest covariances Σ = R S Sᵀ Rᵀ as (xx, yy, zz, xy, xz, yz), scene units².
    pub covariance: Vec<[f32; 6]>,
    /// sigmoid(opacity logit).
    pub opacity: Vec<f32>,
    /// SH coefficients `sh[k][c]`, k = 0 the DC term, in rest space.
    pub sh: Vec<[[f32; 3]; SH_COEFFS]>,
    /// Highest SH degree over the splats (0..=3): bands above it are skipped.
    pub sh_degree: usize,
}

impl SplatCloud {
    /// From the splats of a 3DGS file; errors name the first bad splat (non-finite values,
    /// degenerate quaternion, |log scale| above the field's limit).
    pub fn new(splats: &[Splat]) -> Result<Self> {
        if splats.is_empty() {
            return Err(Error::Other("splats: the scene has no splats".into()));
        }
        let mut c = SplatCloud {
            sh_degree: splats.iter().map(|s| s.sh_degree).max().unwrap_or(0),
            ..Self::default()
        };
        for (i, s) in splats.iter().enumerate() {
            let cov = crate::field::gaussians::covariance(s)
                .map_err(|r| Error::Other(format!("splats: vertex {i}: {r}")))?;
            c.position.push(s.position.map(|v| v as f32));
            c.covariance.push(cov.map(|v| v as f32));
            c.opacity
                .push((1.0 / (1.0 + (-s.opacity_logit).exp())) as f32);
            let mut sh = [[0.0f32; 3]; SH_COEFFS];
            sh[0] = s.f_dc.map(|v| v as f32);
            for (k, band) in s.sh_rest.iter().enumerate() {
                sh[k + 1] = band.map(|v| v as f32);
            }
            c.sh.push(sh);
        }
        Ok(c)
    }

    /// Number of splats.
    pub fn len(&self) -> usize {
        self.position.len()
    }

    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// The box of the rest centres, scene units.
    pub fn bounds(&self) -> Aabb {
        let lo = self.position.iter().fold([f64::INFINITY; 3], |a, p| {
            std::array::from_fn(|i| a[i].min(p[i] as f64))
        });
        let hi = self.position.iter().fold([f64::NEG_INFINITY; 3], |a, p| {
            std::array::from_fn(|i| a[i].max(p[i] as f64))
        });
        Aabb::new(lo.into(), hi.into())
    }

    /// The splats flagged in `keep` (one flag per splat), in order: a captured scene's body
    /// alone. Panics when `keep` does not have one flag per splat.
    pub fn subset(&self, keep: &[bool]) -> SplatCloud {
        assert_eq!(keep.len(), self.len());
        let pick = |i: &usize| keep[*i];
        let idx: Vec<usize> = (0..self.len()).filter(pick).collect();
        SplatCloud {
            position: idx.iter().map(|&i| self.position[i]).collect(),
            covariance: idx.iter().map(|&i| self.covariance[i]).collect(),
            opacity: idx.iter().map(|&i| self.opacity[i]).collect(),
            sh: idx.iter().map(|&i| self.sh[i]).collect(),
            sh_degree: self.sh_degree,
        }
    }

    /// The rest state as [`DeformedSplats`]: centres unchanged, F = I.
    pub fn at_rest(&self) -> DeformedSplats {
        DeformedSplats {
            position: self.position.clone(),
            f: vec![IDENTITY; self.len()],
        }
    }
}

/// The 3×3 identity, row-major.
pub const IDENTITY: [f32; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// Per splat, the deformed centre (scene units) and `F[c][j]` at `3c + j` (world space).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DeformedSplats {
    pub position: Vec<[f32; 3]>,
    pub f: Vec<[f32; 9]>,
}

/// The knobs of the rasterizer (see the module documentation for the fixed conventions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplatOptions {
    /// RGB behind the object.
    pub background: [f32; 3],
}

impl Default for SplatOptions {
    fn default() -> Self {
        SplatOptions {
            background: crate::render::DEFAULT_BACKGROUND.map(|v| v as f32),
        }
    }
}

/// Wall-clock seconds of one frame's stages.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageSeconds {
    /// IP deformation and the per-splat centre and F (filled by the caller of [`bind`]).
    pub deform: f64,
    /// EWA projection and SH colour.
    pub project: f64,
    /// Tile binning and per-tile depth sort.
    pub bin_sort: f64,
    /// Compositing, and the copy into the row-major image.
    pub shade: f64,
}

impl StageSeconds {
    pub fn total(&self) -> f64 {
        self.deform + self.project + self.bin_sort + self.shade
    }

    /// Stage-wise sum.
    pub fn add(&mut self, o: &StageSeconds) {
        self.deform += o.deform;
        self.project += o.project;
        self.bin_sort += o.bin_sort;
        self.shade += o.shade;
    }
}

/// The rasterizer with its reusable per-frame buffers.
#[derive(Clone, Debug, Default)]
pub struct SplatRenderer {
    projected: Vec<Projected>,
    tiles: raster::TileLists,
}

impl SplatRenderer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Renders `cloud` deformed by `deformed` (same length) from `camera` into `image`
    /// (resized to the camera's size); returns the project, bin/sort and shade times
    /// (`deform` is 0).
    pub fn render(
        &mut self,
        cloud: &SplatCloud,
        deformed: &DeformedSplats,
        camera: &Camera,
        opts: &SplatOptions,
        image: &mut Image,
    ) -> StageSeconds {
        assert_eq!(cloud.len(), deformed.position.len());
        assert_eq!(cloud.len(), deformed.f.len());
        let mut s = StageSeconds::default();
        let t = Instant::now();
        project::project_all(cloud, deformed, camera, &mut self.projected);
        s.project = t.elapsed().as_secs_f64();
        let t = Instant::now();
        self.tiles
            .build(&self.projected, camera.width, camera.height);
        s.bin_sort = t.elapsed().as_secs_f64();
        let t = Instant::now();
        raster::shade(
            &self.projected,
            &self.tiles,
            opts.background,
            image,
            camera.width,
            camera.height,
        );
        s.shade = t.elapsed().as_secs_f64();
        s
    }

    /// Number of (tile, splat) entries of the last frame.
    pub fn tile_entries(&self) -> usize {
        self.tiles.entries()
    }
}

/// Renders one image (a convenience over [`SplatRenderer::render`]).
pub fn render_image(
    cloud: &SplatCloud,
    deformed: &DeformedSplats,
    camera: &Camera,
    opts: &SplatOptions,
) -> Image {
    let mut image = Image {
        width: 0,
        height: 0,
        rgb: Vec::new(),
    };
    SplatRenderer::new().render(cloud, deformed, camera, opts, &mut image);
    image
}
