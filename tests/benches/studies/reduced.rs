//! Reduced-model studies (docs/BENCHMARKS.md §7, docs/PHYSICS.md "Full-space reference and modal
//! derivatives"): a large cantilever load on modal derivatives against the full space, and
//! runtime steps per second on Spot with cubature.

use std::time::Instant;

use pienerf_precompute::mechanics::fullspace::NonlinearModel;
use pienerf_precompute::meshless::qgmls;
use pienerf_precompute::pipeline::{self, BuildOptions};
use pienerf_precompute::reduction::cubature::{self, CubatureOptions};
use pienerf_precompute::reduction::{modal, modal_derivatives};
use pienerf_precompute::sampling::Material;
use pienerf_runtime::ReducedModel;
use pienerf_runtime::sim::dynamics::{Integrator, Poke, SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::Quadrature;
use pienerf_runtime::sim::material::MaterialModel;
use pienerf_tests::cubature_fixtures::{
    G, LENGTH, RUBBER, cantilever, full_space_tip, light_body_load, quadrature, reduced_tip,
    relative, tip_load,
};
use pienerf_tests::{model_of_basis, spot_obj};

/// The rubber cantilever under a 3 N tip load, bent well beyond the linear range (a tip sag of
/// over 20% of its length): reduced statics on 30 modal-derivative vectors within 5% of the
/// full-space nonlinear solution and better than 30 linear modes; the light body load still
/// within 2%.
pub fn modal_derivatives_large_load() {
    const R: usize = 30;
    let b = cantilever(RUBBER, R);
    let loads = tip_load(&b.ips, 3.0);
    let t = Instant::now();
    let full = full_space_tip(&b, &loads, 10);
    let t_full = t.elapsed().as_secs_f64();
    let linear = reduced_tip(&b.ips, &b.model, R, &loads, 10);
    let modal_opts = modal::ModalOptions {
        modes: R,
        ..Default::default()
    };
    let modes = modal::solve(&b.stiffness, &b.mass, None, &modal_opts, None).unwrap();
    let nl = NonlinearModel::new(&b.ips, &b.kernels, &b.shapes, MaterialModel::NeoHookean).unwrap();
    let t = Instant::now();
    let basis = modal_derivatives::derivative_basis(
        &nl,
        &b.stiffness,
        &b.mass,
        &modes,
        R,
        R,
        faer::Mat::<f64>::zeros(b.stiffness.nrows, 0).as_ref(),
        None,
    )
    .unwrap();
    let t_md = t.elapsed().as_secs_f64();
    let md_model = model_of_basis(
        &b.ips,
        &b.shapes,
        &basis.vectors,
        &basis.eigenvalues,
        basis.rigid_modes,
    );
    let derived = reduced_tip(&b.ips, &md_model, R, &loads, 10);
    let (err_md, err_linear) = (relative(&derived, &full), relative(&linear, &full));
    println!(
        "large tip load: full-space tip ({:.4}, {:.4}) m = {:.1}% of the length ({t_full:.1} s); \
         modal derivatives r = {R}: ({:.4}, {:.4}) m, error {:.2}% (basis {t_md:.1} s); linear \
         modes r = {R}: ({:.4}, {:.4}) m, error {:.2}%",
        full[0],
        full[1],
        100.0 * full[1].abs() / LENGTH,
        derived[0],
        derived[1],
        100.0 * err_md,
        linear[0],
        linear[1],
        100.0 * err_linear
    );
    let small = light_body_load(&b.ips);
    let small_full = full_space_tip(&b, &small, 1);
    let small_md = relative(&reduced_tip(&b.ips, &md_model, R, &small, 1), &small_full);
    println!(
        "small body load, modal derivatives r = {R}: error {:.3}%",
        100.0 * small_md
    );
    // The mass-PCA keeps 30 of 30 + 465 directions: the light-load response is slightly less
    // well represented than by the 30 linear modes (measured 1.02% vs 0.03%).
    assert!(
        small_md < 0.02,
        "small load with modal derivatives: {small_md}"
    );
    assert!(
        full[1].abs() > 0.2 * LENGTH,
        "bent well beyond the linear range: {full:?}"
    );
    assert!(err_md < 0.05, "modal derivatives: {err_md}");
    assert!(
        err_linear > err_md,
        "linear modes do better? {err_linear} vs {err_md}"
    );
}

/// One-thread steps per second on Spot (66 modes) for r = 10, 30, 60, cubature vs all IPs.
/// Run with `RAYON_NUM_THREADS=1`; `PIENERF_SPOT_MODEL` may name a built model (else it is
/// built into a temporary folder, about 2 minutes); `PIENERF_BENCH_R=30` restricts the run to
/// one r (for profiling).
pub fn spot_steps_per_second() {
    let dir = tempfile::tempdir().unwrap();
    let path = match std::env::var("PIENERF_SPOT_MODEL") {
        Ok(p) => std::path::PathBuf::from(p),
        Err(_) => build_spot(dir.path()),
    };
    let model = pienerf_runtime::io::model_h5::read_model(&path).unwrap();
    println!(
        "Spot: {} IPs, {} modes, RAYON_NUM_THREADS={:?}",
        model.ips.len(),
        model.modes.count(),
        std::env::var("RAYON_NUM_THREADS").ok()
    );
    let only: Option<usize> = std::env::var("PIENERF_BENCH_R")
        .ok()
        .and_then(|v| v.parse().ok());
    for r in [10, 30, 60]
        .into_iter()
        .filter(|r| only.is_none_or(|o| o == *r))
    {
        let t = Instant::now();
        let opts = CubatureOptions {
            modes: Some(r),
            ..CubatureOptions::new(10 * r)
        };
        let fit = cubature::fit(&model, &opts, None).unwrap();
        let t_fit = t.elapsed().as_secs_f64();
        println!(
            "r = {r}: cubature {} points, training error {:.2}%, held-back {:.2}% (fit {t_fit:.1} s)",
            fit.cubature.ip_index.len(),
            100.0 * fit.cubature.training_error.unwrap(),
            100.0 * fit.validation_error,
        );
        for scenario in [Scenario::Poke, Scenario::Drop] {
            let rate_cub = steps_per_second(&model, r, quadrature(&fit.cubature), scenario);
            let rate_all = steps_per_second(&model, r, Quadrature::AllIps, scenario);
            println!(
                "  {scenario:?}: {rate_cub:.0} steps/s with cubature, {rate_all:.1} steps/s with \
                 all IPs ({:.1}x)",
                rate_cub / rate_all
            );
        }
    }
}

/// Builds Spot with 66 linear modes (rubber defaults) into `dir`.
fn build_spot(dir: &std::path::Path) -> std::path::PathBuf {
    let out = dir.join("spot.h5");
    let opts = BuildOptions {
        scene: spot_obj(),
        output: out.clone(),
        modes: 66,
        kernels: Default::default(),
        kernel_count: None,
        ip_spacing: None,
        material: Material::default(),
        pins: Vec::new(),
        basis: qgmls::Basis::Quadratic,
        scale: 1.0,
        command_line: "bench".into(),
        progress: pienerf_precompute::progress::Reporter::none(),
        modal_derivatives: false,
        gravity_snapshots: None,
        cubature: None,
        max_memory: None,
        error_estimate: false,
        capture: Default::default(),
        preview: None,
    };
    pipeline::build(&opts).unwrap();
    out
}

/// Benchmark scenarios: a poke on the free-floating body (no gravity, no ground), and a drop
/// onto the ground with a poke.
#[derive(Clone, Copy, Debug)]
enum Scenario {
    Poke,
    Drop,
}

/// Most steps timed per measurement.
const BENCH_STEPS: usize = 300;
/// Most seconds spent per measurement.
const BENCH_SECONDS: f64 = 4.0;

/// Steps per second (backward Euler, dt = 1/100, light damping) on the first r modes, timed
/// over up to [`BENCH_STEPS`] steps or [`BENCH_SECONDS`] after 10 warm-up steps.
fn steps_per_second(
    model: &ReducedModel,
    r: usize,
    quadrature: Quadrature,
    scenario: Scenario,
) -> f64 {
    let c = model.rigid.center_of_mass;
    let poke = Poke {
        point: [c[0], c[1] + 0.3, c[2]],
        force: [0.0, -2000.0, 500.0],
        t0: 0.0,
        t1: 0.5,
    };
    let (gravity, ground) = match scenario {
        Scenario::Poke => ([0.0; 3], None),
        Scenario::Drop => (G, Some(c[1] - 0.6)),
    };
    let opts = SimulationOptions {
        dt: 0.01,
        integrator: Integrator::BackwardEuler,
        gravity,
        ground,
        pokes: vec![poke],
        rayleigh: (0.0, 0.002),
        modes: Some(r),
        quadrature,
        ..Default::default()
    };
    let mut sim = Simulator::new(std::sync::Arc::new(model.clone()), opts).unwrap();
    sim.set_rigid(Some([c[0], c[1] + 0.3, c[2]]), [0.0; 3], [0.0, 0.0, 1.0])
        .unwrap();
    for _ in 0..10 {
        sim.step();
    }
    let t = Instant::now();
    let mut steps = 0;
    while steps < BENCH_STEPS && t.elapsed().as_secs_f64() < BENCH_SECONDS {
        sim.step();
        steps += 1;
    }
    steps as f64 / t.elapsed().as_secs_f64()
}
