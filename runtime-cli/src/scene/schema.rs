//! The scene file as written (TOML), before validation: every table rejects unknown keys, and
//! the values a semantic check may reject keep their byte span ([`Spanned`]) so that the error
//! can name the line. docs/SCENES.md documents every key.

use serde::Deserialize;
use toml::Spanned;

/// `[x, y, z]`.
pub type Vec3 = [f64; 3];

/// The whole file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub simulation: Spanned<SimulationTable>,
    #[serde(default)]
    pub object: Vec<Spanned<ObjectTable>>,
    #[serde(default)]
    pub collider: Vec<Spanned<ColliderTable>>,
    #[serde(default)]
    pub poke: Vec<Spanned<PokeTable>>,
    #[serde(default)]
    pub grab: Vec<Spanned<GrabTable>>,
    pub camera: Option<Spanned<CameraTable>>,
}

/// `[simulation]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationTable {
    /// Time step, s.
    pub dt: Spanned<f64>,
    /// Simulated time, s (exclusive with `steps`).
    pub duration: Option<Spanned<f64>>,
    /// Number of steps (exclusive with `duration`).
    pub steps: Option<Spanned<i64>>,
    /// m/s², world.
    #[serde(default)]
    pub gravity: Option<Spanned<Vec3>>,
    /// `newmark` (default) or `euler`.
    pub integrator: Option<Spanned<String>>,
    /// `cubature` (default when every model has one) or `full`.
    pub forces: Option<Spanned<String>>,
    /// Rayleigh damping `[α (1/s), β (s)]`.
    pub damping: Option<Spanned<[f64; 2]>>,
    /// Coulomb friction coefficient of every contact (default 0).
    pub friction: Option<Spanned<f64>>,
    /// Damping ratio of the normal dashpots of contact with the ground and the colliders
    /// (default `DEFAULT_CONTACT_DAMPING`).
    pub contact_damping: Option<Spanned<f64>>,
    /// Height of a ground plane `y = ground` (m, world), if any.
    pub ground: Option<Spanned<f64>>,
    /// Keep every N-th step in the trajectories.
    pub frame_every: Option<Spanned<i64>>,
}

/// An orientation: an axis and an angle in degrees, or a unit quaternion `[w, x, y, z]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrientationTable {
    pub axis: Option<Vec3>,
    pub degrees: Option<f64>,
    pub quaternion: Option<[f64; 4]>,
}

/// `[[object]]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectTable {
    /// Name used by the outputs (default `object<i>`).
    pub name: Option<Spanned<String>>,
    /// The reduced model (.pien or .h5), relative to the scene file.
    pub model: Spanned<String>,
    /// Splats (.ply, 3DGS layout) to draw the object with, relative to the scene file.
    pub radiance: Option<Spanned<String>>,
    /// Centre of mass, m, world (free bodies).
    pub position: Option<Spanned<Vec3>>,
    pub orientation: Option<Spanned<OrientationTable>>,
    /// m/s, world.
    pub linear_velocity: Option<Spanned<Vec3>>,
    /// rad/s, world.
    pub angular_velocity: Option<Spanned<Vec3>>,
    /// Multiplies the shear and Lamé moduli of every IP.
    pub stiffness_scale: Option<Spanned<f64>>,
    /// Multiplies the density of every IP.
    pub density_scale: Option<Spanned<f64>>,
}

/// `[[collider]]`: `type` picks the shape; the other keys are its parameters (m, world).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColliderTable {
    #[serde(rename = "type")]
    pub kind: Spanned<String>,
    pub point: Option<Vec3>,
    pub normal: Option<Spanned<Vec3>>,
    pub center: Option<Vec3>,
    pub radius: Option<Spanned<f64>>,
    pub half_extents: Option<Spanned<Vec3>>,
    pub orientation: Option<Spanned<OrientationTable>>,
}

/// `[[poke]]`: a force on a material point of one object over `[start, end)`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PokeTable {
    /// Object index (0-based, file order).
    pub object: Spanned<i64>,
    /// Rest point, the model's scene units.
    pub point: Vec3,
    /// N, world.
    pub force: Vec3,
    pub start: Spanned<f64>,
    pub end: Spanned<f64>,
}

/// One keyframe of a grab's target.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrabKey {
    /// s.
    pub t: f64,
    /// m, world.
    pub target: Vec3,
}

/// `[[grab]]`: a spring from a material point to a target moving along keyframes.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrabTable {
    pub object: Spanned<i64>,
    /// Rest point, the model's scene units.
    pub point: Vec3,
    pub start: Spanned<f64>,
    pub end: Spanned<f64>,
    pub keyframes: Spanned<Vec<GrabKey>>,
}

/// One look-at keyframe of a camera.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraKey {
    /// s (default 0).
    #[serde(default)]
    pub t: f64,
    /// m, world.
    pub eye: Vec3,
    pub target: Vec3,
}

/// `[[camera.view]]`: a named camera moving along look-at keyframes.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewTable {
    pub name: Spanned<String>,
    /// Horizontal field of view, degrees (default 50).
    pub fov_degrees: Option<Spanned<f64>>,
    pub keyframes: Spanned<Vec<CameraKey>>,
}

/// `[camera]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTable {
    /// `[width, height]`, pixels (default 256 × 256).
    pub size: Option<Spanned<[i64; 2]>>,
    /// Frames rendered over the duration (default 48).
    pub frames: Option<Spanned<i64>>,
    /// Background colour, linear RGB in [0, 1] (default white).
    pub background: Option<Spanned<Vec3>>,
    #[serde(default)]
    pub view: Vec<Spanned<ViewTable>>,
}
