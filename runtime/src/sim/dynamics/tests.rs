//! Tests of the simulator on a synthetic model.

use super::*;
use std::sync::Arc;

use crate::error::Error;
use crate::model::testing;

fn model() -> ReducedModel {
    model_of(60)
}

/// The synthetic model with `n` IPs, its modes scaled to small strains.
fn model_of(n: usize) -> ReducedModel {
    let mut m = testing::synthetic(n, 10, 3);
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
    let mut sim = Simulator::new(Arc::new(m.clone()), opts).unwrap();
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
        let mut sim = Simulator::new(Arc::new(m.clone()), opts).unwrap();
        sim.set_rigid(None, [0.0; 3], [1.0, 3.0, -0.5]).unwrap();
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
    let mut sim = Simulator::new(Arc::new(m.clone()), opts).unwrap();
    sim.set_rigid(Some([0.5, 2.0, 0.5]), [0.0, -5.0, 0.0], [0.0; 3])
        .unwrap();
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
    assert!(Simulator::new(Arc::new(m.clone()), bad_dt).is_err());
    let bad_poke = SimulationOptions {
        pokes: vec![Poke {
            point: [0.0; 3],
            force: [1.0, 0.0, 0.0],
            t0: 1.0,
            t1: 0.5,
        }],
        ..Default::default()
    };
    assert!(Simulator::new(Arc::new(m.clone()), bad_poke).is_err());
    let many = SimulationOptions {
        modes: Some(99),
        ..Default::default()
    };
    assert!(Simulator::new(Arc::new(m.clone()), many).is_err());
}

#[test]
fn option_errors_are_typed() {
    let m = Arc::new(model());
    for opts in [
        SimulationOptions {
            threads: Some(0),
            ..Default::default()
        },
        SimulationOptions {
            rayleigh: (-1.0, 0.0),
            ..Default::default()
        },
        SimulationOptions {
            gravity: [f64::NAN, 0.0, 0.0],
            ..Default::default()
        },
        SimulationOptions {
            grab_stiffness: Some(0.0),
            ..Default::default()
        },
    ] {
        let e = Simulator::new(m.clone(), opts).err().expect("rejected");
        assert!(matches!(e, Error::InvalidOption(_)), "{e}");
    }
    let mut sim = Simulator::new(m, SimulationOptions::default()).unwrap();
    assert!(matches!(
        sim.set_elastic(&[0.0; 3], &[0.0; 3]),
        Err(Error::InvalidOption(_))
    ));
    assert!(matches!(
        sim.move_grab(GrabId(7), [0.0; 3]),
        Err(Error::UnknownGrab(7))
    ));
    assert!(matches!(
        sim.apply_force_at([f64::INFINITY, 0.0, 0.0], [1.0, 0.0, 0.0]),
        Err(Error::InvalidPoint(_))
    ));
    assert!(sim.set_damping(0.5, -1.0).is_err());
    assert!(sim.set_ground(Some(f64::NAN)).is_err());
}

#[test]
fn the_simulator_can_be_sent_to_another_thread() {
    fn send<T: Send + 'static>() {}
    send::<Simulator>();
}

/// An elastic state with displacements of a few percent of the model size.
fn excited(sim: &mut Simulator) {
    let r = sim.coordinates();
    let z: Vec<f64> = (0..r).map(|m| 0.3 * ((m as f64) * 1.7).sin()).collect();
    sim.set_elastic(&z, &vec![0.0; r]).unwrap();
    sim.set_rigid(Some([0.6, 0.4, 0.5]), [0.0; 3], [0.0; 3])
        .unwrap();
}

#[test]
fn point_queries_follow_the_ips_and_their_gradient() {
    let m = Arc::new(model());
    let mut sim = Simulator::new(m.clone(), SimulationOptions::default()).unwrap();
    // At rest every point is where it was (the frame at rest).
    let p = sim.point([0.3, 0.2, 0.7]).unwrap();
    for c in 0..3 {
        assert!((p.position[c] - [0.3, 0.2, 0.7][c]).abs() < 1e-12);
        assert!((p.f[c][c] - 1.0).abs() < 1e-12);
    }
    excited(&mut sim);
    let mut ips = vec![[0.0; 3]; sim.ip_count()];
    sim.ip_positions(&mut ips).unwrap();
    for k in [0, 7, 33] {
        let q = sim.point(m.ips.position[k]).unwrap();
        for (a, b) in q.position.iter().zip(&ips[k]) {
            assert!((a - b).abs() < 1e-9, "IP {k}");
        }
    }
    // F is the derivative of the position (central differences near an IP, within its
    // nearest-IP region).
    let x = m.ips.position[11];
    let h = 1e-5;
    let q = sim.point(x).unwrap();
    for j in 0..3 {
        let mut a = x;
        let mut b = x;
        a[j] += h;
        b[j] -= h;
        let (pa, pb) = (sim.point(a).unwrap(), sim.point(b).unwrap());
        for c in 0..3 {
            let fd = (pa.position[c] - pb.position[c]) / (2.0 * h);
            assert!(
                (fd - q.f[c][j]).abs() < 1e-6 * (1.0 + q.f[c][j].abs()),
                "F[{c}][{j}]"
            );
        }
    }
    // A binding gives the same answers as one-off queries.
    let rest: Vec<[f64; 3]> = (0..50)
        .map(|i| {
            let t = i as f64 / 50.0;
            [t, 1.0 - t, (7.0 * t).fract()]
        })
        .collect();
    let binding = sim.bind_points(&rest).unwrap();
    let mut out = vec![DeformedPoint::default(); rest.len()];
    sim.deform_points(&binding, &mut out).unwrap();
    for (x, got) in rest.iter().zip(&out) {
        assert_eq!(*got, sim.point(*x).unwrap());
    }
    assert!(sim.deform_points(&binding, &mut out[..3]).is_err());
}

#[test]
fn live_forces_grabs_and_reset() {
    let m = Arc::new(model());
    let opts = SimulationOptions {
        dt: 0.01,
        rayleigh: (1.0, 0.0),
        ..Default::default()
    };
    let mut sim = Simulator::new(m.clone(), opts).unwrap();
    // A persistent force accelerates the free body along it.
    sim.apply_force_at([0.5, 0.5, 0.5], [0.0, 0.0, 25.0])
        .unwrap();
    for _ in 0..10 {
        sim.step();
    }
    let z_after = sim.state().frame.translation[2];
    assert!(
        z_after > m.rigid.center_of_mass[2] + 1e-3,
        "pushed along +z"
    );
    sim.clear_forces();
    sim.reset();
    assert_eq!(sim.time(), 0.0);
    assert_eq!(sim.state().frame.translation, m.rigid.center_of_mass);
    // A grab pulls its point toward the target.
    let id = sim.grab([0.5, 0.5, 0.5]).unwrap();
    let (start, target) = sim.grab_point(id).unwrap();
    assert_eq!(start, target);
    let goal = [start[0], start[1] + 0.2, start[2]];
    sim.move_grab(id, goal).unwrap();
    for _ in 0..100 {
        sim.step();
    }
    let (now, _) = sim.grab_point(id).unwrap();
    assert!(now[1] - start[1] > 0.1, "lifted from {start:?} to {now:?}");
    sim.release(id).unwrap();
    assert!(sim.release(id).is_err());
}

#[test]
fn steps_are_deterministic_for_a_thread_count() {
    // Enough IPs for several parallel chunks of the force evaluation.
    let m = Arc::new(model_of(1200));
    let run = |threads| {
        let opts = SimulationOptions {
            dt: 0.01,
            gravity: [0.0, -9.81, 0.0],
            ground: Some(0.3),
            threads: Some(threads),
            ..Default::default()
        };
        let mut sim = Simulator::new(m.clone(), opts).unwrap();
        let id = sim.grab([0.2, 0.8, 0.4]).unwrap();
        for i in 0..20 {
            sim.move_grab(id, [0.2, 0.8 + 0.02 * i as f64, 0.4])
                .unwrap();
            sim.step();
        }
        sim.state()
    };
    let (a, b) = (run(2), run(2));
    assert_eq!(a, b);
    // The partial sums are the same fixed chunks added in order whether they run in parallel
    // or on the calling thread (one thread): the same result to the last bit.
    assert_eq!(run(1), a);
}
