//! The splat path on a Spot model and its 3DGS capture (the generator, SH degree 3): against
//! the analytic deformation of the same splats (`deform-bench --renderer splat`, twist 60° and
//! bend 60°), and a poke on the head of a Spot pinned behind the neck, seen by a static camera (the image changes where the
//! object moved, and nowhere else).

use std::path::PathBuf;
use std::sync::OnceLock;

use pienerf_precompute::bench::deform_bench::{BenchOptions, Deformation};
use pienerf_precompute::bench::splat_bench;
use pienerf_precompute::sampling::PinBox;
use pienerf_runtime::field::gaussians::read_splats;
use pienerf_runtime::io::model_h5;
use pienerf_runtime::render::camera::{self, Camera};
use pienerf_runtime::render::splat::bind::SplatBinding;
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud, SplatOptions, render_image};
use pienerf_runtime::sim::dynamics::{Poke, SimulationOptions, Simulator};
use pienerf_runtime::warp::deformer::Deformer;
use pienerf_tests::spot_splats::write_spot_splats;

/// Spot's body behind the neck (z below this, scene units; Spot faces +z) is pinned.
const PIN_BELOW_Z: f64 = 0.45;

/// A small pinned Spot model and a 40k-splat capture, built once for the tests of this file.
fn fixtures() -> &'static (tempfile::TempDir, PathBuf, PathBuf) {
    static F: OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let model = pienerf_tests::build_spot_model_with_pins(
            dir.path(),
            12,
            Some(120),
            Some(0.07),
            vec![PinBox {
                min: [-2.0; 3],
                max: [2.0, 2.0, PIN_BELOW_Z],
            }],
        );
        let scene = dir.path().join("spot_3dgs.ply");
        write_spot_splats(&scene, 40_000, 3);
        (dir, model, scene)
    })
}

#[test]
fn splat_path_matches_the_analytic_twist_and_bend_above_40_db() {
    let (_, model, scene) = fixtures();
    for d in [Deformation::Twist(60.0), Deformation::Bend(60.0)] {
        let opts = BenchOptions {
            model: model.clone(),
            scene: scene.clone(),
            deformation: d,
            warp: Default::default(),
            width: 128,
            height: 128,
            views: 2,
            images: None,
        };
        let r = splat_bench::run(&opts).unwrap();
        let rest = r.views.iter().map(|v| v.rest_psnr).sum::<f64>() / r.views.len() as f64;
        println!(
            "{}: {:.2} dB (rest {rest:.2} dB), centre error {:.2e}",
            d.name(),
            r.psnr,
            r.centre_error
        );
        // The deformation is visible (the rest image scores low), and the splat path is exact
        // to the projection's accuracy.
        assert!(rest < 30.0, "{}: rest image already {rest:.1} dB", d.name());
        assert!(r.psnr >= 40.0, "{}: {:.2} dB", d.name(), r.psnr);
    }
}

/// Pixels a splat at centre p with largest standard deviation s can touch (3σ + 1 px box).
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

#[test]
fn a_poke_on_the_head_changes_the_image_only_where_the_object_moved() {
    let (_, model_path, scene) = fixtures();
    let model = model_h5::read_model(model_path).unwrap();
    let splats = read_splats(scene).unwrap();
    let cloud = SplatCloud::new(&splats).unwrap();
    // The head: the rest IP farthest along +z (Spot faces +z).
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
    let mut sim = Simulator::new(std::sync::Arc::new(model.clone()), opts).unwrap();
    for _ in 0..12 {
        sim.step();
    }
    let mut binding = SplatBinding::from_model(&model, &cloud).unwrap();
    let mut moved = DeformedSplats::default();
    binding
        .deform(&Deformer::new(&model), &sim.state(), &mut moved)
        .unwrap();
    let cam = camera::orbit(&cloud.bounds(), 1, 160, 160).remove(0);
    let opts = SplatOptions::default();
    let rest_img = render_image(&cloud, &cloud.at_rest(), &cam, &opts);
    let poked_img = render_image(&cloud, &moved, &cam, &opts);
    // Where moving splats (|x' − X| > 2e-4 or ‖F − I‖ > 1e-2) can draw, before or after.
    let mut mask = vec![false; 160 * 160];
    let (mut moving, mut far) = (0usize, 0.0f64);
    for (i, s) in splats.iter().enumerate() {
        let d = (0..3)
            .map(|c| (moved.position[i][c] - cloud.position[i][c]) as f64)
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt();
        far = far.max(d);
        let f = &moved.f[i];
        let strain = (0..9)
            .map(|k| (f[k] as f64 - if k % 4 == 0 { 1.0 } else { 0.0 }).powi(2))
            .sum::<f64>()
            .sqrt();
        if d > 2e-4 || strain > 1e-2 {
            moving += 1;
            // ‖F‖_F bounds the stretch of the splat's axes.
            let stretch = f
                .iter()
                .map(|v| (*v as f64).powi(2))
                .sum::<f64>()
                .sqrt()
                .max(1.0);
            let sigma = stretch * s.log_scale.iter().copied().fold(f64::MIN, f64::max).exp();
            footprint(&cam, cloud.position[i], sigma, &mut mask);
            footprint(&cam, moved.position[i], sigma, &mut mask);
        }
    }
    let changed: Vec<usize> = (0..160 * 160)
        .filter(|&k| {
            (0..3).any(|c| (rest_img.rgb[3 * k + c] - poked_img.rgb[3 * k + c]).abs() > 2.0 / 255.0)
        })
        .collect();
    let outside = changed.iter().filter(|&&k| !mask[k]).count();
    let covered = rest_img
        .rgb
        .chunks(3)
        .filter(|p| p.iter().any(|&c| c < 0.95))
        .count();
    let in_mask = mask.iter().filter(|&&m| m).count();
    println!(
        "poke: largest move {far:.3}, {moving} of {} splats moving, {} pixels changed, {outside} \
         outside the moving footprints ({in_mask} pixels), object covers {covered}",
        splats.len(),
        changed.len()
    );
    assert!(far > 0.02, "the poke barely moved the head ({far})");
    assert!(changed.len() > 100, "only {} pixels changed", changed.len());
    // Most splats of the pinned body still move by 1e-5–2e-4 scene units; that can reorder
    // nearly coplanar splats of almost equal depth, which changes a pixel (3DGS "popping").
    // Allow a few of those, no more.
    assert!(
        outside * 50 <= changed.len(),
        "{outside} of {} changed pixels lie where nothing moved",
        changed.len()
    );
    // The poke is local: the pinned body stays still, so the test is not vacuous.
    assert!(moving < splats.len() / 2, "{moving} splats moved");
    assert!(
        in_mask < covered,
        "the moving footprints cover the whole object"
    );
}
