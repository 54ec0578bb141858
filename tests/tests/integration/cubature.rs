//! Cubature against all-IP forces, and reduced statics against the full-space nonlinear
//! reference (issue 7): held-back force poses, a 2-second drop-and-poke trajectory, small and
//! large cantilever loads, and the Spot steps-per-second benchmark.

use std::time::Instant;

use pienerf_precompute::export;
use pienerf_precompute::mechanics::fullspace::{self, NonlinearModel};
use pienerf_precompute::mechanics::statics;
use pienerf_precompute::meshless::qgmls;
use pienerf_precompute::reduction::cubature::{self, CubatureOptions};
use pienerf_precompute::reduction::{modal, modal_derivatives};
use pienerf_precompute::sampling::Material;
use pienerf_runtime::ReducedModel;
use pienerf_runtime::model::Cubature;
use pienerf_runtime::model::state::State;
use pienerf_runtime::sim::dynamics::statics::static_solve;
use pienerf_runtime::sim::dynamics::{Integrator, Poke, SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::{Quadrature, ReducedForces};
use pienerf_runtime::sim::material::MaterialModel;
use pienerf_tests::{BoxModel, box_model};

/// Soft rubber, as `build` defaults to.
const RUBBER: Material = Material {
    young: 1.0e6,
    poisson: 0.45,
    density: 1100.0,
};

const G: [f64; 3] = [0.0, -9.81, 0.0];

/// A free rubber bar 0.4 × 0.1 × 0.1 m: 2048 IPs, 100 kernels, 20 elastic modes.
fn free_bar() -> BoxModel {
    box_model(
        [0.0; 3],
        [0.4, 0.1, 0.1],
        0.0125,
        RUBBER,
        |_| false,
        100,
        26,
    )
}

fn quadrature(c: &Cubature) -> Quadrature {
    Quadrature::Weighted {
        ips: c.ip_index.clone(),
        weights: c.weight.clone(),
    }
}

/// The cubature of the free bar on all its 20 elastic modes: at most 300 of its 2048 IPs, to a
/// training error of 0.25% (the worst held-back pose is a few times the RMS).
fn bar_cubature(model: &ReducedModel) -> cubature::CubatureFit {
    let opts = CubatureOptions {
        error_target: 0.0025,
        ..CubatureOptions::new(300)
    };
    let fit = cubature::fit(model, &opts, None).unwrap();
    eprintln!(
        "cubature: {} points of {}, training error {:.3}%, held-back {:.3}% (worst {:.3}%), {} poses",
        fit.cubature.ip_index.len(),
        model.ips.len(),
        100.0 * fit.cubature.training_error.unwrap(),
        100.0 * fit.validation_error,
        100.0 * fit.validation_max,
        fit.training_poses
    );
    fit
}

#[test]
fn cubature_forces_on_held_back_poses_within_2_percent_of_all_ip_forces() {
    let b = free_bar();
    let m = &b.model;
    let fit = bar_cubature(m);
    let c = &fit.cubature;
    assert!(c.ip_index.len() <= 300 && c.ip_index.len() < m.ips.len() / 6);
    let all = ReducedForces::new(m, MaterialModel::NeoHookean, None, Quadrature::AllIps).unwrap();
    let cub = ReducedForces::new(m, MaterialModel::NeoHookean, None, quadrature(c)).unwrap();
    // Poses from a stream the fit never saw.
    let poses = cubature::training_poses(m, all.coordinates(), 50, 0xBEEF);
    let mut worst: f64 = 0.0;
    let mut worst_strain = 0.0;
    for z in &poses {
        let fa = all.evaluate(z, false).force;
        let fc = cub.evaluate(z, false).force;
        let e = (&fc - &fa).norm() / fa.norm();
        if e > worst {
            worst = e;
            worst_strain = cubature::max_gradient_norm(m, z);
        }
    }
    eprintln!(
        "held-back poses: worst relative force error {:.3}% (at max |F - I| = {worst_strain:.3})",
        100.0 * worst
    );
    assert!(worst < 0.02, "worst held-back force error {worst}");
    // The fit is not trivial: a uniform weight on the same number of random-ish points is far
    // worse.
    let uniform = Cubature {
        ip_index: c.ip_index.clone(),
        weight: vec![m.ips.len() as f64 / c.ip_index.len() as f64; c.ip_index.len()],
        training_error: None,
    };
    let (rms_uniform, _) =
        cubature::force_error(m, MaterialModel::NeoHookean, None, &uniform, &poses).unwrap();
    assert!(
        rms_uniform > 3.0 * fit.validation_error,
        "uniform {rms_uniform}"
    );
}

/// World positions (scene units) of every IP in `state`: `t + R (X + u/scale − c)`.
fn world_positions(model: &ReducedModel, state: &State) -> Vec<[f64; 3]> {
    let first = model.modes.rigid_modes;
    let rot = state.frame.rotation_matrix();
    let t = state.frame.translation_vector();
    let c = nalgebra::Vector3::from(model.rigid.center_of_mass);
    (0..model.ips.len())
        .map(|k| {
            let mut u = nalgebra::Vector3::zeros();
            for (i, &zi) in state.z.iter().enumerate() {
                let d = model.modes.displacement(k, first + i);
                u += nalgebra::Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64) * zi;
            }
            let x = nalgebra::Vector3::from(model.ips.position[k]) + u / model.scale - c;
            (t + rot * x).into()
        })
        .collect()
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Elastic displacements (m, body frame) of every IP in `state`.
fn elastic_displacements(model: &ReducedModel, state: &State) -> Vec<[f64; 3]> {
    let first = model.modes.rigid_modes;
    (0..model.ips.len())
        .map(|k| {
            let mut u = [0.0; 3];
            for (i, &zi) in state.z.iter().enumerate() {
                let d = model.modes.displacement(k, first + i);
                (0..3).for_each(|c| u[c] += d[c] as f64 * zi);
            }
            u
        })
        .collect()
}

/// One run's frames: IP world positions and IP elastic displacements.
struct Run {
    world: Vec<Vec<[f64; 3]>>,
    elastic: Vec<Vec<[f64; 3]>>,
}

/// 2 s of a drop onto the ground with a poke (backward Euler, dt = 1/100), every frame.
fn drop_and_poke(model: &ReducedModel, quadrature: Quadrature) -> Run {
    let opts = SimulationOptions {
        dt: 0.01,
        integrator: Integrator::BackwardEuler,
        gravity: G,
        ground: Some(0.0),
        pokes: vec![Poke {
            point: [0.4, 0.1, 0.05],
            force: [0.0, -40.0, 10.0],
            t0: 1.0,
            t1: 1.3,
        }],
        rayleigh: (0.0, 0.002),
        quadrature,
        ..Default::default()
    };
    let mut sim = Simulator::new(model, opts).unwrap();
    // Dropped from 0.5 m, tilted and spinning slowly.
    sim.set_rigid(Some([0.2, 0.55, 0.05]), [0.2, 0.0, 0.0], [0.0, 0.0, 1.0]);
    let mut run = Run {
        world: vec![world_positions(model, &sim.state())],
        elastic: vec![elastic_displacements(model, &sim.state())],
    };
    for _ in 0..200 {
        let rep = sim.step();
        assert!(rep.converged || rep.relative_residual < 1e-4, "{rep:?}");
        run.world.push(world_positions(model, &sim.state()));
        run.elastic.push(elastic_displacements(model, &sim.state()));
    }
    run
}

/// The largest distance between corresponding points of two runs' frames.
fn max_deviation(a: &[Vec<[f64; 3]>], b: &[Vec<[f64; 3]>]) -> f64 {
    a.iter()
        .zip(b)
        .flat_map(|(fa, fb)| fa.iter().zip(fb).map(|(x, y)| distance(x, y)))
        .fold(0.0, f64::max)
}

#[test]
fn cubature_drop_and_poke_trajectory_within_2_percent_of_all_ips() {
    let b = free_bar();
    let m = &b.model;
    let fit = bar_cubature(m);
    let t = Instant::now();
    let all = drop_and_poke(m, Quadrature::AllIps);
    let t_all = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let cub = drop_and_poke(m, quadrature(&fit.cubature));
    let t_cub = t.elapsed().as_secs_f64();
    // Metric: the largest IP distance between the two runs over all frames, relative to the
    // motion's extent (the largest IP travel from the first frame in the all-IP run); and the
    // same for the elastic displacements alone, relative to the largest one.
    let start = &all.world[0];
    let extent = all
        .world
        .iter()
        .flat_map(|f| f.iter().zip(start).map(|(x, x0)| distance(x, x0)))
        .fold(0.0, f64::max);
    let deviation = max_deviation(&all.world, &cub.world);
    let peak = all
        .elastic
        .iter()
        .flatten()
        .map(|u| distance(u, &[0.0; 3]))
        .fold(0.0, f64::max);
    let elastic = max_deviation(&all.elastic, &cub.elastic);
    let (rel, rel_elastic) = (deviation / extent, elastic / peak);
    eprintln!(
        "trajectory: max IP deviation {deviation:.3e} m over a {extent:.3} m motion = {:.3}%; \
         elastic displacement deviation {elastic:.3e} m of a peak {peak:.3e} m = {:.3}%; wall \
         {t_all:.2} s (all IPs) vs {t_cub:.2} s (cubature)",
        100.0 * rel,
        100.0 * rel_elastic
    );
    assert!(extent > 0.4, "the bar fell to the ground: {extent}");
    assert!(peak > 1e-3, "the bar deformed visibly: {peak}");
    assert!(rel < 0.02, "trajectory deviation {rel}");
    assert!(rel_elastic < 0.02, "elastic deviation {rel_elastic}");
}

/// A cantilever 0.4 × 0.05 × 0.05 m along x, clamped on a 0.02 m stub: 1050 IPs, 100 kernels,
/// `modes` linear modes.
fn cantilever(material: Material, modes: usize) -> BoxModel {
    box_model(
        [-0.02, 0.0, 0.0],
        [0.4, 0.05, 0.05],
        0.01,
        material,
        |p| p[0] < 0.0,
        100,
        modes,
    )
}

/// A downward tip load of `total` N spread evenly over the tip IPs.
fn tip_load(
    ips: &pienerf_precompute::sampling::IntegrationPoints,
    total: f64,
) -> Vec<(usize, [f64; 3])> {
    let tip = tip_ips(ips);
    let each = total / tip.len() as f64;
    tip.into_iter().map(|k| (k, [0.0, -each, 0.0])).collect()
}

/// The IPs with x > 0.39 m (the last layer of the cantilever).
fn tip_ips(ips: &pienerf_precompute::sampling::IntegrationPoints) -> Vec<usize> {
    (0..ips.len())
        .filter(|&k| ips.position[k][0] > 0.39)
        .collect()
}

/// Mean displacement (m) of the tip IPs in the full-space solution q.
fn full_tip(b: &BoxModel, q: &[f64]) -> [f64; 3] {
    let tip = tip_ips(&b.ips);
    let mut s = [0.0; 3];
    for &k in &tip {
        let u = qgmls::interpolate(&b.shapes, k, q).0;
        (0..3).for_each(|i| s[i] += u[i] / tip.len() as f64);
    }
    s
}

/// The full-space nonlinear static tip displacement under `loads`.
fn full_space_tip(b: &BoxModel, loads: &[(usize, [f64; 3])], load_steps: usize) -> [f64; 3] {
    let nl = NonlinearModel::new(&b.ips, &b.kernels, &b.shapes, MaterialModel::NeoHookean).unwrap();
    let f = statics::ip_load_vector(&b.shapes, b.stiffness.nrows, loads);
    let opts = fullspace::StaticOptions {
        load_steps,
        ..Default::default()
    };
    let sol = nl.solve_static(&f, &opts).unwrap();
    full_tip(b, &sol.q)
}

/// The reduced static tip displacement on the first `r` elastic coordinates of `model` (whose
/// IPs are those of `ips`).
fn reduced_tip(
    ips: &pienerf_precompute::sampling::IntegrationPoints,
    model: &ReducedModel,
    r: usize,
    loads: &[(usize, [f64; 3])],
    load_steps: usize,
) -> [f64; 3] {
    let forces = ReducedForces::new(
        model,
        MaterialModel::NeoHookean,
        Some(r),
        Quadrature::AllIps,
    )
    .unwrap();
    let first = model.modes.rigid_modes;
    let u = |k: usize, m: usize| model.modes.displacement(k, first + m);
    let f: Vec<f64> = (0..r)
        .map(|m| {
            loads
                .iter()
                .map(|&(k, p)| (0..3).map(|i| u(k, m)[i] as f64 * p[i]).sum::<f64>())
                .sum()
        })
        .collect();
    let z = static_solve(&forces, &f, load_steps, 1e-9).unwrap();
    let tip = tip_ips(ips);
    let mut s = [0.0; 3];
    for &k in &tip {
        for (m, zm) in z.iter().enumerate() {
            (0..3).for_each(|i| s[i] += u(k, m)[i] as f64 * zm / tip.len() as f64);
        }
    }
    s
}

fn relative(a: &[f64; 3], reference: &[f64; 3]) -> f64 {
    distance(a, reference) / distance(reference, &[0.0; 3])
}

/// A thousandth of gravity on every IP of the cantilever (rubber: tip sag 0.04% of the length,
/// 0.3% of the thickness; at ten times that the linear modes' geometric locking already costs
/// about 1%).
fn light_body_load(
    ips: &pienerf_precompute::sampling::IntegrationPoints,
) -> Vec<(usize, [f64; 3])> {
    (0..ips.len())
        .map(|k| (k, G.map(|g| 1e-3 * g * ips.density[k] * ips.volume[k])))
        .collect()
}

/// Relative tip errors of the reduced static solution (linear modes r = 10, 20, 30) against the
/// full-space nonlinear one, for a light body load and a light tip load.
fn small_load_errors(material: Material, name: &str) -> Vec<f64> {
    const R: usize = 30;
    let b = cantilever(material, R);
    let cases = [
        ("body load", light_body_load(&b.ips)),
        (
            "tip load",
            tip_load(&b.ips, 3e-3 * material.young / RUBBER.young),
        ),
    ];
    let mut errors = Vec::new();
    for (case, loads) in &cases {
        let full = full_space_tip(&b, loads, 1);
        assert!(
            full[1] < 0.0 && full[1].abs() < 0.01 * 0.4,
            "small: {full:?}"
        );
        for r in [10, 20, R] {
            let reduced = reduced_tip(&b.ips, &b.model, r, loads, 1);
            let err = relative(&reduced, &full);
            eprintln!(
                "{name}, small {case}: full-space tip {:.4e} m ({:.3}% of the length), reduced \
                 ({r} modes) {:.4e} m, error {:.3}%",
                full[1],
                100.0 * full[1].abs() / 0.4,
                reduced[1],
                100.0 * err
            );
            errors.push(err);
        }
    }
    errors
}

#[test]
fn small_loads_reduced_and_full_space_statics_agree_within_1_percent() {
    let e = small_load_errors(RUBBER, "rubber");
    assert!(e[2] < 0.01 && e[5] < 0.01, "{e:?}");
    assert!(
        e[2] <= 2.0 * e[0] && e[5] <= e[3],
        "more modes do not do worse: {e:?}"
    );
}

/// The reduced model of a basis in kernel-DOF space (n × (rigid + r), column j for
/// `eigenvalues[j]`).
fn model_of_basis(
    b: &BoxModel,
    vectors: &faer::Mat<f64>,
    eigenvalues: &[f64],
    rigid: usize,
) -> ReducedModel {
    let dofs = vectors.nrows();
    let flat: Vec<f64> = (0..vectors.ncols())
        .flat_map(|j| (0..dofs).map(move |i| (i, j)))
        .map(|(i, j)| vectors[(i, j)])
        .collect();
    let data = export::mode_data(
        &b.shapes,
        &export::Modes {
            eigenvalues,
            rigid_modes: rigid,
            vectors: &flat,
            dofs,
        },
    );
    export::reduced_model(&b.ips, data, 1.0, Default::default(), Cubature::default())
}

#[test]
#[ignore]
fn large_loads_reduced_modal_derivatives_within_5_percent_of_full_space() {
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
    let basis = modal_derivatives::derivative_basis(&nl, &b.stiffness, &b.mass, &modes, R, R, None)
        .unwrap();
    let t_md = t.elapsed().as_secs_f64();
    let md_model = model_of_basis(&b, &basis.vectors, &basis.eigenvalues, basis.rigid_modes);
    let derived = reduced_tip(&b.ips, &md_model, R, &loads, 10);
    let (err_md, err_linear) = (relative(&derived, &full), relative(&linear, &full));
    eprintln!(
        "large tip load: full-space tip ({:.4}, {:.4}) m = {:.1}% of the length ({t_full:.1} s); \
         modal derivatives r = {R}: ({:.4}, {:.4}) m, error {:.2}% (basis {t_md:.1} s); linear \
         modes r = {R}: ({:.4}, {:.4}) m, error {:.2}%",
        full[0],
        full[1],
        100.0 * full[1].abs() / 0.4,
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
    eprintln!(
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
        full[1].abs() > 0.2 * 0.4,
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
/// built into a temporary folder, about 2 minutes).
#[test]
#[ignore]
fn bench_spot_steps_per_second() {
    let dir = tempfile::tempdir().unwrap();
    let path = match std::env::var("PIENERF_SPOT_MODEL") {
        Ok(p) => std::path::PathBuf::from(p),
        Err(_) => build_spot(dir.path()),
    };
    let model = pienerf_runtime::io::model_h5::read_model(&path).unwrap();
    eprintln!(
        "Spot: {} IPs, {} modes, RAYON_NUM_THREADS={:?}",
        model.ips.len(),
        model.modes.count(),
        std::env::var("RAYON_NUM_THREADS").ok()
    );
    // `PIENERF_BENCH_R=30` restricts the run to one r (for profiling).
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
        eprintln!(
            "r = {r}: cubature {} points, training error {:.2}%, held-back {:.2}% (fit {t_fit:.1} s)",
            fit.cubature.ip_index.len(),
            100.0 * fit.cubature.training_error.unwrap(),
            100.0 * fit.validation_error,
        );
        for scenario in [Scenario::Poke, Scenario::Drop] {
            let rate_cub = steps_per_second(&model, r, quadrature(&fit.cubature), scenario);
            let rate_all = steps_per_second(&model, r, Quadrature::AllIps, scenario);
            eprintln!(
                "  {scenario:?}: {rate_cub:.0} steps/s with cubature, {rate_all:.1} steps/s with \
                 all IPs ({:.1}x)",
                rate_cub / rate_all
            );
        }
    }
}

fn build_spot(dir: &std::path::Path) -> std::path::PathBuf {
    use pienerf_precompute::pipeline::{self, BuildOptions};
    let scene =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/spot/spot_triangulated.obj");
    let out = dir.join("spot.h5");
    let opts = BuildOptions {
        scene,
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
        cubature: None,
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
    let mut sim = Simulator::new(model, opts).unwrap();
    sim.set_rigid(Some([c[0], c[1] + 0.3, c[2]]), [0.0; 3], [0.0, 0.0, 1.0]);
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

#[test]
fn build_with_cubature_stores_the_fit_and_reports_it() {
    use pienerf_precompute::pipeline::{self, BuildOptions, CubatureSettings};
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("box.obj");
    pienerf_tests::write_box_obj(&scene, [0.0; 3], [0.4, 0.2, 0.1]);
    let out = dir.path().join("model.h5");
    let opts = BuildOptions {
        scene,
        output: out.clone(),
        modes: 12,
        kernels: Default::default(),
        kernel_count: Some(40),
        ip_spacing: Some(0.02),
        material: RUBBER,
        pins: Vec::new(),
        basis: qgmls::Basis::Quadratic,
        scale: 1.0,
        command_line: "test".into(),
        progress: pienerf_precompute::progress::Reporter::none(),
        modal_derivatives: false,
        cubature: Some(CubatureSettings {
            max_points: 80,
            error_target: 0.02,
        }),
    };
    let report = pipeline::build(&opts).unwrap();
    let json = report.to_json();
    let c = &json["cubature"];
    let points = c["points"].as_u64().unwrap() as usize;
    let training = c["training_error"].as_f64().unwrap();
    eprintln!("build --cubature 80: {c}");
    assert!(points > 0 && points <= 80);
    assert!(training <= 0.02 || points == 80, "{training}");
    assert!(c["validation_error"].as_f64().unwrap().is_finite());
    assert!(json["seconds"]["cubature"].as_f64().unwrap() >= 0.0);
    for path in [out.clone(), out.with_extension("pien")] {
        let model = if path.extension().unwrap() == "h5" {
            pienerf_runtime::io::model_h5::read_model(&path).unwrap()
        } else {
            pienerf_runtime::io::pack::read(&path).unwrap()
        };
        assert_eq!(model.cubature.ip_index.len(), points);
        assert_eq!(model.cubature.training_error, Some(training));
        assert!(model.cubature.weight.iter().all(|&w| w > 0.0));
    }
}
