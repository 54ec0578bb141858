//! Radiance fields: a density σ(x) (per scene unit of length) and a colour c(x) in [0, 1]³
//! (as captured, usually sRGB-encoded),
//! defined over an axis-aligned bounding box in scene units.
//!
//! This is what the precompute sampler reads to place integration points and what the renderer
//! reads to draw the (deformed) object.

use nalgebra::Point3;
pub mod gaussians;
pub mod grid;
pub use grid::RadianceGrid;

/// Axis-aligned box in scene units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

impl Aabb {
    pub fn new(min: Point3<f64>, max: Point3<f64>) -> Self {
        Self { min, max }
    }

    /// Edge lengths (max − min).
    pub fn extent(&self) -> nalgebra::Vector3<f64> {
        self.max - self.min
    }

    pub fn center(&self) -> Point3<f64> {
        nalgebra::center(&self.min, &self.max)
    }

    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

/// A radiance field: density and colour at any point of space.
///
/// Outside [`RadianceField::bbox`] the density is zero. Implementations must be cheap to query
/// from many threads at once (`Sync`).
pub trait RadianceField: Send + Sync {
    /// Volume density σ at `x` (scene units), in 1/scene-unit, ≥ 0.
    fn density(&self, x: &Point3<f64>) -> f64;

    /// RGB colour in [0, 1] at `x`, in the encoding of the capture (usually sRGB, as NeRF and
    /// 3DGS store it; the renderer composites in that space as they do).
    fn rgb(&self, x: &Point3<f64>) -> [f64; 3];

    /// The density level of the object's surface, when the field knows it (e.g. grids
    /// voxelized from a mesh); samplers then use it as their occupancy threshold.
    fn surface_density(&self) -> Option<f64> {
        None
    }

    /// σ(x) and, where σ(x) > 0, the colour c(x): what a renderer needs of one sample, in one
    /// lookup where the field can share the work (the default asks [`Self::density`], then
    /// [`Self::rgb`] only where σ > 0).
    fn density_then_rgb(&self, x: &Point3<f64>) -> (f64, Option<[f64; 3]>) {
        let sigma = self.density(x);
        (sigma, (sigma > 0.0).then(|| self.rgb(x)))
    }

    /// Bounding box of the region where the density may be non-zero.
    fn bbox(&self) -> Aabb;

    /// `Some(σ)` when the field can tell cheaply that the density equals σ everywhere in the
    /// axis-aligned box `[lo, hi]` (scene units); `None` (the default) when it cannot. Samplers
    /// use it to skip sub-sampling cells that lie wholly inside or wholly outside the object.
    fn uniform_density(&self, lo: [f64; 3], hi: [f64; 3]) -> Option<f64> {
        let _ = (lo, hi);
        None
    }

    /// A structure that tells in O(1) whether the density is zero in a box
    /// ([`grid::GridOccupancy`]), built by one pass over the field; the renderer's warp uses it
    /// to drop samples of zero density ([`crate::render::OccupiedWarp`]). `None` (the
    /// default): the field has none.
    fn occupancy(&self) -> Option<grid::GridOccupancy> {
        None
    }

    /// Densities at many points; `out.len() == xs.len()`.
    fn density_batch(&self, xs: &[Point3<f64>], out: &mut [f64]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = self.density(x);
        }
    }

    /// Density and colour at many points; `out.len() == xs.len()`.
    fn query_batch(&self, xs: &[Point3<f64>], out: &mut [(f64, [f64; 3])]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = (self.density(x), self.rgb(x));
        }
    }
}
