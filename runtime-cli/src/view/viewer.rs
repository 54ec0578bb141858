//! The viewer's core, shared by the window and the headless replay: input handling (grab,
//! orbit, zoom, keys), frame production (render the latest simulation snapshot, draw the
//! spring and the overlay) and the measured rates.
//!
//! Input positions are screen coordinates of the displayed image (see [`super::orbit`]).

use std::time::Instant;

use pienerf_runtime::Error;
use pienerf_runtime::ReducedModel;
use pienerf_runtime::render::Image;
use pienerf_runtime::warp::WarpKind;

use super::draw::{Framebuffer, TextRenderer, rgb};
use super::frame::{FrameRenderer, StageTimes};
use super::orbit::{Orbit, on_facing_plane, project};
use super::pick::pick;
use super::sim_thread::{Command, GrabView, SimThread, Snapshot};

/// Window over which the frame rate is measured, s.
pub const FPS_WINDOW_S: f64 = 0.5;
/// Render time per frame the adaptive resolution aims at, s.
pub const FRAME_BUDGET_S: f64 = 1.0 / 30.0;
/// Overlay text size, pixels: the window's smaller edge over this, within [9, 14].
const TEXT_DIVISOR: f32 = 36.0;
/// Slow-motion factors below this are shown.
pub const SLOW_MOTION_SHOWN: f64 = 0.97;

/// A user action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Input {
    /// Left button pressed, moved (with or without the button), released, at `(x, y)`.
    Down(f64, f64),
    Move(f64, f64),
    Up(f64, f64),
    /// Wheel steps (positive: zoom in).
    Wheel(f64),
    Key(Key),
}

/// The keys the viewer knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Key {
    Pause,
    Gravity,
    Reset,
    Warp,
    Help,
    Quit,
}

impl Key {
    /// The key named `name` (`space`/` `, `g`, `r`, `w`, `h`, `q`, `escape`).
    pub fn from_name(name: &str) -> Option<Key> {
        match name {
            " " | "space" => Some(Key::Pause),
            "g" => Some(Key::Gravity),
            "r" => Some(Key::Reset),
            "w" => Some(Key::Warp),
            "h" => Some(Key::Help),
            "q" | "escape" | "esc" => Some(Key::Quit),
            _ => None,
        }
    }
}

/// The keys and mouse actions, as the help overlay lists them.
pub const HELP: &[&str] = &[
    "left-drag on the object: grab and pull",
    "left-drag elsewhere: orbit      wheel: zoom",
    "space: pause      g: gravity      r: reset",
    "w: warp order      h: this help      q / Esc: quit",
];

/// What a drag is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Drag {
    None,
    Orbit {
        last: (f64, f64),
    },
    /// Pulling: the target moves in the plane through `anchor` (world) facing the camera.
    Grab {
        anchor: [f64; 3],
    },
}

/// Frames counted over the current frame-rate window.
struct FrameRate {
    start: Instant,
    frames: usize,
    rate: f64,
}

impl FrameRate {
    fn tick(&mut self) {
        self.frames += 1;
        let wall = self.start.elapsed().as_secs_f64();
        if wall >= FPS_WINDOW_S {
            self.rate = self.frames as f64 / wall;
            self.frames = 0;
            self.start = Instant::now();
        }
    }
}

/// What the last frame drew and measured.
#[derive(Clone, Debug, Default)]
pub struct FrameInfo {
    pub stages: StageTimes,
    /// The snapshot's grab and tracked point (see [`Snapshot`]).
    pub grab: Option<GrabView>,
    pub tracked: Option<([f64; 3], [f64; 3])>,
    /// The snapshot's simulated time, s.
    pub time: f64,
}

/// The viewer: the simulation thread, the renderer, the camera and the interaction state.
pub struct Viewer {
    model: std::sync::Arc<ReducedModel>,
    sim: SimThread,
    renderer: Box<dyn FrameRenderer>,
    orbit: Orbit,
    fb: Framebuffer,
    /// The last frame without the text overlay.
    picture: Framebuffer,
    image: Image,
    text: TextRenderer,
    drag: Drag,
    /// Internal resolution divisor, and the largest one it may adapt to (see
    /// [`Viewer::adapt`]; 1: always full resolution).
    divisor: usize,
    max_divisor: usize,
    overlay: bool,
    help: bool,
    quit: bool,
    rate: FrameRate,
    info: FrameInfo,
}

impl Viewer {
    /// A viewer of `width × height` pixels starting from the camera `orbit`. It lowers the
    /// internal resolution down to 1/`max_divisor` while frames take longer than
    /// [`FRAME_BUDGET_S`]; `overlay` draws the rates and the help.
    pub fn new(
        model: std::sync::Arc<ReducedModel>,
        sim: SimThread,
        renderer: Box<dyn FrameRenderer>,
        orbit: Orbit,
        (width, height): (usize, usize),
        max_divisor: usize,
        overlay: bool,
    ) -> Self {
        Viewer {
            model,
            sim,
            renderer,
            orbit,
            fb: Framebuffer::new(width, height),
            picture: Framebuffer::new(width, height),
            image: Image {
                width: 0,
                height: 0,
                rgb: Vec::new(),
            },
            text: TextRenderer::new(),
            drag: Drag::None,
            divisor: 1,
            max_divisor: max_divisor.max(1),
            overlay,
            help: false,
            quit: false,
            rate: FrameRate {
                start: Instant::now(),
                frames: 0,
                rate: 0.0,
            },
            info: FrameInfo::default(),
        }
    }

    /// Whether the user asked to quit.
    pub fn quit_requested(&self) -> bool {
        self.quit
    }

    /// The simulation thread (the replay drives its clock).
    pub fn sim(&self) -> &SimThread {
        &self.sim
    }

    /// The last frame, as displayed.
    pub fn framebuffer(&self) -> &Framebuffer {
        &self.fb
    }

    /// The last frame without the text overlay (the object and the spring).
    pub fn picture(&self) -> &Framebuffer {
        &self.picture
    }

    /// What the last frame drew and measured.
    pub fn info(&self) -> &FrameInfo {
        &self.info
    }

    /// Handles one user action.
    pub fn input(&mut self, input: Input) {
        let camera = self.orbit.camera(self.fb.width, self.fb.height);
        match input {
            Input::Down(x, y) => {
                let hit = pick(&camera, &self.sim.snapshot().ips, x, y);
                self.drag = match hit {
                    Some(p) => {
                        self.sim.send(Command::Grab(self.model.ips.position[p.ip]));
                        Drag::Grab { anchor: p.world }
                    }
                    None => Drag::Orbit { last: (x, y) },
                };
            }
            Input::Move(x, y) => match self.drag {
                Drag::Grab { anchor } => {
                    if let Some(t) = on_facing_plane(&camera, anchor, x, y) {
                        self.sim.send(Command::MoveGrab(t));
                    }
                }
                Drag::Orbit { last } => {
                    self.orbit.rotate(x - last.0, y - last.1);
                    self.drag = Drag::Orbit { last: (x, y) };
                }
                Drag::None => {}
            },
            Input::Up(..) => {
                if let Drag::Grab { .. } = self.drag {
                    self.sim.send(Command::Release);
                }
                self.drag = Drag::None;
            }
            Input::Wheel(steps) => self.orbit.zoom(steps),
            Input::Key(k) => self.key(k),
        }
    }

    fn key(&mut self, k: Key) {
        match k {
            Key::Pause => self.sim.send(Command::TogglePause),
            Key::Gravity => self.sim.send(Command::ToggleGravity),
            Key::Reset => {
                self.drag = Drag::None;
                self.sim.send(Command::Reset);
            }
            Key::Warp => {
                if let Some(w) = self.renderer.warp() {
                    let i = WarpKind::ALL.iter().position(|k| *k == w).unwrap_or(0);
                    self.renderer
                        .set_warp(WarpKind::ALL[(i + 1) % WarpKind::ALL.len()]);
                }
            }
            Key::Help => self.help = !self.help,
            Key::Quit => self.quit = true,
        }
    }

    /// Renders the latest snapshot into the framebuffer, with the spring and the overlay.
    pub fn frame(&mut self) -> Result<(), Error> {
        let snap: Snapshot = self.sim.snapshot().clone();
        let (w, h) = (self.fb.width, self.fb.height);
        let (iw, ih) = (w.div_ceil(self.divisor), h.div_ceil(self.divisor));
        let stages =
            self.renderer
                .render(&snap.state, &self.orbit.camera(iw, ih), &mut self.image)?;
        self.fb.blit_scaled(&self.image);
        if let Some(g) = snap.grab {
            self.draw_spring(&g);
        }
        self.adapt(&stages);
        self.rate.tick();
        self.info = FrameInfo {
            stages,
            grab: snap.grab,
            tracked: snap.tracked,
            time: snap.time,
        };
        self.picture.clone_from(&self.fb);
        if self.overlay {
            self.draw_overlay(&snap);
        }
        Ok(())
    }

    /// Coarser when the per-pixel stages are over their budget, finer when the finer level
    /// would fit comfortably. Their budget is what the fixed stages leave of
    /// [`FRAME_BUDGET_S`], but at least a third of it (when the fixed stages alone take longer,
    /// a coarser picture would not make the frames much faster).
    fn adapt(&mut self, stages: &StageTimes) {
        let pixels = stages.total(true);
        let fixed = stages.total(false) - pixels;
        let budget = (FRAME_BUDGET_S - fixed).max(FRAME_BUDGET_S / 3.0);
        let d = self.divisor as f64;
        if pixels > 1.2 * budget && self.divisor < self.max_divisor {
            self.divisor += 1;
        } else if self.divisor > 1 && pixels * (d / (d - 1.0)).powi(2) < 0.7 * budget {
            self.divisor -= 1;
        }
    }

    fn draw_spring(&mut self, g: &GrabView) {
        let camera = self.orbit.camera(self.fb.width, self.fb.height);
        let (Some(a), Some(b)) = (project(&camera, g.point), project(&camera, g.target)) else {
            return;
        };
        let thick = (self.fb.width.min(self.fb.height) / 128).max(2) as i64;
        self.fb
            .line((a.0, a.1), (b.0, b.1), rgb(230, 40, 40), thick);
        let r = 1.5 * thick as f64 + 1.0;
        self.fb.disc((a.0, a.1), r, rgb(230, 40, 40));
        self.fb.disc((b.0, b.1), r, rgb(40, 90, 230));
    }

    fn draw_overlay(&mut self, snap: &Snapshot) {
        let stages: Vec<String> = self
            .info
            .stages
            .0
            .iter()
            .map(|s| format!("{} {:.1}", s.name, 1e3 * s.seconds))
            .collect();
        let rates = format!(
            "{:.1} frames/s   {:.0} steps/s   {:.2} ms/step",
            self.rate.rate, snap.steps_per_second, snap.step_ms
        );
        let warp = self.renderer.warp().map_or("-", |w| w.name());
        let mut status = format!(
            "warp {warp}   gravity {}   t = {:.2} s",
            if snap.gravity { "on" } else { "off" },
            snap.time
        );
        if snap.paused {
            status += "   PAUSED";
        }
        if snap.divergences > 0 {
            status += &format!("   diverged and reset {}x", snap.divergences);
        }
        let mut lines = Vec::new();
        if !snap.paused && snap.slow_motion < SLOW_MOTION_SHOWN {
            lines.push(format!(
                "SLOW MOTION x{:.2} (the simulation cannot keep up)",
                snap.slow_motion
            ));
        }
        lines.extend([
            rates,
            format!("ms: {}   resolution 1/{}", stages.join("  "), self.divisor),
            status,
        ]);
        if self.help {
            lines.extend(HELP.iter().map(|s| s.to_string()));
        } else {
            lines.push("h: help".into());
        }
        let px = (self.fb.width.min(self.fb.height) as f32 / TEXT_DIVISOR).clamp(9.0, 14.0);
        let lh = self.text.line_height(px).ceil();
        let width = lines
            .iter()
            .map(|l| self.text.width(l, px))
            .fold(0.0f32, f32::max);
        self.fb.shade(
            0,
            0,
            (width + 12.0) as i64,
            (lh * lines.len() as f32 + 8.0) as i64,
            0.55,
        );
        for (k, l) in lines.iter().enumerate() {
            let y = 4.0 + lh * k as f32;
            self.text
                .draw(&mut self.fb, 6.0, y, l, px, rgb(255, 255, 255));
        }
    }
}
