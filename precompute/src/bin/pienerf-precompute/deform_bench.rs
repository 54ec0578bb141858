//! `deform-bench`: its arguments and its report on standard output.

use std::path::PathBuf;

use pienerf_precompute::bench::deform_bench::{BenchOptions, Deformation, run};
use pienerf_precompute::bench::splat_bench;
use pienerf_runtime::warp::WarpKind;

/// Command-line arguments of `deform-bench`.
#[derive(clap::Args, Debug)]
pub struct DeformBenchArgs {
    /// The model (.h5 written by `build`: it must hold the kernels and the mass matrix).
    pub model: PathBuf,
    /// The radiance field to render: a radiance grid .h5, a 3DGS .ply, or a mesh (voxelized
    /// at 128 cells).
    #[arg(long)]
    pub scene: PathBuf,
    /// shear|squash|twist|bend[:AMOUNT] (defaults 0.3, 0.3, 60°, 60°), relative to the
    /// object's bounding box.
    #[arg(long, value_parser = |s: &str| s.parse::<Deformation>())]
    pub deformation: Deformation,
    /// `march`: the volume ray march through the warp; `splat`: the 3DGS splats moved by the
    /// model and rasterized, against the same splats moved analytically (.ply scenes only).
    #[arg(long, value_enum, default_value = "march")]
    pub renderer: Renderer,
    /// The warp to score (march renderer).
    #[arg(long, default_value = "quadratic", value_parser = |s: &str| s.parse::<WarpKind>())]
    pub warp: WarpKind,
    /// Image width and height in pixels.
    #[arg(long, num_args = 2, value_names = ["W", "H"], default_values_t = [128, 128])]
    pub size: Vec<usize>,
    /// Number of orbit views.
    #[arg(long, default_value_t = 4)]
    pub views: usize,
    /// Write rest | ground truth | warped side by side, one PNG per view, into this folder.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Print a JSON summary on standard output.
    #[arg(long)]
    pub json: bool,
}

/// Which path `deform-bench` scores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Renderer {
    Splat,
    March,
}

/// Runs `deform-bench --renderer splat` and prints its summary.
fn run_splat(opts: &BenchOptions, json: bool) -> anyhow::Result<()> {
    let report = splat_bench::run(opts)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report.to_json(opts))?);
    } else {
        println!(
            "{}:{} splat: PSNR {:.2} dB, MSE {:.3e} (mean of {} views); {} splats on {} IPs",
            opts.deformation.name(),
            opts.deformation.amount(),
            report.psnr,
            report.mse,
            report.views.len(),
            report.splats,
            report.bound_ips
        );
    }
    Ok(())
}

/// Runs `deform-bench` and prints its summary.
pub fn run_cli(args: &DeformBenchArgs) -> anyhow::Result<()> {
    let opts = BenchOptions {
        model: args.model.clone(),
        scene: args.scene.clone(),
        deformation: args.deformation,
        warp: args.warp,
        width: args.size[0],
        height: args.size[1],
        views: args.views,
        images: args.images.clone(),
    };
    if args.renderer == Renderer::Splat {
        return run_splat(&opts, args.json);
    }
    let report = run(&opts)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report.to_json(&opts))?);
    } else {
        println!(
            "{}:{} {} warp: PSNR {:.2} dB, MSE {:.3e} (mean of {} views); {:.2} M warps/s on {} threads",
            opts.deformation.name(),
            opts.deformation.amount(),
            opts.warp.name(),
            report.psnr,
            report.mse,
            report.views.len(),
            report.warp_points_per_second / 1e6,
            report.threads
        );
    }
    Ok(())
}
