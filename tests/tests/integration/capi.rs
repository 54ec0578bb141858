//! The C ABI end to end: `runtime/examples/c/embed.c`, compiled with the system C compiler
//! against the static library, steps a Spot model and writes the same IP positions, bit for
//! bit, as the same calls through the Rust API.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use pienerf_precompute::meshless::kernels::KernelOptions;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::pipeline::{self, BuildOptions, CubatureSettings};
use pienerf_precompute::sampling::Material;
use pienerf_runtime::ReducedModel;
use pienerf_runtime::sim::dynamics::{SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::Quadrature;
use pienerf_tests::spot_obj;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// A target folder of its own for the C library, beside the one this test was built in
/// (`target/capi`). The runtime builds a `cdylib`, so cargo names its artifacts without a hash:
/// a `--features capi` build into the shared folder would overwrite the workspace's own
/// `libpienerf_runtime.rlib` (built with other features) under the crates that depend on it.
fn capi_target_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target = exe.ancestors().nth(3).unwrap();
    target.join("capi")
}

/// A coarse Spot model (`.pien`) with a cubature, built in a few seconds.
fn spot_model(dir: &Path) -> PathBuf {
    let opts = BuildOptions {
        scene: spot_obj(),
        output: dir.join("spot.h5"),
        modes: 12,
        kernels: KernelOptions::default(),
        kernel_count: Some(120),
        ip_spacing: Some(0.06),
        material: Material {
            young: 1e6,
            poisson: 0.4,
            density: 1000.0,
        },
        pins: Vec::new(),
        basis: Basis::Quadratic,
        scale: 1.0,
        command_line: "capi test".into(),
        progress: pienerf_precompute::progress::Reporter::none(),
        modal_derivatives: false,
        gravity_snapshots: None,
        cubature: Some(CubatureSettings {
            max_points: 60,
            error_target: 0.05,
        }),
        max_memory: None,
        error_estimate: false,
        capture: Default::default(),
        preview: None,
    };
    pipeline::build(&opts).expect("build Spot");
    dir.join("spot.pien")
}

/// The example's calls, through the Rust API.
fn rust_positions(model: &Path) -> Vec<f64> {
    let model = Arc::new(ReducedModel::load(model).unwrap());
    let opts = SimulationOptions {
        dt: 1.0 / 240.0,
        quadrature: Quadrature::Weighted {
            ips: model.cubature.ip_index.clone(),
            weights: model.cubature.weight.clone(),
        },
        ..SimulationOptions::default()
    };
    let mut sim = Simulator::new(model, opts).unwrap();
    let mut xyz = vec![[0.0; 3]; sim.ip_count()];
    sim.ip_positions(&mut xyz).unwrap();
    let lowest = xyz.iter().map(|p| p[1]).fold(xyz[0][1], f64::min);
    let top = xyz
        .iter()
        .fold(xyz[0], |a, p| if p[1] > a[1] { *p } else { a });
    sim.set_gravity([0.0, -9.81, 0.0]).unwrap();
    sim.set_ground(Some(lowest - 0.01)).unwrap();
    sim.apply_force_at(top, [20.0, 0.0, 0.0]).unwrap();
    let steps = |sim: &mut Simulator, n: usize| {
        (0..n).for_each(|_| {
            sim.step();
        })
    };
    steps(&mut sim, 24);
    sim.clear_forces();
    let grab = sim.grab(top).unwrap();
    sim.move_grab(grab, [top[0], top[1] + 0.2, top[2]]).unwrap();
    steps(&mut sim, 24);
    sim.release(grab).unwrap();
    steps(&mut sim, 12);
    sim.ip_positions(&mut xyz).unwrap();
    xyz.into_iter().flatten().collect()
}

#[test]
fn the_c_example_matches_the_rust_api_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let model = spot_model(dir.path());
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let target = capi_target_dir();
    let built = Command::new(cargo)
        .args([
            "build",
            "--release",
            "-p",
            "pienerf-runtime",
            "--features",
            "capi",
        ])
        .arg("--target-dir")
        .arg(&target)
        .current_dir(workspace())
        .status()
        .expect("run cargo");
    assert!(built.success(), "building the C library failed");
    let lib = target.join("release/libpienerf_runtime.a");
    assert!(lib.is_file(), "{} missing", lib.display());
    let exe = dir.path().join("embed");
    let cc = Command::new("cc")
        .arg(workspace().join("runtime/examples/c/embed.c"))
        .arg("-std=c99")
        .arg("-Wall")
        .arg("-Werror")
        .arg(format!(
            "-I{}",
            workspace().join("runtime/include").display()
        ))
        .arg(&lib)
        .args(["-lm", "-lpthread", "-ldl", "-o"])
        .arg(&exe)
        .output()
        .expect("run the C compiler (cc)");
    assert!(
        cc.status.success(),
        "{}",
        String::from_utf8_lossy(&cc.stderr)
    );
    let out = dir.path().join("positions.bin");
    let run = Command::new(&exe).arg(&model).arg(&out).output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let bytes = std::fs::read(&out).unwrap();
    let from_c: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    let want = rust_positions(&model);
    assert_eq!(from_c.len(), want.len());
    let moved = from_c
        .iter()
        .zip(&rust_positions_at_rest(&model))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(moved > 1e-3, "the object moved ({moved:.3e})");
    assert_eq!(from_c, want, "C and Rust positions differ");
    let bad = Command::new(&exe)
        .arg(dir.path().join("missing.pien"))
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("missing.pien"), "{err}");
}

fn rust_positions_at_rest(model: &Path) -> Vec<f64> {
    let m = ReducedModel::load(model).unwrap();
    m.ips.position.into_iter().flatten().collect()
}
