//! `build` at default settings against the CalculiX quadratic-FEM references of REFERENCE §3
//! (steel: E = 210 GPa, ν = 0.3, ρ = 7850 kg/m³).

use pienerf_precompute::meshless::kernels::KernelOptions;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::pipeline::{self, BuildOptions, BuildReport};
use pienerf_precompute::sampling::PinBox;
use pienerf_tests::{STEEL, max_relative_error, spot_obj, write_box_obj};

fn build(scene: &std::path::Path, modes: usize, pins: Vec<PinBox>) -> BuildReport {
    let out = tempfile::tempdir().unwrap();
    let opts = BuildOptions {
        scene: scene.to_path_buf(),
        output: out.path().join("model.h5"),
        modes,
        kernels: KernelOptions::default(),
        kernel_count: None,
        ip_spacing: None,
        material: STEEL,
        pins,
        basis: Basis::Quadratic,
        scale: 1.0,
        command_line: "test".into(),
        progress: pienerf_precompute::progress::Reporter::none(),
        modal_derivatives: false,
        gravity_snapshots: None,
        cubature: None,
        max_memory: None,
        error_estimate: false,
        capture: Default::default(),
        preview: None,
    };
    let report = pipeline::build(&opts).unwrap();
    assert!(out.path().join("model.h5").is_file() && out.path().join("model.pien").is_file());
    report
}

#[test]
fn cantilever_first_six_frequencies_within_2_percent_with_both_copies_of_double_modes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("cantilever.obj");
    write_box_obj(&scene, [-0.02, 0.0, 0.0], [1.0, 0.1, 0.1]);
    let pin = PinBox {
        min: [-1.0, -1.0, -1.0],
        max: [0.0, 1.0, 1.0],
    };
    let r = build(&scene, 6, vec![pin]);
    assert_eq!(r.rigid_modes, 0);
    let f = r.frequencies_hz();
    let reference = [83.34, 83.34, 499.83, 499.83, 738.36, 1297.12];
    let err = max_relative_error(&f, &reference);
    eprintln!(
        "cantilever {f:.2?} vs {reference:?}: max error {:.2}%",
        100.0 * err
    );
    assert!(err < 0.02, "max error {:.2}%", 100.0 * err);
    // The square section makes bending modes double: both copies, as two distinct vectors.
    assert!((f[1] - f[0]).abs() < 0.005 * f[0] && (f[3] - f[2]).abs() < 0.005 * f[2]);
    // Pinned K is stiff (penalty): the Lanczos residuals stall near 1e-8 and block inverse
    // iteration polishes them (modal::lanczos::Lanczos::polish).
    assert!(
        r.residuals.iter().all(|&res| res < 1e-8),
        "{:?}",
        r.residuals
    );
}

#[test]
fn free_box_first_six_elastic_frequencies_within_2_percent_and_six_rigid_modes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("box.obj");
    write_box_obj(&scene, [0.0; 3], [1.0, 0.6, 0.4]);
    let r = build(&scene, 12, Vec::new());
    assert_eq!(r.rigid_modes, 6);
    let lambda_first_elastic = r.eigenvalues[6];
    for &l in &r.eigenvalues[..6] {
        assert!(
            l.abs() <= 1e-6 * lambda_first_elastic,
            "rigid eigenvalue {l}"
        );
    }
    let f = &r.frequencies_hz()[6..];
    let reference = [1343.3, 1503.3, 1818.4, 2523.3, 2609.1, 2622.2];
    let err = max_relative_error(f, &reference);
    eprintln!(
        "free box {f:.2?} vs {reference:?}: max error {:.2}%",
        100.0 * err
    );
    assert!(err < 0.02, "max error {:.2}%", 100.0 * err);
}

#[test]
fn spot_first_six_elastic_frequencies_within_2_percent() {
    let r = build(&spot_obj(), 12, Vec::new());
    assert_eq!(r.rigid_modes, 6);
    let volume_error = (r.total_volume - 0.7183).abs() / 0.7183;
    assert!(volume_error < 0.01, "IP volume {} m³", r.total_volume);
    let f = &r.frequencies_hz()[6..];
    let reference = [451.81, 467.00, 475.49, 1032.93, 1110.69, 1141.57];
    let err = max_relative_error(f, &reference);
    eprintln!(
        "Spot {f:.2?} vs {reference:?}: max error {:.2}%",
        100.0 * err
    );
    assert!(err < 0.02, "max error {:.2}%", 100.0 * err);
}
