//! How the viewer turns a simulation state into a picture: the [`FrameRenderer`] trait and its
//! two implementations, the tile rasterizer of the deformed 3DGS splats ([`SplatFrames`], for
//! `.ply` scenes) and the volume ray march through the ray warp ([`MarchRenderer`], for
//! radiance grids), chosen in [`for_scene`].

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use pienerf_runtime::field::{Aabb, RadianceField};
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::background::SceneMarch;
use pienerf_runtime::render::camera::Camera;
use pienerf_runtime::render::splat::scene::SceneBinding;
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud, SplatOptions, SplatRenderer};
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

/// The renderer for a scene file: the splat rasterizer for a 3DGS `.ply`, the ray march for a
/// radiance grid `.h5`. With a capture record in the model, `background` draws the static
/// rest of the scene around the body (false: the body alone).
pub fn for_scene(
    model: Arc<ReducedModel>,
    scene: &Path,
    warp: WarpKind,
    background: bool,
) -> Result<Box<dyn FrameRenderer>, Error> {
    if scene.extension().and_then(|e| e.to_str()) == Some("ply") {
        return Ok(Box::new(SplatFrames::new(model, scene, background)?));
    }
    let (field, density_scale) = crate::render::load_scene(scene)?;
    Ok(Box::new(MarchRenderer::new(
        model,
        field,
        density_scale,
        warp,
        background,
    )?))
}

/// Emission–absorption ray marching ([`render::render`]) through the deformed-to-rest warp.
pub struct MarchRenderer {
    model: Arc<ReducedModel>,
    field: Box<dyn RadianceField>,
    /// The captured scene's background, when the model has a capture record.
    scene: Option<SceneMarch>,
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
        background: bool,
    ) -> Result<Self, Error> {
        let opts = RenderOptions {
            density_scale,
            ..RenderOptions::for_bounds(&field.bbox())
        };
        let spacing = ip_spacing(&model);
        let scene = SceneMarch::new(&model, field.bbox(), background)?;
        Ok(MarchRenderer {
            model,
            field,
            scene,
            opts,
            spacing,
            warp,
        })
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
        let field = self.field.as_ref();
        *out = times.time("march", true, || match &self.scene {
            Some(s) => render::render(field, &s.map(&warp), camera, &self.opts).0,
            None => render::render(field, &warp, camera, &self.opts).0,
        });
        Ok(times)
    }

    fn bounds(&self) -> Aabb {
        pienerf_runtime::render::camera::framing(&self.model, self.field.bbox())
    }

    fn warp(&self) -> Option<WarpKind> {
        Some(self.warp)
    }

    fn set_warp(&mut self, kind: WarpKind) {
        self.warp = kind;
    }
}

/// The 3DGS path: the splats bound to the model once, moved by the state every frame and
/// rasterized (`pienerf_runtime::render::splat`); no ray warp.
pub struct SplatFrames {
    model: Arc<ReducedModel>,
    cloud: SplatCloud,
    binding: SceneBinding,
    deformed: DeformedSplats,
    renderer: SplatRenderer,
    opts: SplatOptions,
}

impl SplatFrames {
    pub fn new(model: Arc<ReducedModel>, scene: &Path, background: bool) -> Result<Self, Error> {
        let cloud = crate::render_splat::load(scene)?;
        let opts = crate::render_splat::Options { background };
        let (cloud, binding) = crate::render_splat::scene(&model, cloud, opts)?;
        Ok(SplatFrames {
            model,
            cloud,
            binding,
            deformed: DeformedSplats::default(),
            renderer: SplatRenderer::new(),
            opts: SplatOptions::default(),
        })
    }
}

impl FrameRenderer for SplatFrames {
    fn render(
        &mut self,
        state: &State,
        camera: &Camera,
        out: &mut Image,
    ) -> Result<StageTimes, Error> {
        let mut times = StageTimes::default();
        let deformer = Deformer::new(&self.model);
        times.time("deform", false, || {
            self.binding.deform(&deformer, state, &mut self.deformed)
        })?;
        let s = self
            .renderer
            .render(&self.cloud, &self.deformed, camera, &self.opts, out);
        for (name, seconds, per_pixel) in [
            ("project", s.project, false),
            ("bin/sort", s.bin_sort, true),
            ("shade", s.shade, true),
        ] {
            times.0.push(Stage {
                name,
                seconds,
                per_pixel,
            });
        }
        Ok(times)
    }

    fn bounds(&self) -> Aabb {
        pienerf_runtime::render::camera::framing(&self.model, self.cloud.bounds())
    }

    fn warp(&self) -> Option<WarpKind> {
        None
    }

    fn set_warp(&mut self, _kind: WarpKind) {}
}
