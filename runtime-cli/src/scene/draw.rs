//! Draws every object of a scene into one image with the splat rasterizer: each object's
//! splats are bound to its model and deformed by its state, then all of them are concatenated
//! into one cloud (positions in metres, world) so that they are depth-sorted together.

use nalgebra::{Point3, Vector3};
use pienerf_runtime::Error;
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::Image;
use pienerf_runtime::render::camera::Camera;
use pienerf_runtime::render::splat::bind::SplatBinding;
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud, SplatOptions, SplatRenderer};
use pienerf_runtime::warp::deformer::Deformer;

use super::{Scene, ViewSpec};

/// One drawn object: its splats' binding and deformer, the model's metres per scene unit.
struct Drawn<'a> {
    object: usize,
    binding: SplatBinding,
    deformer: Deformer<'a>,
    scale: f32,
}

/// The splats of every object that has a `radiance` file, ready to draw frames.
pub struct SceneDrawer<'a> {
    objects: Vec<Drawn<'a>>,
    /// All rest splats, object after object (rest covariances in each model's scene units:
    /// the per-object deformation gradients carry the scale to metres).
    cloud: SplatCloud,
    deformed: DeformedSplats,
    part: DeformedSplats,
    renderer: SplatRenderer,
    opts: SplatOptions,
}

impl<'a> SceneDrawer<'a> {
    /// Loads and binds the splats of every object with a `radiance` file (at least one).
    pub fn new(scene: &'a Scene) -> Result<Self, Error> {
        let mut objects = Vec::new();
        let mut cloud = SplatCloud::default();
        for (i, o) in scene.objects.iter().enumerate() {
            let Some(path) = &o.radiance else { continue };
            let c = crate::render_splat::load(path)?;
            let binding = SplatBinding::from_model(&o.model, &c)?;
            append(&mut cloud, &c);
            objects.push(Drawn {
                object: i,
                binding,
                deformer: Deformer::new(&o.model),
                scale: o.model.scale as f32,
            });
        }
        if objects.is_empty() {
            return Err(Error::invalid(
                &scene.path,
                "no object has a `radiance` splat file to draw",
            ));
        }
        let bg = scene.camera.background.map(|v| v as f32);
        Ok(SceneDrawer {
            objects,
            cloud,
            deformed: DeformedSplats::default(),
            part: DeformedSplats::default(),
            renderer: SplatRenderer::new(),
            opts: SplatOptions { background: bg },
        })
    }

    /// Draws the objects at `states` (one per scene object) from `camera` into `image`.
    pub fn draw(
        &mut self,
        states: &[State],
        camera: &Camera,
        image: &mut Image,
    ) -> Result<(), Error> {
        self.deformed.position.clear();
        self.deformed.f.clear();
        for d in &mut self.objects {
            d.binding
                .deform(&d.deformer, &states[d.object], &mut self.part)?;
            let s = d.scale;
            self.deformed
                .position
                .extend(self.part.position.iter().map(|p| p.map(|x| x * s)));
            self.deformed
                .f
                .extend(self.part.f.iter().map(|f| f.map(|x| x * s)));
        }
        self.renderer
            .render(&self.cloud, &self.deformed, camera, &self.opts, image);
        Ok(())
    }
}

/// Appends the splats of `c` to `all`.
fn append(all: &mut SplatCloud, c: &SplatCloud) {
    all.position.extend_from_slice(&c.position);
    all.covariance.extend_from_slice(&c.covariance);
    all.opacity.extend_from_slice(&c.opacity);
    all.sh.extend_from_slice(&c.sh);
    all.sh_degree = all.sh_degree.max(c.sh_degree);
}

/// The camera of `view` at time `t` (s), `width × height` pixels, +y up.
pub fn camera(view: &ViewSpec, t: f64, width: usize, height: usize) -> Camera {
    let (eye, target) = view.at(t);
    Camera::look_at(
        Point3::from(eye),
        Point3::from(target),
        Vector3::y(),
        view.fov_x,
        width,
        height,
    )
}
