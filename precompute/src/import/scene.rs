//! Scene import: recognises the input format and turns it into integration points.
//!
//! | input | recognised by | becomes |
//! |---|---|---|
//! | radiance grid `.h5` | extension `.h5`/`.hdf5` | trilinear [`RadianceGrid`] field, sampled |
//! | 3DGS `.ply` | PLY header with `opacity`, `scale_0`, `rot_0` | Gaussian field (absurd splats screened out), sampled with δ = 1 |
//! | PIE-NeRF points `.ply` | PLY vertices with `vp` or `mass`, no faces | IPs as they are |
//! | mesh `.ply` | PLY with a face element | mesh field (winding number), sampled |
//! | mesh `.obj`, `.off` | extension | mesh field (winding number), sampled |

use std::path::Path;

use pienerf_runtime::field::RadianceField;
use pienerf_runtime::field::gaussians::{GaussianField, SUGGESTED_ALPHA_STEP, read_splats};

use crate::error::{Error, Result};
use crate::import::mesh::TriangleMesh;
use crate::import::splats::{ScreenReport, screen};
use crate::limits::Budget;
use crate::sampling::{IntegrationPoints, Material, PinBox, SamplingOptions};

/// A loaded scene.
pub enum Scene {
    /// A radiance grid to sample.
    Field(Box<dyn RadianceField>),
    /// 3D Gaussian splats to sample (with the α step suited to splat densities), and what
    /// screening them against the scene dropped ([`crate::import::splats`]).
    Gaussians(Box<GaussianField>, ScreenReport),
    /// A triangle mesh (sampled through its winding-number field).
    Mesh(Box<TriangleMesh>),
    /// A PIE-NeRF point cloud: integration points taken as they are.
    Points(PointCloudPath),
}

/// Point clouds are read together with the material and pins, so the path is kept.
pub struct PointCloudPath(pub std::path::PathBuf);

/// Sampling settings shared by every scene kind.
#[derive(Clone, Debug)]
pub struct SampleSettings {
    /// IP spacing, scene units (`None`: the sampler's default).
    pub spacing: Option<f64>,
    /// Metres per scene unit.
    pub scale: f64,
    pub material: Material,
    pub pins: Vec<PinBox>,
    /// The resource limit the IP count is checked against, before sampling (from the cheap
    /// occupancy pass) and after it (`None`: unchecked).
    pub budget: Option<Budget>,
    /// κ for the thin-part cuts of the sampling ([`SamplingOptions::refine_thin`]; `None`:
    /// none).
    pub refine_thin: Option<f64>,
}

fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Loads a scene file of any supported kind.
pub fn load(path: &Path) -> Result<Scene> {
    if path.is_dir() {
        return Err(Error::input(path, "is a directory, expected a scene file"));
    }
    if !path.exists() {
        return Err(Error::input(path, "no such file"));
    }
    match extension(path).as_str() {
        "h5" | "hdf5" => Ok(Scene::Field(Box::new(
            pienerf_runtime::io::grid_h5::read_grid(path)?,
        ))),
        "obj" => Ok(Scene::Mesh(Box::new(crate::import::mesh::obj::read_obj(
            path,
        )?))),
        "off" => Ok(Scene::Mesh(Box::new(crate::import::mesh::off::read_off(
            path,
        )?))),
        "ply" => load_ply(path),
        other => Err(Error::input(
            path,
            format!("unsupported scene extension '.{other}' (expected .h5, .ply, .obj or .off)"),
        )),
    }
}

fn load_ply(path: &Path) -> Result<Scene> {
    use crate::import::pointcloud::PlyKind;
    match crate::import::pointcloud::classify_ply(path)? {
        PlyKind::Gaussians => load_gaussians(path),
        PlyKind::PointCloud => Ok(Scene::Points(PointCloudPath(path.to_path_buf()))),
        PlyKind::Mesh => Ok(Scene::Mesh(Box::new(
            crate::import::mesh::ply::read_ply_mesh(path)?,
        ))),
    }
}

/// The capture input of a scene file, when it is one: a 3DGS `.ply` always, a radiance grid
/// `.h5` when `grid` (a capture option was given); `None` for other files (and for missing
/// ones: [`load`] reports those).
pub fn load_capture(path: &Path, grid: bool) -> Result<Option<crate::capture::Input>> {
    if !path.is_file() {
        return Ok(None);
    }
    use crate::import::pointcloud::PlyKind;
    match extension(path).as_str() {
        "h5" | "hdf5" if grid => Ok(Some(crate::capture::Input::Grid(Box::new(
            pienerf_runtime::io::grid_h5::read_grid(path)?,
        )))),
        "ply" if crate::import::pointcloud::classify_ply(path)? == PlyKind::Gaussians => Ok(Some(
            crate::capture::Input::Splats(read_checked_splats(path)?),
        )),
        _ => Ok(None),
    }
}

/// Reads 3DGS splats and checks each (the error names the file's vertex index).
fn read_checked_splats(path: &Path) -> Result<Vec<pienerf_runtime::field::gaussians::Splat>> {
    let splats = read_splats(path)?;
    for (i, s) in splats.iter().enumerate() {
        s.check()
            .map_err(|r| Error::input(path, format!("vertex {i}: {r}")))?;
    }
    Ok(splats)
}

/// Reads 3DGS splats, checks each (the error names the file's vertex index), drops those absurd
/// relative to the scene ([`crate::import::splats::screen`]) and builds the field.
fn load_gaussians(path: &Path) -> Result<Scene> {
    let splats = read_checked_splats(path)?;
    let total = splats.len();
    let (kept, report) = screen(splats);
    report.check(total).map_err(|r| Error::input(path, r))?;
    let field = GaussianField::new(&kept).map_err(|e| Error::input(path, e.to_string()))?;
    Ok(Scene::Gaussians(Box::new(field), report))
}

impl Scene {
    /// Splats dropped by screening (0 for other scene kinds).
    pub fn rejected_splats(&self) -> usize {
        match self {
            Scene::Gaussians(_, report) => report.rejected(),
            _ => 0,
        }
    }
}

/// Cells of the estimate pass, [`crate::sampling::ESTIMATE_CELLS_ALONG_LONGEST`]³ at most.
const ESTIMATE_PASS_CELLS: f64 = (crate::sampling::ESTIMATE_CELLS_ALONG_LONGEST
    * crate::sampling::ESTIMATE_CELLS_ALONG_LONGEST
    * crate::sampling::ESTIMATE_CELLS_ALONG_LONGEST) as f64;

/// Lattice cells covering `field`'s box at spacing `h` (as `f64`: it may be astronomical).
fn lattice_cells(field: &dyn RadianceField, h: f64) -> f64 {
    let ext = field.bbox().extent();
    (0..3).map(|a| (ext[a] / h).ceil().max(1.0)).product()
}

/// Integration points of a loaded scene.
pub fn integration_points(
    scene: Scene,
    path: &Path,
    settings: &SampleSettings,
) -> Result<IntegrationPoints> {
    let mut options = SamplingOptions {
        spacing: settings.spacing,
        scale: settings.scale,
        material: settings.material,
        pins: settings.pins.clone(),
        refine_thin: settings.refine_thin,
        ..SamplingOptions::default()
    };
    let sample = |field: &dyn RadianceField, options: &mut SamplingOptions| {
        if options
            .spacing
            .is_some_and(|h| lattice_cells(field, h) <= ESTIMATE_PASS_CELLS)
        {
            // No more cells than the estimate would sample: sample them and check the exact count.
            return crate::sampling::sample_field(field, options).map(|(ips, _)| ips);
        }
        let volume = crate::sampling::occupied_volume(field, options)?;
        let spacing = *options
            .spacing
            .get_or_insert_with(|| (volume / crate::sampling::DEFAULT_TARGET_IPS as f64).cbrt());
        if let Some(budget) = &settings.budget {
            let ips = (volume / spacing.powi(3)).ceil().min(usize::MAX as f64) as usize;
            budget.check(
                ips,
                &format!(
                    "the occupied volume {volume:.4e} (scene units³) at --ip-spacing {spacing} \
                     gives about {ips} integration points, which"
                ),
            )?;
        }
        crate::sampling::sample_field(field, options).map(|(ips, _)| ips)
    };
    let ips = match scene {
        Scene::Field(field) => sample(field.as_ref(), &mut options)?,
        Scene::Gaussians(field, _) => {
            options.delta = SUGGESTED_ALPHA_STEP;
            sample(field.as_ref(), &mut options)?
        }
        Scene::Mesh(mesh) => {
            let field = crate::import::voxelize::MeshField::new(*mesh)?;
            sample(&field, &mut options)?
        }
        Scene::Points(p) => crate::import::pointcloud::read_point_cloud(
            &p.0,
            settings.scale,
            settings.material,
            &settings.pins,
        )?,
    };
    if ips.is_empty() {
        return Err(Error::input(path, "the scene has no occupied volume"));
    }
    if let Some(budget) = &settings.budget {
        budget.check(ips.len(), &format!("{} integration points", ips.len()))?;
    }
    Ok(ips)
}

/// Loads a mesh file (`.obj`, `.off`, or a PLY with faces) for voxelization.
pub fn load_mesh(path: &Path) -> Result<TriangleMesh> {
    match load(path)? {
        Scene::Mesh(m) => Ok(*m),
        _ => Err(Error::input(path, "not a triangle mesh")),
    }
}
