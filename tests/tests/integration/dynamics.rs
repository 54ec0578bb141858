//! The runtime's reduced nonlinear dynamics on real Q-GMLS models: statics against the
//! full-space linear solve, energy conservation of undamped Newmark, and stress runs.

use pienerf_precompute::mechanics::statics;
use pienerf_precompute::meshless::qgmls;
use pienerf_runtime::sim::dynamics::statics::static_gravity_sag;
use pienerf_runtime::sim::dynamics::{Integrator, Poke, SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::{Quadrature, ReducedForces};
use pienerf_runtime::sim::material::MaterialModel;
use pienerf_tests::cubature_fixtures::RUBBER;
use pienerf_tests::{STEEL, box_model};

const G: [f64; 3] = [0.0, -9.81, 0.0];

#[test]
fn reduced_gravity_sag_matches_the_full_space_linear_solve() {
    // A steel cantilever 1 × 0.1 × 0.1 m along x clamped on a 0.02 m stub; under its own
    // weight the tip sags about 6e-5 m, well inside the linear range.
    let b = box_model(
        [-0.02, 0.0, 0.0],
        [1.0, 0.1, 0.1],
        0.025,
        STEEL,
        |p| p[0] < 0.0,
        100,
        24,
    );
    let ips = &b.ips;
    let tip: Vec<usize> = (0..ips.len())
        .filter(|&k| ips.position[k][0] > 0.97)
        .collect();
    let loads: Vec<(usize, [f64; 3])> = (0..ips.len())
        .map(|k| (k, G.map(|g| g * ips.density[k] * ips.volume[k])))
        .collect();
    let f = statics::ip_load_vector(&b.shapes, b.stiffness.nrows, &loads);
    let u = statics::solve(&b.stiffness, &f).unwrap();
    let full: f64 = tip
        .iter()
        .map(|&k| qgmls::interpolate(&b.shapes, k, &u).0[1])
        .sum::<f64>()
        / tip.len() as f64;
    let m = &b.model;
    let mut errors = Vec::new();
    for r in [1, 4, 12, 24] {
        let forces =
            ReducedForces::new(m, MaterialModel::NeoHookean, Some(r), Quadrature::AllIps).unwrap();
        let z = static_gravity_sag(&forces, m, G, 1e-9).unwrap();
        let reduced: f64 = tip
            .iter()
            .map(|&k| {
                (0..r)
                    .map(|i| m.modes.displacement(k, i)[1] as f64 * z[i])
                    .sum::<f64>()
            })
            .sum::<f64>()
            / tip.len() as f64;
        let err = (reduced - full).abs() / full.abs();
        eprintln!(
            "r = {r:2}: reduced tip sag {reduced:.6e} m, full-space {full:.6e} m, error {:.3}%",
            100.0 * err
        );
        errors.push(err);
    }
    assert!(full < 0.0 && full.abs() > 1e-5, "tip sags: {full}");
    assert!(errors[3] < 0.01, "24 modes within 1%: {:?}", errors);
    assert!(errors[3] <= errors[0], "more modes do not do worse");
}

/// A free rubber bar 0.4 × 0.1 × 0.1 m.
fn free_bar() -> pienerf_tests::BoxModel {
    box_model([0.0; 3], [0.4, 0.1, 0.1], 0.025, RUBBER, |_| false, 40, 14)
}

#[test]
fn undamped_newmark_conserves_energy_over_ten_thousand_steps() {
    let b = free_bar();
    let m = &b.model;
    let f1 = m.modes.frequencies_hz()[6];
    let opts = SimulationOptions {
        dt: 1.0 / (80.0 * f1),
        integrator: Integrator::Newmark,
        ..Default::default()
    };
    let mut sim = Simulator::new(std::sync::Arc::new(m.clone()), opts).unwrap();
    let r = sim.coordinates();
    // An excitation of the first elastic modes: about 1 cm of motion on a 0.4 m bar, well
    // into the nonlinear range (the energy is 2.5 J, against 0.06 J at a tenth of it).
    let mut z = vec![0.0; r];
    z[0] = 0.01;
    z[1] = -0.0075;
    z[3] = 0.005;
    sim.set_elastic(&z, &vec![0.0; r]).unwrap();
    let e0 = sim.kinetic_energy() + sim.elastic_energy();
    let mut worst: f64 = 0.0;
    for step in 0..10_000 {
        let rep = sim.step();
        assert!(rep.converged, "step {step} did not converge");
        if step % 100 == 99 {
            let e = sim.kinetic_energy() + sim.elastic_energy();
            worst = worst.max((e - e0).abs() / e0);
            if step % 1000 == 999 {
                eprintln!(
                    "step {}: relative energy change {:+.3e}",
                    step + 1,
                    (e - e0) / e0
                );
            }
        }
    }
    eprintln!(
        "energy {e0:.6e} J, worst relative drift over 10^4 steps {worst:.3e}, max displacement {:.3e} m",
        sim.max_elastic_displacement()
    );
    assert!(e0 > 0.0 && worst < 0.01, "drift {worst}");
}

fn finite(sim: &Simulator) -> bool {
    let s = sim.state();
    s.z.iter()
        .chain(&s.frame.translation)
        .chain(&s.frame.rotation)
        .all(|v| v.is_finite())
        && sim.kinetic_energy().is_finite()
        && sim.elastic_energy().is_finite()
}

#[test]
fn a_drop_onto_the_ground_and_large_pokes_at_dt_one_thirtieth_stay_finite() {
    let b = free_bar();
    let m = &b.model;
    for integrator in [Integrator::Newmark, Integrator::BackwardEuler] {
        let opts = SimulationOptions {
            dt: 1.0 / 30.0,
            integrator,
            gravity: G,
            ground: Some(0.0),
            pokes: vec![Poke {
                point: [0.4, 0.1, 0.05],
                force: [0.0, -2000.0, 500.0],
                t0: 0.3,
                t1: 0.6,
            }],
            rayleigh: (0.0, 0.002),
            ..Default::default()
        };
        let mut sim = Simulator::new(std::sync::Arc::new(m.clone()), opts).unwrap();
        // Dropped from 1 m above the ground, tumbling.
        sim.set_rigid(Some([0.2, 1.05, 0.05]), [0.5, 0.0, 0.0], [0.0, 0.0, 2.0])
            .unwrap();
        let mut contacts = 0;
        let mut lowest = f64::INFINITY;
        for _ in 0..90 {
            let rep = sim.step();
            contacts = contacts.max(rep.contacts);
            assert!(finite(&sim), "{integrator:?}: non-finite state");
            lowest = lowest.min(sim.state().frame.translation[1]);
        }
        eprintln!(
            "{integrator:?}: lowest centre of mass {lowest:.4} m, most IPs in contact {contacts}, max displacement {:.3e} m",
            sim.max_elastic_displacement()
        );
        assert!(contacts > 0, "{integrator:?}: the bar hit the ground");
        let d = sim.max_elastic_displacement();
        assert!(
            d < 0.1,
            "{integrator:?}: deformation stays physical ({d} m on a 0.4 m bar)"
        );
        assert!(
            lowest > -0.05,
            "{integrator:?}: the bar did not fall through the ground ({lowest})"
        );
    }
}

#[test]
fn a_huge_poke_stays_finite() {
    let b = box_model(
        [-0.02, 0.0, 0.0],
        [0.4, 0.1, 0.1],
        0.025,
        RUBBER,
        |p| p[0] < 0.0,
        40,
        10,
    );
    let opts = SimulationOptions {
        dt: 1.0 / 30.0,
        pokes: vec![Poke {
            point: [0.4, 0.05, 0.05],
            force: [3e4, -1e5, 0.0],
            t0: 0.0,
            t1: 0.5,
        }],
        ..Default::default()
    };
    let mut sim = Simulator::new(std::sync::Arc::new(b.model.clone()), opts).unwrap();
    for _ in 0..6 {
        sim.step();
        assert!(finite(&sim));
    }
    eprintln!(
        "huge poke: max displacement {:.3e} m",
        sim.max_elastic_displacement()
    );
}
