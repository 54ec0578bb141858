//! `pienerf-runtime view` on a small Spot (pinned feet) and its voxelized grid: the headless
//! replay of a drag, and the window under Xvfb driven by xdotool.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use pienerf_precompute::import::{scene, voxelize};
use pienerf_precompute::meshless::kernels::KernelOptions;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::pipeline::{self, BuildOptions};
use pienerf_precompute::sampling::{Material, PinBox};
use pienerf_runtime::ReducedModel;
use pienerf_runtime::field::RadianceField;
use pienerf_runtime::io::grid_h5;
use pienerf_runtime::render::camera::{self, Camera};

use crate::serial;

/// The replay's and the window's image size, pixels.
const SIZE: usize = 96;
/// How far the drag pulls, as a fraction of the image height (upward).
const PULL: f64 = 0.2;
/// Patience with a loaded machine when waiting for the window, s.
const PATIENCE_S: f64 = 120.0;

struct Fixture {
    _dir: tempfile::TempDir,
    model: PathBuf,
    grid: PathBuf,
}

/// Spot with its feet pinned (2.7k IPs, 200 kernels, 12 modes) and a 48³ grid of it, built
/// once for the tests of this module.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let obj = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/spot/spot_triangulated.obj");
        let model = dir.path().join("spot.h5");
        let opts = BuildOptions {
            scene: obj.clone(),
            output: model.clone(),
            modes: 12,
            kernels: KernelOptions::default(),
            kernel_count: Some(200),
            ip_spacing: Some(0.07),
            material: Material::default(),
            pins: vec![PinBox {
                min: [-1.0, -1.0, -1.0],
                max: [1.0, -0.66, 2.0],
            }],
            basis: Basis::Quadratic,
            scale: 1.0,
            command_line: "test".into(),
            progress: pienerf_precompute::progress::Reporter::none(),
            modal_derivatives: false,
            gravity_snapshots: None,
            cubature: None,
            max_memory: None,
            error_estimate: false,
            capture: Default::default(),
            preview: None,
        };
        pipeline::build(&opts).unwrap();
        let mesh = scene::load_mesh(&obj).unwrap();
        let grid = dir.path().join("spot_grid.h5");
        grid_h5::write_grid(&grid, &voxelize::voxelize(&mesh, 48).unwrap()).unwrap();
        Fixture {
            model: dir.path().join("spot.pien"),
            grid,
            _dir: dir,
        }
    })
}

/// The default camera (render's orbit view 0) at `SIZE²`.
fn default_camera(f: &Fixture) -> Camera {
    let grid = grid_h5::read_grid(&f.grid).unwrap();
    camera::orbit(&grid.bbox(), 1, SIZE, SIZE)[0]
}

/// Screen position (pixels) of the top-most rest IP (a horn tip) in the default camera.
fn top_of_the_head(f: &Fixture) -> (f64, f64) {
    let model = ReducedModel::load(&f.model).unwrap();
    let top = model
        .ips
        .position
        .iter()
        .copied()
        .max_by(|a, b| a[1].total_cmp(&b[1]))
        .unwrap();
    let cam = default_camera(f);
    let q = cam.rotation.transpose() * (nalgebra::Point3::from(top) - cam.position);
    let fl = cam.focal();
    (
        0.5 * SIZE as f64 + fl * q.x / -q.z,
        0.5 * SIZE as f64 - fl * q.y / -q.z,
    )
}

fn rgb_png(path: &Path) -> Vec<u8> {
    let dec = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width as usize, info.height as usize), (SIZE, SIZE));
    buf.truncate(info.buffer_size());
    buf
}

/// Pixels (index j·W + i) whose colour differs between two RGB images.
fn changed(a: &[u8], b: &[u8]) -> Vec<usize> {
    (0..a.len() / 3)
        .filter(|&k| a[3 * k..3 * k + 3] != b[3 * k..3 * k + 3])
        .collect()
}

#[test]
fn replaying_an_upward_drag_pulls_the_grabbed_point_up() {
    let _serial = serial();
    let f = fixture();
    let (x, y) = top_of_the_head(f);
    let (u, v) = (x / SIZE as f64, y / SIZE as f64);
    let mut events = vec![serde_json::json!({"t": 0.05, "type": "down", "x": u, "y": v})];
    for k in 1..=6 {
        let s = k as f64 / 6.0;
        events.push(
            serde_json::json!({"t": 0.05 + 0.3 * s, "type": "move", "x": u, "y": v - PULL * s}),
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let script = dir.path().join("events.json");
    let text = serde_json::json!({"events": events, "duration": 0.8});
    std::fs::write(&script, text.to_string()).unwrap();
    let out = dir.path().join("frames");
    let o = Command::new(env!("CARGO_BIN_EXE_pienerf-runtime"))
        .args(["view", f.model.to_str().unwrap(), "--scene"])
        .arg(&f.grid)
        .arg("--replay")
        .arg(&script)
        .arg("-o")
        .arg(&out)
        .args(["--size", &SIZE.to_string(), &SIZE.to_string()])
        .args(["--fps", "10", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["frames"], 9, "frames at 0, 0.1, …, 0.8 s");
    assert_eq!(v["grabbed"], true, "the cursor was on the head: {v}");
    assert!(v["frames_per_second"].as_f64().unwrap() > 0.0);
    assert!(v["sim_steps_per_second"].as_f64().unwrap() > 0.0);
    let rest = v["grab_rest_point"].as_array().unwrap();
    assert_eq!(rest.len(), 3);
    // The grabbed point follows the cursor up: its height grows frame by frame while the
    // cursor rises (to 0.35 s) and ends well above where it started.
    let dy: Vec<Option<f64>> = v["grab_displacement"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_array().map(|d| d[1].as_f64().unwrap()))
        .collect();
    assert_eq!(dy[0], None, "no grab before the button goes down");
    let held: Vec<f64> = dy.iter().flatten().copied().collect();
    assert_eq!(held.len(), 8);
    for w in held[..4].windows(2) {
        assert!(
            w[1] > w[0],
            "the point rises while the cursor does: {held:?}"
        );
    }
    let height = {
        let m = ReducedModel::load(&f.model).unwrap();
        let ys = m.ips.position.iter().map(|p| p[1]);
        ys.clone().fold(f64::MIN, f64::max) - ys.fold(f64::MAX, f64::min)
    };
    assert!(
        *held.last().unwrap() > 0.1 * height,
        "pulled up by {held:?} (object height {height})"
    );
    // The last frame differs from the rest frame where the object moved, not at the corners.
    let first = rgb_png(&out.join("frame_0000.png"));
    let last = rgb_png(&out.join("frame_0008.png"));
    let diff = changed(&first, &last);
    assert!(
        diff.len() > SIZE * SIZE / 100,
        "{} pixels changed",
        diff.len()
    );
    let top_rows = diff
        .iter()
        .filter(|&&k| ((k / SIZE) as f64) < y + 2.0)
        .count();
    assert!(
        top_rows > 0,
        "the head moved up into rows above its rest top"
    );
    for (ci, cj) in [(0, 0), (SIZE - 4, 0), (0, SIZE - 4), (SIZE - 4, SIZE - 4)] {
        for k in &diff {
            let (i, j) = (k % SIZE, k / SIZE);
            assert!(
                !(i >= ci && i < ci + 4 && j >= cj && j < cj + 4),
                "corner pixel ({i}, {j}) changed"
            );
        }
    }
}

/// Kills a child process when dropped (a failed assertion must not leave it running).
struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn have(tool: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {tool}")])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Polls `ready` every 100 ms for up to [`PATIENCE_S`].
fn wait_for<T>(what: &str, mut ready: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = ready() {
            return v;
        }
        assert!(
            start.elapsed().as_secs_f64() < PATIENCE_S,
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn xdotool(display: &str, args: &[&str]) {
    let s = Command::new("xdotool")
        .args(args)
        .env("DISPLAY", display)
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(s.success(), "xdotool {args:?}");
}

/// Starts Xvfb on a free display; returns the server and its `DISPLAY`.
fn xvfb() -> (Reaper, String) {
    let mut child = Command::new("Xvfb")
        .args([
            "-displayfd",
            "1",
            "-screen",
            "0",
            "320x240x24",
            "-nolisten",
            "tcp",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    use std::io::BufRead;
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let display = format!(":{}", line.trim());
    assert!(line.trim().parse::<u32>().is_ok(), "Xvfb said {line:?}");
    (Reaper(child), display)
}

#[test]
fn the_window_opens_under_xvfb_a_drag_changes_it_and_q_closes_it() {
    if !(have("Xvfb") && have("xdotool")) {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true: the window test needs Xvfb and xdotool (.ci/run installs them)"
        );
        eprintln!("skipped: Xvfb or xdotool missing");
        return;
    }
    let _serial = serial();
    let f = fixture();
    let (_server, display) = xvfb();
    let dir = tempfile::tempdir().unwrap();
    let shots = dir.path().join("shots");
    let viewer = Command::new(env!("CARGO_BIN_EXE_pienerf-runtime"))
        .args(["view", f.model.to_str().unwrap(), "--scene"])
        .arg(&f.grid)
        .args(["--size", &SIZE.to_string(), &SIZE.to_string()])
        .args(["--max-downscale", "1"])
        .arg("--screenshots")
        .arg(&shots)
        .env("DISPLAY", &display)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut viewer = Reaper(viewer);
    let window = wait_for("the window", || {
        let o = Command::new("xdotool")
            .args(["search", "--name", "pienerf viewer"])
            .env("DISPLAY", &display)
            .output()
            .ok()?;
        let id = String::from_utf8_lossy(&o.stdout)
            .lines()
            .next()?
            .to_string();
        (!id.is_empty()).then_some(id)
    });
    let shot = |n: usize| {
        xdotool(&display, &["key", "--window", &window, "p"]);
        let p = shots.join(format!("shot_{n:03}.png"));
        wait_for("a screenshot", || p.is_file().then_some(()));
        // The PNG is written atomically (renamed into place), so it is complete here.
        rgb_png(&p)
    };
    let before = shot(0);
    let (x, y) = top_of_the_head(f);
    let at = |dy: f64| [format!("{}", x.round()), format!("{}", (y - dy).round())];
    let [sx, sy] = at(0.0);
    xdotool(
        &display,
        &["mousemove", "--window", &window, &sx, &sy, "mousedown", "1"],
    );
    for k in 1..=8 {
        std::thread::sleep(Duration::from_millis(150));
        let [mx, my] = at(PULL * SIZE as f64 * k as f64 / 8.0);
        xdotool(&display, &["mousemove", "--window", &window, &mx, &my]);
    }
    std::thread::sleep(Duration::from_millis(1500));
    let after = shot(1);
    xdotool(&display, &["mouseup", "1"]);
    let diff = changed(&before, &after);
    assert!(
        diff.len() > SIZE * SIZE / 100,
        "the drag changed only {} pixels",
        diff.len()
    );
    let above = diff
        .iter()
        .filter(|&&k| ((k / SIZE) as f64) < y - 2.0)
        .count();
    assert!(
        above > 0,
        "the head was pulled up into rows above its rest top"
    );
    xdotool(&display, &["key", "--window", &window, "q"]);
    let status = wait_for("the viewer to exit", || viewer.0.try_wait().unwrap());
    let mut err = String::new();
    use std::io::Read;
    viewer
        .0
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "viewer exited with {status}: {err}");
}

#[test]
fn a_bad_events_file_is_one_line_and_writes_nothing() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let script = dir.path().join("events.json");
    std::fs::write(
        &script,
        r#"{"events": [{"t": 0, "type": "drag", "x": 0, "y": 0}], "duration": 1}"#,
    )
    .unwrap();
    let out = dir.path().join("out.gif");
    let o = Command::new(env!("CARGO_BIN_EXE_pienerf-runtime"))
        .args([
            "view",
            "no-model.pien",
            "--scene",
            "no-scene.h5",
            "--replay",
        ])
        .arg(&script)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("events[0]") && err.contains("drag"), "{err}");
    assert!(!out.exists());
}
