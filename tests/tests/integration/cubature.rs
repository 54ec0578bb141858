//! Cubature against all-IP forces, and reduced statics against the full-space nonlinear
//! reference (issue 7): held-back force poses, a 2-second drop-and-poke trajectory, small
//! cantilever loads (the large load and the Spot steps-per-second benchmark are in the
//! `studies` bench).

use std::time::Instant;

use pienerf_precompute::meshless::qgmls;
use pienerf_precompute::pipeline::{self, BuildOptions, CubatureSettings};
use pienerf_precompute::reduction::cubature::{self, CubatureOptions};
use pienerf_precompute::sampling::Material;
use pienerf_runtime::ReducedModel;
use pienerf_runtime::model::Cubature;
use pienerf_runtime::model::state::State;
use pienerf_runtime::sim::dynamics::{Integrator, Poke, SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::{Quadrature, ReducedForces};
use pienerf_runtime::sim::material::MaterialModel;
use pienerf_tests::cubature_fixtures::{
    G, RUBBER, cantilever, distance, full_space_tip, light_body_load, quadrature, reduced_tip,
    relative, tip_load,
};
use pienerf_tests::{BoxModel, box_model};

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
    let mut sim = Simulator::new(std::sync::Arc::new(model.clone()), opts).unwrap();
    // Dropped from 0.5 m, tilted and spinning slowly.
    sim.set_rigid(Some([0.2, 0.55, 0.05]), [0.2, 0.0, 0.0], [0.0, 0.0, 1.0])
        .unwrap();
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

#[test]
fn build_with_cubature_stores_the_fit_and_reports_it() {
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
        gravity_snapshots: None,
        cubature: Some(CubatureSettings {
            max_points: 80,
            error_target: 0.02,
        }),
        max_memory: None,
        error_estimate: false,
        capture: Default::default(),
        preview: None,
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
