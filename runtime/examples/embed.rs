//! Embedding the runtime in a host loop: load a model, grab a point and drag it, step, query.
//!
//! ```sh
//! cargo run --release -p pienerf-precompute -- build data/spot/spot_triangulated.obj -o out/spot.h5
//! cargo run --release -p pienerf-runtime --example embed -- out/spot.pien
//! ```

use std::sync::Arc;

use pienerf_runtime::ReducedModel;
use pienerf_runtime::sim::dynamics::{SimulationOptions, Simulator};

fn main() -> std::process::ExitCode {
    let path = std::env::args().nth(1).unwrap_or("out/spot.pien".into());
    match run(&path) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(path: &str) -> Result<(), pienerf_runtime::Error> {
    let model = Arc::new(ReducedModel::load(path)?);
    let opts = SimulationOptions {
        dt: 1.0 / 240.0,
        ..SimulationOptions::default()
    };
    let mut sim = Simulator::new(model.clone(), opts)?;
    let ear = model.ips.position[model.ips.len() / 2]; // any rest point (scene units)
    let grab = sim.grab(ear)?;
    for frame in 0..60 {
        let lift = 0.1 * (frame as f64 / 60.0);
        sim.move_grab(grab, [ear[0], ear[1] + lift, ear[2]])?;
        sim.step();
    }
    let now = sim.point(ear)?;
    println!(
        "after {:.3} s the point at {ear:.3?} is at {:.3?}, F₁₁ = {:.4}",
        sim.time(),
        now.position,
        now.f[1][1]
    );
    Ok(())
}
