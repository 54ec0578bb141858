//! Captured scenes (issue 16, the runtime side): a Spot model whose capture record selects
//! Spot's splats out of a scene with a ground square, a back wall and floaters (3DGS), and
//! Spot voxelized on a floor slab (grid). At rest the split scene renders as the unsplit one;
//! a poke on the head moves Spot's pixels and leaves every ground and background pixel alone.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use pienerf_precompute::import::mesh::obj::read_obj;
use pienerf_precompute::import::voxelize::voxelize;
use pienerf_precompute::sampling::PinBox;
use pienerf_runtime::ReducedModel;
use pienerf_runtime::field::RadianceGrid;
use pienerf_runtime::field::gaussians::{Splat, read_splats};
use pienerf_runtime::io::model_h5;
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::background::SceneMarch;
use pienerf_runtime::render::camera::{self, Camera};
use pienerf_runtime::render::splat::scene::SceneBinding;
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud, SplatOptions, render_image};
use pienerf_runtime::render::{self, Identity, Image, RenderOptions, psnr};
use pienerf_runtime::sim::dynamics::{Poke, SimulationOptions, Simulator};
use pienerf_runtime::warp::deformer::{Deformer, ip_spacing};
use pienerf_runtime::warp::{Warp, WarpOptions};
use pienerf_tests::capture_scene::{capture, grid_scene, splat_region, splat_scene, write_splats};
use pienerf_tests::spot_splats::write_spot_splats;

/// Spot's body behind the neck (z below this, scene units; Spot faces +z) is pinned.
const PIN_BELOW_Z: f64 = 0.45;
/// Image edge, pixels.
const SIZE: usize = 128;
/// A pixel changed when a channel moved by more than this.
const CHANGED: f32 = 1.0 / 255.0;

struct Fixture {
    _dir: tempfile::TempDir,
    /// The model without a capture record.
    model: ReducedModel,
    object: Vec<Splat>,
    /// The scene .ply (object first) and the model with its capture record.
    scene_ply: PathBuf,
    capture_model: PathBuf,
    selected: Vec<bool>,
    /// Spot voxelized (40 cells) on a floor slab, with its region.
    grid: RadianceGrid,
    grid_model: ReducedModel,
}

/// A small pinned Spot model, 15k Spot splats in a scene, the scene grid; built once.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let path = pienerf_tests::build_spot_model_with_pins(
            dir.path(),
            12,
            Some(120),
            Some(0.07),
            vec![PinBox {
                min: [-2.0; 3],
                max: [2.0, 2.0, PIN_BELOW_Z],
            }],
        );
        let model = model_h5::read_model(&path).unwrap();
        let spot_ply = dir.path().join("spot.ply");
        write_spot_splats(&spot_ply, 15_000, 11);
        let object = read_splats(&spot_ply).unwrap();
        let scene = splat_scene(&object, 5);
        let scene_ply = dir.path().join("scene.ply");
        write_splats(&scene_ply, &scene.splats);
        let mut with = model.clone();
        with.capture = Some(capture(
            splat_region(&object, 0.03),
            Some(scene.selected.clone()),
            scene.ground,
        ));
        let capture_model = dir.path().join("capture.h5");
        model_h5::write_model(&capture_model, &with, None).unwrap();
        let spot = voxelize(&read_obj(&pienerf_tests::spot_obj()).unwrap(), 40).unwrap();
        let (grid, region, floor) = grid_scene(&spot);
        let mut grid_model = model.clone();
        grid_model.capture = Some(capture(region, None, floor));
        Fixture {
            _dir: dir,
            model,
            object,
            scene_ply,
            capture_model,
            selected: scene.selected,
            grid,
            grid_model,
        }
    })
}

/// The state after a sideways poke on Spot's head (the rest IP farthest along +z), 12 steps.
fn poked(model: &ReducedModel) -> State {
    let head = *model
        .ips
        .position
        .iter()
        .max_by(|a, b| a[2].total_cmp(&b[2]))
        .unwrap();
    let mass: f64 = (0..model.ips.len())
        .map(|k| model.ips.density[k] * model.ips.volume[k])
        .sum();
    let opts = SimulationOptions {
        pokes: vec![Poke {
            point: head,
            force: [40.0 * mass, 0.0, 0.0],
            t0: 0.0,
            t1: 0.05,
        }],
        ..Default::default()
    };
    let mut sim = Simulator::new(Arc::new(model.clone()), opts).unwrap();
    for _ in 0..12 {
        sim.step();
    }
    sim.state()
}

fn rest_state(model: &ReducedModel) -> State {
    State::at_rest(
        model.modes.count() - model.modes.rigid_modes,
        model.rigid.center_of_mass,
    )
}

/// Marks the pixels a splat at centre p with largest standard deviation s can touch (3σ and
/// the 0.3 px² dilation, + 1 px).
fn footprint(cam: &Camera, p: [f32; 3], s: f64, mask: &mut [bool]) {
    let v = cam.rotation.transpose()
        * (nalgebra::Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - cam.position.coords);
    let t = -v.z;
    let f = cam.focal();
    let (u, w) = (
        0.5 * cam.width as f64 + f * v.x / t,
        0.5 * cam.height as f64 - f * v.y / t,
    );
    let r = 3.0 * (f * s / t).hypot(0.55) + 1.0;
    let (w_px, h_px) = (cam.width as i64, cam.height as i64);
    for j in ((w - r).floor() as i64).max(0)..=((w + r).ceil() as i64).min(h_px - 1) {
        for i in ((u - r).floor() as i64).max(0)..=((u + r).ceil() as i64).min(w_px - 1) {
            mask[(j * w_px + i) as usize] = true;
        }
    }
}

/// Pixels where any channel differs by more than [`CHANGED`].
fn changed(a: &Image, b: &Image) -> Vec<bool> {
    a.rgb
        .chunks(3)
        .zip(b.rgb.chunks(3))
        .map(|(p, q)| p.iter().zip(q).any(|(x, y)| (x - y).abs() > CHANGED))
        .collect()
}

#[test]
fn splat_scene_at_rest_renders_as_the_unsplit_scene_and_a_poke_moves_only_the_body() {
    let f = fixture();
    let model = model_h5::read_model(&f.capture_model).unwrap();
    let splats = read_splats(&f.scene_ply).unwrap();
    let cloud = SplatCloud::new(&splats).unwrap();
    let mut binding = SceneBinding::from_model(&model, &cloud).unwrap();
    assert_eq!(binding.background_len(), splats.len() - f.object.len());
    let deformer = Deformer::new(&model);
    // Framing Spot: the ground and the wall fill the rest of the picture.
    let body_box = cloud.subset(&f.selected).bounds();
    let cam = camera::orbit(&body_box, 1, SIZE, SIZE).remove(0);
    let opts = SplatOptions::default();
    let whole = render_image(&cloud, &cloud.at_rest(), &cam, &opts);
    let mut d = DeformedSplats::default();
    binding
        .deform(&deformer, &rest_state(&model), &mut d)
        .unwrap();
    let at_rest = render_image(&cloud, &d, &cam, &opts);
    let rest_db = psnr(whole.mse(&at_rest));
    binding.deform(&deformer, &poked(&model), &mut d).unwrap();
    let moved = render_image(&cloud, &d, &cam, &opts);
    // The body's footprints, at rest and moved, and the others' (ground, wall, floaters).
    let (mut body, mut others) = (vec![false; SIZE * SIZE], vec![false; SIZE * SIZE]);
    for (i, s) in splats.iter().enumerate() {
        let sigma = s.log_scale.iter().copied().fold(f64::MIN, f64::max).exp();
        if f.selected[i] {
            let stretch = d.f[i]
                .iter()
                .map(|v| (*v as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            footprint(&cam, cloud.position[i], sigma, &mut body);
            footprint(&cam, d.position[i], sigma * stretch.max(1.0), &mut body);
        } else {
            footprint(&cam, cloud.position[i], sigma, &mut others);
        }
    }
    let diff = changed(&whole, &moved);
    let count = |m: &dyn Fn(usize) -> bool| (0..SIZE * SIZE).filter(|&k| m(k)).count();
    let changed_all = count(&|k| diff[k]);
    let background_only = count(&|k| others[k] && !body[k]);
    let background_changed = count(&|k| diff[k] && !body[k]);
    let overlap_changed = count(&|k| diff[k] && body[k] && others[k]);
    println!(
        "splat scene: rest {rest_db:.1} dB; poke changed {changed_all} px, {overlap_changed} \
         where body and background footprints overlap, {background_changed} of \
         {background_only} background-only px"
    );
    assert!(rest_db >= 60.0, "at rest {rest_db:.1} dB");
    assert!(changed_all > 100, "the poke changed only {changed_all} px");
    assert!(
        background_only > SIZE * SIZE / 4,
        "the background is in view"
    );
    assert_eq!(background_changed, 0, "background pixels changed");
}

#[test]
fn render_draws_the_background_unless_told_not_to() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let bin = crate::corpus::binary("pienerf-runtime");
    let run = |extra: &[&str], out: &str| {
        let out = dir.path().join(out);
        let st = std::process::Command::new(&bin)
            .arg("render")
            .arg(&f.capture_model)
            .arg("--scene")
            .arg(&f.scene_ply)
            .args(["--size", "64", "64", "--json", "-o"])
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
        let png = std::fs::read(out.join("frame_0000_view_000.png")).unwrap();
        (v["background"].as_str().unwrap().to_string(), png)
    };
    let (drawn, with) = run(&[], "with");
    let (hidden, without) = run(&["--no-background"], "without");
    assert_eq!((drawn.as_str(), hidden.as_str()), ("drawn", "hidden"));
    assert_ne!(with, without, "the background shows");
    // The scene at rest through the model is the scene as captured.
    let cloud = SplatCloud::new(&read_splats(&f.scene_ply).unwrap()).unwrap();
    // The default camera frames the captured body (and the ground around it).
    let model = pienerf_runtime::ReducedModel::load(&f.capture_model).unwrap();
    let cam = camera::orbit(&camera::framing(&model, cloud.bounds()), 1, 64, 64).remove(0);
    let whole = render_image(&cloud, &cloud.at_rest(), &cam, &SplatOptions::default());
    let expected = pienerf_runtime::render::output::encode_png(&whole).unwrap();
    assert_eq!(with, expected);
}

/// Spot's mesh box.
fn spot_box() -> pienerf_runtime::field::Aabb {
    let mesh = read_obj(&pienerf_tests::spot_obj()).unwrap();
    let (lo, hi) = mesh.vertices.iter().fold(
        ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
        |(lo, hi), p| {
            (
                std::array::from_fn(|a| lo[a].min(p[a])),
                std::array::from_fn(|a| hi[a].max(p[a])),
            )
        },
    );
    pienerf_runtime::field::Aabb::new(lo.into(), hi.into())
}

#[test]
fn grid_scene_at_rest_renders_as_the_unsplit_grid_and_a_poke_moves_only_the_body() {
    let f = fixture();
    let model = &f.grid_model;
    let scene = SceneMarch::new(model, f.grid.bbox, true).unwrap().unwrap();
    let body_only = SceneMarch::new(model, f.grid.bbox, false).unwrap().unwrap();
    let opts = RenderOptions::for_bounds(&f.grid.bbox);
    let cam = camera::orbit(&spot_box(), 1, SIZE, SIZE).remove(0);
    let spacing = ip_spacing(model);
    let warp_of = |s: &State| {
        let ips = Deformer::new(model).deform(s).unwrap();
        Warp::new(&ips, spacing, WarpOptions::default()).unwrap()
    };
    let rest = warp_of(&rest_state(model));
    let moved = warp_of(&poked(model));
    let draw = |m: &dyn render::RestMap| render::render(&f.grid, m, &cam, &opts).0;
    let whole = draw(&Identity(f.grid.bbox));
    let at_rest = draw(&scene.map(&rest));
    let poked_img = draw(&scene.map(&moved));
    let rest_db = psnr(whole.mse(&at_rest));
    // Where the body alone draws anything at all, at rest or poked: a pixel that differs from
    // the background colour, against white or against black.
    let black = RenderOptions {
        background: [0.0; 3],
        ..opts
    };
    let drawn = |w: &State| -> Vec<bool> {
        let warp = warp_of(w);
        let map = body_only.map(&warp);
        let on_white = render::render(&f.grid, &map, &cam, &opts).0;
        let on_black = render::render(&f.grid, &map, &cam, &black).0;
        on_white
            .rgb
            .chunks(3)
            .zip(on_black.rgb.chunks(3))
            .map(|(p, q)| p.iter().zip(q).any(|(&a, &b)| a < 1.0 - 1e-5 || b > 1e-5))
            .collect()
    };
    let (b0, b1) = (drawn(&rest_state(model)), drawn(&poked(model)));
    let white = |im: &Image| -> Vec<bool> {
        im.rgb
            .chunks(3)
            .map(|p| p.iter().any(|&c| c < 1.0 - 1e-5))
            .collect()
    };
    let diff = changed(&whole, &poked_img);
    let n = cam.width * cam.height;
    let changed_all = (0..n).filter(|&k| diff[k]).count();
    let outside = (0..n).filter(|&k| diff[k] && !b0[k] && !b1[k]).count();
    let background = (0..n).filter(|&k| !b0[k] && !b1[k]).count();
    let floor_seen = white(&whole)
        .iter()
        .zip(b0.iter().zip(&b1))
        .filter(|(w, (a, b))| **w && !**a && !**b)
        .count();
    println!(
        "grid scene: rest {rest_db:.1} dB; poke changed {changed_all} px, {outside} of \
         {background} px outside the body ({floor_seen} of them show the floor)"
    );
    assert!(rest_db >= 60.0, "at rest {rest_db:.1} dB");
    assert!(changed_all > 20, "the poke changed only {changed_all} px");
    assert!(floor_seen > n / 10, "the floor is in view");
    assert_eq!(outside, 0, "background pixels changed");
    // Without a capture record the model draws as before: the warp alone.
    assert!(
        SceneMarch::new(&f.model, f.grid.bbox, true)
            .unwrap()
            .is_none()
    );
}
