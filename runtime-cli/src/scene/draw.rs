//! Draws every object of a scene into one image with the splat rasterizer: each object's
//! splats are bound to its model and deformed by its state, then all of them are concatenated
//! into one cloud (positions in metres, world) so that they are depth-sorted together.
//! Sphere and box colliders are drawn too, as static grey splats on their surfaces (planes are
//! not drawn).

use nalgebra::{Point3, Vector3};
use pienerf_runtime::Error;
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::Image;
use pienerf_runtime::render::camera::Camera;
use pienerf_runtime::render::splat::bind::SplatBinding;
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud, SplatOptions, SplatRenderer};
use pienerf_runtime::warp::deformer::Deformer;

use super::{ColliderSpec, Scene, ViewSpec};

/// Splats per square metre of a drawn collider's surface.
const COLLIDER_SPLATS_PER_M2: f64 = 40_000.0;
/// Colour of drawn colliders, linear RGB.
const COLLIDER_GREY: f32 = 0.55;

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
    /// The colliders' splats (static, metres), drawn after the objects'.
    statics: DeformedSplats,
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
        let mut statics = DeformedSplats::default();
        for c in &scene.colliders {
            collider_splats(c, &mut cloud, &mut statics);
        }
        let bg = scene.camera.background.map(|v| v as f32);
        Ok(SceneDrawer {
            objects,
            cloud,
            statics,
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
        self.deformed
            .position
            .extend_from_slice(&self.statics.position);
        self.deformed.f.extend_from_slice(&self.statics.f);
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

/// Appends splats on the surface of a sphere or box collider to `cloud` (rest) and `at`
/// (their fixed positions, F = I): points of a Fibonacci lattice (sphere) or a grid on each face
/// (box), isotropic Gaussians of the lattice spacing.
fn collider_splats(c: &ColliderSpec, cloud: &mut SplatCloud, at: &mut DeformedSplats) {
    let points: Vec<[f64; 3]> = match *c {
        ColliderSpec::Plane { .. } => return,
        ColliderSpec::Sphere { center, radius } => {
            let n = (COLLIDER_SPLATS_PER_M2 * 4.0 * std::f64::consts::PI * radius * radius).ceil()
                as usize;
            let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
            (0..n)
                .map(|i| {
                    let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                    let r = (1.0 - y * y).sqrt();
                    let a = golden * i as f64;
                    let d = [r * a.cos(), y, r * a.sin()];
                    std::array::from_fn(|k| center[k] + radius * d[k])
                })
                .collect()
        }
        ColliderSpec::Box {
            center,
            half_extents: h,
            rotation,
        } => box_points(center, h, rotation),
    };
    let Some(spacing) = spacing(c, points.len()) else {
        return;
    };
    let var = (0.6 * spacing).powi(2) as f32;
    let grey = (COLLIDER_GREY - 0.5) / pienerf_runtime::field::gaussians::SH_C0 as f32;
    for p in points {
        let p32 = p.map(|x| x as f32);
        cloud.position.push(p32);
        cloud.covariance.push([var, var, var, 0.0, 0.0, 0.0]);
        cloud.opacity.push(0.95);
        let mut sh = [[0.0f32; 3]; pienerf_runtime::render::splat::SH_COEFFS];
        sh[0] = [grey; 3];
        cloud.sh.push(sh);
        at.position.push(p32);
        at.f.push(pienerf_runtime::render::splat::IDENTITY);
    }
}

/// The mean spacing of `n` splats on the surface of `c` (m).
fn spacing(c: &ColliderSpec, n: usize) -> Option<f64> {
    let area = match *c {
        ColliderSpec::Plane { .. } => return None,
        ColliderSpec::Sphere { radius, .. } => 4.0 * std::f64::consts::PI * radius * radius,
        ColliderSpec::Box {
            half_extents: h, ..
        } => 8.0 * (h[0] * h[1] + h[1] * h[2] + h[0] * h[2]),
    };
    (n > 0).then(|| (area / n as f64).sqrt())
}

/// Grid points on the six faces of a box (world, m).
fn box_points(center: [f64; 3], h: [f64; 3], rotation: [[f64; 3]; 3]) -> Vec<[f64; 3]> {
    let step = 1.0 / COLLIDER_SPLATS_PER_M2.sqrt();
    let mut out = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let (nu, nv) = (
            ((2.0 * h[u] / step).ceil() as usize).max(1),
            ((2.0 * h[v] / step).ceil() as usize).max(1),
        );
        for side in [-1.0, 1.0] {
            for i in 0..nu {
                for j in 0..nv {
                    let mut local = [0.0; 3];
                    local[axis] = side * h[axis];
                    local[u] = -h[u] + (i as f64 + 0.5) * 2.0 * h[u] / nu as f64;
                    local[v] = -h[v] + (j as f64 + 0.5) * 2.0 * h[v] / nv as f64;
                    out.push(std::array::from_fn(|r| {
                        center[r] + (0..3).map(|c| rotation[r][c] * local[c]).sum::<f64>()
                    }));
                }
            }
        }
    }
    out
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
