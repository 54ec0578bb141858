//! Contact (issue 18): proxies, static colliders, friction and contact between bodies, on a
//! small free rubber box (0.2 × 0.1 × 0.1 m, 128 IPs of 0.025 m, 6 elastic modes; its IP
//! centres, where the contact acts, lie 0.0125 m inside its faces).

use std::sync::Arc;

use pienerf_runtime::ReducedModel;
use pienerf_runtime::sim::collider::Collider;
use pienerf_runtime::sim::dynamics::{
    DEFAULT_CONTACT_DAMPING, MAX_PROXIES, SimulationOptions, Simulator,
};
use pienerf_runtime::sim::world::{BodyId, World};
use pienerf_tests::box_model;
use pienerf_tests::cubature_fixtures::RUBBER;

/// The box's largest edge, m: penetrations are compared with 2% of it.
const SIZE: f64 = 0.2;
const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

fn free_box(spacing: f64) -> Arc<ReducedModel> {
    let b = box_model(
        [0.0, 0.0, 0.0],
        [SIZE, 0.1, 0.1],
        spacing,
        RUBBER,
        |_| false,
        20,
        12,
    );
    Arc::new(b.model)
}

fn options(gravity: bool, ground: Option<f64>) -> SimulationOptions {
    SimulationOptions {
        dt: 0.005,
        gravity: if gravity { [0.0, -9.81, 0.0] } else { [0.0; 3] },
        ground,
        rayleigh: (4.0, 0.0),
        ..Default::default()
    }
}

/// Steps `n` times; returns the largest penetration seen and the mean Newton iterations of the
/// last `tail` steps. Every step must stay finite, and the last `tail` converge without
/// sub-steps (an impact's steps may be halved down to the last level by Newmark's energy check:
/// the penalty force switching on inside a step, see docs/CONTACT.md).
fn run(sim: &mut Simulator, n: usize, tail: usize) -> (f64, f64) {
    let (mut deepest, mut iterations) = (0.0f64, 0);
    for i in 0..n {
        let rep = sim.step();
        assert!(sim.kinetic_energy().is_finite(), "step {i} finite");
        deepest = deepest.max(sim.contact_report().max_penetration);
        if i >= n - tail {
            assert!(rep.converged && rep.substeps == 1, "step {i}: {rep:?}");
            iterations += rep.newton_iterations;
        }
    }
    (deepest, iterations as f64 / tail as f64)
}

/// The lowest signed distance of the IP centres from `shape`, m.
fn clearance(sim: &Simulator, shape: &Collider) -> f64 {
    let mut xyz = vec![[0.0; 3]; sim.ip_count()];
    sim.ip_positions(&mut xyz).unwrap();
    let s = sim.model().scale;
    xyz.iter()
        .map(|p| shape.distance(&(nalgebra::Vector3::from(*p) * s)).0)
        .fold(f64::INFINITY, f64::min)
}

/// A box dropped 5 cm onto the ground with friction comes to rest within 3 s (kinetic energy
/// below 1 µJ), presses in by less than 2% of its size, and resting steps (with friction)
/// take at most two Newton iterations (issue 18's goal: 1–2).
#[test]
fn a_dropped_box_comes_to_rest_on_the_ground() {
    let mut sim = Simulator::new(free_box(0.025), options(true, Some(-0.05))).unwrap();
    sim.set_friction(0.5).unwrap();
    let (deepest, resting) = run(&mut sim, 600, 100);
    eprintln!(
        "drop: deepest {deepest:.2e} m, KE {:.2e} J, {resting:.2} iterations/step at rest, {} contacts",
        sim.kinetic_energy(),
        sim.contact_report().contacts
    );
    assert!(deepest < 0.02 * SIZE, "penetration {deepest:.4} m");
    assert!(
        sim.kinetic_energy() < 1e-6,
        "KE {:.3e} J",
        sim.kinetic_energy()
    );
    assert!(resting <= 2.0, "{resting:.2} iterations per resting step");
    let rep = sim.contact_report();
    assert!(rep.contacts > 0 && rep.energy > 0.0, "{rep:?}");
}

/// Dropped onto a ball and onto a box, the body stays on top of them: no IP centre goes
/// deeper than 2% of the body's size.
#[test]
fn a_body_dropped_on_a_sphere_and_on_a_box_stays_above_them() {
    let shapes = [
        Collider::Sphere {
            center: [0.1, -0.3, 0.05],
            radius: 0.29,
        },
        Collider::Box {
            center: [0.1, -0.25, 0.05],
            half_extents: [0.05, 0.24, 0.3],
            rotation: IDENTITY,
        },
    ];
    for shape in shapes {
        let mut sim = Simulator::new(free_box(0.025), options(true, None)).unwrap();
        sim.set_colliders(&[shape]).unwrap();
        sim.set_friction(0.5).unwrap();
        let (deepest, _) = run(&mut sim, 400, 1);
        let lowest = clearance(&sim, &shape);
        let c = sim.state().frame.translation;
        eprintln!("{shape:?}: deepest {deepest:.2e} m, clearance {lowest:.2e} m, c {c:?}");
        assert!(
            deepest < 0.02 * SIZE,
            "{shape:?}: penetration {deepest:.4} m"
        );
        assert!(lowest > -0.02 * SIZE, "{shape:?}: an IP at {lowest:.4} m");
        assert!(
            c[1] > 0.0,
            "{shape:?}: the body rests on top (centre at {c:?})"
        );
    }
}

/// The total linear momentum of a world's bodies, kg·m/s.
fn total_momentum(world: &World) -> nalgebra::Vector3<f64> {
    (0..world.len())
        .map(|i| nalgebra::Vector3::from(world.body(BodyId(i)).linear_momentum()))
        .sum()
}

/// Two free bodies `model` thrown at each other without gravity, ground or friction: body a
/// at the origin with velocity `va`, body b at `pb` (m) with `vb` (m/s), stepped `steps` times
/// at `dt`. Returns the world, the relative momentum error, the steps in contact, the deepest
/// pair overlap seen (m), the Newton iterations of all steps and the most closing sub-steps of
/// a step; every state stays finite.
fn collide(
    model: &Arc<ReducedModel>,
    dt: f64,
    steps: usize,
    (va, pb, vb): ([f64; 3], [f64; 3], [f64; 3]),
) -> (World, f64, usize, f64, usize, usize) {
    let opts = SimulationOptions {
        dt,
        ..options(false, None)
    };
    let mut world = World::new();
    let (mut its, mut sub) = (0, 0);
    let a = world.add_body(Simulator::new(model.clone(), opts.clone()).unwrap());
    let b = world.add_body(Simulator::new(model.clone(), opts).unwrap());
    world.body_mut(a).set_rigid(None, va, [0.0; 3]).unwrap();
    world.body_mut(b).set_rigid(Some(pb), vb, [0.0; 3]).unwrap();
    let before = total_momentum(&world);
    let (mut touched, mut deepest) = (0, 0.0f64);
    for i in 0..steps {
        let rep = world.step().unwrap();
        touched += usize::from(rep.pair_penetration > 0.0);
        deepest = deepest.max(rep.pair_penetration);
        its += rep.newton_iterations;
        sub = sub.max(rep.closing_substeps);
        let finite = (0..world.len()).all(|k| world.body(BodyId(k)).kinetic_energy().is_finite());
        assert!(finite, "step {i} is not finite");
    }
    let error = (total_momentum(&world) - before).norm() / before.norm();
    (world, error, touched, deepest, its, sub)
}

/// Two free boxes meet head on, and off centre (offset by half their height and depth, so
/// that they also spin), without gravity, ground or friction: the collision reverses the
/// slower box, and the total linear momentum is kept within issue 18's 1%.
#[test]
fn two_free_bodies_colliding_conserve_momentum() {
    let model = free_box(0.025);
    let mass = model.rigid.mass;
    for (name, pb) in [
        ("head on", [0.4, 0.05, 0.05]),
        ("off centre", [0.4, 0.1, 0.1]),
    ] {
        let throw = ([1.5, 0.0, 0.0], pb, [-0.5, 0.0, 0.0]);
        let (world, error, touched, deepest, _, _) = collide(&model, 0.001, 1000, throw);
        let vb = world.body(BodyId(1)).linear_momentum()[0] / mass;
        let spin = world.body(BodyId(1)).kinetic_energy() - 0.5 * mass * vb * vb;
        eprintln!(
            "{name}: momentum error {:.2e}%, {touched} steps in contact, deepest {deepest:.2e} m, \
             vb {vb:.3} m/s, other KE {spin:.2e} J",
            100.0 * error
        );
        assert!(touched > 0, "{name}: the boxes met");
        assert!(
            vb > 0.0,
            "{name}: the slower box was pushed back ({vb} m/s)"
        );
        assert!(error < 0.01, "{name}: momentum error {:.3}%", 100.0 * error);
    }
}

/// Two 0.2 m cubes closing at 10 m/s at dt = 1/30 (a cube size every 0.6 step) bounce off
/// each other instead of passing through: afterwards they separate, overlapped by less than
/// 2% of their size at the deepest, and keep their total momentum within 1%.
#[test]
fn fast_bodies_bounce_instead_of_tunnelling() {
    let model = Arc::new(pienerf_tests::free_rubber_cube());
    let throw = ([6.0, 0.0, 0.0], [0.6, 0.1, 0.1], [-4.0, 0.0, 0.0]);
    let (world, error, touched, deepest, iterations, substeps) =
        collide(&model, 1.0 / 30.0, 30, throw);
    let x = |i: usize| world.body(BodyId(i)).state().frame.translation[0];
    let v = |i: usize| world.body(BodyId(i)).linear_momentum()[0] / model.rigid.mass;
    eprintln!(
        "10 m/s: momentum error {:.2e}%, {touched} steps in contact, deepest {deepest:.2e} m, \
         x {:.3} {:.3} m, v {:.3} {:.3} m/s, {iterations} iterations, {substeps} sub-steps",
        100.0 * error,
        x(0),
        x(1),
        v(0),
        v(1)
    );
    assert!(touched > 0, "the cubes met");
    assert!(x(0) < x(1) && v(0) < v(1), "the cubes bounced apart");
    assert!(deepest < 0.02 * 0.2, "overlap {deepest:.4} m");
    assert!(error < 0.01, "momentum error {:.3}%", 100.0 * error);
}

/// A box sliding at 1 m/s on the ground stops within 0.5 s with μ = 0.5 (Coulomb: 0.2 s), and
/// keeps its tangential momentum within 1% with μ = 0.
#[test]
fn friction_stops_a_sliding_body_and_no_friction_keeps_it_sliding() {
    for mu in [0.5, 0.0] {
        let opts = SimulationOptions {
            rayleigh: (0.0, 0.0),
            ..options(true, Some(0.0120))
        };
        let mut sim = Simulator::new(free_box(0.025), opts).unwrap();
        sim.set_friction(mu).unwrap();
        run(&mut sim, 40, 1);
        let m = sim.model().rigid.mass;
        sim.set_rigid(None, [1.0, 0.0, 0.0], [0.0; 3]).unwrap();
        run(&mut sim, 100, 1);
        let v = sim.linear_momentum()[0] / m;
        eprintln!("μ = {mu}: sliding speed after 0.5 s {v:.4} m/s");
        if mu > 0.0 {
            assert!(v.abs() < 0.02, "μ = {mu}: still sliding at {v} m/s");
        } else {
            assert!((v - 1.0).abs() < 0.01, "μ = 0: slowed to {v} m/s");
        }
    }
}

/// The normal dashpots (docs/CONTACT.md): without them (ζ = 0) a box resting on the ground keeps
/// bouncing on its contact stiffness (undamped micro-oscillation, steps that need more Newton
/// iterations); with the default ratio the bouncing dies out. A negative ratio is refused.
#[test]
fn contact_damping_stops_a_resting_body_bouncing_on_its_contact_springs() {
    let mut results = Vec::new();
    for zeta in [0.0, DEFAULT_CONTACT_DAMPING] {
        let mut sim = Simulator::new(free_box(0.025), options(true, Some(-0.05))).unwrap();
        sim.set_friction(0.5).unwrap();
        sim.set_contact_damping(zeta).unwrap();
        let (_, iterations) = run(&mut sim, 600, 100);
        let ke = sim.kinetic_energy();
        eprintln!("ζ = {zeta}: KE {ke:.2e} J after 3 s, {iterations:.2} iterations/step at rest");
        results.push((ke, iterations));
    }
    let ((ke0, it0), (ke1, it1)) = (results[0], results[1]);
    assert!(
        ke1 < 1e-3 * ke0,
        "KE {ke0:.2e} J undamped, {ke1:.2e} J damped"
    );
    assert!(it1 < it0, "{it0:.2} iterations undamped, {it1:.2} damped");
    let mut sim = Simulator::new(free_box(0.025), options(true, Some(-0.05))).unwrap();
    assert!(sim.set_contact_damping(-0.1).is_err());
    assert!(sim.set_contact_damping(f64::NAN).is_err());
}

/// Steps of the stress run: 10⁴ took over two minutes on the 2-core machine (impacts at
/// dt = 1/30 are halved down to 16 sub-steps by the energy check), past the test budget.
const STRESS_STEPS: usize = 1_000;

/// [`STRESS_STEPS`] steps at dt = 1/30 of a body thrown at 5 m/s at a ball on the ground under gravity,
/// spinning, with friction and a large force for the first 200 steps: every state stays
/// finite.
#[test]
fn a_fast_body_at_dt_one_thirtieth_stays_finite() {
    let opts = SimulationOptions {
        dt: 1.0 / 30.0,
        ..options(true, Some(-0.2))
    };
    let mut sim = Simulator::new(free_box(0.025), opts).unwrap();
    sim.set_colliders(&[Collider::Sphere {
        center: [0.6, -0.2, 0.05],
        radius: 0.1,
    }])
    .unwrap();
    sim.set_friction(0.3).unwrap();
    sim.set_rigid(None, [5.0, 1.0, 0.0], [0.0, 0.0, 3.0])
        .unwrap();
    sim.apply_force_at([0.2, 0.1, 0.1], [0.0, 300.0, 50.0])
        .unwrap();
    for i in 0..STRESS_STEPS {
        if i == 200 {
            sim.clear_forces();
        }
        sim.step();
        let s = sim.state();
        let finite =
            s.z.iter()
                .chain(&s.frame.translation)
                .all(|v| v.is_finite());
        assert!(finite, "step {i} is not finite");
    }
}

/// The proxies are the surface IPs of a coarse box (all 104 of its 128 IPs that have a face
/// outside), and at most [`MAX_PROXIES`] of a fine one's.
#[test]
fn the_proxy_count_is_bounded() {
    let coarse = Simulator::new(free_box(0.025), options(false, None)).unwrap();
    assert_eq!(coarse.proxy_count(), 8 * 4 * 4 - 6 * 2 * 2);
    let fine = Simulator::new(free_box(0.01), options(false, None)).unwrap();
    eprintln!("proxies: {} of {} IPs", fine.proxy_count(), fine.ip_count());
    assert_eq!(fine.proxy_count(), MAX_PROXIES);
}

/// Contact with colliders and friction stays bit-identical across thread counts.
#[test]
fn contact_steps_are_deterministic_across_thread_counts() {
    let model = free_box(0.025);
    let states: Vec<_> = [1, 2]
        .into_iter()
        .map(|threads| {
            let opts = SimulationOptions {
                threads: Some(threads),
                ..options(true, Some(-0.02))
            };
            let mut sim = Simulator::new(model.clone(), opts).unwrap();
            sim.set_colliders(&[Collider::Sphere {
                center: [0.2, -0.02, 0.05],
                radius: 0.05,
            }])
            .unwrap();
            sim.set_friction(0.4).unwrap();
            sim.set_rigid(None, [0.3, 0.0, 0.1], [0.0, 1.0, 0.0])
                .unwrap();
            run(&mut sim, 150, 1);
            sim.state()
        })
        .collect();
    assert_eq!(states[0], states[1]);
}
