//! The cost of each call of the live runtime API on Spot, as a host loop makes them.

use std::sync::Arc;
use std::time::Instant;

use pienerf_runtime::ReducedModel;
use pienerf_runtime::sim::dynamics::{DeformedPoint, SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::Quadrature;

/// Mean seconds per call of `f` over `n` calls.
fn per_call(n: usize, mut f: impl FnMut()) -> f64 {
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    t.elapsed().as_secs_f64() / n as f64
}

/// Microseconds per call of step (free flight and while dragging), move_grab, grab/release,
/// ip_positions, point, bind_points and deform_points on `$PIENERF_SPOT_MODEL` (a model with a
/// cubature, e.g. `build … --modes 36 --cubature 300`), r = 30 cubature forces. Thread count:
/// `RAYON_NUM_THREADS`; `PIENERF_EXACT_NEWTON` (set: a new tangent every iteration) and
/// `PIENERF_GRAB_K` (grab stiffness, N/m) override the defaults.
pub fn embed_costs() {
    let path = std::env::var("PIENERF_SPOT_MODEL").expect("set PIENERF_SPOT_MODEL to a model");
    let model = Arc::new(ReducedModel::load(&path).unwrap());
    assert!(
        !model.cubature.ip_index.is_empty(),
        "the model needs a cubature"
    );
    let newton = pienerf_runtime::sim::newton::NewtonOptions {
        reuse_tangent: std::env::var("PIENERF_EXACT_NEWTON").is_err(),
        ..Default::default()
    };
    let opts = SimulationOptions {
        dt: 1.0 / 240.0,
        newton,
        grab_stiffness: std::env::var("PIENERF_GRAB_K")
            .ok()
            .and_then(|v| v.parse().ok()),
        modes: Some(30.min(model.modes.count() - model.modes.rigid_modes)),
        quadrature: Quadrature::Weighted {
            ips: model.cubature.ip_index.clone(),
            weights: model.cubature.weight.clone(),
        },
        ..SimulationOptions::default()
    };
    let mut sim = Simulator::new(model.clone(), opts).unwrap();
    let n = model.ips.len();
    println!(
        "{path}: {n} IPs, r = {}, {} cubature points, RAYON_NUM_THREADS={:?}",
        sim.coordinates(),
        model.cubature.ip_index.len(),
        std::env::var("RAYON_NUM_THREADS").ok()
    );
    let ear = model.ips.position[n / 3];
    sim.apply_force_at(ear, [0.0, 50.0, 0.0]).unwrap();
    let free = per_call(2000, || {
        sim.step();
    });
    sim.clear_forces();
    let id = sim.grab(ear).unwrap();
    let mut i = 0;
    let (mut iterations, mut substeps, mut rejections) = (0, 0, 0);
    let dragging = per_call(2000, || {
        i += 1;
        let t = i as f64 / 240.0;
        sim.move_grab(id, [ear[0], ear[1] + 0.2 * (3.0 * t).sin(), ear[2]])
            .unwrap();
        let rep = sim.step();
        iterations += rep.newton_iterations;
        substeps += rep.substeps;
        rejections += rep.energy_rejections;
    });
    println!(
        "dragging: {:.2} Newton iterations, {:.2} sub-steps, {rejections} energy rejections per 2000 steps",
        iterations as f64 / 2000.0,
        substeps as f64 / 2000.0
    );
    let moving = per_call(100_000, || {
        sim.move_grab(id, ear).unwrap();
    });
    sim.release(id).unwrap();
    let grab_release = per_call(200, || {
        let g = sim.grab(ear).unwrap();
        sim.release(g).unwrap();
    });
    let mut xyz = vec![[0.0; 3]; n];
    let positions = per_call(500, || sim.ip_positions(&mut xyz).unwrap());
    let point = per_call(500, || {
        sim.point(ear).unwrap();
    });
    let rest: Vec<[f64; 3]> = model.ips.position.iter().step_by(10).copied().collect();
    let bind = per_call(20, || {
        sim.bind_points(&rest).unwrap();
    });
    let binding = sim.bind_points(&rest).unwrap();
    let mut out = vec![DeformedPoint::default(); rest.len()];
    let deform = per_call(200, || sim.deform_points(&binding, &mut out).unwrap());
    let us = |s: f64| s * 1e6;
    println!("step, a live force          {:10.1} µs", us(free));
    println!("step + move_grab, dragging  {:10.1} µs", us(dragging));
    println!("move_grab                   {:10.3} µs", us(moving));
    println!("grab + release              {:10.1} µs", us(grab_release));
    println!("ip_positions ({n} IPs)     {:10.1} µs", us(positions));
    println!("point (one query)           {:10.1} µs", us(point));
    println!("bind_points ({} points)   {:10.1} µs", rest.len(), us(bind));
    println!(
        "deform_points ({} points) {:10.1} µs",
        rest.len(),
        us(deform)
    );
}

/// The drop scene of issue 18 on `$PIENERF_SPOT_MODEL` (cubature forces, all modes): Spot
/// falls onto a floor at y = −1 and rests there; every `$PIENERF_SOAK_EVERY` (default 250) of
/// `$PIENERF_SOAK_STEPS` (default 5000) steps it prints the rate and the Newton statistics;
/// `$PIENERF_SOAK_DAMPING` sets the mass-proportional damping α (1/s, default 0).
pub fn contact_soak() {
    let path = std::env::var("PIENERF_SPOT_MODEL").expect("set PIENERF_SPOT_MODEL to a model");
    let env = |k: &str, d: usize| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (steps, every) = (
        env("PIENERF_SOAK_STEPS", 5000),
        env("PIENERF_SOAK_EVERY", 250),
    );
    let damping: f64 = std::env::var("PIENERF_SOAK_DAMPING")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let model = Arc::new(ReducedModel::load(&path).unwrap());
    let opts = SimulationOptions {
        dt: 0.005,
        gravity: [0.0, -9.8, 0.0],
        ground: Some(-1.0),
        rayleigh: (damping, 0.0),
        quadrature: Quadrature::Weighted {
            ips: model.cubature.ip_index.clone(),
            weights: model.cubature.weight.clone(),
        },
        ..SimulationOptions::default()
    };
    let mut sim = Simulator::new(model, opts).unwrap();
    let mut t = Instant::now();
    let (mut it, mut sub, mut rej, mut unconv) = (0, 0, 0, 0);
    let mut contacts;
    for step in 1..=steps {
        let rep = sim.step();
        it += rep.newton_iterations;
        sub += rep.substeps;
        rej += rep.energy_rejections;
        unconv += usize::from(!rep.converged);
        contacts = rep.contacts;
        if step % every == 0 {
            let s = t.elapsed().as_secs_f64();
            println!(
                "steps {:5}..{step:5}: {:8.1} steps/s, {:.2} iterations, {:.2} sub-steps, {rej} energy rejections, {unconv} unconverged, {contacts} contacts, KE {:.3e} J",
                step + 1 - every,
                every as f64 / s,
                it as f64 / every as f64,
                sub as f64 / every as f64,
                sim.kinetic_energy()
            );
            (it, sub, rej, unconv) = (0, 0, 0, 0);
            t = Instant::now();
        }
    }
}
