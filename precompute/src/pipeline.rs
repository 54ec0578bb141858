//! The `build` pipeline: scene → IPs → kernels → shape functions → K, M → modes → model files.

use std::path::{Path, PathBuf};
use std::time::Instant;

use faer::{Mat, MatRef};
use pienerf_runtime::io::model_h5::FullSpace;
use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_runtime::model::{Cubature, Provenance};
use rayon::prelude::*;
use serde_json::json;

use crate::accuracy;
use crate::capture::{self, CaptureOptions, CaptureReport};
use crate::error::{Error, Result};
use crate::export;
use crate::import::scene::{self, SampleSettings};
use crate::limits::{self, Budget};
use crate::mechanics::assembly::{self, Operator};
use crate::mechanics::fullspace::{NonlinearModel, StaticOptions};
use crate::meshless::kernels::{self, KernelOptions};
use crate::meshless::qgmls::{self, Basis};
use crate::meshless::supports;
use crate::progress::{Progress, Reporter};
use crate::reduction::cubature::{self, CubatureOptions};
use crate::reduction::modal::{self, ModalOptions};
use crate::reduction::modal_derivatives::{
    self, BASIS_KIND_LINEAR_MODES, BASIS_KIND_MODAL_DERIVATIVES, DerivativeBasis,
};
use crate::sampling::{IntegrationPoints, Material, PinBox};
use pienerf_runtime::sim::material::MaterialModel;

/// Default number of modes, rigid ones included (6 rigid + 14 elastic for a free body).
pub const DEFAULT_MODES: usize = 20;

/// Fewest IPs per kernel accepted. Each IP integrates 6 strain and 18 strain-gradient
/// components against 30 DOFs per kernel; with fewer IPs than this per kernel the quadrature
/// leaves spurious near-zero-energy modes (measured: a cantilever with 4 IPs per kernel came out
/// 17% too soft, with 2 IPs per kernel 130%; see docs/BENCHMARKS.md).
pub const MIN_IPS_PER_KERNEL: f64 = 8.0;

/// Kernels used by default: on Spot, 400 kernels leave the first six elastic frequencies up to
/// 3.6% above the FEM reference and 800 bring them within 1.8% (docs/BENCHMARKS.md).
pub const DEFAULT_KERNELS: usize = 800;

/// IPs per kernel aimed at by the default kernel count (16: measured accurate on the cantilever
/// and on Spot; [`MIN_IPS_PER_KERNEL`] is the hard limit).
pub const DEFAULT_IPS_PER_KERNEL: usize = 16;

/// The default kernel count: [`DEFAULT_KERNELS`], or fewer when there are fewer than
/// [`DEFAULT_IPS_PER_KERNEL`] IPs per kernel.
pub fn default_kernel_count(ips: usize) -> usize {
    DEFAULT_KERNELS.min(ips / DEFAULT_IPS_PER_KERNEL).max(1)
}

/// Everything `build` needs to know.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    pub scene: PathBuf,
    pub output: PathBuf,
    /// Modes to compute, rigid ones included.
    pub modes: usize,
    /// Kernel placement settings; `kernel_count` overrides its target count.
    pub kernels: KernelOptions,
    /// Kernels wanted (`None`: [`default_kernel_count`]).
    pub kernel_count: Option<usize>,
    /// IP grid spacing in scene units (`None`: the sampler's default).
    pub ip_spacing: Option<f64>,
    pub material: Material,
    pub pins: Vec<PinBox>,
    pub basis: Basis,
    /// Metres per scene unit.
    pub scale: f64,
    /// The command line, for provenance.
    pub command_line: String,
    /// Where stage starts, ends and step counts are reported (the library never prints).
    pub progress: Reporter,
    /// Replace the linear elastic modes by the mass-PCA basis of the modes and their modal
    /// derivatives (`--modal-derivatives`): the derivatives of all elastic modes computed, PCA
    /// to the same number of elastic vectors (see [`crate::reduction::modal_derivatives`]).
    pub modal_derivatives: bool,
    /// With `modal_derivatives` on a pinned body: also give the mass-PCA the nonlinear static
    /// responses to this gravity (m/s², model frame) along its load path
    /// (`--gravity-snapshots`; [`GRAVITY_SNAPSHOT_STEPS`] increments), so that the basis holds
    /// the body's large sag or swing under its own weight.
    pub gravity_snapshots: Option<[f64; 3]>,
    /// Fit a cubature (`--cubature N`, `--cubature-error E`) and store it in the model.
    pub cubature: Option<CubatureSettings>,
    /// Largest estimated peak memory accepted, bytes (`--max-memory`; `None`:
    /// [`limits::machine_memory`]). Checked before sampling, before the kernels and once they
    /// are placed ([`limits::placed_estimate`]).
    pub max_memory: Option<u64>,
    /// How the body is picked out of a captured scene (3DGS, or a radiance grid when an
    /// option is given; see [`crate::capture`]).
    pub capture: CaptureOptions,
    /// Draw the capture preview there once the kernels are placed (`--preview`).
    pub preview: Option<PathBuf>,
    /// Estimate each mode's discretisation error by solving again with half the kernels on the
    /// same IPs (`--error-estimate`; [`crate::accuracy`]). Costs one more kernels + shape +
    /// assembly + modal pass at K/2 (run before the main level, so the peak memory is the
    /// larger of the two, not their sum).
    pub error_estimate: bool,
}

/// The two-level error estimate of a build (see [`crate::accuracy`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorEstimate {
    /// Kernels of the coarse level.
    pub coarse_kernels: usize,
    /// Frequencies of the coarse level, Hz, ascending.
    pub coarse_frequencies_hz: Vec<f64>,
    /// The convergence order p assumed by the extrapolation.
    pub order: f64,
    /// The geometric term |V_ip − V| / V ([`accuracy::geometric_error`]; 0 without an exact V).
    pub geometric: f64,
    /// Estimated |f − f_∞| / f_∞ per mode, aligned with the build's modes (0 for rigid modes).
    pub relative_error: Vec<f64>,
}

impl ErrorEstimate {
    fn new(
        modal: &modal::ModalResult,
        kernels: usize,
        coarse: CoarseLevel,
        geometric: f64,
    ) -> Self {
        let fine = pienerf_runtime::model::frequencies_hz(&modal.eigenvalues);
        let mut coarse_hz = pienerf_runtime::model::frequencies_hz(&coarse.eigenvalues);
        coarse_hz.sort_by(f64::total_cmp);
        let relative_error = accuracy::relative_error(
            &fine,
            &coarse_hz,
            kernels,
            coarse.kernels,
            modal.rigid_modes,
            accuracy::ASSUMED_ORDER,
            geometric,
        );
        Self {
            coarse_kernels: coarse.kernels,
            coarse_frequencies_hz: coarse_hz,
            order: accuracy::ASSUMED_ORDER,
            geometric,
            relative_error,
        }
    }

    /// Largest estimate over the modes ([`accuracy::worst`]).
    pub fn worst(&self) -> f64 {
        accuracy::worst(&self.relative_error)
    }
}

/// The coarse level's kernel count and eigenvalues (rad²/s²).
struct CoarseLevel {
    kernels: usize,
    eigenvalues: Vec<f64>,
}

/// The cubature requested by `build --cubature N --cubature-error E`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubatureSettings {
    /// Point budget N.
    pub max_points: usize,
    /// Relative training error at which the greedy selection stops
    /// (default [`cubature::DEFAULT_ERROR_TARGET`]).
    pub error_target: f64,
}

/// The fitted cubature, for the report.
#[derive(Clone, Debug, PartialEq)]
pub struct CubatureReport {
    pub points: usize,
    pub training_error: f64,
    /// RMS relative force error on the held-back poses.
    pub validation_error: f64,
    /// Largest relative force error on a held-back pose.
    pub validation_max: f64,
    pub training_poses: usize,
    pub candidates: usize,
}

/// Seconds per stage, in pipeline order (`.0`), and the process's peak resident memory at
/// each stage's end (`.1`, bytes, `VmHWM`: monotone, so a stage's own peak shows as the step up
/// from the stage before).
#[derive(Clone, Debug, Default)]
pub struct StageTimes(pub Vec<(String, f64)>, pub Vec<(String, u64)>);

impl StageTimes {
    /// Runs one stage, recording its wall-clock time and reporting its start and end.
    fn time<T>(
        &mut self,
        name: &str,
        progress: &Reporter,
        f: impl FnOnce() -> Result<T>,
    ) -> Result<T> {
        let t = Instant::now();
        progress.report(Progress::Started { stage: name });
        let out = f()?;
        let seconds = t.elapsed().as_secs_f64();
        progress.report(Progress::Finished {
            stage: name,
            seconds,
        });
        self.0.push((name.to_string(), seconds));
        self.1
            .push((name.to_string(), crate::adaptive::peak_rss_bytes()));
        Ok(out)
    }
}

/// What `build` produced, for the summary and `--json`.
pub struct BuildReport {
    pub ips: usize,
    /// How the body was picked out of a captured scene (`None` for a clean object).
    pub capture: Option<CaptureReport>,
    /// 3DGS splats dropped as absurd relative to the scene ([`crate::import::splats`]).
    pub rejected_splats: usize,
    /// The memory limit the build was held to and its estimate once the kernels were placed
    /// ([`limits::placed_estimate`]), bytes.
    pub max_memory: u64,
    pub estimated_peak_memory: f64,
    pub pinned_ips: usize,
    pub total_volume: f64,
    pub kernels: usize,
    pub dofs: usize,
    pub stiffness_nnz: usize,
    pub coverage: qgmls::CoverageReport,
    /// (IP, kernel) pairs removed because the support reached the IP only across empty space.
    pub disconnected_pairs: usize,
    pub eigenvalues: Vec<f64>,
    pub rigid_modes: usize,
    pub residuals: Vec<f64>,
    /// Eigen-solver details: factorisation and iteration seconds, block iterations, restarts.
    pub modal_seconds_factor: f64,
    pub modal_seconds_iterate: f64,
    pub modal_iterations: usize,
    pub modal_restarts: usize,
    pub shift: f64,
    /// `/modes` attribute `basis_kind` of the exported basis.
    pub basis_kind: &'static str,
    /// With `--modal-derivatives`: (linear modes used, derivatives, worst solve residual).
    pub modal_derivatives: Option<(usize, usize, f64)>,
    /// With `--gravity-snapshots`: the static solve and how well the basis holds its result.
    pub gravity_snapshots: Option<SnapshotReport>,
    /// With `--cubature`: the fit.
    pub cubature: Option<CubatureReport>,
    /// With `--error-estimate`: the two-level estimate ([`crate::accuracy`]).
    pub error_estimate: Option<ErrorEstimate>,
    pub seconds: StageTimes,
    pub pack: PathBuf,
}

impl BuildReport {
    /// Natural frequencies in Hz, one per mode
    /// ([`pienerf_runtime::model::frequencies_hz`]).
    pub fn frequencies_hz(&self) -> Vec<f64> {
        pienerf_runtime::model::frequencies_hz(&self.eigenvalues)
    }

    pub fn to_json(&self) -> serde_json::Value {
        let seconds: serde_json::Map<String, serde_json::Value> = self
            .seconds
            .0
            .iter()
            .map(|(k, v)| (k.clone(), json!(v)))
            .collect();
        let peak: serde_json::Map<String, serde_json::Value> = self
            .seconds
            .1
            .iter()
            .map(|(k, v)| (k.clone(), json!(v)))
            .collect();
        json!({
            "ips": self.ips,
            "capture": self.capture.as_ref().map(CaptureReport::to_json),
            "rejected_splats": self.rejected_splats,
            "max_memory_bytes": self.max_memory,
            "estimated_peak_memory_bytes": self.estimated_peak_memory,
            "pinned_ips": self.pinned_ips,
            "total_volume_m3": self.total_volume,
            "kernels": self.kernels,
            "dofs": self.dofs,
            "stiffness_nnz": self.stiffness_nnz,
            "coverage": { "min": self.coverage.min, "median": self.coverage.median,
                          "max": self.coverage.max, "worst_condition": self.coverage.worst_condition,
                          "disconnected_pairs": self.disconnected_pairs },
            "modes": self.eigenvalues.len(),
            "rigid_modes": self.rigid_modes,
            "eigenvalues": self.eigenvalues,
            "frequencies_hz": self.frequencies_hz(),
            "residuals": self.residuals,
            "modal": { "seconds_factor": self.modal_seconds_factor,
                       "seconds_iterate": self.modal_seconds_iterate,
                       "block_iterations": self.modal_iterations,
                       "restarts": self.modal_restarts, "shift": self.shift },
            "basis_kind": self.basis_kind,
            "modal_derivatives": self.modal_derivatives.map(|(linear, count, residual)| json!({
                "linear_modes": linear, "derivatives": count, "worst_solve_residual": residual })),
            "gravity_snapshots": self.gravity_snapshots.as_ref().map(SnapshotReport::to_json),
            "cubature": self.cubature.as_ref().map(|c| json!({
                "points": c.points, "training_error": c.training_error,
                "validation_error": c.validation_error, "validation_max": c.validation_max,
                "training_poses": c.training_poses, "candidates": c.candidates })),
            "estimated_relative_error": self.error_estimate.as_ref().map(|e| &e.relative_error),
            "error_estimate": self.error_estimate.as_ref().map(|e| json!({
                "method": "two-level Richardson", "coarse_kernels": e.coarse_kernels,
                "coarse_frequencies_hz": e.coarse_frequencies_hz, "order": e.order,
                "geometric": e.geometric,
                "worst": e.worst() })),
            "seconds": seconds,
            "peak_rss_bytes_after_stage": peak,
            "pack": self.pack,
        })
    }
}

/// The IPs of the scene, and the capture selection when the scene is a capture.
struct Prepared {
    ips: IntegrationPoints,
    rejected_splats: usize,
    /// The exact volume of a mesh input, m³ (for the error estimate's geometric term).
    shape_volume: Option<f64>,
    selection: Option<capture::Selection>,
}

/// Imports and samples the scene (through [`crate::capture`] for captures).
fn prepare(opts: &BuildOptions, budget: Budget, times: &mut StageTimes) -> Result<Prepared> {
    let settings = SampleSettings {
        spacing: opts.ip_spacing,
        scale: opts.scale,
        material: opts.material,
        pins: opts.pins.clone(),
        budget: Some(budget),
        refine_thin: Some(opts.kernels.kernels_across_thickness),
    };
    let requested = opts.capture.requested();
    let input = times.time("import", &opts.progress, || {
        scene::load_capture(&opts.scene, requested)
    })?;
    let Some(input) = input else {
        if requested {
            return Err(Error::Invalid(
                "--crop, --opacity-min, --density-min, --keep, --fill and --ground apply to \
                 3DGS (.ply) and radiance-grid (.h5) captures only"
                    .into(),
            ));
        }
        let loaded = times.time("import", &opts.progress, || scene::load(&opts.scene))?;
        let rejected_splats = loaded.rejected_splats();
        let shape_volume = match &loaded {
            scene::Scene::Mesh(mesh) => Some(mesh.signed_volume().abs() * opts.scale.powi(3)),
            _ => None,
        };
        let ips = times.time("sample", &opts.progress, || {
            scene::integration_points(loaded, &opts.scene, &settings)
        })?;
        return Ok(Prepared {
            ips,
            rejected_splats,
            shape_volume,
            selection: None,
        });
    };
    let selection = times.time("select", &opts.progress, || match &input {
        capture::Input::Splats(splats) => {
            capture::select_splats(&opts.scene, splats, &opts.capture, &settings)
        }
        capture::Input::Grid(field) => {
            capture::select_grid(field.as_ref(), &opts.capture, &settings)
        }
    })?;
    Ok(Prepared {
        ips: selection.ips.clone(),
        rejected_splats: selection.report.screening.rejected(),
        shape_volume: None,
        selection: Some(selection),
    })
}

fn budget(opts: &BuildOptions) -> Budget {
    Budget {
        max_memory: opts.max_memory.unwrap_or_else(limits::machine_memory),
        kernels: opts.kernel_count,
        min_coverage: opts.kernels.min_coverage,
        basis: opts.basis,
        modes: opts.modes,
    }
}

/// The kernel placement settings for `ips` (the requested or default count).
fn kernel_options(opts: &BuildOptions, ips: &IntegrationPoints) -> KernelOptions {
    KernelOptions {
        target_count: opts
            .kernel_count
            .unwrap_or_else(|| default_kernel_count(ips.len())),
        ..opts.kernels.clone()
    }
}

/// Places the kernels on the IPs (after the integration-density check).
fn place(
    opts: &BuildOptions,
    ips: &IntegrationPoints,
    times: &mut StageTimes,
) -> Result<kernels::Kernels> {
    let kernel_opts = kernel_options(opts, ips);
    check_integration_density(ips.len(), kernel_opts.target_count)?;
    times.time("kernels", &opts.progress, || {
        kernels::place_kernels(&ips.position, &ips.volume, &kernel_opts)
    })
}

/// The memory estimate from the placed kernels' supports ([`limits::placed_estimate`]),
/// refused when over the budget: before the shape functions, the most memory-hungry stages.
fn check_placed(
    budget: &Budget,
    ips: &IntegrationPoints,
    kernels: &kernels::Kernels,
    opts: &BuildOptions,
) -> Result<limits::Estimate> {
    let index = kernels.index()?;
    let entries: usize = ips.position.par_iter().map(|&x| index.coverage(x)).sum();
    let (p, r) = (&kernels.position, &kernels.radius);
    let pairs: usize = (0..p.len())
        .into_par_iter()
        .map(|i| {
            (0..p.len())
                .filter(|&j| {
                    let d2: f64 = (0..3).map(|a| (p[i][a] - p[j][a]).powi(2)).sum();
                    d2 < (r[i] + r[j]).powi(2)
                })
                .count()
        })
        .sum();
    let e = limits::placed_estimate(
        ips.len(),
        entries,
        pairs,
        kernels.len(),
        opts.basis,
        opts.modes,
    );
    budget.check_estimate(
        e,
        &format!(
            "{} integration points, whose placed kernel supports give K {} non-zeros,",
            ips.len(),
            e.stiffness_nnz
        ),
    )
}

/// Draws the preview of `prepared` with `kernels` to `path`.
fn draw_preview(
    path: &Path,
    opts: &BuildOptions,
    prepared: &Prepared,
    kernels: &kernels::Kernels,
) -> Result<()> {
    let centres: Vec<[f64; 3]> = kernels
        .position
        .iter()
        .map(|c| c.map(|v| v / opts.scale))
        .collect();
    match &prepared.selection {
        Some(s) => capture::preview::write_png(path, &s.preview, &centres),
        None => {
            let points = prepared
                .ips
                .position
                .iter()
                .map(|p| p.map(|v| v / opts.scale))
                .collect();
            let scene = capture::preview::Scene::of_body(points, opts.capture.up);
            capture::preview::write_png(path, &scene, &centres)
        }
    }
}

/// What `build --preview-only` did.
pub struct PreviewReport {
    pub ips: usize,
    pub kernels: usize,
    pub capture: Option<CaptureReport>,
    pub seconds: StageTimes,
}

impl PreviewReport {
    pub fn to_json(&self) -> serde_json::Value {
        let seconds: serde_json::Map<String, serde_json::Value> = self
            .seconds
            .0
            .iter()
            .map(|(k, v)| (k.clone(), json!(v)))
            .collect();
        json!({ "ips": self.ips, "kernels": self.kernels,
                "capture": self.capture.as_ref().map(CaptureReport::to_json),
                "seconds": seconds })
    }
}

/// `build --preview OUT.png --preview-only`: the import, selection, sampling and kernel
/// placement of [`build`], then the preview picture (`opts.preview`); no model is written.
pub fn preview(opts: &BuildOptions) -> Result<PreviewReport> {
    let Some(path) = &opts.preview else {
        return Err(Error::Invalid(
            "--preview-only needs --preview OUT.png".into(),
        ));
    };
    validate(opts)?;
    let total = Instant::now();
    let mut times = StageTimes::default();
    let prepared = prepare(opts, budget(opts), &mut times)?;
    let kernels = place(opts, &prepared.ips, &mut times)?;
    times.time("preview", &opts.progress, || {
        draw_preview(path, opts, &prepared, &kernels)
    })?;
    times
        .0
        .push(("total".into(), total.elapsed().as_secs_f64()));
    Ok(PreviewReport {
        ips: prepared.ips.len(),
        kernels: kernels.len(),
        capture: prepared.selection.map(|s| s.report),
        seconds: times,
    })
}

/// Runs the whole pipeline and writes `opts.output` (HDF5) and the `.pien` pack beside it.
pub fn build(opts: &BuildOptions) -> Result<BuildReport> {
    validate(opts)?;
    let budget = budget(opts);
    let total = Instant::now();
    let mut times = StageTimes::default();
    let prepared = prepare(opts, budget, &mut times)?;
    let kernels = place(opts, &prepared.ips, &mut times)?;
    let placed = check_placed(&budget, &prepared.ips, &kernels, opts)?;
    if let Some(path) = &opts.preview {
        times.time("preview", &opts.progress, || {
            draw_preview(path, opts, &prepared, &kernels)
        })?;
    }
    let rejected_splats = prepared.rejected_splats;
    let ips = &prepared.ips;
    let positions = &ips.position;
    let coarse = if opts.error_estimate {
        Some(times.time("error_estimate", &opts.progress, || {
            coarse_level(ips, opts, &kernel_options(opts, ips), free_body(ips))
        })?)
    } else {
        None
    };
    let (sf, coverage, cut) = times.time("shape", &opts.progress, || {
        let (allowed, cut) = supports::connected_supports(positions, &ips.volume, &kernels);
        let (sf, coverage) =
            qgmls::shape_functions_restricted(&kernels, positions, opts.basis, Some(&allowed))?;
        Ok((sf, coverage, cut))
    })?;
    let (k, m) = times.time("assembly", &opts.progress, || {
        let k = assembly::assemble(Operator::Stiffness, ips, &kernels, &sf);
        let m = assembly::assemble(Operator::Mass, ips, &kernels, &sf);
        Ok((k, m))
    })?;
    let free = free_body(ips);
    let modal = times.time("modal", &opts.progress, || {
        solve_modes(&k, &m, &kernels, ips, opts, free)
    })?;
    check_null_modes(&modal, free)?;
    let mut modal = modal;
    let mut derivatives = None;
    let mut snapshot_report = None;
    if opts.modal_derivatives {
        let nl = NonlinearModel::new(ips, &kernels, &sf, MaterialModel::NeoHookean)?;
        let snapshots = match opts.gravity_snapshots {
            Some(g) => Some(times.time("gravity_snapshots", &opts.progress, || {
                gravity_snapshots(&nl, &sf, g)
            })?),
            None => None,
        };
        let empty = Mat::<f64>::zeros(k.nrows, 0);
        let snapshot_vectors = snapshots.as_ref().map_or(empty.as_ref(), |s| s.1.as_ref());
        let basis = times.time("modal_derivatives", &opts.progress, || {
            derivative_basis(&nl, &k, &m, &modal, snapshot_vectors, &opts.progress)
        })?;
        derivatives = Some((
            basis.linear_modes,
            basis.derivatives,
            basis.worst_solve_residual,
        ));
        if let Some((mut report, vectors)) = snapshots {
            if let Some(last) = vectors.ncols().checked_sub(1) {
                let full_load = vectors.subcols(last, 1);
                report.basis_error =
                    modal_derivatives::m_projection_error(&m, basis.vectors.as_ref(), full_load);
            }
            snapshot_report = Some(report);
        }
        replace_basis(&mut modal, basis, &k, &m);
    }
    let basis_kind = if derivatives.is_some() {
        BASIS_KIND_MODAL_DERIVATIVES
    } else {
        BASIS_KIND_LINEAR_MODES
    };
    let geometric = accuracy::geometric_error(ips.volume.iter().sum(), prepared.shape_volume);
    let error_estimate = coarse.map(|c| ErrorEstimate::new(&modal, kernels.len(), c, geometric));
    let (dofs, stiffness_nnz) = (k.nrows, k.nnz());
    let vectors = column_major(&modal.vectors);
    let mut model = times.time("mode_data", &opts.progress, || {
        let modes = export::Modes {
            eigenvalues: &modal.eigenvalues,
            rigid_modes: modal.rigid_modes,
            vectors: &vectors,
            dofs,
        };
        let data = export::mode_data(&sf, &modes);
        Ok(export::reduced_model(
            ips,
            data,
            opts.scale,
            provenance(opts),
            Cubature::default(),
        ))
    })?;
    model.capture = prepared.selection.as_ref().map(|s| s.capture.clone());
    drop(vectors);
    let mut cubature_report = None;
    if let Some(settings) = opts.cubature {
        let fit = times.time("cubature", &opts.progress, || {
            fit_cubature(&model, settings, &opts.progress)
        })?;
        cubature_report = Some(CubatureReport {
            points: fit.cubature.ip_index.len(),
            training_error: fit.cubature.training_error.unwrap_or(f64::NAN),
            validation_error: fit.validation_error,
            validation_max: fit.validation_max,
            training_poses: fit.training_poses,
            candidates: fit.candidates,
        });
        model.cubature = fit.cubature;
    }
    model.provenance.stage_seconds = times.0.clone();
    let pack = times.time("export", &opts.progress, || {
        let mut full = full_space(&kernels, opts, k, m, &modal, dofs);
        full.basis_kind = basis_kind.to_string();
        full.estimated_relative_error = error_estimate.as_ref().map(|e| e.relative_error.clone());
        export::write(&opts.output, &model, &full)
    })?;
    times
        .0
        .push(("total".into(), total.elapsed().as_secs_f64()));
    Ok(BuildReport {
        ips: ips.len(),
        capture: prepared.selection.map(|s| s.report),
        rejected_splats,
        max_memory: budget.max_memory,
        estimated_peak_memory: placed.peak_bytes,
        pinned_ips: ips.pinned.iter().filter(|&&p| p).count(),
        total_volume: ips.volume.iter().sum(),
        kernels: kernels.len(),
        dofs,
        stiffness_nnz,
        coverage,
        disconnected_pairs: cut,
        eigenvalues: modal.eigenvalues,
        rigid_modes: modal.rigid_modes,
        residuals: modal.residuals,
        modal_seconds_factor: modal.seconds_factor,
        modal_seconds_iterate: modal.seconds_iterate,
        modal_iterations: modal.iterations,
        modal_restarts: modal.restarts,
        shift: modal.shift,
        basis_kind,
        modal_derivatives: derivatives,
        gravity_snapshots: snapshot_report,
        cubature: cubature_report,
        error_estimate,
        seconds: times,
        pack,
    })
}

/// An elastic eigenvalue below this fraction of the largest computed one is a null mode.
pub const NULL_MODE_FRACTION: f64 = 1e-6;

/// Refuses a free body whose elastic spectrum starts with near-zero eigenvalues: a body in
/// several pieces (or joined by too little) has more null modes than the 6 rigid ones.
fn check_null_modes(modal: &modal::ModalResult, free: bool) -> Result<()> {
    if !free {
        return Ok(());
    }
    let largest = modal.eigenvalues.iter().copied().fold(0.0, f64::max);
    let null: Vec<f64> = modal.eigenvalues[modal.rigid_modes..]
        .iter()
        .copied()
        .filter(|&l| l < NULL_MODE_FRACTION * largest)
        .collect();
    if null.is_empty() {
        return Ok(());
    }
    Err(Error::Invalid(format!(
        "the body has {} null modes beyond the 6 rigid ones (eigenvalues {null:.3?}): it is in          several pieces or joined too weakly; use --crop or --keep largest",
        null.len()
    )))
}

/// A body with no pinned IP is free (six rigid modes).
fn free_body(ips: &IntegrationPoints) -> bool {
    !ips.pinned.iter().any(|&p| p)
}

/// Kernels, shape functions, K, M and modes at [`accuracy::coarse_kernel_count`] kernels on
/// the same IPs; only the eigenvalues are kept.
fn coarse_level(
    ips: &IntegrationPoints,
    opts: &BuildOptions,
    kernel_opts: &KernelOptions,
    free: bool,
) -> Result<CoarseLevel> {
    let coarse_opts = KernelOptions {
        target_count: accuracy::coarse_kernel_count(kernel_opts.target_count),
        kernels_across_thickness: accuracy::coarse_kernels_across_thickness(
            kernel_opts.kernels_across_thickness,
        ),
        ..kernel_opts.clone()
    };
    let kernels = kernels::place_kernels(&ips.position, &ips.volume, &coarse_opts)?;
    let (allowed, _) = supports::connected_supports(&ips.position, &ips.volume, &kernels);
    let (sf, _) =
        qgmls::shape_functions_restricted(&kernels, &ips.position, opts.basis, Some(&allowed))?;
    drop(allowed);
    let k = assembly::assemble(Operator::Stiffness, ips, &kernels, &sf);
    let m = assembly::assemble(Operator::Mass, ips, &kernels, &sf);
    drop(sf);
    let quiet = BuildOptions {
        progress: Reporter::none(),
        ..opts.clone()
    };
    let modal = solve_modes(&k, &m, &kernels, ips, &quiet, free)?;
    Ok(CoarseLevel {
        kernels: kernels.len(),
        eigenvalues: modal.eigenvalues,
    })
}

fn validate(opts: &BuildOptions) -> Result<()> {
    opts.material.validate().map_err(Error::Invalid)?;
    if !(opts.scale.is_finite() && opts.scale > 0.0) {
        return Err(Error::Invalid(format!(
            "--scale {} must be positive",
            opts.scale
        )));
    }
    if opts.modes == 0 {
        return Err(Error::Invalid("--modes must be at least 1".into()));
    }
    if let Some(g) = opts.gravity_snapshots {
        if !opts.modal_derivatives {
            return Err(Error::Invalid(
                "--gravity-snapshots needs --modal-derivatives (it enriches that basis)".into(),
            ));
        }
        if opts.pins.is_empty() {
            return Err(Error::Invalid(
                "--gravity-snapshots needs a pinned body (--pin-box): a free body has no static \
                 response to gravity"
                    .into(),
            ));
        }
        if !g.iter().all(|x| x.is_finite()) || g == [0.0; 3] {
            return Err(Error::Invalid(format!(
                "--gravity-snapshots {g:?} must be finite and not zero"
            )));
        }
    }
    if let Some(h) = opts.ip_spacing
        && !(h.is_finite() && h > 0.0)
    {
        return Err(Error::Invalid(format!("--ip-spacing {h} must be positive")));
    }
    check_output_path(&opts.output)
}

/// Refuses discretisations with too few IPs per kernel (under-integration).
fn check_integration_density(ips: usize, kernels: usize) -> Result<()> {
    let ratio = ips as f64 / kernels.max(1) as f64;
    if ratio < MIN_IPS_PER_KERNEL {
        return Err(Error::Invalid(format!(
            "{ips} integration points for {kernels} kernels is {ratio:.1} per kernel, fewer than \
             {MIN_IPS_PER_KERNEL}: lower --ip-spacing or --kernels"
        )));
    }
    Ok(())
}

/// The output's folder must exist and the output must not be a directory.
fn check_output_path(path: &Path) -> Result<()> {
    if path.is_dir() {
        return Err(Error::Invalid(format!(
            "output {} is a directory",
            path.display()
        )));
    }
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(parent) = parent
        && !parent.is_dir()
    {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    Ok(())
}

fn solve_modes(
    k: &pienerf_runtime::math::sparse::CsrMatrix,
    m: &pienerf_runtime::math::sparse::CsrMatrix,
    kernels: &kernels::Kernels,
    ips: &IntegrationPoints,
    opts: &BuildOptions,
    free: bool,
) -> Result<modal::ModalResult> {
    let rigid = free.then(|| {
        let (_, com, _) = export::rigid_properties(ips);
        let dofs = k.nrows;
        let flat = assembly::rigid_modes(kernels, opts.basis.slots(), com);
        Mat::<f64>::from_fn(dofs, 6, |i, j| flat[j * dofs + i])
    });
    let wanted = if free { opts.modes.max(7) } else { opts.modes };
    let modal_opts = ModalOptions {
        modes: wanted,
        // The assembly mirrors every upper block exactly (tested), so K and M are symmetric.
        check_symmetry: false,
        ..ModalOptions::default()
    };
    let callback = opts.progress.steps("modal");
    modal::solve(
        k,
        m,
        rigid.as_ref().map(|r| r.as_ref()),
        &modal_opts,
        Some(&callback),
    )
}

/// The modal-derivative basis of `modal`: derivatives of all its elastic modes, mass-PCA with
/// the static `snapshots` (n × s) to as many elastic vectors (`nl`: the Neo-Hookean energy
/// whose tangent at rest is K).
fn derivative_basis(
    nl: &NonlinearModel<'_>,
    k: &CsrMatrix,
    m: &CsrMatrix,
    modal: &modal::ModalResult,
    snapshots: MatRef<'_, f64>,
    progress: &Reporter,
) -> Result<DerivativeBasis> {
    let elastic = modal.eigenvalues.len() - modal.rigid_modes;
    let callback = progress.steps("modal_derivatives");
    modal_derivatives::derivative_basis(
        nl,
        k,
        m,
        modal,
        elastic,
        elastic,
        snapshots,
        Some(&callback),
    )
}

/// Load increments of the `--gravity-snapshots` static solve: one snapshot each.
pub const GRAVITY_SNAPSHOT_STEPS: usize = 8;

/// The `--gravity-snapshots` static solve and the basis's hold on it.
#[derive(Clone, Debug, PartialEq)]
pub struct SnapshotReport {
    /// Gravity, m/s².
    pub gravity: [f64; 3],
    /// Load factor of each snapshot, ascending (ends at 1).
    pub load_factors: Vec<f64>,
    /// Newton iterations over all increments.
    pub iterations: usize,
    /// Final `‖∇Π‖₂ / ‖f‖₂`.
    pub relative_residual: f64,
    /// Largest IP displacement of the full load's solution, m.
    pub max_displacement: f64,
    /// `‖u − P u‖_M / ‖u‖_M` of the full load's solution u against the exported basis (P the
    /// M-orthogonal projection): 0 when the basis holds it exactly.
    pub basis_error: f64,
}

impl SnapshotReport {
    fn to_json(&self) -> serde_json::Value {
        json!({ "gravity": self.gravity, "load_factors": self.load_factors,
                "iterations": self.iterations, "relative_residual": self.relative_residual,
                "max_displacement_m": self.max_displacement, "basis_error": self.basis_error })
    }
}

/// The nonlinear static responses of the pinned body to gravity `g` after each of
/// [`GRAVITY_SNAPSHOT_STEPS`] load increments: the report (its `basis_error` still 0) and the
/// n × s snapshot matrix.
fn gravity_snapshots(
    nl: &NonlinearModel<'_>,
    sf: &qgmls::ShapeFunctions,
    g: [f64; 3],
) -> Result<(SnapshotReport, Mat<f64>)> {
    let opts = StaticOptions {
        load_steps: GRAVITY_SNAPSHOT_STEPS,
        ..StaticOptions::default()
    };
    let solution = nl.solve_static(&nl.gravity_load(g), &opts)?;
    let path = &solution.path;
    let vectors = Mat::<f64>::from_fn(nl.dofs(), path.len(), |i, j| path[j].1[i]);
    let report = SnapshotReport {
        gravity: g,
        load_factors: path.iter().map(|p| p.0).collect(),
        iterations: solution.iterations(),
        relative_residual: solution.relative_residual,
        max_displacement: (0..sf.ip_count())
            .map(|k| {
                let u = qgmls::interpolate(sf, k, &solution.q).0;
                (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt()
            })
            .fold(0.0, f64::max),
        basis_error: 0.0,
    };
    Ok((report, vectors))
}

/// Fits the cubature on all elastic modes of `model` (Neo-Hookean, the runtime's default).
fn fit_cubature(
    model: &pienerf_runtime::ReducedModel,
    settings: CubatureSettings,
    progress: &Reporter,
) -> Result<cubature::CubatureFit> {
    let opts = CubatureOptions {
        error_target: settings.error_target,
        ..CubatureOptions::new(settings.max_points)
    };
    let callback = progress.steps("cubature");
    cubature::fit(model, &opts, Some(&callback))
}

/// Puts the derivative basis in place of the linear modes: its vectors and Rayleigh quotients,
/// and as residuals `‖Kb − λ̃Mb‖/‖Kb‖` (how far each vector is from an eigenvector; the rigid
/// modes keep theirs).
fn replace_basis(
    modal: &mut modal::ModalResult,
    basis: DerivativeBasis,
    k: &pienerf_runtime::math::sparse::CsrMatrix,
    m: &pienerf_runtime::math::sparse::CsrMatrix,
) {
    let q = basis.rigid_modes;
    let residuals = modal::relative_residuals(k, m, &basis.eigenvalues, basis.vectors.as_ref());
    modal.residuals = modal.residuals[..q]
        .iter()
        .chain(&residuals[q..])
        .copied()
        .collect();
    modal.eigenvalues = basis.eigenvalues;
    modal.vectors = basis.vectors;
}

fn column_major(v: &Mat<f64>) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.nrows() * v.ncols());
    for j in 0..v.ncols() {
        out.extend((0..v.nrows()).map(|i| v[(i, j)]));
    }
    out
}

fn full_space(
    kernels: &kernels::Kernels,
    opts: &BuildOptions,
    stiffness: pienerf_runtime::math::sparse::CsrMatrix,
    mass: pienerf_runtime::math::sparse::CsrMatrix,
    modal: &modal::ModalResult,
    dofs: usize,
) -> FullSpace {
    let r = modal.eigenvalues.len();
    let mut basis = vec![0.0; dofs * r];
    for i in 0..dofs {
        for j in 0..r {
            basis[i * r + j] = modal.vectors[(i, j)];
        }
    }
    FullSpace {
        kernel_position: kernels
            .position
            .iter()
            .map(|p| p.map(|v| v / opts.scale))
            .collect(),
        kernel_radius: kernels.radius.iter().map(|r| r / opts.scale).collect(),
        basis: match opts.basis {
            Basis::Quadratic => "quadratic".into(),
            Basis::Linear => "linear".into(),
        },
        dofs_per_kernel: opts.basis.dofs_per_kernel(),
        stiffness,
        mass,
        mode_basis: basis,
        residuals: modal.residuals.clone(),
        shift: modal.shift,
        basis_kind: BASIS_KIND_LINEAR_MODES.to_string(),
        estimated_relative_error: None,
    }
}

fn provenance(opts: &BuildOptions) -> Provenance {
    Provenance {
        tool: format!("pienerf-precompute {}", env!("CARGO_PKG_VERSION")),
        command_line: opts.command_line.clone(),
        input_file: opts.scene.display().to_string(),
        created_utc: utc_now(),
        stage_seconds: Vec::new(),
    }
}

/// Current UTC time as RFC 3339 (civil-from-days, no time-zone crate needed).
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}
