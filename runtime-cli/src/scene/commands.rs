//! `simulate --scene-file`, `render --scene-file`: run a scene and write one trajectory per
//! object, or render it from its named cameras as GIFs.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use pienerf_runtime::Error;
use pienerf_runtime::io::trajectory::{self, Trajectory};
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::{Image, output};

use super::draw::{SceneDrawer, camera};
use super::runner::SceneRun;
use super::{Scene, SceneObject};

/// What a finished run measured.
struct RunSummary {
    seconds: f64,
    newton_iterations: usize,
    unconverged: usize,
    max_contacts: usize,
}

/// Runs `scene` to its end, calling `record(step, run)` after every step whose index `frame`
/// says to keep (and once before the first step, with index 0). Fails on a non-finite state.
fn run_scene(
    scene: &Scene,
    keep: impl Fn(usize) -> bool,
    mut record: impl FnMut(&SceneRun),
) -> anyhow::Result<RunSummary> {
    let mut run = SceneRun::new(scene)?;
    record(&run);
    let start = Instant::now();
    let mut s = RunSummary {
        seconds: 0.0,
        newton_iterations: 0,
        unconverged: 0,
        max_contacts: 0,
    };
    for step in 1..=scene.steps {
        let rep = run.step()?;
        s.newton_iterations += rep.newton_iterations;
        s.unconverged += rep.unconverged;
        s.max_contacts = s.max_contacts.max(rep.contacts);
        if let Some((i, what)) = run.non_finite() {
            anyhow::bail!(
                "{}: the simulation blew up at step {step} (t = {:.6} s): object[{i}] ({}) has a \
                 non-finite {what}; nothing written; try a smaller dt or smaller loads",
                scene.path.display(),
                run.time(),
                scene.objects[i].name
            );
        }
        if keep(step) {
            record(&run);
        }
    }
    s.seconds = start.elapsed().as_secs_f64();
    Ok(s)
}

/// `simulate --scene-file SCENE -o DIR`: writes `DIR/<object name>.h5` for every object.
pub fn simulate(scene_path: &Path, out_dir: &Path, json: bool) -> anyhow::Result<()> {
    let scene = super::load(scene_path)?;
    if out_dir.exists() && !out_dir.is_dir() {
        return Err(Error::invalid(out_dir, "the scene's output must be a directory").into());
    }
    let mut trajs: Vec<Trajectory> = scene
        .objects
        .iter()
        .map(|o| Trajectory {
            model: o.model_path.display().to_string(),
            integrator: scene.integrator.name().into(),
            dt: scene.dt,
            ..Default::default()
        })
        .collect();
    let mut max_disp = vec![0.0f64; scene.objects.len()];
    let every = scene.frame_every;
    let summary = run_scene(
        &scene,
        |step| step % every == 0 || step == scene.steps,
        |run| {
            for (i, (t, d)) in trajs.iter_mut().zip(&mut max_disp).enumerate() {
                let sim = run.body(i);
                t.time.push(sim.time());
                t.states.push(sim.state());
                t.kinetic_energy.push(sim.kinetic_energy());
                t.elastic_energy.push(sim.elastic_energy());
                *d = d.max(sim.max_elastic_displacement());
            }
        },
    )?;
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let paths: Vec<PathBuf> = scene
        .objects
        .iter()
        .map(|o| out_dir.join(format!("{}.h5", o.name)))
        .collect();
    for (p, t) in paths.iter().zip(&trajs) {
        trajectory::write(p, t).with_context(|| format!("writing {}", p.display()))?;
    }
    report(&scene, &summary, &trajs, &max_disp, &paths, json)
}

fn report(
    scene: &Scene,
    s: &RunSummary,
    trajs: &[Trajectory],
    max_disp: &[f64],
    paths: &[PathBuf],
    json: bool,
) -> anyhow::Result<()> {
    let last = |v: &[f64]| v.last().copied().unwrap_or(0.0);
    let per_object: Vec<serde_json::Value> = scene
        .objects
        .iter()
        .zip(trajs)
        .zip(max_disp.iter().zip(paths))
        .map(|((o, t), (d, p))| object_json(o, t, *d, p))
        .collect();
    let kinetic: f64 = trajs.iter().map(|t| last(&t.kinetic_energy)).sum();
    let elastic: f64 = trajs.iter().map(|t| last(&t.elastic_energy)).sum();
    let steps_per_second = scene.steps as f64 / s.seconds.max(1e-12);
    if json {
        let v = serde_json::json!({
            "scene": scene.path.display().to_string(),
            "steps": scene.steps,
            "dt": scene.dt,
            "duration": scene.duration(),
            "integrator": scene.integrator.name(),
            "objects": per_object,
            "total": {
                "seconds": s.seconds,
                "steps_per_second": steps_per_second,
                "newton_iterations_mean": s.newton_iterations as f64 / scene.steps as f64,
                "unconverged_body_steps": s.unconverged,
                "max_contacts": s.max_contacts,
                "final_kinetic_energy": kinetic,
                "final_elastic_energy": elastic,
                "final_energy": kinetic + elastic,
            },
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{} objects, {} steps in {:.2} s ({steps_per_second:.1} steps/s, {} unconverged \
             body steps); final energy {:.6e} J; wrote {} trajectories",
            scene.objects.len(),
            scene.steps,
            s.seconds,
            s.unconverged,
            kinetic + elastic,
            paths.len()
        );
    }
    Ok(())
}

fn object_json(o: &SceneObject, t: &Trajectory, max_disp: f64, path: &Path) -> serde_json::Value {
    let last = |v: &[f64]| v.last().copied().unwrap_or(0.0);
    let frame = t.states.last().map(|s| s.frame);
    serde_json::json!({
        "name": o.name,
        "model": o.model_path.display().to_string(),
        "free_body": o.model.modes.rigid_modes == 6,
        "mass_kg": o.model.rigid.mass,
        "stiffness_scale": o.stiffness_scale,
        "density_scale": o.density_scale,
        "frames": t.len(),
        "max_displacement": max_disp,
        "final_position": frame.as_ref().map(|f| f.translation.map(|x| x * o.model.scale)),
        "final_kinetic_energy": last(&t.kinetic_energy),
        "final_elastic_energy": last(&t.elastic_energy),
        "output": path.display().to_string(),
    })
}

/// The file of view `name` for the output `out`: `out` with `_<name>` before `.gif`, or
/// `out/<name>.gif` for a directory.
fn view_output(out: &Path, name: &str) -> PathBuf {
    if out.extension().and_then(|e| e.to_str()) == Some("gif") {
        let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("scene");
        out.with_file_name(format!("{stem}_{name}.gif"))
    } else {
        out.join(format!("{name}.gif"))
    }
}

/// `render --scene-file SCENE -o OUT [--view NAME]`: runs the scene, draws `frames` evenly
/// spaced frames from each named camera and writes one GIF per camera (see [`view_output`]).
pub fn render(scene_path: &Path, out: &Path, only: Option<&str>, json: bool) -> anyhow::Result<()> {
    let scene = super::load(scene_path)?;
    let views: Vec<_> = scene
        .camera
        .views
        .iter()
        .filter(|v| only.is_none_or(|n| n == v.name))
        .collect();
    if views.is_empty() {
        let what = only.map_or("no [[camera.view]]".to_string(), |n| {
            format!("no view named {n:?}")
        });
        return Err(Error::invalid(scene_path, format!("{what} to render")).into());
    }
    let gif = out.extension().and_then(|e| e.to_str()) == Some("gif");
    let folder = if gif {
        out.parent().filter(|p| !p.as_os_str().is_empty())
    } else {
        None
    };
    if folder.is_some_and(|p| !p.is_dir()) || (!gif && out.exists() && !out.is_dir()) {
        return Err(Error::invalid(
            out,
            "the output must be a .gif in an existing folder, or a folder",
        )
        .into());
    }
    let mut drawer = SceneDrawer::new(&scene)?;
    let frames = scene.camera.frames;
    let step_of = |k: usize| {
        if frames == 1 {
            0
        } else {
            (k * scene.steps + (frames - 1) / 2) / (frames - 1)
        }
    };
    let kept: Vec<usize> = (0..frames).map(step_of).collect();
    let mut states: Vec<(f64, Vec<State>)> = Vec::with_capacity(frames);
    let summary = run_scene(
        &scene,
        |s| kept.contains(&s),
        |run| {
            states.push((run.time(), run.states()));
        },
    )?;
    let (w, h) = (scene.camera.width, scene.camera.height);
    let start = Instant::now();
    let mut written = Vec::new();
    let mut gifs: Vec<(PathBuf, Vec<Image>)> = Vec::new();
    for v in &views {
        let mut images = Vec::with_capacity(states.len());
        for (t, s) in &states {
            let mut img = Image {
                width: 0,
                height: 0,
                rgb: Vec::new(),
            };
            drawer.draw(s, &camera(v, *t, w, h), &mut img)?;
            images.push(img);
        }
        gifs.push((view_output(out, &v.name), images));
    }
    let draw_seconds = start.elapsed().as_secs_f64();
    if !gif {
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    }
    for (p, images) in &gifs {
        output::write_gif(p, images)?;
        written.push(p.display().to_string());
    }
    if json {
        let v = serde_json::json!({
            "scene": scene.path.display().to_string(),
            "steps": scene.steps,
            "frames": states.len(),
            "views": views.iter().map(|v| v.name.clone()).collect::<Vec<_>>(),
            "width": w,
            "height": h,
            "seconds_simulating": summary.seconds,
            "seconds_drawing": draw_seconds,
            "outputs": written,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {} ({} frames each)",
            written.join(", "),
            states.len()
        );
    }
    Ok(())
}
