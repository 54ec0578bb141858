//! Captured scenes (issue 16): on the synthetic captures of [`pienerf_tests::captures`] (an
//! object's surface as 40k flat splats, the ground square under it, a far background sphere,
//! 500 floaters, 2000 transparent noise splats), a crop around the object gives one free body
//! whose volume is within 3% of the solid's, with every floater dropped, the lowest
//! frequencies within 5% of a build from the solid mesh at the same settings, and the ground
//! found within 1% of the object's height; bad selections end in a one-line error naming the
//! option, with no output file.
//!
//! Settings (to keep the suite fast): IP spacing giving about 2,500 IPs in the solid
//! ([`spacing`]), 150 kernels, 10 modes, for the capture and its mesh reference alike.

use std::path::Path;

use pienerf_precompute::capture::{CaptureOptions, CropBox, FillMode};
use pienerf_precompute::meshless::kernels::KernelOptions;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::pipeline::{self, BuildOptions, BuildReport};
use pienerf_precompute::sampling::Material;
use pienerf_tests::captures::{
    CaptureFixture, CaptureSpec, Part, Shape, write_capture, write_grid_capture,
};

use crate::corpus::run;

const KERNELS: usize = 150;
const MODES: usize = 10;
/// IPs wanted in the solid.
const TARGET_IPS: f64 = 2500.0;
/// Elastic frequencies compared with the mesh build.
const COMPARED: usize = 4;

/// The solid's volume (the closed mesh's signed volume), scene units³.
fn solid_volume(f: &CaptureFixture) -> f64 {
    pienerf_precompute::import::scene::load_mesh(&f.mesh)
        .unwrap()
        .signed_volume()
}

/// The IP spacing giving about [`TARGET_IPS`] IPs in the solid.
fn spacing(f: &CaptureFixture) -> f64 {
    (solid_volume(f) / TARGET_IPS).cbrt()
}

fn options(scene: &Path, output: &Path, spacing: f64, capture: CaptureOptions) -> BuildOptions {
    BuildOptions {
        scene: scene.to_path_buf(),
        output: output.to_path_buf(),
        modes: MODES,
        kernels: KernelOptions::default(),
        kernel_count: Some(KERNELS),
        ip_spacing: Some(spacing),
        material: Material::default(),
        pins: Vec::new(),
        basis: Basis::Quadratic,
        scale: 1.0,
        command_line: "captures test".into(),
        progress: pienerf_precompute::progress::Reporter::none(),
        modal_derivatives: false,
        gravity_snapshots: None,
        cubature: None,
        max_memory: Some(4_000_000_000),
        capture,
        preview: None,
        error_estimate: false,
    }
}

fn cropped(f: &CaptureFixture) -> CaptureOptions {
    let c = f.crop();
    CaptureOptions {
        crop: Some(CropBox::from_corners(
            [c[0], c[1], c[2]],
            [c[3], c[4], c[5]],
        )),
        ..CaptureOptions::default()
    }
}

fn check_ground(f: &CaptureFixture, height: f64) {
    let object_height = f.object_max[1] - f.object_min[1];
    let err = (height - f.ground_height).abs();
    assert!(
        err < 0.01 * object_height,
        "ground at {height}, true {}: off by {err} for an object {object_height} high",
        f.ground_height
    );
}

/// The capture and mesh builds of `shape`, and the checks of the module documentation.
fn capture_matches_the_solid(shape: Shape) {
    let dir = tempfile::tempdir().unwrap();
    let f = write_capture(dir.path(), &CaptureSpec::issue(shape));
    let h = spacing(&f);
    let out = dir.path().join("capture.h5");
    let capture = pipeline::build(&options(&f.path, &out, h, cropped(&f))).unwrap();
    let mesh = pipeline::build(&options(
        &f.mesh,
        &dir.path().join("mesh.h5"),
        h,
        CaptureOptions::default(),
    ))
    .unwrap();
    one_free_body(&capture);
    let solid = solid_volume(&f);
    let v = capture.total_volume;
    assert!(
        (v / solid - 1.0).abs() < 0.03,
        "{shape:?}: body {v} m³ vs solid {solid} m³"
    );
    let report = capture.capture.as_ref().expect("a capture report");
    check_ground(&f, report.ground.expect("a ground").height);
    let model = pienerf_precompute::inspect::load(&out).unwrap().model;
    let record = model.capture.expect("the model's capture record");
    let selected = record.selected_splats.expect("selected splats");
    for part in [Part::Floaters, Part::Noise, Part::Background] {
        let kept = f.range(part).filter(|&i| selected[i]).count();
        assert_eq!(kept, 0, "{shape:?}: {kept} {part:?} splats in the body");
    }
    // Only the ground hidden under the object (within a band of the foot) moves with it.
    let splats = pienerf_runtime::field::gaussians::read_splats(&f.path).unwrap();
    for i in f.range(Part::Ground).filter(|&i| selected[i]) {
        let p = splats[i].position;
        let under = [0, 2]
            .iter()
            .all(|&a| p[a] > f.object_min[a] && p[a] < f.object_max[a]);
        assert!(under, "{shape:?}: ground splat {i} at {p:?} is in the body");
    }
    let object = f.range(Part::Object);
    let kept = object.clone().filter(|&i| selected[i]).count();
    assert!(
        kept as f64 > 0.95 * object.len() as f64,
        "{shape:?}: {kept} of {} object splats",
        object.len()
    );
    let (fc, fm) = (capture.frequencies_hz(), mesh.frequencies_hz());
    for i in 6..6 + COMPARED {
        let rel = fc[i] / fm[i] - 1.0;
        assert!(
            rel.abs() < 0.05,
            "{shape:?} mode {i}: {} Hz vs the mesh's {} Hz",
            fc[i],
            fm[i]
        );
    }
}

/// Six rigid modes, then a clearly elastic spectrum.
fn one_free_body(r: &BuildReport) {
    assert_eq!(r.rigid_modes, 6);
    let f = r.frequencies_hz();
    assert!(f[..6].iter().all(|&x| x < 1e-3 * f[6]), "{f:?}");
}

#[test]
fn a_cropped_spot_capture_builds_like_the_solid_spot() {
    capture_matches_the_solid(Shape::Spot);
}

#[test]
fn a_cropped_torus_capture_builds_like_the_solid_torus() {
    capture_matches_the_solid(Shape::Torus);
}

#[test]
fn a_cropped_grid_capture_fills_to_the_solid_volume() {
    let dir = tempfile::tempdir().unwrap();
    let f = write_grid_capture(dir.path(), &CaptureSpec::issue(Shape::Spot), 64);
    let h = spacing(&f);
    let mut opts = options(
        &f.path,
        &dir.path().join("grid.h5"),
        h,
        CaptureOptions {
            fill: FillMode::On,
            ..cropped(&f)
        },
    );
    opts.preview = Some(dir.path().join("grid.png"));
    let r = pipeline::preview(&opts).unwrap();
    assert!(dir.path().join("grid.png").is_file());
    assert!(!dir.path().join("grid.h5").exists(), "preview only");
    let c = r.capture.expect("a capture report");
    let solid = solid_volume(&f);
    assert!(
        (c.body_volume / solid - 1.0).abs() < 0.03,
        "body {} vs solid {solid}",
        c.body_volume
    );
    assert!(c.pieces.len() > 1, "the floaters are separate pieces");
    assert!(c.pieces[1].volume < 0.01 * c.pieces[0].volume);
    check_ground(&f, c.ground.expect("a ground").height);
}

/// A small capture for the CLI error cases.
fn small_capture(dir: &Path) -> CaptureFixture {
    let spec = CaptureSpec {
        object_splats: 6_000,
        floaters: 200,
        noise: 200,
        background: 1_000,
        ..CaptureSpec::issue(Shape::Torus)
    };
    write_capture(dir, &spec)
}

/// `base` followed by `extra`.
fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
    [base, extra].concat()
}

fn assert_refused(args: &[&str], option: &str, output: &Path) {
    let r = run("pienerf-precompute", args);
    let context = format!("{args:?}: exit {:?}, stderr {:?}", r.code, r.stderr);
    assert!(matches!(r.code, Some(c) if c != 0), "{context}");
    let lines: Vec<&str> = r.stderr.trim_end().lines().collect();
    let last = lines.last().copied().unwrap_or_default();
    assert!(
        last.starts_with("error:") && last.contains(option),
        "{context}"
    );
    assert_eq!(lines.iter().filter(|l| l.starts_with("error:")).count(), 1);
    assert!(!r.stderr.contains("panicked"), "{context}");
    assert!(!output.exists(), "{context}: the output was written");
}

#[test]
fn bad_selections_end_in_one_line_naming_the_option() {
    let dir = tempfile::tempdir().unwrap();
    let f = small_capture(dir.path());
    let scene = f.path.to_str().unwrap();
    let out = dir.path().join("m.h5");
    let o = out.to_str().unwrap();
    let crop = |b: [f64; 6]| b.map(|v| v.to_string());
    let base = ["build", scene, "-o", o, "--kernels", "60", "--modes", "8"];
    // An empty crop: far from every splat.
    let far = crop([50.0, 50.0, 50.0, 51.0, 51.0, 51.0]);
    let far: Vec<&str> = far.iter().map(String::as_str).collect();
    assert_refused(
        &with(&base, &[&["--crop"], &far[..]].concat()),
        "--crop",
        &out,
    );
    // A crop around one floater.
    let splats = pienerf_runtime::field::gaussians::read_splats(&f.path).unwrap();
    let p = splats[f.range(Part::Floaters).start].position;
    let m = 0.03 * f.size();
    let around = crop([p[0] - m, p[1] - m, p[2] - m, p[0] + m, p[1] + m, p[2] + m]);
    let around: Vec<&str> = around.iter().map(String::as_str).collect();
    assert_refused(
        &with(&base, &[&["--crop"], &around[..]].concat()),
        "--crop",
        &out,
    );
    // A threshold that keeps nothing.
    assert_refused(
        &with(&base, &["--opacity-min", "0.999"]),
        "--opacity-min",
        &out,
    );
    // Several pieces with --keep all.
    let c = crop(f.crop());
    let c: Vec<&str> = c.iter().map(String::as_str).collect();
    let all = [&["--crop"], &c[..], &["--keep", "all"]].concat();
    assert_refused(&with(&base, &all), "disconnected pieces", &out);
    // Grid options on a mesh.
    let mesh = f.mesh.to_str().unwrap();
    assert_refused(&["build", mesh, "-o", o, "--fill", "on"], "--fill", &out);
}
