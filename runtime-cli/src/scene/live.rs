//! `view --scene-file`: the scene run live in a window, every object drawn through the splat
//! rasterizer from the scene's first camera (following its keyframes); the left mouse button
//! grabs the IP nearest the cursor among all objects and drags it in the plane facing the
//! camera; Space pauses, R restarts, Q or Esc quits.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use minifb::{Key, KeyRepeat, MouseButton, MouseMode, Window, WindowOptions};
use nalgebra::Vector3;
use pienerf_runtime::Error;
use pienerf_runtime::render::Image;
use pienerf_runtime::render::camera::Camera;
use pienerf_runtime::sim::dynamics::GrabId;

use super::Scene;
use super::draw::{SceneDrawer, camera};
use super::runner::SceneRun;
use crate::view::pick::pick;

/// Most simulation steps per drawn frame (the simulation slows down rather than the window).
const MAX_STEPS_PER_FRAME: usize = 8;

/// A grab by the mouse: the object, the handle, the depth of the grabbed point along the view.
struct MouseGrab {
    object: usize,
    id: GrabId,
    depth: f64,
}

/// Runs the window until it is closed or Q/Esc is pressed.
pub fn view(scene_path: &Path) -> anyhow::Result<()> {
    let scene = super::load(scene_path)?;
    let Some(first) = scene.camera.views.first() else {
        return Err(Error::invalid(scene_path, "no [[camera.view]] to look through").into());
    };
    let (w, h) = (scene.camera.width, scene.camera.height);
    let mut drawer = SceneDrawer::new(&scene)?;
    let mut run = SceneRun::new(&scene)?;
    let mut window = Window::new(
        "pienerf scene (drag: grab, space: pause, r: restart, q: quit)",
        w,
        h,
        WindowOptions::default(),
    )
    .map_err(|e| anyhow::anyhow!("cannot open a window (is DISPLAY set?): {e}"))?;
    let mut image = Image {
        width: 0,
        height: 0,
        rgb: Vec::new(),
    };
    let mut pixels = vec![0u32; w * h];
    let mut grab: Option<MouseGrab> = None;
    let mut paused = false;
    let mut clock = Instant::now();
    let mut owed = 0.0f64;
    while window.is_open() && !window.is_key_down(Key::Escape) && !window.is_key_down(Key::Q) {
        if window.is_key_pressed(Key::Space, KeyRepeat::No) {
            paused = !paused;
        }
        if window.is_key_pressed(Key::R, KeyRepeat::No) {
            run = SceneRun::new(&scene)?;
            grab = None;
        }
        let cam = camera(first, run.time(), w, h);
        mouse(&window, &scene, &mut run, &cam, &mut grab)?;
        let elapsed = clock.elapsed().as_secs_f64();
        clock = Instant::now();
        if !paused {
            owed += elapsed;
            let steps = ((owed / scene.dt) as usize).min(MAX_STEPS_PER_FRAME);
            owed = (owed - steps as f64 * scene.dt).min(scene.dt);
            for _ in 0..steps {
                run.step()?;
            }
        }
        drawer.draw(&run.states(), &cam, &mut image)?;
        for (p, c) in pixels.iter_mut().zip(image.to_rgb8().chunks_exact(3)) {
            *p = (u32::from(c[0]) << 16) | (u32::from(c[1]) << 8) | u32::from(c[2]);
        }
        window
            .update_with_buffer(&pixels, w, h)
            .context("presenting the frame")?;
    }
    Ok(())
}

/// Starts, moves or ends the mouse grab.
fn mouse(
    window: &Window,
    scene: &Scene,
    run: &mut SceneRun,
    cam: &Camera,
    grab: &mut Option<MouseGrab>,
) -> anyhow::Result<()> {
    let down = window.get_mouse_down(MouseButton::Left);
    let Some((x, y)) = window.get_mouse_pos(MouseMode::Discard) else {
        return Ok(());
    };
    let (x, y) = (f64::from(x), f64::from(y));
    match (grab.as_ref(), down) {
        (None, true) => {
            let (ips, owner) = world_ips(scene, run);
            if let Some(p) = pick(cam, &ips, x, y) {
                let (object, k) = owner[p.ip];
                let rest = scene.objects[object].model.ips.position[k];
                let id = run.grab(object, rest)?;
                let depth =
                    (cam.rotation.transpose() * (Vector3::from(p.world) - cam.position.coords)).z;
                *grab = Some(MouseGrab {
                    object,
                    id,
                    depth: -depth,
                });
            }
        }
        (Some(g), true) => {
            let (origin, dir) = cam.ray(x.max(0.0) as usize, y.max(0.0) as usize);
            let forward = cam.rotation.column(2) * -1.0;
            let t = g.depth / dir.dot(&forward).max(1e-9);
            let target = origin.coords + dir * t;
            run.move_grab(g.object, g.id, target.into())?;
        }
        (Some(g), false) => {
            run.release(g.object, g.id)?;
            *grab = None;
        }
        (None, false) => {}
    }
    Ok(())
}

/// Every object's deformed IPs in world metres, and the (object, IP) of each.
fn world_ips(scene: &Scene, run: &SceneRun) -> (Vec<[f64; 3]>, Vec<(usize, usize)>) {
    let mut all = Vec::new();
    let mut owner = Vec::new();
    for (i, o) in scene.objects.iter().enumerate() {
        let n = o.model.ips.len();
        let mut ips = vec![[0.0; 3]; n];
        if run.body(i).ip_positions(&mut ips).is_ok() {
            let s = o.model.scale;
            all.extend(ips.iter().map(|p| p.map(|x| x * s)));
            owner.extend((0..n).map(|k| (i, k)));
        }
    }
    (all, owner)
}
