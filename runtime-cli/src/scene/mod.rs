//! Scene files: several objects, colliders, loads over time and cameras in one TOML file
//! (docs/SCENES.md). [`load`] parses and checks a file into a [`Scene`] (every error names the
//! file, line and key), [`runner`] steps it, [`draw`] renders it, [`commands`] holds the
//! `simulate` and `render` entry points, [`live`] the `view` window.
//!
//! Units: world positions (object positions, colliders, the ground, grab targets, cameras) are
//! metres; rest points of pokes and grabs are in the object's model's scene units.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use pienerf_runtime::ReducedModel;
use pienerf_runtime::sim::dynamics::{DEFAULT_CONTACT_DAMPING, Integrator};
use toml::Spanned;

pub mod commands;
pub mod draw;
pub mod live;
mod location;
mod material;
pub mod runner;
mod schema;
#[cfg(test)]
mod tests;

pub use location::SceneError;
use location::Source;
use schema::{OrientationTable, SceneFile, Vec3};

/// Largest number of steps a scene may ask for.
pub const MAX_STEPS: usize = 10_000_000;
/// Largest image edge of a scene camera, pixels.
pub const MAX_IMAGE: usize = 4096;
/// Default image edge, pixels.
pub const DEFAULT_IMAGE: usize = 256;
/// Default number of rendered frames.
pub const DEFAULT_FRAMES: usize = 48;
/// Default horizontal field of view, degrees.
pub const DEFAULT_FOV_DEGREES: f64 = 50.0;
/// Tolerance of the orthonormality of an orientation built from a quaternion.
const UNIT_TOLERANCE: f64 = 1e-6;

/// A checked scene, its models loaded.
pub struct Scene {
    /// The scene file.
    pub path: PathBuf,
    /// Time step, s.
    pub dt: f64,
    pub steps: usize,
    /// m/s², world.
    pub gravity: [f64; 3],
    pub integrator: Integrator,
    /// Evaluate the nonlinear forces at every IP instead of the models' cubature points.
    pub full_forces: bool,
    /// Rayleigh damping (α 1/s, β s).
    pub damping: (f64, f64),
    pub frame_every: usize,
    /// Ground height, m, world.
    pub ground: Option<f64>,
    /// Coulomb friction coefficient of every contact.
    pub friction: f64,
    /// Damping ratio of the normal dashpots of contact with the ground and the colliders.
    pub contact_damping: f64,
    pub objects: Vec<SceneObject>,
    pub colliders: Vec<ColliderSpec>,
    pub pokes: Vec<ScenePoke>,
    pub grabs: Vec<SceneGrab>,
    pub camera: CameraSpec,
}

/// One object of a scene.
pub struct SceneObject {
    pub name: String,
    pub model_path: PathBuf,
    /// The model, material overrides applied.
    pub model: Arc<ReducedModel>,
    /// Splats (.ply) to draw it with.
    pub radiance: Option<PathBuf>,
    /// Centre of mass, m, world (`None`: where the model has it).
    pub position: Option<[f64; 3]>,
    /// Body-frame rotation, world axes (`None`: identity).
    pub rotation: Option<[[f64; 3]; 3]>,
    /// m/s and rad/s, world.
    pub velocity: [f64; 3],
    pub angular_velocity: [f64; 3],
    pub stiffness_scale: f64,
    pub density_scale: f64,
}

/// A static collider, m, world; the normal points out of the solid.
#[derive(Clone, Debug, PartialEq)]
pub enum ColliderSpec {
    Plane {
        point: [f64; 3],
        normal: [f64; 3],
    },
    Sphere {
        center: [f64; 3],
        radius: f64,
    },
    Box {
        center: [f64; 3],
        half_extents: [f64; 3],
        rotation: [[f64; 3]; 3],
    },
}

/// A force on a material point of one object.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenePoke {
    pub object: usize,
    /// Rest point, the model's scene units.
    pub point: [f64; 3],
    /// N, world.
    pub force: [f64; 3],
    /// Active for `start ≤ t < end`, s.
    pub start: f64,
    pub end: f64,
}

/// A grab: a spring from a material point to a target moving along keyframes.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneGrab {
    pub object: usize,
    /// Rest point, the model's scene units.
    pub point: [f64; 3],
    pub start: f64,
    pub end: f64,
    /// `(t s, target m world)`, times increasing.
    pub keyframes: Vec<(f64, [f64; 3])>,
}

impl SceneGrab {
    /// The target at time `t` (m, world): linear between keyframes, held outside them.
    pub fn target(&self, t: f64) -> [f64; 3] {
        interpolate(&self.keyframes, t, lerp3)
    }
}

/// The cameras of the rendered outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSpec {
    pub width: usize,
    pub height: usize,
    pub frames: usize,
    /// Linear RGB in [0, 1].
    pub background: [f64; 3],
    pub views: Vec<ViewSpec>,
}

/// A named camera moving along look-at keyframes.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewSpec {
    pub name: String,
    /// Horizontal field of view, radians.
    pub fov_x: f64,
    /// `(t s, (eye m, target m))`, times non-decreasing.
    pub keyframes: Vec<(f64, LookAt)>,
}

/// A camera's eye and target, m, world.
pub type LookAt = ([f64; 3], [f64; 3]);

impl ViewSpec {
    /// Eye and target at time `t` (m, world).
    pub fn at(&self, t: f64) -> ([f64; 3], [f64; 3]) {
        interpolate(&self.keyframes, t, |a, b, w| {
            (lerp3(a.0, b.0, w), lerp3(a.1, b.1, w))
        })
    }
}

fn lerp3(a: [f64; 3], b: [f64; 3], w: f64) -> [f64; 3] {
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * w)
}

/// Piecewise-linear interpolation of keyframes `(t, value)` sorted by time (non-empty).
fn interpolate<T: Copy>(keys: &[(f64, T)], t: f64, mix: impl Fn(T, T, f64) -> T) -> T {
    let i = keys.partition_point(|k| k.0 <= t);
    match i {
        0 => keys[0].1,
        i if i == keys.len() => keys[i - 1].1,
        i => {
            let (a, b) = (keys[i - 1], keys[i]);
            let span = b.0 - a.0;
            let w = if span > 0.0 { (t - a.0) / span } else { 1.0 };
            mix(a.1, b.1, w)
        }
    }
}

impl Scene {
    /// Simulated time, s.
    pub fn duration(&self) -> f64 {
        self.steps as f64 * self.dt
    }
}

/// Reads and checks the scene file `path`: syntax, types, unknown keys, value ranges, files and
/// references; loads every object's model.
pub fn load(path: &Path) -> Result<Scene, SceneError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| SceneError {
        file: file.clone(),
        line: 0,
        key: String::new(),
        message: format!("cannot read the scene file: {e}"),
    })?;
    let src = Source {
        file: &file,
        text: &text,
    };
    let raw: SceneFile = toml::from_str(&text).map_err(|e| {
        let offset = e.span().map_or(0, |s| s.start);
        src.error_at(offset, e.message().trim().to_string())
    })?;
    let dir = path.parent().unwrap_or(Path::new("")).to_path_buf();
    Checker { src: &src, dir }.scene(raw, path)
}

/// Turns the parsed tables into a [`Scene`], naming the line of the first bad value.
struct Checker<'a> {
    src: &'a Source<'a>,
    /// The scene file's folder: relative paths start there.
    dir: PathBuf,
}

type Checked<T> = Result<T, SceneError>;

impl Checker<'_> {
    fn bad<T>(&self, span: std::ops::Range<usize>, message: impl Into<String>) -> Checked<T> {
        Err(self.src.error(span, message))
    }

    fn finite3(&self, v: &Spanned<Vec3>) -> Checked<[f64; 3]> {
        if v.get_ref().iter().all(|x| x.is_finite()) {
            Ok(*v.get_ref())
        } else {
            self.bad(v.span(), format!("{:?} is not finite", v.get_ref()))
        }
    }

    fn positive(&self, v: &Spanned<f64>) -> Checked<f64> {
        let x = *v.get_ref();
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            self.bad(v.span(), format!("{x} is not a positive number"))
        }
    }

    fn count(&self, v: &Spanned<i64>, lo: usize, hi: usize) -> Checked<usize> {
        let x = *v.get_ref();
        if x >= lo as i64 && x <= hi as i64 {
            Ok(x as usize)
        } else {
            self.bad(v.span(), format!("{x} is not in {lo}..={hi}"))
        }
    }

    /// A path relative to the scene file's folder that must exist.
    fn file(&self, v: &Spanned<String>) -> Checked<PathBuf> {
        let p = self.dir.join(v.get_ref());
        if p.is_file() {
            Ok(p)
        } else {
            self.bad(v.span(), format!("no such file '{}'", v.get_ref()))
        }
    }

    fn scene(&self, raw: SceneFile, path: &Path) -> Checked<Scene> {
        let sim_span = raw.simulation.span();
        let sim = raw.simulation.into_inner();
        let dt = self.positive(&sim.dt)?;
        let steps = match (&sim.duration, &sim.steps) {
            (Some(d), None) => {
                let d = self.positive(d)?;
                ((d / dt).round() as usize).max(1)
            }
            (None, Some(s)) => self.count(s, 1, MAX_STEPS)?,
            _ => {
                return Err(self.src.error_in(
                    sim_span,
                    "duration",
                    "give exactly one of `duration` (s) and `steps`",
                ));
            }
        };
        if steps > MAX_STEPS {
            let span = sim.duration.as_ref().map_or(sim_span, |d| d.span());
            return self.bad(span, format!("{steps} steps exceed {MAX_STEPS}"));
        }
        let gravity = match &sim.gravity {
            Some(g) => self.finite3(g)?,
            None => [0.0; 3],
        };
        let integrator = match &sim.integrator {
            Some(s) => s
                .get_ref()
                .parse()
                .or_else(|e: String| self.bad(s.span(), e))?,
            None => Integrator::Newmark,
        };
        let full_forces = match &sim.forces {
            None => false,
            Some(s) => match s.get_ref().as_str() {
                "cubature" => false,
                "full" => true,
                other => {
                    return self.bad(
                        s.span(),
                        format!("unknown forces {other:?} (expected cubature or full)"),
                    );
                }
            },
        };
        let damping = match &sim.damping {
            Some(d) => {
                let [a, b] = *d.get_ref();
                if !(a.is_finite() && b.is_finite() && a >= 0.0 && b >= 0.0) {
                    return self.bad(d.span(), "damping must be finite and non-negative");
                }
                (a, b)
            }
            None => (0.0, 0.002),
        };
        let frame_every = match &sim.frame_every {
            Some(f) => self.count(f, 1, MAX_STEPS)?,
            None => 1,
        };
        let ground = match &sim.ground {
            Some(g) if !g.get_ref().is_finite() => {
                return self.bad(g.span(), "the ground height is not finite");
            }
            g => g.as_ref().map(|g| *g.get_ref()),
        };
        let friction = match &sim.friction {
            Some(f) if !(f.get_ref().is_finite() && *f.get_ref() >= 0.0) => {
                return self.bad(f.span(), "friction must be finite and non-negative");
            }
            f => f.as_ref().map_or(0.0, |f| *f.get_ref()),
        };
        let contact_damping = match &sim.contact_damping {
            Some(z) if !(z.get_ref().is_finite() && *z.get_ref() >= 0.0) => {
                return self.bad(z.span(), "contact_damping must be finite and non-negative");
            }
            z => z.as_ref().map_or(DEFAULT_CONTACT_DAMPING, |z| *z.get_ref()),
        };
        if raw.object.is_empty() {
            return Err(self
                .src
                .error_at(0, "object: a scene needs at least one [[object]]"));
        }
        let objects = raw
            .object
            .into_iter()
            .enumerate()
            .map(|(i, o)| self.object(i, o))
            .collect::<Checked<Vec<_>>>()?;
        let colliders = raw
            .collider
            .iter()
            .map(|c| self.collider(c))
            .collect::<Checked<Vec<_>>>()?;
        let n = objects.len();
        let pokes = raw
            .poke
            .iter()
            .map(|p| self.poke(p, n))
            .collect::<Checked<Vec<_>>>()?;
        let grabs = raw
            .grab
            .iter()
            .map(|g| self.grab(g, n))
            .collect::<Checked<Vec<_>>>()?;
        let camera = self.camera(raw.camera.as_ref())?;
        Ok(Scene {
            path: path.to_path_buf(),
            dt,
            steps,
            gravity,
            integrator,
            full_forces,
            damping,
            frame_every,
            ground,
            friction,
            contact_damping,
            objects,
            colliders,
            pokes,
            grabs,
            camera,
        })
    }

    fn object(&self, index: usize, raw: Spanned<schema::ObjectTable>) -> Checked<SceneObject> {
        let span = raw.span();
        let o = raw.into_inner();
        let model_path = self.file(&o.model)?;
        let scale_of = |v: &Option<Spanned<f64>>| v.as_ref().map_or(Ok(1.0), |s| self.positive(s));
        let stiffness_scale = scale_of(&o.stiffness_scale)?;
        let density_scale = scale_of(&o.density_scale)?;
        let mut model =
            ReducedModel::load(&model_path).or_else(|e| self.bad(o.model.span(), e.to_string()))?;
        material::scale(&mut model, stiffness_scale, density_scale);
        let radiance = match &o.radiance {
            Some(r) => {
                let p = self.file(r)?;
                if p.extension().and_then(|e| e.to_str()) != Some("ply") {
                    return self.bad(r.span(), "radiance must be a 3DGS splat .ply");
                }
                Some(p)
            }
            None => None,
        };
        let free = model.modes.rigid_modes == 6;
        let placed = [
            o.position.as_ref().map(|p| p.span()),
            o.orientation.as_ref().map(|p| p.span()),
            o.linear_velocity.as_ref().map(|p| p.span()),
            o.angular_velocity.as_ref().map(|p| p.span()),
        ];
        if !free && let Some(s) = placed.into_iter().flatten().next() {
            return self.bad(
                s,
                "the model is pinned (no rigid frame): it stays where its mesh is",
            );
        }
        let opt3 = |v: &Option<Spanned<Vec3>>| v.as_ref().map(|v| self.finite3(v)).transpose();
        let name = o
            .name
            .as_ref()
            .map_or_else(|| format!("object{index}"), |n| n.get_ref().clone());
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            let s = o.name.as_ref().map_or(span, |n| n.span());
            return self.bad(
                s,
                format!("name {name:?}: use letters, digits, '_' and '-'"),
            );
        }
        Ok(SceneObject {
            name,
            model_path,
            model: Arc::new(model),
            radiance,
            position: opt3(&o.position)?,
            rotation: o
                .orientation
                .as_ref()
                .map(|r| self.rotation(r))
                .transpose()?,
            velocity: opt3(&o.linear_velocity)?.unwrap_or([0.0; 3]),
            angular_velocity: opt3(&o.angular_velocity)?.unwrap_or([0.0; 3]),
            stiffness_scale,
            density_scale,
        })
    }

    /// An orientation table as a rotation matrix (rows are world axes).
    fn rotation(&self, raw: &Spanned<OrientationTable>) -> Checked<[[f64; 3]; 3]> {
        let o = raw.get_ref();
        let m: Matrix3<f64> = match (&o.axis, &o.degrees, &o.quaternion) {
            (Some(axis), Some(deg), None) => {
                let a = Vector3::from(*axis);
                if !(a.iter().all(|x| x.is_finite()) && a.norm() > 0.0 && deg.is_finite()) {
                    return self.bad(
                        raw.span(),
                        "axis must be finite and non-zero, degrees finite",
                    );
                }
                Rotation3::from_axis_angle(&Unit::new_normalize(a), deg.to_radians()).into_inner()
            }
            (None, None, Some(q)) => {
                let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                if !(n.is_finite() && (n - 1.0).abs() < UNIT_TOLERANCE) {
                    return self.bad(
                        raw.span(),
                        format!("quaternion {q:?} is not a unit quaternion"),
                    );
                }
                let uq = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    q[0], q[1], q[2], q[3],
                ));
                uq.to_rotation_matrix().into_inner()
            }
            _ => {
                return self.bad(
                    raw.span(),
                    "give either `axis` and `degrees`, or `quaternion` [w, x, y, z]",
                );
            }
        };
        Ok(std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])))
    }

    fn collider(&self, raw: &Spanned<schema::ColliderTable>) -> Checked<ColliderSpec> {
        let c = raw.get_ref();
        let need = |v: Option<Vec3>, key: &str| {
            let v = v.ok_or_else(|| {
                self.src.error_in(
                    raw.span(),
                    key,
                    format!("a {} collider needs `{key}`", c.kind.get_ref()),
                )
            })?;
            if v.iter().all(|x| x.is_finite()) {
                Ok(v)
            } else {
                Err(self
                    .src
                    .error_in(raw.span(), key, format!("{v:?} is not finite")))
            }
        };
        let spanned = |v: &Option<Spanned<Vec3>>| v.as_ref().map(|s| *s.get_ref());
        let allowed: &[&str] = match c.kind.get_ref().as_str() {
            "plane" => &["point", "normal"],
            "sphere" => &["center", "radius"],
            "box" => &["center", "half_extents", "orientation"],
            other => {
                return self.bad(
                    c.kind.span(),
                    format!("unknown collider type {other:?} (expected plane, sphere or box)"),
                );
            }
        };
        let given = [
            ("point", c.point.is_some()),
            ("normal", c.normal.is_some()),
            ("center", c.center.is_some()),
            ("radius", c.radius.is_some()),
            ("half_extents", c.half_extents.is_some()),
            ("orientation", c.orientation.is_some()),
        ];
        if let Some((key, _)) = given.iter().find(|(k, g)| *g && !allowed.contains(k)) {
            return Err(self.src.error_in(
                raw.span(),
                key,
                format!("a {} collider has no `{key}`", c.kind.get_ref()),
            ));
        }
        Ok(match c.kind.get_ref().as_str() {
            "plane" => {
                let normal = need(spanned(&c.normal), "normal")?;
                if Vector3::from(normal).norm() == 0.0 {
                    let s = c.normal.as_ref().map_or(raw.span(), |n| n.span());
                    return self.bad(s, "the normal is zero");
                }
                let n = Vector3::from(normal).normalize();
                ColliderSpec::Plane {
                    point: need(c.point, "point")?,
                    normal: n.into(),
                }
            }
            "sphere" => {
                let radius = match &c.radius {
                    Some(r) => self.positive(r)?,
                    None => {
                        return Err(self.src.error_in(
                            raw.span(),
                            "radius",
                            "a sphere collider needs `radius`",
                        ));
                    }
                };
                ColliderSpec::Sphere {
                    center: need(c.center, "center")?,
                    radius,
                }
            }
            _ => {
                let half = need(spanned(&c.half_extents), "half_extents")?;
                if half.iter().any(|&h| h <= 0.0) {
                    let s = c.half_extents.as_ref().map_or(raw.span(), |h| h.span());
                    return self.bad(s, format!("half extents {half:?} must be positive"));
                }
                let rotation = match &c.orientation {
                    Some(o) => self.rotation(o)?,
                    None => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                };
                ColliderSpec::Box {
                    center: need(c.center, "center")?,
                    half_extents: half,
                    rotation,
                }
            }
        })
    }

    fn window(&self, start: &Spanned<f64>, end: &Spanned<f64>) -> Checked<(f64, f64)> {
        let (s, e) = (*start.get_ref(), *end.get_ref());
        if !(s.is_finite() && s >= 0.0) {
            return self.bad(start.span(), format!("start {s} must be a time ≥ 0"));
        }
        if !(e.is_finite() && e > s) {
            return self.bad(
                end.span(),
                format!("end {e} must be finite and after start {s}"),
            );
        }
        Ok((s, e))
    }

    fn finite_plain(&self, span: std::ops::Range<usize>, v: Vec3) -> Checked<[f64; 3]> {
        if v.iter().all(|x| x.is_finite()) {
            Ok(v)
        } else {
            self.bad(span, format!("{v:?} is not finite"))
        }
    }

    fn poke(&self, raw: &Spanned<schema::PokeTable>, objects: usize) -> Checked<ScenePoke> {
        let p = raw.get_ref();
        let object = self.object_index(&p.object, objects)?;
        let (start, end) = self.window(&p.start, &p.end)?;
        Ok(ScenePoke {
            object,
            point: self.finite_plain(raw.span(), p.point)?,
            force: self.finite_plain(raw.span(), p.force)?,
            start,
            end,
        })
    }

    fn object_index(&self, v: &Spanned<i64>, objects: usize) -> Checked<usize> {
        let i = *v.get_ref();
        if i >= 0 && (i as usize) < objects {
            Ok(i as usize)
        } else {
            self.bad(
                v.span(),
                format!("object {i} out of range (the scene has {objects} objects, from 0)"),
            )
        }
    }

    fn grab(&self, raw: &Spanned<schema::GrabTable>, objects: usize) -> Checked<SceneGrab> {
        let g = raw.get_ref();
        let object = self.object_index(&g.object, objects)?;
        let (start, end) = self.window(&g.start, &g.end)?;
        let keys = g.keyframes.get_ref();
        if keys.is_empty() {
            return self.bad(g.keyframes.span(), "a grab needs at least one keyframe");
        }
        let mut keyframes = Vec::with_capacity(keys.len());
        for k in keys {
            let ok = k.t.is_finite() && keyframes.last().is_none_or(|&(t, _)| k.t > t);
            if !ok {
                return self.bad(
                    g.keyframes.span(),
                    "keyframe times must be finite and increasing",
                );
            }
            keyframes.push((k.t, self.finite_plain(g.keyframes.span(), k.target)?));
        }
        Ok(SceneGrab {
            object,
            point: self.finite_plain(raw.span(), g.point)?,
            start,
            end,
            keyframes,
        })
    }

    fn camera(&self, raw: Option<&Spanned<schema::CameraTable>>) -> Checked<CameraSpec> {
        let Some(raw) = raw else {
            return Ok(CameraSpec {
                width: DEFAULT_IMAGE,
                height: DEFAULT_IMAGE,
                frames: DEFAULT_FRAMES,
                background: [1.0; 3],
                views: Vec::new(),
            });
        };
        let c = raw.get_ref();
        let (width, height) = match &c.size {
            Some(s) => {
                let [w, h] = *s.get_ref();
                let ok = |x: i64| x >= 1 && x <= MAX_IMAGE as i64;
                if !(ok(w) && ok(h)) {
                    return self.bad(s.span(), format!("size {w} × {h}: each in 1..={MAX_IMAGE}"));
                }
                (w as usize, h as usize)
            }
            None => (DEFAULT_IMAGE, DEFAULT_IMAGE),
        };
        let frames = match &c.frames {
            Some(f) => self.count(f, 1, 100_000)?,
            None => DEFAULT_FRAMES,
        };
        let background = match &c.background {
            Some(b) => {
                let v = self.finite3(b)?;
                if v.iter().any(|x| !(0.0..=1.0).contains(x)) {
                    return self.bad(b.span(), "background colour components must be in [0, 1]");
                }
                v
            }
            None => [1.0; 3],
        };
        let mut views: Vec<ViewSpec> = Vec::new();
        for v in &c.view {
            let view = self.view(v)?;
            if views.iter().any(|o| o.name == view.name) {
                return self.bad(
                    v.get_ref().name.span(),
                    format!("a second view named {:?}", view.name),
                );
            }
            views.push(view);
        }
        Ok(CameraSpec {
            width,
            height,
            frames,
            background,
            views,
        })
    }

    fn view(&self, raw: &Spanned<schema::ViewTable>) -> Checked<ViewSpec> {
        let v = raw.get_ref();
        let fov = match &v.fov_degrees {
            Some(f) => {
                let d = *f.get_ref();
                if !(d > 0.0 && d < 180.0) {
                    return self.bad(f.span(), format!("field of view {d}° must be in (0, 180)"));
                }
                d
            }
            None => DEFAULT_FOV_DEGREES,
        };
        let keys = v.keyframes.get_ref();
        let span = v.keyframes.span();
        if keys.is_empty() {
            return self.bad(span, "a view needs at least one keyframe");
        }
        let mut keyframes: Vec<(f64, LookAt)> = Vec::with_capacity(keys.len());
        for k in keys {
            if !(k.t.is_finite() && keyframes.last().is_none_or(|l| k.t >= l.0)) {
                return self.bad(span, "keyframe times must be finite and non-decreasing");
            }
            let (eye, target) = (
                self.finite_plain(span.clone(), k.eye)?,
                self.finite_plain(span.clone(), k.target)?,
            );
            let back = Vector3::from(eye) - Vector3::from(target);
            if back.norm() == 0.0 || back.normalize().y.abs() > 0.999 {
                return self.bad(
                    span,
                    "eye and target must differ and not be vertically aligned",
                );
            }
            keyframes.push((k.t, (eye, target)));
        }
        Ok(ViewSpec {
            name: v.name.get_ref().clone(),
            fov_x: fov.to_radians(),
            keyframes,
        })
    }
}
