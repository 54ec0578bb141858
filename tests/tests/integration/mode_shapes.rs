//! Mode-shape animations through the same deformer, warp and renderer as every other frame: a
//! free rubber bar's first elastic mode (mode 6) oscillates, returns to the rest image after one
//! period, and is a bending mode (the ends move opposite to the middle).

use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_precompute::import::voxelize::voxelize;
use pienerf_runtime::field::RadianceField;
use pienerf_runtime::render::modes::{DEFAULT_AMPLITUDE, DEFAULT_FRAMES_PER_CYCLE, oscillation};
use pienerf_runtime::render::{self, Image, RenderOptions, camera};
use pienerf_runtime::warp::deformer::{Deformer, ip_spacing};
use pienerf_runtime::warp::{Warp, WarpKind, WarpOptions};
use pienerf_tests::box_model;
use pienerf_tests::cubature_fixtures::RUBBER;

const MIN: [f64; 3] = [0.0, 0.0, 0.0];
const MAX: [f64; 3] = [0.6, 0.1, 0.1];

fn largest_pixel_difference(a: &Image, b: &Image) -> f32 {
    a.rgb
        .iter()
        .zip(&b.rgb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn the_first_mode_of_a_free_bar_bends_oscillates_and_returns_to_rest() {
    let b = box_model(MIN, MAX, 0.025, RUBBER, |_| false, 48, 12);
    let model = &b.model;
    assert_eq!(model.modes.rigid_modes, 6);
    let mode = 6;

    // A bending mode: the transverse displacement of the middle and of the ends point opposite.
    let (mut middle, mut ends) = (Vec::new(), Vec::new());
    for (k, p) in model.ips.position.iter().enumerate() {
        let d = model.modes.displacement(k, mode);
        let t = [d[1] as f64, d[2] as f64];
        if (p[0] - 0.3).abs() < 0.05 {
            middle.push(t);
        } else if p[0] < 0.05 || p[0] > 0.55 {
            ends.push(t);
        }
    }
    let mean = |v: &[[f64; 2]]| {
        let n = v.len() as f64;
        [
            v.iter().map(|t| t[0]).sum::<f64>() / n,
            v.iter().map(|t| t[1]).sum::<f64>() / n,
        ]
    };
    let (m, e) = (mean(&middle), mean(&ends));
    let norm = (m[0] * m[0] + m[1] * m[1]).sqrt();
    assert!(norm > 0.0);
    let along = |v: [f64; 2]| (v[0] * m[0] + v[1] * m[1]) / norm;
    assert!(
        along(m) > 0.0 && along(e) < -0.5 * along(m),
        "middle {m:?}, ends {e:?}"
    );

    // The animation, rendered.
    let mesh = TriangleMesh::cuboid(MIN, MAX);
    let grid = voxelize(&mesh, 48).unwrap();
    let cam = camera::orbit(&grid.bbox(), 1, 64, 40).remove(0);
    let opts = RenderOptions::for_bounds(&grid.bbox());
    let deformer = Deformer::new(model);
    let spacing = ip_spacing(model);
    let states = oscillation(model, mode, DEFAULT_AMPLITUDE, DEFAULT_FRAMES_PER_CYCLE, 1).unwrap();
    assert_eq!(states.len(), DEFAULT_FRAMES_PER_CYCLE + 1);
    let frames: Vec<Image> = states
        .iter()
        .map(|s| {
            let ips = deformer.deform(s).unwrap();
            let warp =
                Warp::new(&ips, spacing, WarpOptions::with_kind(WarpKind::Quadratic)).unwrap();
            render::render(&grid, &warp, &cam, &opts).0
        })
        .collect();
    let rest = &frames[0];
    let quarter = DEFAULT_FRAMES_PER_CYCLE / 4;
    assert!(
        largest_pixel_difference(rest, &frames[quarter]) > 0.1,
        "the peak frame looks like the rest frame"
    );
    let changed = rest
        .rgb
        .iter()
        .zip(&frames[quarter].rgb)
        .filter(|(a, b)| (*a - *b).abs() > 1.0 / 255.0)
        .count();
    assert!(
        changed > 30,
        "only {changed} channel values changed at the peak"
    );
    assert!(
        largest_pixel_difference(rest, frames.last().unwrap()) <= 1.0 / 255.0,
        "one full period later the image is not the rest image"
    );
}
