//! `pienerf-runtime render`: frames of a model's radiance field, at rest or along a simulated
//! trajectory, through the ray warp.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use pienerf_runtime::field::RadianceField;
use pienerf_runtime::field::gaussians::{GaussianField, read_splats};
use pienerf_runtime::io::grid_h5;
use pienerf_runtime::io::trajectory;
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::camera::{self, Camera};
use pienerf_runtime::render::modes;
use pienerf_runtime::render::{self, Image, RenderOptions, output};
use pienerf_runtime::warp::deformer::{Deformer, ip_spacing};
use pienerf_runtime::warp::{Warp, WarpKind, WarpOptions};
use pienerf_runtime::{Error, ReducedModel};

/// Default image size, pixels.
const DEFAULT_SIZE: usize = 256;
/// Largest accepted image edge, pixels.
const MAX_SIZE: usize = 8192;

#[derive(Args)]
pub struct RenderArgs {
    /// The model (.h5 or .pien).
    pub model: PathBuf,
    /// The radiance field to draw: a radiance grid .h5 (from `pienerf-precompute voxelize`) or
    /// a 3D Gaussian splatting .ply (Inria layout). Meshes and point clouds need the precompute.
    #[arg(long)]
    pub scene: PathBuf,
    /// A trajectory .h5 from `simulate`: one frame per state (default: the rest state only).
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Animate mode K oscillating (modes count the rigid ones first: a free body's first
    /// elastic mode is 6), or `all`: a contact sheet PNG with one tile per elastic mode at its
    /// peak, labelled with its frequency.
    #[arg(long, conflicts_with = "trajectory", value_parser = parse_mode)]
    pub mode: Option<ModeArg>,
    /// Peak displacement of a mode, as a fraction of the object size.
    #[arg(long, default_value_t = modes::DEFAULT_AMPLITUDE, requires = "mode")]
    pub amplitude: f64,
    /// Oscillation cycles of a mode animation (16 frames each, from rest back to rest).
    #[arg(long, default_value_t = 1, requires = "mode")]
    pub cycles: usize,
    /// Cameras from a NeRF transforms.json (camera_angle_x, frames[].transform_matrix).
    #[arg(long, conflicts_with = "orbit")]
    pub camera: Option<PathBuf>,
    /// N cameras on an orbit around the object [default: 1].
    #[arg(long)]
    pub orbit: Option<usize>,
    /// Image width and height in pixels.
    #[arg(long, num_args = 2, value_names = ["W", "H"], default_values_t = [DEFAULT_SIZE, DEFAULT_SIZE])]
    pub size: Vec<usize>,
    /// How rays are warped into rest space.
    #[arg(long, default_value = "quadratic", value_parser = parse_warp)]
    pub warp: WarpKind,
    /// Output: a directory of PNGs (frame_FFFF_view_VVV.png), or an animated .gif.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Print a JSON summary on standard output.
    #[arg(long)]
    pub json: bool,
}

fn parse_warp(s: &str) -> Result<WarpKind, String> {
    s.parse()
}

/// `--mode K` or `--mode all`.
#[derive(Clone, Copy, Debug)]
pub enum ModeArg {
    One(usize),
    All,
}

fn parse_mode(s: &str) -> Result<ModeArg, String> {
    if s == "all" {
        return Ok(ModeArg::All);
    }
    s.parse()
        .map(ModeArg::One)
        .map_err(|_| format!("{s:?} is neither a mode index nor `all`"))
}

/// Loads a scene the runtime can read without the precompute, with its density multiplier.
pub fn load_scene(path: &Path) -> Result<(Box<dyn RadianceField>, f64), Error> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("h5") => Ok((Box::new(grid_h5::read_grid(path)?), 1.0)),
        Some("ply") => {
            let splats = read_splats(path)?;
            let scale = render::gaussian_density_scale(&splats);
            let field =
                GaussianField::new(&splats).map_err(|e| Error::invalid(path, e.to_string()))?;
            Ok((Box::new(field), scale))
        }
        _ => Err(Error::invalid(
            path,
            "unsupported scene: render reads a radiance grid .h5 or a 3DGS .ply",
        )),
    }
}

pub fn cameras(
    args: &RenderArgs,
    field: &dyn RadianceField,
    w: usize,
    h: usize,
) -> Result<Vec<Camera>, Error> {
    if let Some(p) = &args.camera {
        let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
        return camera::from_transforms_json(&text, p, w, h);
    }
    let n = args.orbit.unwrap_or(1);
    if n == 0 {
        return Err(Error::Other("--orbit must be at least 1".into()));
    }
    Ok(camera::orbit(&field.bbox(), n, w, h))
}

fn states(args: &RenderArgs, model: &ReducedModel) -> Result<Vec<State>, Error> {
    if let Some(ModeArg::One(k)) = args.mode {
        return modes::oscillation(
            model,
            k,
            args.amplitude,
            modes::DEFAULT_FRAMES_PER_CYCLE,
            args.cycles,
        );
    }
    match &args.trajectory {
        Some(p) => {
            let t = trajectory::read(p)?;
            if t.is_empty() {
                return Err(Error::invalid(p, "the trajectory has no frames"));
            }
            Ok(t.states)
        }
        None => {
            let elastic = model.modes.count() - model.modes.rigid_modes;
            Ok(vec![State::at_rest(elastic, model.rigid.center_of_mass)])
        }
    }
}

pub fn check_output(path: &Path, gif: bool) -> Result<(), Error> {
    if gif {
        let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
        if let Some(p) = parent
            && !p.is_dir()
        {
            return Err(Error::invalid(p, "the output's folder does not exist"));
        }
        if path.is_dir() {
            return Err(Error::invalid(path, "the .gif output is a directory"));
        }
    } else if path.exists() && !path.is_dir() {
        return Err(Error::invalid(path, "the PNG output must be a directory"));
    }
    Ok(())
}

pub fn run(args: &RenderArgs, model: &ReducedModel) -> anyhow::Result<()> {
    let [w, h] = [args.size[0], args.size[1]];
    if !(1..=MAX_SIZE).contains(&w) || !(1..=MAX_SIZE).contains(&h) {
        return Err(Error::Other(format!("--size {w} {h}: each must be in 1..={MAX_SIZE}")).into());
    }
    if let Some(ModeArg::All) = args.mode {
        return crate::contact_sheet::run(args, model);
    }
    let gif = args.output.extension().and_then(|e| e.to_str()) == Some("gif");
    check_output(&args.output, gif)?;
    let (field, density_scale) = load_scene(&args.scene)?;
    let cams = cameras(args, field.as_ref(), w, h)?;
    let states = states(args, model)?;
    let deformer = Deformer::new(model);
    let spacing = ip_spacing(model);
    let opts = RenderOptions {
        density_scale,
        ..RenderOptions::for_bounds(&field.bbox())
    };
    if !gif {
        std::fs::create_dir_all(&args.output).map_err(|e| Error::io(&args.output, e))?;
    }
    let bar = (!args.json).then(|| {
        let b = indicatif::ProgressBar::new((states.len() * cams.len()) as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("render {bar:40} {pos}/{len} {eta}")
                .expect("valid template"),
        );
        b
    });
    let start = Instant::now();
    let mut frames: Vec<Image> = Vec::new();
    let mut samples = 0usize;
    for (f, state) in states.iter().enumerate() {
        let ips = deformer.deform(state)?;
        let warp = Warp::new(&ips, spacing, WarpOptions::with_kind(args.warp))?;
        for (v, cam) in cams.iter().enumerate() {
            let (img, stats) = render::render(field.as_ref(), &warp, cam, &opts);
            samples += stats.samples;
            if gif {
                frames.push(img);
            } else {
                let p = args.output.join(format!("frame_{f:04}_view_{v:03}.png"));
                output::write_png(&p, &img)?;
            }
            if let Some(b) = &bar {
                b.inc(1);
            }
        }
    }
    if gif {
        output::write_gif(&args.output, &frames)?;
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let seconds = start.elapsed().as_secs_f64();
    let images = states.len() * cams.len();
    if args.json {
        let v = serde_json::json!({
            "frames": states.len(),
            "views": cams.len(),
            "images": images,
            "width": w,
            "height": h,
            "warp": args.warp.name(),
            "step": opts.step,
            "samples": samples,
            "seconds": seconds,
            "seconds_per_image": seconds / images as f64,
            "output": args.output.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {} ({images} images, {:.3} s each)",
            args.output.display(),
            seconds / images as f64
        );
    }
    Ok(())
}
