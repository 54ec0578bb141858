//! Captured scenes: a generator of a demo capture (`capture_scene`: Spot's splats on a ground
//! square before a wall, with floaters, the grid scene, and a pinned Spot model with their
//! capture records, in `$CAPTURE_OUT`, default `target/capture_scene`), and the cost of the
//! static background (`capture_render`: 100k body splats + background at 512², the grid scene
//! at 256², with the background and body alone, ms per frame). Run with `RAYON_NUM_THREADS=2`.

use std::path::PathBuf;
use std::time::Instant;

use pienerf_precompute::import::mesh::obj::read_obj;
use pienerf_precompute::import::voxelize::voxelize;
use pienerf_precompute::sampling::PinBox;
use pienerf_runtime::field::gaussians::read_splats;
use pienerf_runtime::io::{grid_h5, model_h5};
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::background::SceneMarch;
use pienerf_runtime::render::modes::{DEFAULT_AMPLITUDE, DEFAULT_FRAMES_PER_CYCLE, oscillation};
use pienerf_runtime::render::splat::scene::SceneBinding;
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud, SplatOptions, SplatRenderer};
use pienerf_runtime::render::{self, Image, RenderOptions, camera};
use pienerf_runtime::warp::deformer::{Deformer, ip_spacing};
use pienerf_runtime::warp::{Warp, WarpOptions};
use pienerf_tests::capture_scene::{capture, grid_scene, splat_region, splat_scene, write_splats};
use pienerf_tests::spot_splats::write_spot_splats;

/// Spot's body behind the neck (z below this) is pinned in the demo model.
const PIN_BELOW_Z: f64 = 0.45;

fn out_dir() -> PathBuf {
    let d = std::env::var("CAPTURE_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/capture_scene")
        });
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes `spot.h5` (no capture), `scene.ply` + `capture.h5` (3DGS, `$SPLAT_COUNT` Spot splats,
/// default 40k), `scene_grid.h5` + `capture_grid.h5` into the output folder.
pub fn capture_scene() {
    let dir = out_dir();
    let count = std::env::var("SPLAT_COUNT")
        .ok()
        .map(|s| s.parse().expect("SPLAT_COUNT must be a count"))
        .unwrap_or(40_000);
    let model_path = pienerf_tests::build_spot_model_with_pins(
        &dir,
        12,
        Some(120),
        Some(0.07),
        vec![PinBox {
            min: [-2.0; 3],
            max: [2.0, 2.0, PIN_BELOW_Z],
        }],
    );
    let model = model_h5::read_model(&model_path).unwrap();
    let spot_ply = dir.join("spot_3dgs.ply");
    write_spot_splats(&spot_ply, count, 11);
    let object = read_splats(&spot_ply).unwrap();
    let scene = splat_scene(&object, 5);
    write_splats(&dir.join("scene.ply"), &scene.splats);
    let mut m = model.clone();
    m.capture = Some(capture(
        splat_region(&object, 0.03),
        Some(scene.selected.clone()),
        scene.ground,
    ));
    model_h5::write_model(&dir.join("capture.h5"), &m, None).unwrap();
    let spot = voxelize(&read_obj(&pienerf_tests::spot_obj()).unwrap(), 64).unwrap();
    let (grid, region, floor) = grid_scene(&spot);
    grid_h5::write_grid(&dir.join("scene_grid.h5"), &grid).unwrap();
    let mut m = model;
    m.capture = Some(capture(region, None, floor));
    model_h5::write_model(&dir.join("capture_grid.h5"), &m, None).unwrap();
    println!(
        "wrote {}: scene.ply ({} splats, {} of them Spot's), capture.h5, scene_grid.h5 ({:?} \
         cells), capture_grid.h5; ground y = {:.4}",
        dir.display(),
        scene.splats.len(),
        object.len(),
        grid.dims,
        scene.ground
    );
}

/// ms per frame of the splat scene (100k body splats) and the grid scene, with and without
/// the background, mode 6 oscillating.
pub fn capture_render() {
    let dir = tempfile::tempdir().unwrap();
    let model_path = pienerf_tests::build_spot_model(dir.path(), 12, Some(120), Some(0.07));
    let model = model_h5::read_model(&model_path).unwrap();
    let spot_ply = dir.path().join("spot.ply");
    write_spot_splats(&spot_ply, 100_000, 7);
    let object = read_splats(&spot_ply).unwrap();
    let scene = splat_scene(&object, 5);
    let mut m = model.clone();
    m.capture = Some(capture(
        splat_region(&object, 0.03),
        Some(scene.selected.clone()),
        scene.ground,
    ));
    let states = oscillation(&m, 6, DEFAULT_AMPLITUDE, DEFAULT_FRAMES_PER_CYCLE, 1).unwrap();
    let whole = SplatCloud::new(&scene.splats).unwrap();
    let body = whole.subset(&scene.selected);
    let cam = camera::orbit(&whole.bounds(), 1, 512, 512).remove(0);
    for (name, cloud, sel) in [
        ("body + background", &whole, Some(scene.selected.as_slice())),
        ("body alone", &body, None),
    ] {
        let mut b = SceneBinding::new(&m, cloud, sel).unwrap();
        let ms = time_splats(&m, cloud, &mut b, &cam, &states);
        println!(
            "splats, {name}: {} splats, 512², {ms:.1} ms/frame ({:.1} frames/s)",
            cloud.len(),
            1e3 / ms
        );
    }
    let spot = voxelize(&read_obj(&pienerf_tests::spot_obj()).unwrap(), 64).unwrap();
    let (grid, region, floor) = grid_scene(&spot);
    m.capture = Some(capture(region, None, floor));
    let cam = camera::orbit(&grid.bbox, 1, 256, 256).remove(0);
    let opts = RenderOptions::for_bounds(&grid.bbox);
    for (name, background) in [("body + background", true), ("body alone", false)] {
        let scene = SceneMarch::new(&m, grid.bbox, background).unwrap().unwrap();
        let (ms, samples) = time_march(&m, &grid, &scene, &cam, &opts, &states);
        println!(
            "grid {:?}, {name}: 256², {ms:.1} ms/frame ({:.2} frames/s), {samples:.0} samples/frame",
            grid.dims,
            1e3 / ms
        );
    }
    println!(
        "RAYON_NUM_THREADS={:?}",
        std::env::var("RAYON_NUM_THREADS").ok()
    );
}

/// Mean ms per frame (deform + rasterize) over `states`, after one warm-up pass.
fn time_splats(
    m: &pienerf_runtime::ReducedModel,
    cloud: &SplatCloud,
    b: &mut SceneBinding,
    cam: &camera::Camera,
    states: &[State],
) -> f64 {
    let deformer = Deformer::new(m);
    let mut r = SplatRenderer::new();
    let mut d = DeformedSplats::default();
    let mut img = Image {
        width: 0,
        height: 0,
        rgb: Vec::new(),
    };
    let opts = SplatOptions::default();
    let mut total = 0.0;
    for pass in 0..3 {
        for s in states {
            let t = Instant::now();
            b.deform(&deformer, s, &mut d).unwrap();
            r.render(cloud, &d, cam, &opts, &mut img);
            if pass > 0 {
                total += t.elapsed().as_secs_f64();
            }
        }
    }
    1e3 * total / (2 * states.len()) as f64
}

/// Mean ms per frame (deform, warp, march) and samples per frame over every 4th state.
fn time_march(
    m: &pienerf_runtime::ReducedModel,
    grid: &pienerf_runtime::field::RadianceGrid,
    scene: &SceneMarch,
    cam: &camera::Camera,
    opts: &RenderOptions,
    states: &[State],
) -> (f64, f64) {
    let deformer = Deformer::new(m);
    let (mut total, mut samples, mut n) = (0.0, 0usize, 0usize);
    for s in states.iter().step_by(4) {
        let t = Instant::now();
        let ips = deformer.deform(s).unwrap();
        let warp = Warp::new(&ips, ip_spacing(m), WarpOptions::default()).unwrap();
        let (_, st) = render::render(grid, &scene.map(&warp), cam, opts);
        total += t.elapsed().as_secs_f64();
        samples += st.samples;
        n += 1;
    }
    (1e3 * total / n as f64, samples as f64 / n as f64)
}
