//! Tests of the simulator on a synthetic model.

use super::*;
use crate::model::testing;

fn model() -> ReducedModel {
    let mut m = testing::synthetic(60, 10, 3);
    for v in m.modes.gradient.iter_mut() {
        *v *= 0.1;
    }
    for v in m.modes.displacement.iter_mut() {
        *v *= 0.01;
    }
    m
}

#[test]
fn free_fall_is_exact_with_newmark() {
    let m = model();
    let opts = SimulationOptions {
        dt: 0.01,
        gravity: [0.0, -9.81, 0.0],
        ..Default::default()
    };
    let mut sim = Simulator::new(&m, opts).unwrap();
    assert!(sim.is_free());
    let y0 = sim.state().frame.translation[1];
    for _ in 0..100 {
        assert!(sim.step().converged);
    }
    let t = sim.time();
    let y = sim.state().frame.translation[1];
    let want = y0 - 0.5 * 9.81 * t * t / m.scale;
    assert!(
        (y - want).abs() < 1e-9 * want.abs().max(1.0),
        "{y} vs {want}"
    );
}

#[test]
fn torque_free_rotation_conserves_angular_momentum() {
    let m = model();
    for integrator in [Integrator::Newmark, Integrator::BackwardEuler] {
        let opts = SimulationOptions {
            dt: 0.01,
            integrator,
            ..Default::default()
        };
        let mut sim = Simulator::new(&m, opts).unwrap();
        sim.set_rigid(None, [0.0; 3], [1.0, 3.0, -0.5]);
        let l0 = sim.rigid.momentum;
        for _ in 0..200 {
            sim.step();
        }
        assert!((sim.rigid.momentum - l0).norm() < 1e-10 * l0.norm());
        let q = sim.state().frame.unit_quaternion();
        assert!(q.angle() > 0.1, "the body turned");
    }
}

#[test]
fn violent_pokes_and_ground_impact_stay_finite() {
    let m = model();
    let opts = SimulationOptions {
        dt: 1.0 / 30.0,
        gravity: [0.0, -9.81, 0.0],
        ground: Some(0.2),
        pokes: vec![Poke {
            point: [0.5, 0.5, 0.5],
            force: [1e5, -3e5, 2e4],
            t0: 0.0,
            t1: 0.2,
        }],
        ..Default::default()
    };
    let mut sim = Simulator::new(&m, opts).unwrap();
    sim.set_rigid(Some([0.5, 2.0, 0.5]), [0.0, -5.0, 0.0], [0.0; 3]);
    let mut touched = false;
    for _ in 0..60 {
        let rep = sim.step();
        touched |= rep.contacts > 0;
        let s = sim.state();
        assert!(
            s.z.iter()
                .chain(&s.frame.translation)
                .chain(&s.frame.rotation)
                .all(|v| v.is_finite())
        );
    }
    assert!(touched, "the body reached the ground");
    assert!(
        sim.state().frame.translation[1] > 0.2 - 0.5,
        "did not fall through the ground"
    );
}

#[test]
fn bad_options_are_rejected() {
    let m = model();
    let bad_dt = SimulationOptions {
        dt: 0.0,
        ..Default::default()
    };
    assert!(Simulator::new(&m, bad_dt).is_err());
    let bad_poke = SimulationOptions {
        pokes: vec![Poke {
            point: [0.0; 3],
            force: [1.0, 0.0, 0.0],
            t0: 1.0,
            t1: 0.5,
        }],
        ..Default::default()
    };
    assert!(Simulator::new(&m, bad_poke).is_err());
    let many = SimulationOptions {
        modes: Some(99),
        ..Default::default()
    };
    assert!(Simulator::new(&m, many).is_err());
}
