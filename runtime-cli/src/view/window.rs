//! The interactive window (minifb: software presentation over X11, no GPU): polls the mouse
//! and keys into [`Input`]s, draws a frame, presents it, until the window closes or the user
//! quits.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use anyhow::Context;
use minifb::{InputCallback, MouseButton, MouseMode, Window, WindowOptions};
use pienerf_runtime::render::output;

use super::viewer::{Input, Key, Viewer};

/// The title bar's text.
const TITLE: &str = "pienerf viewer (h: help)";

/// The viewer's key for a window key.
fn key(k: minifb::Key) -> Option<Key> {
    use minifb::Key as K;
    match k {
        K::Space => Some(Key::Pause),
        K::G => Some(Key::Gravity),
        K::R => Some(Key::Reset),
        K::W => Some(Key::Warp),
        K::H => Some(Key::Help),
        K::Q | K::Escape => Some(Key::Quit),
        _ => None,
    }
}

/// Collects every key press as it arrives (polling the key state once per frame would miss a
/// press and release that both fall between two slow frames).
struct Presses(Rc<RefCell<Vec<minifb::Key>>>);

impl InputCallback for Presses {
    fn add_char(&mut self, _: u32) {}

    fn set_key_state(&mut self, key: minifb::Key, down: bool) {
        if down {
            self.0.borrow_mut().push(key);
        }
    }
}

/// Runs the window until it is closed or `q`/Esc is pressed. With `screenshots`, the `p` key
/// writes the picture without the text overlay to `DIR/shot_NNN.png` (for scripted tests).
pub fn run(mut viewer: Viewer, screenshots: Option<&Path>) -> anyhow::Result<()> {
    let (w, h) = {
        let fb = viewer.framebuffer();
        (fb.width, fb.height)
    };
    let mut window = Window::new(TITLE, w, h, WindowOptions::default())
        .map_err(|e| anyhow::anyhow!("cannot open a window (is DISPLAY set?): {e}"))?;
    let presses = Rc::new(RefCell::new(Vec::new()));
    window.set_input_callback(Box::new(Presses(Rc::clone(&presses))));
    let mut button = false;
    let mut last = None;
    let mut shots = 0usize;
    let start = std::time::Instant::now();
    let mut frames = 0usize;
    while window.is_open() && !viewer.quit_requested() {
        if let Some((x, y)) = window.get_mouse_pos(MouseMode::Pass) {
            let (x, y) = (f64::from(x), f64::from(y));
            let down = window.get_mouse_down(MouseButton::Left);
            if down && !button {
                viewer.input(Input::Down(x, y));
            } else if !down && button {
                viewer.input(Input::Up(x, y));
            } else if last != Some((x, y)) {
                viewer.input(Input::Move(x, y));
            }
            button = down;
            last = Some((x, y));
        }
        if let Some((_, dy)) = window.get_scroll_wheel() {
            viewer.input(Input::Wheel(f64::from(dy).signum()));
        }
        let pressed: Vec<minifb::Key> = presses.borrow_mut().drain(..).collect();
        for k in pressed.iter().filter_map(|k| key(*k)) {
            viewer.input(Input::Key(k));
        }
        viewer.frame()?;
        frames += 1;
        let fb = viewer.framebuffer();
        window
            .update_with_buffer(&fb.pixels, fb.width, fb.height)
            .context("presenting the frame")?;
        if let Some(dir) = screenshots
            && pressed.contains(&minifb::Key::P)
        {
            let path: PathBuf = dir.join(format!("shot_{shots:03}.png"));
            output::write_png(&path, &viewer.picture().to_image())?;
            shots += 1;
        }
    }
    let wall = start.elapsed().as_secs_f64().max(1e-9);
    let (steps, dt) = {
        let s = viewer.sim().snapshot();
        (s.total_steps, s.dt)
    };
    println!(
        "{frames} frames in {wall:.1} s ({:.1} frames/s); {steps} simulation steps ({:.0} steps/s, {:.2}x real time)",
        frames as f64 / wall,
        steps as f64 / wall,
        steps as f64 * dt / wall
    );
    Ok(())
}
