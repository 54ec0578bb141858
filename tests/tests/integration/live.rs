//! The live runtime API on a real Q-GMLS model: a rubber cantilever grabbed at its tip, lifted,
//! released, swinging back and settling.

use std::sync::Arc;

use pienerf_runtime::sim::dynamics::{SimulationOptions, Simulator};
use pienerf_tests::box_model;
use pienerf_tests::cubature_fixtures::RUBBER;

#[test]
fn a_grabbed_tip_follows_the_target_then_swings_back_and_settles() {
    // 0.4 m cantilever along x, clamped on a 0.02 m stub (first bending mode ≈ 3 Hz).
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
        dt: 1.0 / 240.0,
        ..Default::default()
    };
    let mut sim = Simulator::new(Arc::new(b.model.clone()), opts).unwrap();
    sim.set_damping(3.0, 0.0).unwrap();
    let id = sim.grab([0.4, 0.05, 0.05]).unwrap();
    let (rest, _) = sim.grab_point(id).unwrap();
    let lift = 0.04;
    // Raise the target over 0.25 s, then hold it for 0.25 s.
    for i in 0..120 {
        let t = ((i + 1) as f64 / 60.0).min(1.0);
        sim.move_grab(id, [rest[0], rest[1] + lift * t, rest[2]])
            .unwrap();
        assert!(sim.step().converged);
    }
    let (held, target) = sim.grab_point(id).unwrap();
    let rise = held[1] - rest[1];
    assert!(
        rise > 0.8 * lift && rise < 1.05 * lift,
        "tip lifted {rise:.4} m toward {:.4} m",
        target[1] - rest[1]
    );
    sim.release(id).unwrap();
    // Follow the same material point after release.
    let point = sim.point([0.4, 0.05, 0.05]).unwrap().position;
    let offset = point[1] - held[1];
    let mut heights = Vec::new();
    for _ in 0..(3 * 240) {
        sim.step();
        heights.push(sim.point([0.4, 0.05, 0.05]).unwrap().position[1] - offset - rest[1]);
    }
    let lowest = heights.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        lowest < -0.2 * rise,
        "the tip overshoots below its rest height ({lowest:.4} m)"
    );
    let late = heights[heights.len() - 120..]
        .iter()
        .fold(0.0f64, |a, h| a.max(h.abs()));
    assert!(
        late < 0.15 * rise,
        "the swing decays: last 0.5 s within {late:.5} m of rest (lift {rise:.4} m)"
    );
    eprintln!("grab: lifted {rise:.4} m, overshoot {lowest:.4} m, final amplitude {late:.5} m");
}

/// Issue 18's stall: once a body rests on the ground its Newton steps must stay cheap. A free
/// rubber box dropped onto a floor with damping comes to rest, then rests for 10⁵ steps (500 s
/// of simulated time); the cost per step (Newton iterations, sub-steps) stays what it was when
/// it first settled, and every step converges.
#[test]
fn a_body_resting_on_the_ground_for_1e5_steps_keeps_a_steady_cost() {
    let b = box_model(
        [0.0, 0.0, 0.0],
        [0.2, 0.1, 0.1],
        0.025,
        RUBBER,
        |_| false,
        20,
        12,
    );
    let opts = SimulationOptions {
        dt: 0.005,
        gravity: [0.0, -9.81, 0.0],
        ground: Some(-0.002),
        rayleigh: (4.0, 0.0),
        ..Default::default()
    };
    let mut sim = Simulator::new(Arc::new(b.model.clone()), opts).unwrap();
    let windows = 10;
    let per_window = 10_000;
    let mut iterations = Vec::new();
    for w in 0..windows {
        let (mut it, mut substeps, mut unconverged) = (0, 0, 0);
        for _ in 0..per_window {
            let rep = sim.step();
            it += rep.newton_iterations;
            substeps += rep.substeps;
            unconverged += usize::from(!rep.converged);
        }
        let mean = it as f64 / per_window as f64;
        eprintln!(
            "window {w}: {mean:.2} iterations/step, {substeps} sub-steps, {unconverged} unconverged, KE {:.3e} J",
            sim.kinetic_energy()
        );
        if w > 0 {
            assert_eq!(unconverged, 0, "window {w}: unconverged steps at rest");
            assert_eq!(substeps, per_window, "window {w}: steps were split");
        }
        iterations.push(mean);
    }
    assert!(
        sim.kinetic_energy() < 1e-8,
        "at rest: KE {:.3e} J",
        sim.kinetic_energy()
    );
    let settled = iterations[1];
    let worst = iterations[1..].iter().copied().fold(0.0, f64::max);
    assert!(
        worst <= 1.25 * settled + 0.5,
        "iterations per step grew from {settled:.2} to {worst:.2}"
    );
    // Contact acts on the IPs (cell centres, 0.0125 m inside the surface): the lowest rests
    // on the floor, pressed in by far less than a millimetre.
    let mut xyz = vec![[0.0; 3]; sim.ip_count()];
    sim.ip_positions(&mut xyz).unwrap();
    let lowest = xyz.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
    assert!(
        (lowest + 0.002).abs() < 1e-3,
        "the lowest IP rests on the floor at y = -0.002 (at {lowest:.5})"
    );
}
