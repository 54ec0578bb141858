//! Frame rate of the ray-warped radiance-grid renderer along a deforming trajectory, per stage.
//!
//! ```sh
//! PIENERF_SPOT_MODEL=/abs/spot.pien PIENERF_SPOT_GRID=/abs/spot_grid.h5 \
//! PIENERF_TRAJECTORY=/abs/traj.h5 RAYON_NUM_THREADS=2 \
//!     cargo bench -p pienerf-tests --bench studies -- grid_frame_rate
//! ```
//!
//! Without `PIENERF_TRAJECTORY` the frames are one oscillation of mode 6. Each frame is
//! deformed, warped and rendered from the first orbit camera (as `pienerf-runtime render`
//! does, without writing images), at 256² and 512², quadratic warp; the whole trajectory is
//! rendered twice and the second pass is timed.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pienerf_runtime::ReducedModel;
use pienerf_runtime::field::RadianceField;
use pienerf_runtime::io::{grid_h5, model_h5, pack, trajectory};
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::{self, OccupiedWarp, RenderOptions, camera, modes};
use pienerf_runtime::warp::deformer::{Deformer, ip_spacing};
use pienerf_runtime::warp::{Warp, WarpKind, WarpOptions};

/// Image edges timed, pixels.
const SIZES: [usize; 2] = [256, 512];

fn env_path(name: &str) -> Option<PathBuf> {
    std::env::var(name).ok().map(PathBuf::from)
}

fn read_model(path: &Path) -> ReducedModel {
    match path.extension().and_then(|e| e.to_str()) {
        Some("pien") => pack::read(path).unwrap(),
        _ => model_h5::read_model(path).unwrap(),
    }
}

fn frames(model: &ReducedModel) -> Vec<State> {
    match env_path("PIENERF_TRAJECTORY") {
        Some(p) => trajectory::read(&p).unwrap().states,
        None => modes::oscillation(
            model,
            6,
            modes::DEFAULT_AMPLITUDE,
            modes::DEFAULT_FRAMES_PER_CYCLE,
            1,
        )
        .unwrap(),
    }
}

/// Seconds per stage summed over one pass of the trajectory: wall clock, and CPU time of the
/// whole process (all threads; what the stage would cost on idle cores).
#[derive(Default)]
struct Pass {
    deform: f64,
    warp: f64,
    /// Part of `warp`.
    occupancy: f64,
    render: f64,
    cpu_deform: f64,
    cpu_warp: f64,
    cpu_render: f64,
    samples: usize,
    explained: usize,
    dense: usize,
}

/// User plus system CPU seconds of this process so far, all threads (`/proc/self/stat`,
/// clock ticks of 1/100 s).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let ticks: f64 = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse::<f64>().ok())
        .sum();
    ticks / 100.0
}

/// PSNR of renders with early termination at `1e-3` against the default threshold, for the
/// first, middle and last frame at 256².
fn termination_psnr(grid: &dyn RadianceField, model: &ReducedModel, states: &[State]) {
    let deformer = Deformer::new(model);
    let cam = camera::orbit(&grid.bbox(), 1, 256, 256)[0];
    let opts = RenderOptions::for_bounds(&grid.bbox());
    let loose = RenderOptions {
        min_transmittance: 1e-3,
        ..opts
    };
    for f in [0, states.len() / 2, states.len() - 1] {
        let ips = deformer.deform(&states[f]).unwrap();
        let warp = Warp::new(&ips, ip_spacing(model), WarpOptions::default()).unwrap();
        let (a, sa) = render::render(grid, &warp, &cam, &opts);
        let (b, sb) = render::render(grid, &warp, &cam, &loose);
        println!(
            "frame {f}: min transmittance 1e-3 vs {:e}: PSNR {:.1} dB, max |Δ| {:.2e}, \
             samples {} vs {}",
            opts.min_transmittance,
            render::psnr(a.mse(&b)),
            a.rgb
                .iter()
                .zip(&b.rgb)
                .fold(0.0f32, |m, (x, y)| m.max((x - y).abs())),
            sb.samples,
            sa.samples
        );
    }
}

pub fn grid_frame_rate() {
    let (Some(model_path), Some(grid_path)) = (
        env_path("PIENERF_SPOT_MODEL"),
        env_path("PIENERF_SPOT_GRID"),
    ) else {
        panic!("grid_frame_rate needs PIENERF_SPOT_MODEL and PIENERF_SPOT_GRID");
    };
    let model = read_model(&model_path);
    let grid = grid_h5::read_grid(&grid_path).unwrap();
    let states = frames(&model);
    let deformer = Deformer::new(&model);
    let spacing = ip_spacing(&model);
    let opts = RenderOptions::for_bounds(&grid.bbox());
    let occupancy = grid.occupancy();
    println!(
        "{} IPs, grid {:?}, {} frames, {} threads",
        model.ips.len(),
        grid.dims,
        states.len(),
        rayon::current_num_threads()
    );
    termination_psnr(&grid, &model, &states);
    for size in SIZES {
        let cam = camera::orbit(&grid.bbox(), 1, size, size)[0];
        let mut pass = Pass::default();
        for _ in 0..2 {
            pass = Pass::default();
            for state in &states {
                let (t, c) = (Instant::now(), cpu_seconds());
                let ips = deformer.deform(state).unwrap();
                pass.deform += t.elapsed().as_secs_f64();
                pass.cpu_deform += cpu_seconds() - c;
                let (t, c) = (Instant::now(), cpu_seconds());
                let warp =
                    Warp::new(&ips, spacing, WarpOptions::with_kind(WarpKind::Quadratic)).unwrap();
                pass.warp += t.elapsed().as_secs_f64();
                pass.cpu_warp += cpu_seconds() - c;
                pass.occupancy += warp.timings().occupancy;
                let (t, c) = (Instant::now(), cpu_seconds());
                let map = OccupiedWarp {
                    warp: &warp,
                    occupancy: occupancy.as_ref(),
                };
                let (img, stats) = render::render(&grid, &map, &cam, &opts);
                pass.render += t.elapsed().as_secs_f64();
                pass.cpu_render += cpu_seconds() - c;
                pass.samples += stats.samples;
                pass.explained += stats.explained;
                pass.dense += stats.dense;
                std::hint::black_box(img);
            }
        }
        let n = states.len() as f64;
        let total = pass.deform + pass.warp + pass.render;
        println!(
            "{size}x{size}: {:.2} frames/s ({:.1} ms/frame): deform {:.2} ms, warp build {:.2} ms \
             (occupancy {:.2} ms), render {:.2} ms; {:.2} M samples/frame, {:.3} M explained, \
             {:.3} M of σ > 0",
            n / total,
            1e3 * total / n,
            1e3 * pass.deform / n,
            1e3 * pass.warp / n,
            1e3 * pass.occupancy / n,
            1e3 * pass.render / n,
            pass.samples as f64 / n / 1e6,
            pass.explained as f64 / n / 1e6,
            pass.dense as f64 / n / 1e6
        );
        let cpu = pass.cpu_deform + pass.cpu_warp + pass.cpu_render;
        println!(
            "{size}x{size} CPU time: {:.1} ms/frame (deform {:.1}, warp build {:.1}, render {:.1}): \
             {:.2} frames/s on {} idle cores",
            1e3 * cpu / n,
            1e3 * pass.cpu_deform / n,
            1e3 * pass.cpu_warp / n,
            1e3 * pass.cpu_render / n,
            n * rayon::current_num_threads() as f64 / cpu,
            rayon::current_num_threads()
        );
    }
}
