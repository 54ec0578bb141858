//! `pienerf-runtime render`: frames of a model's radiance field, at rest or along a simulated
//! trajectory, by the 3DGS splat rasterizer (`render_splat`) or by ray marching through the
//! ray warp.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use pienerf_runtime::field::gaussians::{GaussianField, read_splats};
use pienerf_runtime::field::{Aabb, RadianceField};
use pienerf_runtime::io::grid_h5;
use pienerf_runtime::io::trajectory;
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::background::SceneMarch;
use pienerf_runtime::render::camera::{self, Camera};
use pienerf_runtime::render::modes;
use pienerf_runtime::render::splat::SplatCloud;
use pienerf_runtime::render::{self, Image, OccupiedWarp, RenderOptions, output};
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
    #[arg(required_unless_present = "scene_file")]
    pub model: Option<PathBuf>,
    /// The radiance field to draw: a radiance grid .h5 (from `pienerf-precompute voxelize`) or
    /// a 3D Gaussian splatting .ply (Inria layout). Meshes and point clouds need the precompute.
    #[arg(long, required_unless_present = "scene_file")]
    pub scene: Option<PathBuf>,
    /// Simulate and draw a scene file (docs/SCENES.md) from its named cameras, all objects in
    /// one image (splat renderer): one GIF per camera, `OUT_<camera>.gif` for `-o OUT.gif`
    /// or `OUT/<camera>.gif` for a folder.
    #[arg(long, conflicts_with_all = ["model", "scene", "trajectory", "mode", "camera", "orbit"])]
    pub scene_file: Option<PathBuf>,
    /// With --scene-file: draw only the camera of this name.
    #[arg(long, requires = "scene_file")]
    pub view: Option<String>,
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
    /// How rays are warped into rest space (march renderer).
    #[arg(long, default_value = "quadratic", value_parser = parse_warp)]
    pub warp: WarpKind,
    /// `splat` (3DGS scenes: deform the splats, rasterize them) or `march` (volume ray march
    /// through the ray warp) [default: splat for a .ply scene, march for a grid .h5].
    #[arg(long, value_enum)]
    pub renderer: Option<Renderer>,
    /// Output: a directory of PNGs (frame_FFFF_view_VVV.png), or an animated .gif.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Print a JSON summary on standard output.
    #[arg(long)]
    pub json: bool,
    /// Draw a captured scene's body alone, without the static background (a model with a
    /// capture record draws both by default; see docs/CAPTURES.md).
    #[arg(long)]
    pub no_background: bool,
}

impl RenderArgs {
    /// The model file (given unless `--scene-file` is).
    pub fn model_path(&self) -> &Path {
        self.model.as_deref().unwrap_or(Path::new(""))
    }

    /// The radiance field file (given unless `--scene-file` is).
    pub fn scene_path(&self) -> &Path {
        self.scene.as_deref().unwrap_or(Path::new(""))
    }
}

/// Which renderer draws the frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Renderer {
    Splat,
    March,
}

impl Renderer {
    pub fn name(self) -> &'static str {
        match self {
            Renderer::Splat => "splat",
            Renderer::March => "march",
        }
    }
}

/// The renderer asked for, or the default for the scene; `splat` needs a 3DGS .ply.
fn renderer(args: &RenderArgs) -> Result<Renderer, Error> {
    let is_ply = args.scene_path().extension().and_then(|e| e.to_str()) == Some("ply");
    match args.renderer {
        Some(Renderer::Splat) if !is_ply => Err(Error::invalid(
            args.scene_path(),
            "--renderer splat draws 3DGS scenes (.ply); use --renderer march for a grid",
        )),
        Some(r) => Ok(r),
        None if is_ply => Ok(Renderer::Splat),
        None => Ok(Renderer::March),
    }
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

/// The cameras of `--camera`, or `--orbit` cameras around `bbox` (scene units).
pub fn cameras(args: &RenderArgs, bbox: &Aabb, w: usize, h: usize) -> Result<Vec<Camera>, Error> {
    if let Some(p) = &args.camera {
        let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
        return camera::from_transforms_json(&text, p, w, h);
    }
    let n = args.orbit.unwrap_or(1);
    if n == 0 {
        return Err(Error::Other("--orbit must be at least 1".into()));
    }
    Ok(camera::orbit(bbox, n, w, h))
}

pub fn states(args: &RenderArgs, model: &ReducedModel) -> Result<Vec<State>, Error> {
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

/// Writes each image as it comes (PNG) or keeps it (GIF), with the progress bar.
pub struct Sink<'a> {
    args: &'a RenderArgs,
    gif: bool,
    frames: Vec<Image>,
    bar: Option<indicatif::ProgressBar>,
}

impl Sink<'_> {
    /// Image `v` of frame `f`.
    pub fn put(&mut self, f: usize, v: usize, img: &Image) -> Result<(), Error> {
        if self.gif {
            self.frames.push(img.clone());
        } else {
            let p = self
                .args
                .output
                .join(format!("frame_{f:04}_view_{v:03}.png"));
            output::write_png(&p, img)?;
        }
        if let Some(b) = &self.bar {
            b.inc(1);
        }
        Ok(())
    }

    fn finish(self) -> Result<(), Error> {
        if self.gif {
            output::write_gif(&self.args.output, &self.frames)?;
        }
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
        Ok(())
    }
}

/// Rendering seconds summed over all images, by stage (march: `deform` = IP deformation and
/// warp build, `shade` = the march).
#[derive(Clone, Copy, Debug, Default)]
pub struct Timing {
    pub deform: f64,
    pub project: f64,
    pub bin_sort: f64,
    pub shade: f64,
}

impl Timing {
    fn total(&self) -> f64 {
        self.deform + self.project + self.bin_sort + self.shade
    }
}

/// The march renderer's frames of `field` (density multiplier `density_scale`); returns the
/// timing and the number of ray samples.
fn march(
    args: &RenderArgs,
    model: &ReducedModel,
    (field, density_scale): (&dyn RadianceField, f64),
    states: &[State],
    cams: &[Camera],
    sink: &mut Sink,
) -> Result<(Timing, usize), Error> {
    let deformer = Deformer::new(model);
    let spacing = ip_spacing(model);
    let opts = RenderOptions {
        density_scale,
        ..RenderOptions::for_bounds(&field.bbox())
    };
    let mut timing = Timing::default();
    let scene = SceneMarch::new(model, field.bbox(), !args.no_background)?;
    let occupancy = field.occupancy();
    let mut samples = 0usize;
    for (f, state) in states.iter().enumerate() {
        let t = Instant::now();
        let ips = deformer.deform(state)?;
        let warp = Warp::new(&ips, spacing, WarpOptions::with_kind(args.warp))?;
        timing.deform += t.elapsed().as_secs_f64();
        let warp = OccupiedWarp {
            warp: &warp,
            occupancy: occupancy.as_ref(),
        };
        for (v, cam) in cams.iter().enumerate() {
            let t = Instant::now();
            let (img, stats) = match &scene {
                Some(s) => render::render(field, &s.map(&warp), cam, &opts),
                None => render::render(field, &warp, cam, &opts),
            };
            timing.shade += t.elapsed().as_secs_f64();
            samples += stats.samples;
            sink.put(f, v, &img)?;
        }
    }
    Ok((timing, samples))
}

/// A loaded scene: a field to march, or splats to rasterize.
enum Scene {
    Field(Box<dyn RadianceField>, f64),
    Splats(SplatCloud),
}

impl Scene {
    fn load(args: &RenderArgs, renderer: Renderer) -> Result<Self, Error> {
        Ok(match renderer {
            Renderer::March => {
                let (f, s) = load_scene(args.scene_path())?;
                Scene::Field(f, s)
            }
            Renderer::Splat => Scene::Splats(crate::render_splat::load(args.scene_path())?),
        })
    }

    /// The box orbit cameras frame: the field's, or the splat centres'.
    fn bbox(&self) -> Aabb {
        match self {
            Scene::Field(f, _) => f.bbox(),
            Scene::Splats(c) => c.bounds(),
        }
    }
}

/// What `--json` says of the static background: `none` (no capture record), `drawn`, or
/// `hidden` (`--no-background`).
fn background_json(model: &ReducedModel, hidden: bool) -> &'static str {
    match (&model.capture, hidden) {
        (None, _) => "none",
        (Some(_), false) => "drawn",
        (Some(_), true) => "hidden",
    }
}

pub fn run(args: &RenderArgs, model: &ReducedModel) -> anyhow::Result<()> {
    let [w, h] = [args.size[0], args.size[1]];
    if !(1..=MAX_SIZE).contains(&w) || !(1..=MAX_SIZE).contains(&h) {
        return Err(Error::Other(format!("--size {w} {h}: each must be in 1..={MAX_SIZE}")).into());
    }
    let renderer = renderer(args)?;
    if let Some(ModeArg::All) = args.mode {
        if args.renderer == Some(Renderer::Splat) {
            return Err(Error::Other("--mode all draws with --renderer march".into()).into());
        }
        return crate::contact_sheet::run(args, model);
    }
    let gif = args.output.extension().and_then(|e| e.to_str()) == Some("gif");
    check_output(&args.output, gif)?;
    let scene = Scene::load(args, renderer)?;
    let cams = cameras(args, &camera::framing(model, scene.bbox()), w, h)?;
    let states = states(args, model)?;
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
    let mut sink = Sink {
        args,
        gif,
        frames: Vec::new(),
        bar,
    };
    let (timing, samples) = match &scene {
        Scene::Field(f, s) => march(args, model, (f.as_ref(), *s), &states, &cams, &mut sink)?,
        Scene::Splats(cloud) => {
            let opts = crate::render_splat::Options {
                background: !args.no_background,
            };
            crate::render_splat::frames(model, cloud, opts, &states, &cams, &mut sink)?
        }
    };
    sink.finish()?;
    let images = states.len() * cams.len();
    let per = |s: f64| s / images as f64;
    if args.json {
        let v = serde_json::json!({
            "renderer": renderer.name(),
            "frames": states.len(),
            "views": cams.len(),
            "images": images,
            "width": w,
            "height": h,
            "warp": args.warp.name(),
            "samples": samples,
            "seconds": timing.total(),
            "seconds_per_image": per(timing.total()),
            "frames_per_second": images as f64 / timing.total().max(f64::MIN_POSITIVE),
            "seconds_per_frame": {
                "deform": per(timing.deform),
                "project": per(timing.project),
                "bin_sort": per(timing.bin_sort),
                "shade": per(timing.shade),
                "total": per(timing.total()),
            },
            "background": background_json(model, args.no_background),
            "threads": rayon::current_num_threads(),
            "output": args.output.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {} ({images} images, {:.1} frames/s)",
            args.output.display(),
            images as f64 / timing.total().max(f64::MIN_POSITIVE)
        );
    }
    Ok(())
}
