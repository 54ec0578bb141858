use super::*;
use crate::limits::Budget;
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::model::capture::GroundPlane;

/// A flat splat at `p` with its thin axis along `normal`.
fn flat(p: [f64; 3], normal: [f64; 3], sigma: f64) -> Splat {
    use nalgebra::{Rotation3, UnitQuaternion, Vector3};
    let n = Vector3::from(normal).normalize();
    let rot = Rotation3::rotation_between(&Vector3::z(), &n)
        .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
    let q = UnitQuaternion::from_rotation_matrix(&rot);
    Splat {
        position: p,
        log_scale: [sigma.ln(), sigma.ln(), (0.3 * sigma).ln()],
        rotation: [q.w, q.i, q.j, q.k],
        opacity_logit: 3.0,
        f_dc: [0.0; 3],
        sh_degree: 0,
        sh_rest: [[0.0; 3]; pienerf_runtime::field::gaussians::SH_REST],
    }
}

/// A unit sphere's surface as `n` flat splats, centred at (0, 1, 0), on a ground square
/// `y = 0` of side 3, with a floater.
fn sphere_on_ground(n: usize) -> Vec<Splat> {
    let mut rng = SplitMix64::new(3);
    let sigma = 0.8 * (4.0 * std::f64::consts::PI / n as f64).sqrt();
    let mut splats: Vec<Splat> = (0..n)
        .map(|_| {
            let d = [0; 3].map(|_| rng.normal());
            let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let d = d.map(|v| v / r);
            flat([d[0], 1.0 + d[1], d[2]], d, sigma)
        })
        .collect();
    let step = 1.2 * sigma;
    let m = (3.0 / step) as usize;
    for i in 0..m {
        for k in 0..m {
            let p = [-1.5 + i as f64 * step, 0.0, -1.5 + k as f64 * step];
            splats.push(flat(p, [0.0, 1.0, 0.0], sigma));
        }
    }
    splats.push(flat([1.4, 1.5, 0.0], [1.0, 0.0, 0.0], 0.02));
    splats
}

fn settings(spacing: f64) -> SampleSettings {
    SampleSettings {
        spacing: Some(spacing),
        scale: 1.0,
        material: crate::sampling::Material::default(),
        pins: Vec::new(),
        budget: None::<Budget>,
        refine_thin: None,
    }
}

#[test]
fn a_sphere_of_surface_splats_on_the_ground_fills_to_one_solid_body() {
    let splats = sphere_on_ground(20_000);
    let opts = CaptureOptions {
        crop: Some(CropBox::from_corners([-1.5, -0.2, -1.5], [1.5, 2.2, 1.5])),
        ..CaptureOptions::default()
    };
    let s = select_splats(Path::new("sphere.ply"), &splats, &opts, &settings(0.08)).unwrap();
    let exact = 4.0 / 3.0 * std::f64::consts::PI;
    let v = s.report.body_volume;
    assert!(
        (v / exact - 1.0).abs() < 0.03,
        "{v} vs {exact}: {:?}",
        s.report
    );
    let g = s.report.ground.expect("a ground");
    assert!(g.height.abs() < 0.01, "{g:?}");
    let selected = s.capture.selected_splats.as_ref().unwrap();
    assert!(selected[..20_000].iter().filter(|&&b| b).count() > 19_000);
    assert!(!selected[splats.len() - 1], "the floater is dropped");
    assert!(s.report.pieces.len() >= 2);
}

#[test]
fn without_fill_the_sphere_stays_hollow_and_keep_all_refuses_pieces() {
    let splats = sphere_on_ground(20_000);
    let crop = Some(CropBox::from_corners([-1.5, -0.2, -1.5], [1.5, 2.2, 1.5]));
    let hollow = CaptureOptions {
        crop,
        fill: FillMode::Off,
        ..CaptureOptions::default()
    };
    let s = select_splats(Path::new("s.ply"), &splats, &hollow, &settings(0.08)).unwrap();
    assert!(s.report.body_volume < 0.5 * 4.0 / 3.0 * std::f64::consts::PI);
    let all = CaptureOptions {
        crop,
        keep: Keep::All,
        ..CaptureOptions::default()
    };
    let e = select_splats(Path::new("s.ply"), &splats, &all, &settings(0.08))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--keep all: 2 disconnected pieces"), "{e}");
    let plane = GroundPlane {
        height: 0.0,
        normal: [0.0, 1.0, 0.0],
    };
    assert_eq!(
        s.capture.ground,
        Some(plane).map(|_| s.capture.ground.unwrap())
    );
}
