//! The simulation thread: owns the [`Simulator`], steps it at a fixed dt, takes commands from
//! the UI through a channel and publishes a [`Snapshot`] of what the renderer needs.
//!
//! # Clocks
//! - [`Clock::RealTime`] (the window): the simulation follows the wall clock, one step per dt
//!   of wall time. When it falls behind by more than [`MAX_BACKLOG_S`] it drops the backlog
//!   instead of catching up, so it runs in slow motion; [`Snapshot::slow_motion`] is the
//!   simulated seconds per wall second over the last [`RATE_WINDOW_S`]. Snapshots are
//!   published at most every [`PUBLISH_INTERVAL_S`].
//! - [`Clock::Lockstep`] (the replay): the thread steps only on [`Command::AdvanceTo`] and
//!   acknowledges each, so frames are reproducible whatever the machine's speed.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pienerf_runtime::model::state::State;
use pienerf_runtime::sim::dynamics::{GrabId, Simulator};

/// Gravity switched on by the `g` key, m/s², world axes (+y up).
pub const GRAVITY: [f64; 3] = [0.0, -9.81, 0.0];
/// Largest lag behind the wall clock, s, before the backlog is dropped (slow motion).
pub const MAX_BACKLOG_S: f64 = 0.1;
/// Window over which the step rate and the slow-motion factor are measured, s.
pub const RATE_WINDOW_S: f64 = 0.5;
/// Shortest interval between two snapshots in real time, s (each costs all IP positions; the
/// renderer needs one per frame).
pub const PUBLISH_INTERVAL_S: f64 = 1.0 / 120.0;
/// Longest the real-time loop waits for a command while idle or paused, s.
const IDLE_WAIT_S: f64 = 0.01;

/// How the simulation time advances.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clock {
    RealTime,
    Lockstep,
}

/// What the UI asks of the simulation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Command {
    /// Grab the material point at this rest point (scene units), letting go of any other.
    Grab([f64; 3]),
    /// Move the grab's target (scene units, world).
    MoveGrab([f64; 3]),
    Release,
    TogglePause,
    ToggleGravity,
    /// Back to rest (gravity and pause keep their settings).
    Reset,
    /// [`Clock::Lockstep`] only: step until the simulated time reaches this (s), then
    /// publish and acknowledge.
    AdvanceTo(f64),
    Quit,
}

/// The grab as the renderer draws it, scene units, world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrabView {
    /// The grabbed rest point.
    pub rest: [f64; 3],
    /// Where the grabbed material point is now (the spring's one end).
    pub point: [f64; 3],
    /// The spring's other end.
    pub target: [f64; 3],
}

/// The simulation as last published.
#[derive(Clone, Debug)]
pub struct Snapshot {
    pub state: State,
    /// Every IP's world position, scene units (for picking).
    pub ips: Vec<[f64; 3]>,
    /// Simulated time since the start or the last reset, s.
    pub time: f64,
    pub grab: Option<GrabView>,
    /// The last grabbed rest point (kept after release, cleared by a reset) and where it is
    /// now ([`Simulator::point`]), scene units.
    pub tracked: Option<([f64; 3], [f64; 3])>,
    /// Steps per wall second and mean wall time per step (ms) over the last window.
    pub steps_per_second: f64,
    pub step_ms: f64,
    /// Simulated seconds per wall second over the last window (1 in real time; < 1 when the
    /// simulation cannot keep up; lockstep: 1).
    pub slow_motion: f64,
    pub paused: bool,
    pub gravity: bool,
    /// Times the state went non-finite and was reset.
    pub divergences: usize,
    /// Steps taken and wall time spent in [`Simulator::step`] since the thread started, s.
    pub total_steps: usize,
    pub total_stepping: f64,
    /// The time step, s.
    pub dt: f64,
}

/// The UI's side of the simulation thread.
pub struct SimThread {
    commands: Sender<Command>,
    acks: Receiver<()>,
    shared: Arc<Mutex<Snapshot>>,
    handle: Option<JoinHandle<()>>,
}

impl SimThread {
    /// Moves `sim` (at rest) into a new thread.
    pub fn spawn(sim: Simulator, clock: Clock) -> Self {
        let (commands, rx) = mpsc::channel();
        let (ack_tx, acks) = mpsc::channel();
        let mut worker = Worker::new(sim, clock);
        let shared = Arc::new(Mutex::new(worker.snapshot()));
        let out = Arc::clone(&shared);
        let handle = std::thread::Builder::new()
            .name("simulation".into())
            .spawn(move || worker.run(&rx, &ack_tx, &out))
            .expect("start the simulation thread");
        SimThread {
            commands,
            acks,
            shared,
            handle: Some(handle),
        }
    }

    /// Sends a command (ignored once the thread has stopped).
    pub fn send(&self, c: Command) {
        let _ = self.commands.send(c);
    }

    /// Lockstep: steps to time `t` (s) and waits until the snapshot is published.
    pub fn advance_to(&self, t: f64) {
        self.send(Command::AdvanceTo(t));
        let _ = self.acks.recv();
    }

    /// The last published snapshot (held while the guard lives: copy what you need).
    pub fn snapshot(&self) -> MutexGuard<'_, Snapshot> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Drop for SimThread {
    fn drop(&mut self) {
        self.send(Command::Quit);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Steps and wall time over the current rate window.
struct RateWindow {
    start: Instant,
    sim_start: f64,
    steps: usize,
    stepping: f64,
}

impl RateWindow {
    fn new(sim_time: f64) -> Self {
        RateWindow {
            start: Instant::now(),
            sim_start: sim_time,
            steps: 0,
            stepping: 0.0,
        }
    }
}

/// The thread's side: the simulator and its bookkeeping.
struct Worker {
    sim: Simulator,
    clock: Clock,
    grab: Option<(GrabId, [f64; 3])>,
    tracked: Option<[f64; 3]>,
    paused: bool,
    gravity: bool,
    divergences: usize,
    /// Real time: the wall instant and simulated time that correspond.
    anchor: (Instant, f64),
    window: RateWindow,
    rates: (f64, f64, f64),
    totals: (usize, f64),
    ips: Vec<[f64; 3]>,
    /// When the last snapshot was published.
    published: Instant,
}

impl Worker {
    fn new(sim: Simulator, clock: Clock) -> Self {
        let n = sim.ip_count();
        let t = sim.time();
        Worker {
            sim,
            clock,
            grab: None,
            tracked: None,
            paused: false,
            gravity: false,
            divergences: 0,
            anchor: (Instant::now(), t),
            window: RateWindow::new(t),
            rates: (0.0, 0.0, 1.0),
            totals: (0, 0.0),
            ips: vec![[0.0; 3]; n],
            published: Instant::now(),
        }
    }

    fn run(&mut self, rx: &Receiver<Command>, acks: &Sender<()>, out: &Mutex<Snapshot>) {
        self.anchor = (Instant::now(), self.sim.time());
        loop {
            let wait = match self.clock {
                Clock::Lockstep => None,
                Clock::RealTime => Some(self.real_time_steps()),
            };
            let due = self.published.elapsed().as_secs_f64() >= PUBLISH_INTERVAL_S;
            if wait.is_none() || due {
                self.publish(out);
            }
            let command = match wait {
                None => rx.recv().map_err(|_| RecvTimeoutError::Disconnected),
                Some(w) => rx.recv_timeout(w),
            };
            match command {
                Ok(Command::Quit) | Err(RecvTimeoutError::Disconnected) => return,
                Ok(Command::AdvanceTo(t)) => {
                    self.advance_to(t);
                    self.publish(out);
                    let _ = acks.send(());
                }
                Ok(c) => self.apply(c),
                Err(RecvTimeoutError::Timeout) => {}
            }
        }
    }

    /// Real time: steps up to the wall clock (at most [`MAX_BACKLOG_S`] of backlog) and
    /// returns how long to wait for a command before the next step is due.
    fn real_time_steps(&mut self) -> Duration {
        let dt = self.sim.options().dt;
        if self.paused {
            self.anchor = (Instant::now(), self.sim.time());
            return Duration::from_secs_f64(IDLE_WAIT_S);
        }
        let started = Instant::now();
        let due = |w: &Worker| w.anchor.1 + w.anchor.0.elapsed().as_secs_f64();
        while self.sim.time() + 0.5 * dt < due(self)
            && started.elapsed().as_secs_f64() < MAX_BACKLOG_S
        {
            self.step();
        }
        let behind = due(self) - self.sim.time();
        if behind > MAX_BACKLOG_S {
            self.anchor = (Instant::now(), self.sim.time());
        }
        let until_next = (self.sim.time() + dt - due(self)).clamp(0.0, IDLE_WAIT_S);
        Duration::from_secs_f64(until_next)
    }

    fn advance_to(&mut self, t: f64) {
        let dt = self.sim.options().dt;
        while !self.paused && self.sim.time() + 0.5 * dt < t {
            self.step();
        }
    }

    fn step(&mut self) {
        let t = Instant::now();
        self.sim.step();
        let seconds = t.elapsed().as_secs_f64();
        self.window.stepping += seconds;
        self.window.steps += 1;
        self.totals.0 += 1;
        self.totals.1 += seconds;
        if !self.sim.state().z.iter().all(|v| v.is_finite()) {
            self.divergences += 1;
            self.reset();
        }
    }

    fn reset(&mut self) {
        self.sim.reset();
        self.grab = None;
        self.tracked = None;
        self.anchor = (Instant::now(), self.sim.time());
        self.window = RateWindow::new(self.sim.time());
    }

    fn apply(&mut self, c: Command) {
        match c {
            Command::Grab(rest) => {
                if let Some((id, _)) = self.grab.take() {
                    let _ = self.sim.release(id);
                }
                self.grab = self.sim.grab(rest).ok().map(|id| (id, rest));
                self.tracked = Some(rest);
            }
            Command::MoveGrab(target) => {
                if let Some((id, _)) = self.grab {
                    let _ = self.sim.move_grab(id, target);
                }
            }
            Command::Release => {
                if let Some((id, _)) = self.grab.take() {
                    let _ = self.sim.release(id);
                }
            }
            Command::TogglePause => self.paused = !self.paused,
            Command::ToggleGravity => {
                self.gravity = !self.gravity;
                let g = if self.gravity { GRAVITY } else { [0.0; 3] };
                let _ = self.sim.set_gravity(g);
            }
            Command::Reset => self.reset(),
            Command::AdvanceTo(_) | Command::Quit => {}
        }
    }

    /// Updates the measured rates once the window is full.
    fn measure(&mut self) {
        let wall = self.window.start.elapsed().as_secs_f64();
        if wall < RATE_WINDOW_S {
            return;
        }
        let w = &self.window;
        let slow = match self.clock {
            Clock::Lockstep => 1.0,
            Clock::RealTime if self.paused => 1.0,
            Clock::RealTime => (self.sim.time() - w.sim_start) / wall,
        };
        let step_ms = if w.steps > 0 {
            1e3 * w.stepping / w.steps as f64
        } else {
            self.rates.1
        };
        self.rates = (w.steps as f64 / wall, step_ms, slow);
        self.window = RateWindow::new(self.sim.time());
    }

    fn snapshot(&mut self) -> Snapshot {
        let _ = self.sim.ip_positions(&mut self.ips);
        let grab = self.grab.and_then(|(id, rest)| {
            let (point, target) = self.sim.grab_point(id).ok()?;
            Some(GrabView {
                rest,
                point,
                target,
            })
        });
        let tracked = self.tracked.and_then(|rest| {
            let now = self.sim.point(rest).ok()?.position;
            Some((rest, now))
        });
        Snapshot {
            state: self.sim.state(),
            ips: self.ips.clone(),
            time: self.sim.time(),
            grab,
            tracked,
            steps_per_second: self.rates.0,
            step_ms: self.rates.1,
            slow_motion: self.rates.2,
            paused: self.paused,
            gravity: self.gravity,
            divergences: self.divergences,
            total_steps: self.totals.0,
            total_stepping: self.totals.1,
            dt: self.sim.options().dt,
        }
    }

    fn publish(&mut self, out: &Mutex<Snapshot>) {
        self.published = Instant::now();
        self.measure();
        let s = self.snapshot();
        *out.lock().unwrap_or_else(|e| e.into_inner()) = s;
    }
}
