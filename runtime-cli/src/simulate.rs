//! `pienerf-runtime simulate`: step a reduced model and write its trajectory.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use pienerf_runtime::io::trajectory::{self, Trajectory};
use pienerf_runtime::sim::collider::Collider;
use pienerf_runtime::sim::dynamics::{Integrator, Poke, SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::Quadrature;
use pienerf_runtime::sim::material::MaterialModel;
use pienerf_runtime::sim::newton::NewtonOptions;
use pienerf_runtime::{Error, ReducedModel};

use crate::ground::{self, GroundArg};

/// Which IPs carry the nonlinear forces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ForceSet {
    /// The model's cubature points (the default when the model has them).
    Cubature,
    /// Every integration point.
    AllIps,
}

#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Model file (.h5 or .pien).
    #[arg(required_unless_present = "scene_file")]
    pub model: Option<PathBuf>,
    /// Run a scene file instead (docs/SCENES.md): every setting comes from the file, the
    /// output is a folder with one trajectory per object.
    #[arg(long, conflicts_with = "model")]
    pub scene_file: Option<PathBuf>,
    /// Trajectory file to write (HDF5, see docs/FORMAT.md); with --scene-file a folder.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Number of time steps.
    #[arg(long, default_value_t = 240)]
    pub steps: usize,
    /// Time step, s.
    #[arg(long, default_value_t = 1.0 / 120.0)]
    pub dt: f64,
    /// Time integrator.
    #[arg(long, default_value = "newmark", value_parser = parse_integrator)]
    pub integrator: Integrator,
    /// Gravity, m/s², world axes (default: none).
    #[arg(long, num_args = 3, value_names = ["GX", "GY", "GZ"], allow_negative_numbers = true)]
    pub gravity: Option<Vec<f64>>,
    /// A ground plane y = Y (scene units, normal +y), penalty contact on the IPs, or `none`
    /// [default: the model's capture ground, if it has one].
    #[arg(long, allow_negative_numbers = true, value_parser = ground::parse)]
    pub ground: Option<GroundArg>,
    /// A static sphere collider at X Y Z of radius R (scene units); repeatable.
    #[arg(long, num_args = 4, value_names = ["X", "Y", "Z", "R"], allow_negative_numbers = true, action = clap::ArgAction::Append)]
    pub sphere: Vec<f64>,
    /// A static axis-aligned box collider at X Y Z with half extents HX HY HZ (scene units);
    /// repeatable.
    #[arg(long = "box", num_args = 6, value_names = ["X", "Y", "Z", "HX", "HY", "HZ"], allow_negative_numbers = true, action = clap::ArgAction::Append)]
    pub boxes: Vec<f64>,
    /// Regularised Coulomb friction coefficient of every contact.
    #[arg(long, default_value_t = 0.0)]
    pub friction: f64,
    /// Damping ratio of the normal dashpots of contact with the ground and the colliders
    /// (0: elastic contact; 1: a body's bounce on its contact stiffness critically damped).
    #[arg(long, default_value_t = pienerf_runtime::sim::dynamics::DEFAULT_CONTACT_DAMPING)]
    pub contact_damping: f64,
    /// A force FX FY FZ (N, world) at rest point X Y Z (scene units) for T0 ≤ t < T1 (s); repeatable.
    #[arg(long, num_args = 8, value_names = ["X", "Y", "Z", "FX", "FY", "FZ", "T0", "T1"], allow_negative_numbers = true, action = clap::ArgAction::Append)]
    pub poke: Vec<f64>,
    /// Constitutive model.
    #[arg(long, default_value = "neo-hookean", value_parser = parse_material)]
    pub material: MaterialModel,
    /// IPs carrying the nonlinear forces (default: cubature when the model has it).
    #[arg(long, value_enum)]
    pub forces: Option<ForceSet>,
    /// Use only the first R elastic modes.
    #[arg(long)]
    pub modes: Option<usize>,
    /// Rayleigh damping C = α M + β K: α (1/s) and β (s).
    #[arg(long, num_args = 2, value_names = ["ALPHA", "BETA"], default_values_t = [0.0, 0.002])]
    pub damping: Vec<f64>,
    /// Initial centre of mass (scene units) of a free body (default: at rest).
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
    pub position: Option<Vec<f64>>,
    /// Initial velocity of a free body, m/s.
    #[arg(long, num_args = 3, value_names = ["VX", "VY", "VZ"], allow_negative_numbers = true)]
    pub velocity: Option<Vec<f64>>,
    /// Initial angular velocity of a free body, rad/s.
    #[arg(long, num_args = 3, value_names = ["WX", "WY", "WZ"], allow_negative_numbers = true)]
    pub spin: Option<Vec<f64>>,
    /// Newton tolerance on the residual relative to the step's initial residual.
    #[arg(long, default_value_t = 1e-8)]
    pub tolerance: f64,
    /// Newton iteration limit per step.
    #[arg(long, default_value_t = 30)]
    pub max_iterations: usize,
    /// Rebuild the tangent at every Newton iteration (default: keep it across iterations and
    /// steps while they converge fast, a modified Newton method with the same tolerance).
    #[arg(long)]
    pub exact_newton: bool,
    /// Store every N-th step in the trajectory (the first and last are always stored).
    #[arg(long, default_value_t = 1)]
    pub frame_every: usize,
    /// Print a JSON summary on standard output.
    #[arg(long)]
    pub json: bool,
}

fn parse_integrator(s: &str) -> Result<Integrator, String> {
    s.parse()
}

fn parse_material(s: &str) -> Result<MaterialModel, String> {
    s.parse()
}

fn vec3(v: &Option<Vec<f64>>) -> Option<[f64; 3]> {
    v.as_ref().map(|v| [v[0], v[1], v[2]])
}

fn bad(model: &std::path::Path, reason: impl Into<String>) -> anyhow::Error {
    Error::invalid(model, reason).into()
}

impl SimulateArgs {
    /// The model file (given unless `--scene-file` is).
    pub fn model_path(&self) -> &Path {
        self.model.as_deref().unwrap_or(Path::new(""))
    }
}

fn options(args: &SimulateArgs, model: &ReducedModel) -> anyhow::Result<SimulationOptions> {
    let path = args.model_path();
    if !(args.dt.is_finite() && args.dt > 0.0) {
        return Err(bad(
            path,
            format!("--dt {} is not a positive number", args.dt),
        ));
    }
    if args.frame_every == 0 {
        return Err(bad(path, "--frame-every must be at least 1"));
    }
    let quadrature = match args.forces {
        Some(ForceSet::AllIps) => Quadrature::AllIps,
        Some(ForceSet::Cubature) if model.cubature.ip_index.is_empty() => {
            return Err(bad(
                path,
                "--forces cubature: the model has no cubature points (build it with --cubature N)",
            ));
        }
        None if model.cubature.ip_index.is_empty() => Quadrature::AllIps,
        _ => Quadrature::Weighted {
            ips: model.cubature.ip_index.clone(),
            weights: model.cubature.weight.clone(),
        },
    };
    let pokes = args
        .poke
        .chunks_exact(8)
        .map(|p| Poke {
            point: [p[0], p[1], p[2]],
            force: [p[3], p[4], p[5]],
            t0: p[6],
            t1: p[7],
        })
        .collect();
    let finite = args
        .gravity
        .iter()
        .flatten()
        .chain(&args.damping)
        .all(|v| v.is_finite());
    if !finite || args.damping.iter().any(|&d| d < 0.0) {
        return Err(bad(
            path,
            "gravity, ground and damping must be finite (damping ≥ 0)",
        ));
    }
    Ok(SimulationOptions {
        dt: args.dt,
        integrator: args.integrator,
        gravity: vec3(&args.gravity).unwrap_or([0.0; 3]),
        ground: ground::floor(args.ground, model, None).height,
        pokes,
        material: args.material,
        rayleigh: (args.damping[0], args.damping[1]),
        modes: args.modes,
        quadrature,
        newton: NewtonOptions {
            tolerance: args.tolerance,
            max_iterations: args.max_iterations,
            reuse_tangent: !args.exact_newton,
            ..NewtonOptions::default()
        },
        ..SimulationOptions::default()
    })
}

/// Runs the command on a loaded model.
pub fn run(args: SimulateArgs, model: ReducedModel) -> anyhow::Result<()> {
    let opts = options(&args, &model)?;
    let floor = ground::floor(args.ground, &model, None);
    let integrator = opts.integrator;
    let mut sim =
        Simulator::new(Arc::new(model), opts).map_err(|e| bad(args.model_path(), e.to_string()))?;
    sim.set_rigid(
        vec3(&args.position),
        vec3(&args.velocity).unwrap_or([0.0; 3]),
        vec3(&args.spin).unwrap_or([0.0; 3]),
    )
    .map_err(|e| bad(args.model_path(), e.to_string()))?;
    let scale = sim.model().scale;
    let mut all = colliders(&args, scale);
    all.extend(floor.colliders(scale));
    sim.set_colliders(&all)
        .and_then(|()| sim.set_friction(args.friction))
        .and_then(|()| sim.set_contact_damping(args.contact_damping))
        .map_err(|e| bad(args.model_path(), e.to_string()))?;
    let mut traj = Trajectory {
        model: args.model_path().display().to_string(),
        integrator: integrator.name().into(),
        dt: args.dt,
        ..Default::default()
    };
    let record = |sim: &Simulator, traj: &mut Trajectory| {
        traj.time.push(sim.time());
        traj.states.push(sim.state());
        traj.kinetic_energy.push(sim.kinetic_energy());
        traj.elastic_energy.push(sim.elastic_energy());
    };
    record(&sim, &mut traj);
    let bar = progress(args.steps as u64, args.json);
    let (mut iterations, mut unconverged, mut regularized, mut tangents) = (0usize, 0, 0, 0usize);
    let mut max_disp = 0.0f64;
    let (mut contacts, mut max_contacts, mut max_penetration) = (0usize, 0usize, 0.0f64);
    let start = Instant::now();
    let mut stepping = 0.0;
    for step in 1..=args.steps {
        let t = Instant::now();
        let rep = sim.step();
        stepping += t.elapsed().as_secs_f64();
        iterations += rep.newton_iterations;
        unconverged += usize::from(!rep.converged);
        regularized += usize::from(rep.regularized);
        tangents += rep.tangent_evaluations;
        let contact = sim.contact_report();
        contacts += contact.contacts;
        max_contacts = max_contacts.max(contact.contacts);
        max_penetration = max_penetration.max(contact.max_penetration);
        if let Some(what) = non_finite(&sim) {
            anyhow::bail!(
                "simulation blew up at step {step} (t = {:.6} s): non-finite state ({what}); \
                 nothing written; try a smaller --dt, more --max-iterations or smaller forces",
                sim.time()
            );
        }
        if step % args.frame_every == 0 || step == args.steps {
            max_disp = max_disp.max(sim.max_elastic_displacement());
            record(&sim, &mut traj);
        }
        bar.inc(1);
    }
    let seconds = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    trajectory::write(&args.output, &traj).with_context(|| "writing the trajectory")?;
    let final_energy = sim.kinetic_energy() + sim.elastic_energy();
    // The stepping rate counts only `Simulator::step`, not recording frames or the progress bar.
    let steps_per_second = args.steps as f64 / stepping.max(1e-12);
    let mean_iterations = iterations as f64 / args.steps.max(1) as f64;
    if args.json {
        let v = serde_json::json!({
            "steps": args.steps,
            "dt": args.dt,
            "integrator": integrator.name(),
            "material": format!("{:?}", args.material),
            "elastic_modes": sim.coordinates(),
            "force_points": sim.forces().point_count(),
            "free_body": sim.is_free(),
            "seconds": seconds,
            "seconds_stepping": stepping,
            "steps_per_second": steps_per_second,
            "newton_iterations_mean": mean_iterations,
            "unconverged_steps": unconverged,
            "tangent_evaluations": tangents,
            "regularized_steps": regularized,
            "max_displacement": max_disp,
            "final_energy": final_energy,
            "final_kinetic_energy": sim.kinetic_energy(),
            "final_elastic_energy": sim.elastic_energy(),
            "contact_proxies": sim.proxy_count(),
            "contacts_mean": contacts as f64 / args.steps.max(1) as f64,
            "contacts_max": max_contacts,
            "max_penetration_m": max_penetration,
            "contact_energy_j": sim.contact_report().energy,
            "frames": traj.len(),
            "ground": floor.height,
            "ground_source": floor.source,
            "output": args.output.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{} steps in {seconds:.2} s ({steps_per_second:.1} steps/s, {mean_iterations:.2} Newton iterations/step, {unconverged} unconverged); max displacement {max_disp:.4e} m; final energy {final_energy:.6e} J; wrote {} ({} frames)",
            args.steps,
            args.output.display(),
            traj.len()
        );
    }
    Ok(())
}

/// The `--sphere` and `--box` colliders in metres (`scale` metres per scene unit).
fn colliders(args: &SimulateArgs, scale: f64) -> Vec<Collider> {
    let m = |v: &[f64]| [v[0] * scale, v[1] * scale, v[2] * scale];
    let spheres = args.sphere.chunks_exact(4).map(|v| Collider::Sphere {
        center: m(v),
        radius: v[3] * scale,
    });
    let boxes = args.boxes.chunks_exact(6).map(|v| Collider::Box {
        center: m(v),
        half_extents: m(&v[3..]),
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    });
    spheres.chain(boxes).collect()
}

/// What part of the simulator's state after a step is not finite (`None`: all finite).
pub fn non_finite(sim: &Simulator) -> Option<&'static str> {
    let state = sim.state();
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    [
        ("modal coordinates", finite(&state.z)),
        ("translation", finite(&state.frame.translation)),
        ("rotation", finite(&state.frame.rotation)),
        ("time", sim.time().is_finite()),
        ("kinetic energy", sim.kinetic_energy().is_finite()),
        ("elastic energy", sim.elastic_energy().is_finite()),
    ]
    .into_iter()
    .find_map(|(what, ok)| (!ok).then_some(what))
}

fn progress(len: u64, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "simulate [{bar:40}] {pos}/{len} steps {per_sec} eta {eta}",
        )
        .expect("progress template")
        .progress_chars("=> "),
    );
    bar
}
