//! The warp-fidelity benchmark (`pienerf-precompute deform-bench`, DESIGN §5; the seed's
//! Table 1 made exact).
//!
//! 1. An analytic deformation φ (see [`Deformation`]) of the object's rest bounding box.
//! 2. Its displacement `u = φ(X) − X` is **projected onto the model's Q-GMLS space** by least
//!    squares in the mass metric: the kernel DOFs q minimise
//!    `Σ_k ρ_k V_k (|u_h(X_k) − u(X_k)|² + Σ_l h_kl²/12 |∂_l u_h − ∂_l u|²)`, i.e. `M q = b`
//!    with the model's own mass matrix M (the IP cuboids' second moments included). So the
//!    benchmark covers the representation (u, ∇u, ∇²u from the shape functions), not only the
//!    warp.
//! 3. Per IP, x_k, F_k and ∇F_k from the projected field; the runtime's [`Warp`] of the chosen
//!    kind renders the deformed object.
//! 4. The ground truth renders the same radiance field at the analytic inverse `φ⁻¹(x)`, with
//!    the same cameras and the same sample lattice along each ray.
//! 5. A model with a capture record: both renders keep the scene's static background around
//!    the deformed body ([`SceneMarch`]: only the region moves, the rest is read in place).
//!
//! Scores: MSE over all pixels and channels per view, PSNR = −10 log₁₀ MSE, and their means
//! over views (`psnr` is the mean of the per-view PSNRs).

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Matrix3, Point3, Vector3};
use pienerf_runtime::ReducedModel;
use pienerf_runtime::field::gaussians::read_splats;
use pienerf_runtime::field::{Aabb, RadianceField};
use pienerf_runtime::io::{h5, model_h5};
use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_runtime::render::background::SceneMarch;
use pienerf_runtime::render::camera;
use pienerf_runtime::render::{self, Identity, Image, OccupiedWarp, RenderOptions, RestMap};
use pienerf_runtime::warp::deformer::{DeformedIp, ip_spacing};
use pienerf_runtime::warp::{Warp, WarpKind, WarpOptions};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::import::scene::{self, Scene};
use crate::import::voxelize;
use crate::linalg::cholesky::SparseCholesky;
use crate::meshless::kernels::Kernels;
use crate::meshless::qgmls::{self, Basis};
use crate::meshless::supports;

/// Default amounts: shear factor, squash fraction, twist and bend angles in degrees.
pub const DEFAULT_SHEAR: f64 = 0.3;
pub const DEFAULT_SQUASH: f64 = 0.3;
pub const DEFAULT_TWIST_DEG: f64 = 60.0;
pub const DEFAULT_BEND_DEG: f64 = 60.0;
/// Cells along the longest edge when a mesh scene is voxelized for rendering.
pub const MESH_RESOLUTION: usize = 128;
/// Lattice points per box edge used to bound the image of the rest box under φ.
const BOUNDS_SAMPLES: usize = 17;
/// Padding of that bound, as a fraction of its diagonal.
const BOUNDS_PADDING: f64 = 0.02;
/// Points per parallel task in the warp timing.
const TIMING_CHUNK: usize = 4096;
/// Most sample points kept for the warp timing.
const MAX_TIMED_POINTS: usize = 4_000_000;

/// An analytic deformation, relative to the object's rest bounding box (centre c, edges e):
/// y is vertical; the "length" axis is the longer horizontal edge (x or z), the bend axis the
/// other horizontal one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Deformation {
    /// `x += s·(y − c_y)`.
    Shear(f64),
    /// Height × (1 − a), the two horizontal axes × 1/√(1 − a), about c (volume preserving).
    Squash(f64),
    /// Rotation about the vertical axis through c by `θ = deg·(y − c_y)/e_y`.
    Twist(f64),
    /// The length axis bent into an arc of total angle `deg` about the bend axis, centre of
    /// curvature above the object (radius `e_L / angle`); the ends rise.
    Bend(f64),
}

impl std::str::FromStr for Deformation {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (name, amount) = match s.split_once(':') {
            Some((n, a)) => {
                let v: f64 = a
                    .parse()
                    .map_err(|_| format!("deformation amount {a:?} is not a number"))?;
                if !v.is_finite() {
                    return Err(format!("deformation amount {a:?} is not finite"));
                }
                (n, Some(v))
            }
            None => (s, None),
        };
        let d = match name {
            "shear" => Deformation::Shear(amount.unwrap_or(DEFAULT_SHEAR)),
            "squash" => Deformation::Squash(amount.unwrap_or(DEFAULT_SQUASH)),
            "twist" => Deformation::Twist(amount.unwrap_or(DEFAULT_TWIST_DEG)),
            "bend" => Deformation::Bend(amount.unwrap_or(DEFAULT_BEND_DEG)),
            _ => {
                return Err(format!(
                    "unknown deformation {name:?} (shear, squash, twist or bend[:AMOUNT])"
                ));
            }
        };
        if let Deformation::Squash(a) = d
            && !(0.0..1.0).contains(&a)
        {
            return Err(format!("squash amount {a} must be in [0, 1)"));
        }
        if let Deformation::Bend(deg) = d
            && deg.abs() >= 180.0
        {
            return Err(format!("bend angle {deg}° must be below 180°"));
        }
        Ok(d)
    }
}

impl Deformation {
    pub fn name(&self) -> &'static str {
        match self {
            Deformation::Shear(_) => "shear",
            Deformation::Squash(_) => "squash",
            Deformation::Twist(_) => "twist",
            Deformation::Bend(_) => "bend",
        }
    }

    pub fn amount(&self) -> f64 {
        match *self {
            Deformation::Shear(a)
            | Deformation::Squash(a)
            | Deformation::Twist(a)
            | Deformation::Bend(a) => a,
        }
    }
}

/// A deformation placed on a rest bounding box: φ, its Jacobian and its inverse.
#[derive(Clone, Copy, Debug)]
pub struct AnalyticMap {
    pub deformation: Deformation,
    center: Vector3<f64>,
    extent: Vector3<f64>,
    /// Index of the length axis (0 = x or 2 = z).
    length_axis: usize,
}

/// Index of the vertical axis.
const UP: usize = 1;

impl AnalyticMap {
    pub fn new(deformation: Deformation, bbox: &Aabb) -> Self {
        let extent = bbox.extent();
        AnalyticMap {
            deformation,
            center: bbox.center().coords,
            extent,
            length_axis: if extent.z >= extent.x { 2 } else { 0 },
        }
    }

    /// φ(X) and F = ∂φ/∂X (`F[(c, j)]`) at rest point X, scene units.
    pub fn forward(&self, p: &Point3<f64>) -> (Point3<f64>, Matrix3<f64>) {
        let c = self.center;
        let d = p.coords - c;
        let mut x = p.coords;
        let mut f = Matrix3::identity();
        match self.deformation {
            Deformation::Shear(s) => {
                x.x += s * d.y;
                f[(0, 1)] = s;
            }
            Deformation::Squash(a) => {
                let side = 1.0 / (1.0 - a).sqrt();
                for i in 0..3 {
                    let k = if i == UP { 1.0 - a } else { side };
                    x[i] = c[i] + k * d[i];
                    f[(i, i)] = k;
                }
            }
            Deformation::Twist(deg) => {
                let rate = deg.to_radians() / self.extent.y;
                let (s, co) = (rate * d.y).sin_cos();
                x.x = c.x + co * d.x + s * d.z;
                x.z = c.z - s * d.x + co * d.z;
                f = Matrix3::new(
                    co,
                    rate * (-s * d.x + co * d.z),
                    s,
                    0.0,
                    1.0,
                    0.0,
                    -s,
                    rate * (-co * d.x - s * d.z),
                    co,
                );
            }
            Deformation::Bend(deg) => {
                let kappa = deg.to_radians() / self.extent[self.length_axis];
                let (l, v) = (d[self.length_axis], d.y);
                let (s, co) = (kappa * l).sin_cos();
                let stretch = 1.0 - kappa * v;
                if kappa == 0.0 {
                    return (*p, f);
                }
                let rho = 1.0 / kappa - v;
                x[self.length_axis] = c[self.length_axis] + rho * s;
                x.y = c.y + 1.0 / kappa - rho * co;
                let la = self.length_axis;
                f[(la, la)] = stretch * co;
                f[(la, UP)] = -s;
                f[(UP, la)] = stretch * s;
                f[(UP, UP)] = co;
            }
        }
        (Point3::from(x), f)
    }

    /// φ⁻¹(x), scene units.
    pub fn inverse(&self, x: &Point3<f64>) -> Point3<f64> {
        let c = self.center;
        let d = x.coords - c;
        let mut p = x.coords;
        match self.deformation {
            Deformation::Shear(s) => p.x -= s * d.y,
            Deformation::Squash(a) => {
                let side = (1.0 - a).sqrt();
                for i in 0..3 {
                    p[i] = c[i] + d[i] * if i == UP { 1.0 / (1.0 - a) } else { side };
                }
            }
            Deformation::Twist(deg) => {
                let rate = deg.to_radians() / self.extent.y;
                let (s, co) = (rate * d.y).sin_cos();
                p.x = c.x + co * d.x - s * d.z;
                p.z = c.z + s * d.x + co * d.z;
            }
            Deformation::Bend(deg) => {
                let kappa = deg.to_radians() / self.extent[self.length_axis];
                if kappa != 0.0 {
                    let r = 1.0 / kappa;
                    let (l, v) = (d[self.length_axis], d.y);
                    let (a, b) = (l * kappa.signum(), (r - v) * kappa.signum());
                    let theta = a.atan2(b);
                    let rho = (l * l + (r - v) * (r - v)).sqrt() * kappa.signum();
                    p[self.length_axis] = c[self.length_axis] + theta / kappa;
                    p.y = c.y + r - rho;
                }
            }
        }
        Point3::from(p)
    }

    /// A box containing φ(bbox).
    pub fn image_bounds(&self, bbox: &Aabb) -> Aabb {
        let n = BOUNDS_SAMPLES;
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        let e = bbox.extent();
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let t = Vector3::new(i as f64, j as f64, k as f64) / (n - 1) as f64;
                    let p = bbox.min + e.component_mul(&t);
                    let x = self.forward(&p).0.coords;
                    lo = lo.inf(&x);
                    hi = hi.sup(&x);
                }
            }
        }
        let pad = BOUNDS_PADDING * (hi - lo).norm();
        Aabb::new(
            Point3::from(lo - Vector3::repeat(pad)),
            Point3::from(hi + Vector3::repeat(pad)),
        )
    }
}

/// The ground truth's rest map: φ⁻¹ inside the image of the rest box.
struct InverseMap {
    map: AnalyticMap,
    bounds: Aabb,
}

impl RestMap for InverseMap {
    fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        Some(self.map.inverse(x))
    }
    fn bounds(&self) -> Aabb {
        self.bounds
    }
}

/// What to run.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    pub model: PathBuf,
    pub scene: PathBuf,
    pub deformation: Deformation,
    pub warp: WarpKind,
    pub width: usize,
    pub height: usize,
    pub views: usize,
    /// Folder for side-by-side PNGs (rest | ground truth | warped), one per view.
    pub images: Option<PathBuf>,
}

/// Scores of one view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewScore {
    pub mse: f64,
    pub psnr: f64,
    /// PSNR of the undeformed render against the ground truth (the score of not warping at
    /// all: how visible the deformation is).
    pub rest_psnr: f64,
    /// Seconds for the warped render of this view.
    pub render_seconds: f64,
}

/// The per-view scores as the `per_view` array of a report's JSON.
pub fn per_view_json(views: &[ViewScore]) -> Vec<serde_json::Value> {
    views
        .iter()
        .map(|v| {
            serde_json::json!({
                "psnr": v.psnr, "mse": v.mse, "rest_psnr": v.rest_psnr,
                "render_seconds": v.render_seconds })
        })
        .collect()
}

/// The mean over views of the rest image's PSNR (how visible the deformation is).
pub fn mean_rest_psnr(views: &[ViewScore]) -> f64 {
    views.iter().map(|v| v.rest_psnr).sum::<f64>() / views.len().max(1) as f64
}

/// The benchmark's result.
#[derive(Clone, Debug)]
pub struct BenchReport {
    pub views: Vec<ViewScore>,
    /// Mean of the per-view MSEs and PSNRs.
    pub mse: f64,
    pub psnr: f64,
    /// Quadratic/linear/nearest warps per second over the samples near the object (those the
    /// warp explains), all threads.
    pub warp_points_per_second: f64,
    /// Warps per second over every sample inside the warp's bounds (most are rejected cheaply).
    pub warp_all_samples_per_second: f64,
    pub warp_points_timed: usize,
    pub threads: usize,
    /// RMS over IPs of |u_h − u| of the projection, relative to the bounding-box diagonal.
    pub projection_error: f64,
    /// RMS over IPs of ‖F_h − F‖ (Frobenius) of the projection.
    pub projection_gradient_error: f64,
    /// Stage times, s.
    pub seconds: Vec<(String, f64)>,
    pub images: Vec<PathBuf>,
}

impl BenchReport {
    pub fn to_json(&self, opts: &BenchOptions) -> serde_json::Value {
        let seconds: serde_json::Map<String, serde_json::Value> = self
            .seconds
            .iter()
            .map(|(k, v)| (k.clone(), (*v).into()))
            .collect();
        serde_json::json!({
            "deformation": opts.deformation.name(),
            "amount": opts.deformation.amount(),
            "warp": opts.warp.name(),
            "width": opts.width,
            "height": opts.height,
            "views": opts.views,
            "psnr": self.psnr,
            "mse": self.mse,
            "per_view": per_view_json(&self.views),
            "rest_psnr": mean_rest_psnr(&self.views),
            "warp_points_per_second": self.warp_points_per_second,
            "warp_all_samples_per_second": self.warp_all_samples_per_second,
            "warp_points_timed": self.warp_points_timed,
            "threads": self.threads,
            "projection_error": self.projection_error,
            "projection_gradient_error": self.projection_gradient_error,
            "seconds": seconds,
            "images": self.images.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        })
    }
}

/// Loads the scene as a field to render, with its density multiplier (3DGS: see
/// [`render::gaussian_density_scale`]; meshes are voxelized at [`MESH_RESOLUTION`]).
pub fn load_field(path: &Path) -> Result<(Box<dyn RadianceField>, f64)> {
    match scene::load(path)? {
        Scene::Field(f) => Ok((f, 1.0)),
        Scene::Gaussians(g, _) => {
            let scale = render::gaussian_density_scale(&read_splats(path)?);
            Ok((g, scale))
        }
        Scene::Mesh(m) => Ok((Box::new(voxelize::voxelize(&m, MESH_RESOLUTION)?), 1.0)),
        Scene::Points(_) => Err(Error::input(
            path,
            "a point cloud has no radiance to render; use a grid, 3DGS or mesh scene",
        )),
    }
}

/// What the projection needs from the model file beyond the [`ReducedModel`].
pub(crate) struct Discretisation {
    /// IP rest positions, metres.
    points: Vec<[f64; 3]>,
    /// Kernels, metres.
    kernels: Kernels,
    basis: Basis,
    /// The scalar mass matrix `M_s` (kg, `[kernels·S]²`): M couples only equal components,
    /// `M[(i·S+a)·3+c][(j·S+b)·3+d] = δ_cd M_s[i·S+a][j·S+b]`.
    scalar_mass: CsrMatrix,
}

/// Reads `/kernels` and `/matrices/mass` (not the stiffness or the mode basis) of a model.
pub(crate) fn discretisation(model: &ReducedModel, path: &Path) -> Result<Discretisation> {
    let missing = || {
        Error::input(
            path,
            "the model has no /kernels or /matrices/mass (full-space data)",
        )
    };
    let file = model_h5::open_model(path)?;
    let root = h5::Group::root(&file);
    let e = h5::h5err(path);
    let k = root.group("kernels").map_err(|_| missing())?;
    let g = root.group("matrices/mass").map_err(|_| missing())?;
    let (pos, shape) = h5::read_array::<f64>(&k, "position", &[None, Some(3)], path)?;
    let (radius, _) = h5::read_array::<f64>(&k, "radius", &[Some(shape[0])], path)?;
    let basis = match h5::read_str_attr(&k, "basis").map_err(&e)?.as_str() {
        "quadratic" => Basis::Quadratic,
        "linear" => Basis::Linear,
        other => return Err(Error::input(path, format!("unknown basis {other:?}"))),
    };
    let mass = model_h5::read_csr(&g, path)?;
    let n = mass.nrows;
    if n != 3 * basis.slots() * shape[0] {
        return Err(Error::input(
            path,
            format!("mass is {n}×{n} for {} kernels", shape[0]),
        ));
    }
    let s = model.scale;
    Ok(Discretisation {
        points: model
            .ips
            .position
            .iter()
            .map(|p| p.map(|v| v * s))
            .collect(),
        kernels: Kernels {
            position: pos
                .chunks_exact(3)
                .map(|p| [p[0] * s, p[1] * s, p[2] * s])
                .collect(),
            radius: radius.iter().map(|r| r * s).collect(),
        },
        basis,
        scalar_mass: component_block(&mass),
    })
}

/// The (x, x) component block of a matrix in the `(i·S+a)·3+c` layout.
fn component_block(m: &CsrMatrix) -> CsrMatrix {
    let n = m.nrows / 3;
    let mut out = CsrMatrix {
        nrows: n,
        ncols: n,
        indptr: vec![0],
        ..Default::default()
    };
    for r in 0..n {
        for p in m.indptr[3 * r]..m.indptr[3 * r + 1] {
            if m.indices[p].is_multiple_of(3) {
                out.indices.push(m.indices[p] / 3);
                out.data.push(m.data[p]);
            }
        }
        out.indptr.push(out.indices.len());
    }
    out
}

/// Solves `M q = b` for the full DOF vector through the scalar block (three right-hand sides).
fn solve_mass(scalar: &CsrMatrix, b: &[f64]) -> Result<Vec<f64>> {
    let mut factor = SparseCholesky::analyse(scalar)?;
    factor.factorize(&scalar.data)?;
    let n = scalar.nrows;
    let mut x = faer::Mat::<f64>::from_fn(n, 3, |i, c| b[3 * i + c]);
    factor.solve_in_place(x.as_mut());
    Ok((0..3 * n).map(|i| x[(i / 3, i % 3)]).collect())
}

/// The mass-metric right-hand side `b = Σ_k ρV (Nᵀu + Σ_l h_l²/12 ∂_l Nᵀ ∂_l u)` (SI).
fn projection_rhs(
    sf: &qgmls::ShapeFunctions,
    model: &ReducedModel,
    map: &AnalyticMap,
    dofs: usize,
) -> Vec<f64> {
    let s = sf.basis.slots();
    let mut b = vec![0.0; dofs];
    for k in 0..sf.ip_count() {
        let rest = Point3::from(model.ips.position[k]);
        let (x, f) = map.forward(&rest);
        let u = (x - rest) * model.scale;
        let grad = f - Matrix3::identity();
        let rho_v = model.ips.density[k] * model.ips.volume[k];
        let h = model.ips.extent[k];
        for e in sf.entries(k) {
            let i = sf.kernel_index[e] as usize;
            for a in 0..s {
                let n = e * s + a;
                let g = &sf.gradient[n * 3..n * 3 + 3];
                for c in 0..3 {
                    let second: f64 = (0..3)
                        .map(|l| h[l] * h[l] / 12.0 * g[l] * grad[(c, l)])
                        .sum();
                    b[(i * s + a) * 3 + c] += rho_v * (sf.value[n] * u[c] + second);
                }
            }
        }
    }
    b
}

/// The deformed IPs of the projected field, and the projection's RMS errors (|u|, ‖F‖).
fn projected_ips(
    sf: &qgmls::ShapeFunctions,
    model: &ReducedModel,
    map: &AnalyticMap,
    q: &[f64],
) -> (Vec<DeformedIp>, f64, f64) {
    let scale = model.scale;
    let per_ip: Vec<(DeformedIp, f64, f64)> = (0..sf.ip_count())
        .into_par_iter()
        .map(|k| {
            let (u, grad, hess) = qgmls::interpolate(sf, k, q);
            let rest = model.ips.position[k];
            let x: [f64; 3] = std::array::from_fn(|c| rest[c] + u[c] / scale);
            let f: [[f64; 3]; 3] = std::array::from_fn(|c| {
                std::array::from_fn(|j| grad[c][j] + if c == j { 1.0 } else { 0.0 })
            });
            let grad_f = hess.map(|m| m.map(|row| row.map(|v| v * scale)));
            let (xe, fe) = map.forward(&Point3::from(rest));
            let du = (Point3::from(x) - xe).norm_squared();
            let df = (Matrix3::from_fn(|c, j| f[c][j]) - fe).norm_squared();
            (DeformedIp::new(x, rest, &f, &grad_f), du, df)
        })
        .collect();
    let n = per_ip.len().max(1) as f64;
    let du = (per_ip.iter().map(|v| v.1).sum::<f64>() / n).sqrt();
    let df = (per_ip.iter().map(|v| v.2).sum::<f64>() / n).sqrt();
    (per_ip.into_iter().map(|v| v.0).collect(), du, df)
}

/// Every ray sample of `camera` inside `warp`'s bounds (capped at [`MAX_TIMED_POINTS`]).
fn ray_samples(warp: &Warp, cam: &camera::Camera, step: f64) -> Vec<Point3<f64>> {
    let b = warp.bounds();
    let mut out = Vec::new();
    for j in 0..cam.height {
        for i in 0..cam.width {
            let (o, d) = cam.ray(i, j);
            let mut t = 0.5 * step;
            let far = (b.max - o).norm().max((b.min - o).norm()) + b.extent().norm();
            while t < far && out.len() < MAX_TIMED_POINTS {
                let x = o + t * d;
                if b.contains(&x) {
                    out.push(x);
                }
                t += step;
            }
        }
    }
    out
}

/// Warps per second over `points`, in parallel.
fn time_warp(warp: &Warp, points: &[Point3<f64>]) -> f64 {
    let start = Instant::now();
    let explained: usize = points
        .par_chunks(TIMING_CHUNK)
        .map(|c| {
            let mut out = vec![None; c.len()];
            warp.warp_batch(c, &mut out);
            out.iter().filter(|o| o.is_some()).count()
        })
        .sum();
    std::hint::black_box(explained);
    points.len() as f64 / start.elapsed().as_secs_f64().max(1e-9)
}

/// Runs the benchmark.
pub fn run(opts: &BenchOptions) -> Result<BenchReport> {
    if opts.views == 0 || opts.width == 0 || opts.height == 0 {
        return Err(Error::Invalid(
            "--views and --size must be at least 1".into(),
        ));
    }
    let mut seconds = Vec::new();
    let mut clock = Instant::now();
    let mut lap = |name: &str, seconds: &mut Vec<(String, f64)>| {
        seconds.push((name.to_string(), clock.elapsed().as_secs_f64()));
        clock = Instant::now();
    };
    let model = model_h5::read_model(&opts.model)?;
    let (field, density_scale) = load_field(&opts.scene)?;
    let disc = discretisation(&model, &opts.model)?;
    lap("load", &mut seconds);
    let sf = shape_functions(&model, &disc)?;
    lap("shape_functions", &mut seconds);
    let Projection {
        ips,
        map,
        rest_box,
        error: projection_error,
        gradient_error: projection_gradient_error,
    } = project(&model, &disc, &sf, opts.deformation)?;
    lap("projection", &mut seconds);
    let warp = Warp::new(&ips, ip_spacing(&model), WarpOptions::with_kind(opts.warp))?;
    lap("warp_build", &mut seconds);
    let field_box = field.bbox();
    let truth = InverseMap {
        map,
        bounds: map.image_bounds(&field_box),
    };
    let frame = union(&field_box, &truth.bounds);
    let cams = camera::orbit(&frame, opts.views, opts.width, opts.height);
    let render_opts = RenderOptions {
        density_scale,
        ..RenderOptions::for_bounds(&field_box)
    };
    let mut views = Vec::new();
    let mut images = Vec::new();
    // A captured scene: the body deformed (by the truth, by the warp), the background static.
    let scene = SceneMarch::new(&model, field_box, true)?;
    let occupancy = field.occupancy();
    let occupied = OccupiedWarp {
        warp: &warp,
        occupancy: occupancy.as_ref(),
    };
    let draw = |map: &dyn RestMap, cam: &camera::Camera| match &scene {
        Some(s) => render::render(field.as_ref(), &s.map(map), cam, &render_opts).0,
        None => render::render(field.as_ref(), map, cam, &render_opts).0,
    };
    for (v, cam) in cams.iter().enumerate() {
        let gt = draw(&truth, cam);
        let t = Instant::now();
        let warped = draw(&occupied, cam);
        let render_seconds = t.elapsed().as_secs_f64();
        let mse = gt.mse(&warped);
        let (rest, _) = render::render(field.as_ref(), &Identity(field_box), cam, &render_opts);
        views.push(ViewScore {
            mse,
            psnr: render::psnr(mse),
            rest_psnr: render::psnr(gt.mse(&rest)),
            render_seconds,
        });
        if let Some(dir) = &opts.images {
            images.push(write_strip(dir, opts, v, &[&rest, &gt, &warped])?);
        }
    }
    lap("render", &mut seconds);
    let samples = ray_samples(&warp, &cams[0], render_opts.step);
    let all_rate = time_warp(&warp, &samples);
    let near: Vec<Point3<f64>> = samples
        .par_iter()
        .filter(|x| warp.warp(x).is_some())
        .copied()
        .collect();
    let rate = time_warp(&warp, &near);
    lap("timing", &mut seconds);
    let n = views.len() as f64;
    Ok(BenchReport {
        mse: views.iter().map(|v| v.mse).sum::<f64>() / n,
        psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        views,
        warp_points_per_second: rate,
        warp_all_samples_per_second: all_rate,
        warp_points_timed: near.len(),
        threads: rayon::current_num_threads(),
        projection_error: projection_error / rest_box.extent().norm(),
        projection_gradient_error,
        seconds,
        images,
    })
}

/// The analytic deformation projected onto the model's Q-GMLS space (steps 1–3).
pub(crate) struct Projection {
    /// Every IP of the model, deformed by the projected field.
    pub ips: Vec<DeformedIp>,
    pub map: AnalyticMap,
    /// The rest IPs' box, the map's reference box.
    pub rest_box: Aabb,
    /// RMS |u_h − u| (scene units) and ‖F_h − F‖ over the IPs.
    pub error: f64,
    pub gradient_error: f64,
}

/// The shape functions at the model's IPs on connected supports.
pub(crate) fn shape_functions(
    model: &ReducedModel,
    disc: &Discretisation,
) -> Result<qgmls::ShapeFunctions> {
    let (points, kernels) = (&disc.points, &disc.kernels);
    let (allowed, _) = supports::connected_supports(points, &model.ips.volume, kernels);
    Ok(qgmls::shape_functions_restricted(kernels, points, disc.basis, Some(&allowed))?.0)
}

/// Projects `deformation` (placed on the rest IPs' box) onto the model's space.
pub(crate) fn project(
    model: &ReducedModel,
    disc: &Discretisation,
    sf: &qgmls::ShapeFunctions,
    deformation: Deformation,
) -> Result<Projection> {
    let rest_box = ip_box(model);
    let map = AnalyticMap::new(deformation, &rest_box);
    let b = projection_rhs(sf, model, &map, 3 * disc.scalar_mass.nrows);
    let q = solve_mass(&disc.scalar_mass, &b)?;
    let (ips, error, gradient_error) = projected_ips(sf, model, &map, &q);
    Ok(Projection {
        ips,
        map,
        rest_box,
        error,
        gradient_error,
    })
}

/// The bounding box of the model's rest IPs, scene units (the deformations' reference box).
pub fn ip_box(model: &ReducedModel) -> Aabb {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for p in &model.ips.position {
        lo = lo.inf(&Vector3::from(*p));
        hi = hi.sup(&Vector3::from(*p));
    }
    Aabb::new(Point3::from(lo), Point3::from(hi))
}

pub(crate) fn union(a: &Aabb, b: &Aabb) -> Aabb {
    Aabb::new(
        Point3::from(a.min.coords.inf(&b.min.coords)),
        Point3::from(a.max.coords.sup(&b.max.coords)),
    )
}

/// Writes `rest | truth | warped` side by side.
fn write_strip(dir: &Path, opts: &BenchOptions, v: usize, images: &[&Image]) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = format!(
        "{}_{}_{}_view{v}.png",
        opts.deformation.name(),
        opts.deformation.amount(),
        opts.warp.name()
    );
    let path = dir.join(name);
    render::output::write_png(&path, &Image::side_by_side(images))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::math::fd::{approximate_jacobian, relative_error};

    fn spot_like_box() -> Aabb {
        Aabb::new(
            Point3::new(-0.47, -0.74, -0.67),
            Point3::new(0.47, 0.95, 1.05),
        )
    }

    #[test]
    fn forward_jacobians_match_finite_differences_and_inverses_invert() {
        let b = spot_like_box();
        for d in [
            "shear:0.3",
            "squash:0.3",
            "twist:60",
            "bend:60",
            "bend:-45",
            "twist:0",
        ] {
            let map = AnalyticMap::new(d.parse().unwrap(), &b);
            for p in [
                Point3::new(0.1, 0.2, 0.3),
                Point3::new(-0.4, -0.7, 1.0),
                Point3::new(0.45, 0.9, -0.6),
            ] {
                let (x, f) = map.forward(&p);
                let fd = approximate_jacobian(
                    |v| {
                        map.forward(&Point3::new(v[0], v[1], v[2]))
                            .0
                            .coords
                            .as_slice()
                            .to_vec()
                    },
                    p.coords.as_slice(),
                    1e-6,
                );
                let exact: Vec<f64> = (0..9).map(|i| f[(i / 3, i % 3)]).collect();
                assert!(relative_error(&exact, &fd, 1e-12) < 1e-7, "{d} at {p:?}");
                let back = map.inverse(&x);
                assert!((back - p).norm() < 1e-12, "{d}: {back:?} vs {p:?}");
            }
        }
    }

    #[test]
    fn amounts_are_relative_to_the_box() {
        let b = spot_like_box();
        // Twist: the top and bottom faces turn by ±30° relative to the centre.
        let map = AnalyticMap::new(Deformation::Twist(60.0), &b);
        let top = Point3::new(b.center().x + 0.3, b.max.y, b.center().z);
        let x = map.forward(&top).0 - b.center();
        let angle = (-x.z).atan2(x.x).to_degrees();
        assert!((angle - 30.0).abs() < 1e-9, "{angle}");
        // Squash preserves volume.
        let map = AnalyticMap::new(Deformation::Squash(0.3), &b);
        assert!((map.forward(&b.min).1.determinant() - 1.0).abs() < 1e-12);
        // Bend: the length axis (z here) becomes an arc of 60° in total.
        let map = AnalyticMap::new(Deformation::Bend(60.0), &b);
        let c = b.center();
        let end = |z: f64| {
            map.forward(&Point3::new(c.x, c.y, z))
                .1
                .column(2)
                .into_owned()
        };
        let (t0, t1) = (end(b.min.z), end(b.max.z));
        let turn = t0.normalize().dot(&t1.normalize()).acos().to_degrees();
        assert!((turn - 60.0).abs() < 1e-9, "{turn}");
    }

    #[test]
    fn bad_deformations_are_refused() {
        for bad in [
            "wobble",
            "shear:x",
            "squash:1.0",
            "squash:-0.1",
            "bend:200",
            "twist:inf",
        ] {
            assert!(bad.parse::<Deformation>().is_err(), "{bad}");
        }
        assert_eq!("twist".parse::<Deformation>(), Ok(Deformation::Twist(60.0)));
    }
}
