//! How the viewer turns a simulation state into a picture: the [`FrameRenderer`] trait, and its
//! implementation by the volume ray march through the ray warp ([`MarchRenderer`]), which
//! draws both scene kinds (radiance grids and 3DGS fields).
//!
//! Another renderer (e.g. a splat rasterizer of the deformed Gaussians) implements
//! [`FrameRenderer`] and is chosen in [`for_scene`].

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use pienerf_runtime::field::{Aabb, RadianceField};
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::camera::Camera;
use pienerf_runtime::render::{self, Image, RenderOptions};
use pienerf_runtime::warp::deformer::{Deformer, ip_spacing};
use pienerf_runtime::warp::{Warp, WarpKind, WarpOptions};
use pienerf_runtime::{Error, ReducedModel};

/// One stage of a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage {
    pub name: &'static str,
    /// Wall time, s.
    pub seconds: f64,
    /// Whether its cost grows with the image's pixel count (what a lower internal
    /// resolution speeds up).
    pub per_pixel: bool,
}

/// The stages of one frame, in order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimes(pub Vec<Stage>);

impl StageTimes {
    /// Sum over the stages (all of them, or only those that are per pixel), s.
    pub fn total(&self, per_pixel_only: bool) -> f64 {
        self.0
            .iter()
            .filter(|s| s.per_pixel || !per_pixel_only)
            .map(|s| s.seconds)
            .sum()
    }

    /// Times `f` as stage `name`.
    pub fn time<T>(&mut self, name: &'static str, per_pixel: bool, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let out = f();
        self.0.push(Stage {
            name,
            seconds: t.elapsed().as_secs_f64(),
            per_pixel,
        });
        out
    }
}

/// Draws the object in a state.
pub trait FrameRenderer: Send {
    /// Renders `state` from `camera` into `out` (resized to the camera's image size).
    fn render(
        &mut self,
        state: &State,
        camera: &Camera,
        out: &mut Image,
    ) -> Result<StageTimes, Error>;

    /// The scene's bounding box at rest, scene units (the orbit's centre, the default camera).
    fn bounds(&self) -> Aabb;

    /// The local-map order of the ray warp, for renderers that warp rays (`None` otherwise).
    fn warp(&self) -> Option<WarpKind>;

    /// Sets the warp order (renderers without a ray warp ignore it).
    fn set_warp(&mut self, kind: WarpKind);
}

/// The renderer for a scene file: a radiance grid `.h5` or a 3DGS `.ply`, both by the march.
pub fn for_scene(
    model: Arc<ReducedModel>,
    scene: &Path,
    warp: WarpKind,
) -> Result<Box<dyn FrameRenderer>, Error> {
    let (field, density_scale) = crate::render::load_scene(scene)?;
    Ok(Box::new(MarchRenderer::new(
        model,
        field,
        density_scale,
        warp,
    )))
}

/// Emission–absorption ray marching ([`render::render`]) through the deformed-to-rest warp.
pub struct MarchRenderer {
    model: Arc<ReducedModel>,
    field: Box<dyn RadianceField>,
    opts: RenderOptions,
    spacing: f64,
    warp: WarpKind,
}

impl MarchRenderer {
    pub fn new(
        model: Arc<ReducedModel>,
        field: Box<dyn RadianceField>,
        density_scale: f64,
        warp: WarpKind,
    ) -> Self {
        let opts = RenderOptions {
            density_scale,
            ..RenderOptions::for_bounds(&field.bbox())
        };
        let spacing = ip_spacing(&model);
        MarchRenderer {
            model,
            field,
            opts,
            spacing,
            warp,
        }
    }
}

impl FrameRenderer for MarchRenderer {
    fn render(
        &mut self,
        state: &State,
        camera: &Camera,
        out: &mut Image,
    ) -> Result<StageTimes, Error> {
        let mut times = StageTimes::default();
        let ips = times.time("deform", false, || Deformer::new(&self.model).deform(state))?;
        let warp = times.time("warp", false, || {
            Warp::new(&ips, self.spacing, WarpOptions::with_kind(self.warp))
        })?;
        *out = times.time("march", true, || {
            render::render(self.field.as_ref(), &warp, camera, &self.opts).0
        });
        Ok(times)
    }

    fn bounds(&self) -> Aabb {
        self.field.bbox()
    }

    fn warp(&self) -> Option<WarpKind> {
        Some(self.warp)
    }

    fn set_warp(&mut self, kind: WarpKind) {
        self.warp = kind;
    }
}
