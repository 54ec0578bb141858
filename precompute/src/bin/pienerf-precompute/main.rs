//! `pienerf-precompute`: scene → reduced model, and model inspection.

mod deform_bench;
mod progress;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Args, Parser, Subcommand, ValueEnum};
use pienerf_precompute::capture::{CaptureOptions, CropBox, FillMode, GroundChoice, Keep};
use pienerf_precompute::meshless::kernels::KernelOptions;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::pipeline::{self, BuildOptions};
use pienerf_precompute::progress::Progress;
use pienerf_precompute::sampling::{Material, PinBox};
use pienerf_precompute::{Error, adaptive, inspect};

#[derive(Parser)]
#[command(
    name = "pienerf-precompute",
    version,
    about = "Build reduced-order elastodynamic models of captured objects"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Build a reduced model from a scene (radiance grid .h5, 3DGS .ply, PIE-NeRF point .ply,
    /// or a mesh .obj/.ply/.off): writes MODEL.h5 and MODEL.pien.
    Build(Box<BuildArgs>),
    /// Voxelize a mesh (with its texture) into a radiance grid .h5.
    Voxelize {
        /// The mesh (.obj with .mtl/texture, .ply, .off).
        mesh: PathBuf,
        /// Output radiance grid (.h5).
        #[arg(short, long)]
        output: PathBuf,
        /// Cells along the longest bounding-box edge.
        #[arg(long, default_value_t = 128)]
        resolution: usize,
        /// Refuse when the grid's estimated peak memory exceeds this (bytes, or with a unit:
        /// 4GB, 512MiB) [default: 75% of the machine's memory].
        #[arg(long, value_name = "BYTES", value_parser = pienerf_precompute::limits::parse_memory)]
        max_memory: Option<u64>,
    },
    /// Summarise a model file: counts, memory, frequency table, provenance.
    Inspect {
        /// The model (.h5) to inspect.
        model: PathBuf,
        /// Print a machine-readable JSON summary instead of text.
        #[arg(long)]
        json: bool,
        /// Also draw the model into a PNG: spectrum, counts, and three views of the IPs
        /// coloured by volume with the kernels and their supports.
        #[arg(long, value_name = "OUT.png")]
        plot: Option<PathBuf>,
    },
    /// Warp-fidelity benchmark: an analytic deformation projected onto the model's Q-GMLS
    /// space, rendered with a warp, scored against the analytic inverse map.
    DeformBench(deform_bench::DeformBenchArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum BasisArg {
    Quadratic,
    Linear,
}

#[derive(Args)]
struct BuildArgs {
    /// The scene file.
    scene: PathBuf,
    /// Output model (.h5); the .pien pack is written beside it.
    #[arg(short, long)]
    output: PathBuf,
    /// Modes to compute, rigid ones included (a free body has 6).
    #[arg(long, default_value_t = pipeline::DEFAULT_MODES)]
    modes: usize,
    /// Number of Q-GMLS kernels [default: 800, or IPs/16 when fewer].
    #[arg(long)]
    kernels: Option<usize>,
    /// Integration-point grid spacing in scene units [default: about 12,000 IPs].
    #[arg(long)]
    ip_spacing: Option<f64>,
    /// Young's modulus, Pa.
    #[arg(long, default_value_t = Material::default().young)]
    young: f64,
    /// Poisson's ratio.
    #[arg(long, default_value_t = Material::default().poisson)]
    poisson: f64,
    /// Mass density, kg/m³.
    #[arg(long, default_value_t = Material::default().density)]
    density: f64,
    /// Pin the IPs inside a box X0 Y0 Z0 X1 Y1 Z1 (scene units); repeatable.
    #[arg(long, num_args = 6, value_names = ["X0", "Y0", "Z0", "X1", "Y1", "Z1"], action = clap::ArgAction::Append, allow_negative_numbers = true)]
    pin_box: Vec<f64>,
    /// Export the mass-PCA basis of the elastic modes and their modal derivatives (Barbič &
    /// James 2005) instead of the linear modes; same number of modes.
    #[arg(long)]
    modal_derivatives: bool,
    /// With --modal-derivatives on a pinned body: add the nonlinear static responses to this
    /// gravity (m/s², model frame; e.g. 0 -9.81 0) along its load path to the basis, so that
    /// large sag or swing under the body's own weight is in it (one full-space static solve).
    #[arg(long, num_args = 3, value_names = ["GX", "GY", "GZ"], allow_negative_numbers = true, requires = "modal_derivatives")]
    gravity_snapshots: Option<Vec<f64>>,
    /// Fit a cubature of at most N integration points (An et al. 2008) and store it in the
    /// model; the runtime then evaluates the nonlinear forces at those points only.
    #[arg(long, value_name = "N")]
    cubature: Option<usize>,
    /// Relative training error at which the cubature fit stops.
    #[arg(long, value_name = "E", default_value_t = pienerf_precompute::reduction::cubature::DEFAULT_ERROR_TARGET, requires = "cubature")]
    cubature_error: f64,
    /// Polynomial basis of the GMLS fit.
    #[arg(long, value_enum, default_value = "quadratic")]
    basis: BasisArg,
    /// Metres per scene unit.
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// Print a machine-readable JSON summary on standard output.
    #[arg(long)]
    json: bool,
    /// Refuse the build when its estimated peak memory exceeds this (bytes, or with a unit:
    /// 4GB, 512MiB) [default: 75% of the machine's memory].
    #[arg(long, value_name = "BYTES", value_parser = pienerf_precompute::limits::parse_memory)]
    max_memory: Option<u64>,
    /// Estimate each mode's relative frequency error: solve again with half the kernels on the
    /// same IPs and extrapolate (about 40% more build time); reported in the summary, in
    /// `--json` (`estimated_relative_error`) and stored in the model for `inspect`.
    #[arg(long)]
    error_estimate: bool,
    /// κ: kernels placed across the local thickness of thin parts (legs, plates, necks).
    #[arg(long, default_value_t = KernelOptions::default().kernels_across_thickness)]
    kernels_across_thickness: f64,
    /// Support radius of a kernel before the coverage rule, as a multiple of the distance to
    /// its 6th nearest kernel (below about 0.8 the radii come from --min-coverage alone).
    #[arg(long, value_name = "F", default_value_t = KernelOptions::default().radius_factor)]
    support_radius_factor: f64,
    /// Fewest kernels covering every integration point (supports are enlarged to reach it).
    /// K's non-zeros and the build's memory scale with it: 4 about halves them, but the
    /// frequencies come out stiffer (Spot's worst mode +2.9% against +1.9%; BENCHMARKS §31).
    #[arg(long, value_name = "N", default_value_t = KernelOptions::default().min_coverage)]
    min_coverage: usize,
    /// Rebuild with more kernels (and IPs to keep 16 per kernel) until every computed mode's
    /// estimated relative error is at most E (e.g. 0.01); implies --error-estimate. The JSON
    /// gains `adaptive`: the passes, their kernel and IP counts, estimates, seconds, peak memory.
    #[arg(long, value_name = "E")]
    accuracy: Option<f64>,
    /// Captures: keep only the splats (grid cells) whose centre lies in the box X0 Y0 Z0 X1 Y1
    /// Z1 (scene units).
    #[arg(long, num_args = 6, value_names = ["X0", "Y0", "Z0", "X1", "Y1", "Z1"], allow_negative_numbers = true)]
    crop: Option<Vec<f64>>,
    /// 3DGS: drop splats of opacity below A.
    #[arg(long, value_name = "A")]
    opacity_min: Option<f64>,
    /// Radiance grids: occupancy density threshold S (1/scene unit) [default: the grid's
    /// surface density or the α threshold].
    #[arg(long, value_name = "S")]
    density_min: Option<f64>,
    /// Captures: which connected pieces become the body (all: refuse several).
    #[arg(long, value_enum, default_value = "largest")]
    keep: KeepArg,
    /// Fill the interior enclosed by the occupied shell (auto: on for 3DGS, off for grids).
    #[arg(long, value_enum, default_value = "auto")]
    fill: FillArg,
    /// The scene's up axis.
    #[arg(long, default_value = "+y", value_parser = parse_up, allow_hyphen_values = true)]
    up: [f64; 3],
    /// Captures: the ground plane, `auto` (fitted; none when not found), `none`, or a height
    /// along the up axis (scene units). On grids `auto` acts only with another capture option.
    #[arg(long, default_value = "auto", value_parser = parse_ground, allow_hyphen_values = true)]
    ground: GroundChoice,
    /// Draw three views of the capture (the body in colour, the rest grey, kernel centres as
    /// dots) to OUT.png once the kernels are placed.
    #[arg(long, value_name = "OUT.png")]
    preview: Option<PathBuf>,
    /// Stop after the preview: no model is written.
    #[arg(long, requires = "preview")]
    preview_only: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum KeepArg {
    Largest,
    All,
}

#[derive(Clone, Copy, ValueEnum)]
enum FillArg {
    Auto,
    On,
    Off,
}

/// `±x`, `±y`, `±z` (a bare axis is +).
fn parse_up(s: &str) -> Result<[f64; 3], String> {
    let (sign, axis) = match s.as_bytes().first() {
        Some(b'-') => (-1.0, &s[1..]),
        Some(b'+') => (1.0, &s[1..]),
        _ => (1.0, s),
    };
    let a = match axis {
        "x" => 0,
        "y" => 1,
        "z" => 2,
        _ => return Err(format!("'{s}' is not one of ±x, ±y, ±z")),
    };
    let mut up = [0.0; 3];
    up[a] = sign;
    Ok(up)
}

/// `auto`, `none` or a finite height.
fn parse_ground(s: &str) -> Result<GroundChoice, String> {
    match s {
        "auto" => Ok(GroundChoice::Auto),
        "none" => Ok(GroundChoice::None),
        _ => s
            .parse::<f64>()
            .ok()
            .filter(|h| h.is_finite())
            .map(GroundChoice::Height)
            .ok_or_else(|| format!("'{s}' is not auto, none or a finite height")),
    }
}

impl BuildArgs {
    fn options(&self) -> BuildOptions {
        let pins = self
            .pin_box
            .chunks_exact(6)
            .map(|b| PinBox {
                min: [b[0].min(b[3]), b[1].min(b[4]), b[2].min(b[5])],
                max: [b[0].max(b[3]), b[1].max(b[4]), b[2].max(b[5])],
            })
            .collect();
        BuildOptions {
            scene: self.scene.clone(),
            output: self.output.clone(),
            modes: self.modes,
            kernels: KernelOptions {
                kernels_across_thickness: self.kernels_across_thickness,
                radius_factor: self.support_radius_factor,
                min_coverage: self.min_coverage,
                ..KernelOptions::default()
            },
            kernel_count: self.kernels,
            ip_spacing: self.ip_spacing,
            material: Material {
                young: self.young,
                poisson: self.poisson,
                density: self.density,
            },
            pins,
            basis: match self.basis {
                BasisArg::Quadratic => Basis::Quadratic,
                BasisArg::Linear => Basis::Linear,
            },
            scale: self.scale,
            command_line: std::env::args().collect::<Vec<_>>().join(" "),
            progress: progress::reporter(self.json),
            modal_derivatives: self.modal_derivatives,
            gravity_snapshots: self.gravity_snapshots.as_ref().map(|g| [g[0], g[1], g[2]]),
            cubature: self.cubature.map(|max_points| pipeline::CubatureSettings {
                max_points,
                error_target: self.cubature_error,
            }),
            max_memory: self.max_memory,
            error_estimate: self.error_estimate,
            capture: CaptureOptions {
                crop: self
                    .crop
                    .as_ref()
                    .map(|b| CropBox::from_corners([b[0], b[1], b[2]], [b[3], b[4], b[5]])),
                opacity_min: self.opacity_min,
                density_min: self.density_min,
                keep: match self.keep {
                    KeepArg::Largest => Keep::Largest,
                    KeepArg::All => Keep::All,
                },
                fill: match self.fill {
                    FillArg::Auto => FillMode::Auto,
                    FillArg::On => FillMode::On,
                    FillArg::Off => FillMode::Off,
                },
                up: self.up,
                ground: self.ground,
            },
            preview: self.preview.clone(),
        }
    }
}

/// Exit status for bad input or usage.
const EXIT_BAD_INPUT: u8 = 2;
/// Exit status for internal failures.
const EXIT_INTERNAL: u8 = 1;

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_BAD_INPUT } else { 0 };
            print_usage_error(&e);
            return ExitCode::from(code);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let code = exit_code(&e);
            let msg = format!("{e:#}").replace('\n', " ");
            eprintln!("error: {msg}");
            ExitCode::from(code)
        }
    }
}

fn exit_code(e: &anyhow::Error) -> u8 {
    match e.downcast_ref::<Error>() {
        Some(Error::Numerical(_)) => EXIT_INTERNAL,
        Some(_) => EXIT_BAD_INPUT,
        None => EXIT_INTERNAL,
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Build(args) if args.preview_only => {
            let report = pipeline::preview(&args.options())?;
            if args.json {
                println!("{}", serde_json::to_string_pretty(&report.to_json())?);
            } else {
                let path = args.preview.as_ref().map(|p| p.display().to_string());
                println!(
                    "wrote {} ({} IPs, {} kernels)",
                    path.unwrap_or_default(),
                    report.ips,
                    report.kernels
                );
                if let Some(c) = &report.capture {
                    print_capture(c);
                }
            }
        }
        Command::Build(args) => {
            let (report, adaptive) = match args.accuracy {
                Some(target) => {
                    let (r, a) = adaptive::build_to_accuracy(&args.options(), target)?;
                    (r, Some(a))
                }
                None => (pipeline::build(&args.options())?, None),
            };
            if args.json {
                let mut v = report.to_json();
                if let Some(a) = &adaptive {
                    v["adaptive"] = a.to_json();
                }
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print_build(&args, &report);
                if let Some(a) = &adaptive {
                    print_adaptive(a);
                }
            }
        }
        Command::Voxelize {
            mesh,
            output,
            resolution,
            max_memory,
        } => {
            let mesh = pienerf_precompute::import::scene::load_mesh(&mesh)?;
            check_voxel_memory(&mesh, resolution, max_memory)?;
            let reporter = progress::reporter(false);
            let t = Instant::now();
            reporter.report(Progress::Started { stage: "voxelize" });
            let steps = reporter.steps("voxelize");
            let grid = pienerf_precompute::import::voxelize::voxelize_with_progress(
                &mesh,
                resolution,
                Some(&steps),
            )?;
            reporter.report(Progress::Finished {
                stage: "voxelize",
                seconds: t.elapsed().as_secs_f64(),
            });
            pienerf_runtime::io::grid_h5::write_grid(&output, &grid)?;
            let [x, y, z] = grid.dims;
            println!("wrote {} ({x}×{y}×{z} cells)", output.display());
        }
        Command::DeformBench(args) => deform_bench::run_cli(&args)?,
        Command::Inspect { model, json, plot } => {
            let summary = inspect::load(&model)?;
            if let Some(out) = &plot {
                inspect::plot::write_png(&summary, None, out)?;
            }
            if json {
                let mut v = summary.to_json();
                if let Some(out) = &plot {
                    v["plot"] = serde_json::json!(out.display().to_string());
                }
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print!("{}", summary.to_text());
                if let Some(out) = &plot {
                    println!("wrote {}", out.display());
                }
            }
        }
    }
    Ok(())
}

/// Refuses a voxelization whose grid would not fit the memory limit.
fn check_voxel_memory(
    mesh: &pienerf_precompute::import::mesh::TriangleMesh,
    resolution: usize,
    max_memory: Option<u64>,
) -> Result<(), Error> {
    use pienerf_precompute::limits::{gigabytes, machine_memory};
    let limit = max_memory.unwrap_or_else(machine_memory);
    let (cells, bytes) = pienerf_precompute::import::voxelize::estimate(&mesh.bbox(), resolution);
    if bytes > limit as f64 {
        return Err(Error::Invalid(format!(
            "--resolution {resolution} gives {cells} cells, an estimated {} of memory, over the \
             limit of {}: lower --resolution or raise --max-memory",
            gigabytes(bytes),
            gigabytes(limit as f64)
        )));
    }
    Ok(())
}

fn print_capture(c: &pienerf_precompute::capture::CaptureReport) {
    for (name, value) in c.summary() {
        println!("capture {name}: {value}");
    }
}

fn print_build(args: &BuildArgs, r: &pipeline::BuildReport) {
    if let Some(c) = &r.capture {
        print_capture(c);
    }
    println!(
        "{}: {} IPs ({} pinned, {:.6} m³), {} kernels, {} DOFs, K nnz {}",
        args.output.display(),
        r.ips,
        r.pinned_ips,
        r.total_volume,
        r.kernels,
        r.dofs,
        r.stiffness_nnz
    );
    println!(
        "coverage min/median/max {}/{}/{}, worst condition {:.2e}",
        r.coverage.min, r.coverage.median, r.coverage.max, r.coverage.worst_condition
    );
    let estimate = r.error_estimate.as_ref().map(|e| &e.relative_error);
    let header = if estimate.is_some() {
        "   est. error"
    } else {
        ""
    };
    println!("   #  frequency (Hz)   residual{header}");
    for (i, (f, res)) in r.frequencies_hz().iter().zip(&r.residuals).enumerate() {
        let kind = if i < r.rigid_modes { "  rigid" } else { "" };
        let est = estimate.map_or(String::new(), |e| format!("   {:10.2}%", 100.0 * e[i]));
        println!("{i:4}  {f:14.4}   {res:.1e}{est}{kind}");
    }
    if let Some(e) = &r.error_estimate {
        println!(
            "error estimate: {} kernels against {} (Richardson, order {}), worst {:.2}%",
            r.kernels,
            e.coarse_kernels,
            e.order,
            100.0 * e.worst()
        );
    }
    if let Some(c) = &r.cubature {
        println!(
            "cubature: {} points, training error {:.2}%, held-back poses {:.2}% (worst {:.2}%)",
            c.points,
            100.0 * c.training_error,
            100.0 * c.validation_error,
            100.0 * c.validation_max
        );
    }
    let stages: Vec<String> = r
        .seconds
        .0
        .iter()
        .map(|(k, v)| format!("{k} {v:.2}"))
        .collect();
    println!("seconds: {}", stages.join(", "));
}

fn print_adaptive(a: &adaptive::AdaptiveReport) {
    for (i, p) in a.passes.iter().enumerate() {
        println!(
            "accuracy pass {}: {} kernels, {} IPs, worst estimate {:.2}%, {:.1} s, peak {}",
            i + 1,
            p.kernels,
            p.ips,
            100.0 * p.worst_estimate,
            p.seconds,
            pienerf_precompute::limits::gigabytes(p.peak_rss_bytes as f64)
        );
    }
    match &a.stopped {
        None => println!(
            "accuracy {:.2}% reached in {:.1} s",
            100.0 * a.target,
            a.seconds
        ),
        Some(why) => println!(
            "accuracy {:.2}% NOT reached (stopped: {why}) after {:.1} s",
            100.0 * a.target,
            a.seconds
        ),
    }
}

/// Help and version go to standard output as clap renders them; a usage error is reduced to
/// its first line (`error: …`), the one-line form of every other error.
fn print_usage_error(e: &clap::Error) {
    if e.use_stderr() {
        let text = e.render().to_string();
        eprintln!(
            "{}",
            text.lines().next().unwrap_or("error: invalid arguments")
        );
    } else {
        let _ = e.print();
    }
}
