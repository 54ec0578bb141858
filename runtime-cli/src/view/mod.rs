//! `pienerf-runtime view`: the interactive viewer, and its headless replay (`--replay`), which
//! shares everything but the window.
//!
//! # Threads
//! - The simulation thread ([`sim_thread`]) owns the `Simulator` and steps it at a fixed dt
//!   (in real time for the window, in lockstep with the frames for the replay) on its own pool
//!   of `--sim-threads` workers; it publishes a snapshot (state, IP positions, grab, rates).
//! - The main thread ([`viewer`]) turns input into commands for the simulation thread (grab,
//!   move, release, pause, gravity, reset), renders the latest snapshot through a
//!   [`frame::FrameRenderer`] (parallel over rayon's global pool), and draws the spring and
//!   the overlay ([`draw`]); [`window`] presents it, [`replay`] keeps it.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use clap::Args;
use pienerf_runtime::render::camera::{self, Camera};
use pienerf_runtime::render::output;
use pienerf_runtime::sim::collider::Collider;
use pienerf_runtime::sim::dynamics::{SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::Quadrature;
use pienerf_runtime::warp::WarpKind;
use pienerf_runtime::{Error, ReducedModel};

pub mod draw;
pub mod frame;
pub mod orbit;
pub mod pick;
pub mod replay;
pub mod sim_thread;
pub mod viewer;
pub mod window;

use orbit::Orbit;
use sim_thread::{Clock, SimThread};
use viewer::Viewer;

/// Default window and replay size, pixels.
pub const DEFAULT_SIZE: usize = 512;
/// Largest accepted image edge, pixels.
pub const MAX_SIZE: usize = 4096;

#[derive(Args)]
pub struct ViewArgs {
    /// The model (.h5 or .pien).
    #[arg(required_unless_present = "scene_file")]
    pub model: Option<PathBuf>,
    /// The radiance field: a radiance grid .h5 or a 3DGS .ply.
    #[arg(long, required_unless_present = "scene_file")]
    pub scene: Option<PathBuf>,
    /// Run a scene file (docs/SCENES.md) live instead: all its objects drawn from its first
    /// camera, the mouse grabs the nearest object's IP (no replay; the window's size is the
    /// scene's).
    #[arg(long, conflicts_with_all = ["model", "scene", "replay", "camera"])]
    pub scene_file: Option<PathBuf>,
    /// Start from the first camera of a NeRF transforms.json (default: the orbit camera of
    /// `render`, view 0).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Play an events file headless instead of opening a window (see docs/VIEWER.md).
    #[arg(long, requires = "output")]
    pub replay: Option<PathBuf>,
    /// The replay's frames: an animated .gif, or a directory of PNGs (frame_FFFF.png).
    #[arg(short, long, requires = "replay")]
    pub output: Option<PathBuf>,
    /// Replay frames per second (the GIF plays at 25).
    #[arg(long, default_value_t = 25.0, requires = "replay")]
    pub fps: f64,
    /// Window or replay size in pixels.
    #[arg(long, num_args = 2, value_names = ["W", "H"], default_values_t = [DEFAULT_SIZE, DEFAULT_SIZE])]
    pub size: Vec<usize>,
    /// Print the replay's JSON summary on standard output.
    #[arg(long, requires = "replay")]
    pub json: bool,
    /// Simulation time step, s.
    #[arg(long, default_value_t = 1.0 / 240.0)]
    pub dt: f64,
    /// Use only the first R elastic modes.
    #[arg(long)]
    pub modes: Option<usize>,
    /// Rayleigh damping C = α M + β K: α (1/s) and β (s).
    #[arg(long, num_args = 2, value_names = ["ALPHA", "BETA"], default_values_t = [0.0, 0.002])]
    pub damping: Vec<f64>,
    /// Worker threads of the simulation (rendering uses all cores).
    #[arg(long, default_value_t = 1)]
    pub sim_threads: usize,
    /// Initial warp order of the ray march (the `w` key cycles).
    #[arg(long, default_value = "quadratic", value_parser = parse_warp)]
    pub warp: WarpKind,
    /// Coarsest internal resolution while frames are slow: 1/N of the window's in each
    /// direction (1: always full resolution; the replay always renders at full resolution).
    #[arg(long, default_value_t = 16)]
    pub max_downscale: usize,
    /// Write the picture (without the text overlay) to DIR/shot_NNN.png on the `p` key (for
    /// scripted tests).
    #[arg(long, hide = true)]
    pub screenshots: Option<PathBuf>,
    /// The floor y = Y (scene units), or `none` [default: the model's capture ground; else, for
    /// a free body, the lowest rest IP].
    #[arg(long, allow_negative_numbers = true, value_parser = crate::ground::parse)]
    pub ground: Option<crate::ground::GroundArg>,
    /// Draw a captured scene's body alone, without the static background.
    #[arg(long)]
    pub no_background: bool,
}

fn parse_warp(s: &str) -> Result<WarpKind, String> {
    s.parse()
}

/// The simulation options of the viewer: cubature forces when the model has them, the floor
/// of `--ground`, else the capture record's ground, else one at the lowest rest IP of a free
/// body (so gravity drops it onto the floor it stands on). Warns on standard error when the
/// capture's ground cannot be used.
/// The simulation options and the static colliders (a tilted capture ground) of the viewer.
fn options(args: &ViewArgs, model: &ReducedModel) -> (SimulationOptions, Vec<Collider>) {
    let quadrature = if model.cubature.ip_index.is_empty() {
        Quadrature::AllIps
    } else {
        Quadrature::Weighted {
            ips: model.cubature.ip_index.clone(),
            weights: model.cubature.weight.clone(),
        }
    };
    let free = model.modes.rigid_modes == 6;
    let ground = free
        .then(|| {
            model
                .ips
                .position
                .iter()
                .map(|p| p[1])
                .fold(f64::INFINITY, f64::min)
        })
        .filter(|y| y.is_finite());
    let floor = crate::ground::floor(args.ground, model, ground);
    let options = SimulationOptions {
        dt: args.dt,
        rayleigh: (args.damping[0], args.damping[1]),
        modes: args.modes,
        quadrature,
        ground: floor.height,
        threads: Some(args.sim_threads),
        ..SimulationOptions::default()
    };
    (options, floor.colliders(model.scale))
}

fn start_camera(args: &ViewArgs, bounds: &pienerf_runtime::field::Aabb) -> Result<Camera, Error> {
    let [w, h] = [args.size[0], args.size[1]];
    match &args.camera {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
            Ok(camera::from_transforms_json(&text, p, w, h)?[0])
        }
        None => Ok(camera::orbit(bounds, 1, w, h)[0]),
    }
}

/// Runs the command: the window, or the replay when `--replay` is given.
pub fn run(args: &ViewArgs) -> anyhow::Result<()> {
    let [w, h] = [args.size[0], args.size[1]];
    if !(1..=MAX_SIZE).contains(&w) || !(1..=MAX_SIZE).contains(&h) {
        return Err(Error::Other(format!("--size {w} {h}: each must be in 1..={MAX_SIZE}")).into());
    }
    if args.max_downscale == 0 {
        return Err(Error::Other("--max-downscale must be at least 1".into()).into());
    }
    if !(args.fps.is_finite() && args.fps > 0.0 && args.fps <= 1000.0) {
        return Err(Error::Other(format!("--fps {} must be in (0, 1000]", args.fps)).into());
    }
    let script = match (&args.replay, &args.output) {
        (Some(r), Some(o)) => {
            crate::render::check_output(o, is_gif(o))?;
            Some(replay::read(r)?)
        }
        _ => None,
    };
    if let Some(s) = &args.scene_file {
        return crate::scene::live::view(s);
    }
    let model_path = args.model.as_deref().unwrap_or(Path::new(""));
    let model = Arc::new(ReducedModel::load(model_path)?);
    let bad = |e: Error| Error::invalid(model_path, e.to_string());
    let (opts, colliders) = options(args, &model);
    let mut sim = Simulator::new(Arc::clone(&model), opts).map_err(bad)?;
    sim.set_colliders(&colliders).map_err(bad)?;
    let renderer = frame::for_scene(
        Arc::clone(&model),
        args.scene.as_deref().unwrap_or(Path::new("")),
        args.warp,
        !args.no_background,
    )?;
    let bounds = renderer.bounds();
    let orbit = Orbit::new(start_camera(args, &bounds)?, bounds.center());
    let clock = if script.is_some() {
        Clock::Lockstep
    } else {
        Clock::RealTime
    };
    let interactive = script.is_none();
    let max_divisor = if interactive { args.max_downscale } else { 1 };
    let viewer = Viewer::new(
        model,
        SimThread::spawn(sim, clock),
        renderer,
        orbit,
        (w, h),
        max_divisor,
        interactive,
    );
    match (script, &args.output) {
        (Some(s), Some(out)) => run_replay(args, viewer, &s, out),
        _ => {
            if let Some(d) = &args.screenshots {
                std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
            }
            window::run(viewer, args.screenshots.as_deref())
        }
    }
}

fn is_gif(p: &Path) -> bool {
    p.extension().and_then(|e| e.to_str()) == Some("gif")
}

fn run_replay(
    args: &ViewArgs,
    mut viewer: Viewer,
    script: &replay::Script,
    out: &Path,
) -> anyhow::Result<()> {
    let start = Instant::now();
    let frames = replay::play(&mut viewer, script, args.fps)?;
    let seconds = start.elapsed().as_secs_f64();
    let images: Vec<_> = frames.iter().map(|f| f.image.clone()).collect();
    if is_gif(out) {
        output::write_gif(out, &images)?;
    } else {
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        for (k, im) in images.iter().enumerate() {
            output::write_png(&out.join(format!("frame_{k:04}.png")), im)?;
        }
    }
    let (steps, stepping) = {
        let s = viewer.sim().snapshot();
        (s.total_steps, s.total_stepping)
    };
    let rest = frames.iter().find_map(|f| f.info.tracked.map(|t| t.0));
    let displacement: Vec<Option<[f64; 3]>> = frames
        .iter()
        .map(|f| {
            f.info
                .tracked
                .map(|(r, now)| std::array::from_fn(|a| now[a] - r[a]))
        })
        .collect();
    let targets: Vec<Option<[f64; 3]>> = frames
        .iter()
        .map(|f| f.info.grab.map(|g| g.target))
        .collect();
    let mut stage_ms = serde_json::Map::new();
    for f in &frames {
        for s in &f.info.stages.0 {
            let e = stage_ms.entry(s.name.to_string()).or_insert(0.0.into());
            *e = (e.as_f64().unwrap_or(0.0) + 1e3 * s.seconds / frames.len() as f64).into();
        }
    }
    if args.json {
        let v = serde_json::json!({
            "frames": frames.len(),
            "width": args.size[0],
            "height": args.size[1],
            "fps": args.fps,
            "dt": args.dt,
            "seconds": seconds,
            "frames_per_second": frames.len() as f64 / seconds.max(1e-12),
            "sim_steps": steps,
            "sim_steps_per_second": steps as f64 / stepping.max(1e-12),
            "stage_ms_mean": stage_ms,
            "grabbed": rest.is_some(),
            "grab_rest_point": rest,
            "grab_displacement": displacement,
            "grab_target": targets,
            "sim_time": frames.iter().map(|f| f.info.time).collect::<Vec<_>>(),
            "output": out.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {} ({} frames, {:.1} frames/s, {:.0} simulation steps/s)",
            out.display(),
            frames.len(),
            frames.len() as f64 / seconds.max(1e-12),
            steps as f64 / stepping.max(1e-12)
        );
    }
    Ok(())
}
