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
/// `RAYON_NUM_THREADS`.
pub fn embed_costs() {
    let path = std::env::var("PIENERF_SPOT_MODEL").expect("set PIENERF_SPOT_MODEL to a model");
    let model = Arc::new(ReducedModel::load(&path).unwrap());
    assert!(
        !model.cubature.ip_index.is_empty(),
        "the model needs a cubature"
    );
    let opts = SimulationOptions {
        dt: 1.0 / 240.0,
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
    let dragging = per_call(2000, || {
        i += 1;
        let t = i as f64 / 240.0;
        sim.move_grab(id, [ear[0], ear[1] + 0.2 * (3.0 * t).sin(), ear[2]])
            .unwrap();
        sim.step();
    });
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
