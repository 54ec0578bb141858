//! Scene files through the real binary: a two-object scene runs and writes one trajectory per
//! object; each class of bad scene ends in one `error: FILE:LINE: KEY: …` line with nothing
//! written; a long stress run (10⁴ steps at dt = 1/30, large pokes, fast throws) stays finite.

use std::path::{Path, PathBuf};

use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_runtime::io::{pack, trajectory};
use pienerf_tests::spot_splats::{SplatColour, write_mesh_splats};

use crate::corpus::{binary, run};

/// A free 0.2 m rubber cube (scene units = metres) as `dir/cube.pien`, with splats
/// `dir/cube.ply`.
fn cube(dir: &Path) -> PathBuf {
    let path = dir.join("cube.pien");
    pack::write(&path, &pienerf_tests::free_rubber_cube()).unwrap();
    let mesh = TriangleMesh::cuboid([0.0; 3], [0.2; 3]);
    let colour = SplatColour::Checker {
        a: [0.8, 0.2, 0.2],
        b: [0.9, 0.9, 0.9],
        cell: 0.05,
    };
    write_mesh_splats(&mesh, colour, &dir.join("cube.ply"), 2000, 3);
    path
}

/// The two-cube scene, with `extra` appended; `[simulation]` from `sim`.
fn scene_text(sim: &str, extra: &str) -> String {
    format!(
        "[simulation]\n{sim}\nground = 0.0\n\n\n\
         [[object]]\nname = \"left\"\nmodel = \"cube.pien\"\nradiance = \"cube.ply\"\n\
         position = [-1.0, 0.4, 0.0]\nlinear_velocity = [1.0, 0.0, 0.0]\n\
         orientation = {{ axis = [0.0, 1.0, 0.0], degrees = 30.0 }}\n\n\
         [[object]]\nname = \"right\"\nmodel = \"cube.pien\"\n\
         position = [1.0, 0.4, 0.0]\nlinear_velocity = [-1.0, 0.0, 0.0]\n\
         angular_velocity = [0.0, 0.0, 2.0]\n\
         stiffness_scale = 5.0\n{extra}"
    )
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

#[test]
fn a_two_object_scene_runs_and_writes_a_trajectory_per_object() {
    let dir = tempfile::tempdir().unwrap();
    cube(dir.path());
    let sim = "dt = 0.01\nduration = 0.5\ngravity = [0.0, -9.81, 0.0]\nframe_every = 5";
    let cam = "\n[camera]\nsize = [32, 24]\nframes = 3\n\
               [[camera.view]]\nname = \"front\"\n\
               keyframes = [{ eye = [0.0, 0.4, 2.0], target = [0.0, 0.2, 0.0] }]\n";
    let scene = write(dir.path(), "s.toml", &scene_text(sim, cam));
    let out = dir.path().join("traj");
    let scene_s = scene.to_str().unwrap();
    let r = run(
        "pienerf-runtime",
        &[
            "simulate",
            "--scene-file",
            scene_s,
            "-o",
            out.to_str().unwrap(),
            "--json",
        ],
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let v = json(&r.stdout);
    assert_eq!(v["steps"], 50);
    let objects = v["objects"].as_array().unwrap();
    assert_eq!(objects.len(), 2);
    for (o, (name, dir_x)) in objects.iter().zip([("left", 1.0), ("right", -1.0)]) {
        assert_eq!(o["name"], name);
        let t = trajectory::read(&out.join(format!("{name}.h5"))).unwrap();
        assert_eq!(t.len(), 11, "frames every 5 steps and the first");
        let (first, last) = (&t.states[0].frame, &t.states[t.len() - 1].frame);
        // Thrown at 1 m/s for 0.5 s toward the middle (they meet only after 0.9 s), falling.
        let dx = (last.translation[0] - first.translation[0]) * dir_x;
        assert!(dx > 0.4 && dx < 0.6, "{name} moved {dx} m along its throw");
        assert!(
            last.translation[1] < first.translation[1] - 0.2,
            "{name} fell"
        );
        assert!(t.first_non_finite().is_none());
    }
    // The stiffness override makes the right cube's elastic energy per unit strain larger:
    // its mass is the same, and its reported scale is 5.
    assert_eq!(objects[1]["stiffness_scale"], 5.0);
    assert_eq!(objects[0]["mass_kg"], objects[1]["mass_kg"]);
    // The first cube starts turned by 30° about y.
    let t = trajectory::read(&out.join("left.h5")).unwrap();
    let q = t.states[0].frame.rotation;
    let angle = 2.0 * q[0].abs().min(1.0).acos().to_degrees();
    assert!((angle - 30.0).abs() < 1e-6, "start angle {angle}");
    // Rendered: one GIF per view, only the object with splats drawn.
    let gif = dir.path().join("s.gif");
    let r = run(
        "pienerf-runtime",
        &[
            "render",
            "--scene-file",
            scene_s,
            "-o",
            gif.to_str().unwrap(),
        ],
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let front = dir.path().join("s_front.gif");
    assert!(std::fs::metadata(&front).unwrap().len() > 100);
}

/// Runs `simulate --scene-file` on `text` and returns the error line.
fn error_of(dir: &Path, text: &str) -> String {
    let scene = write(dir, "bad.toml", text);
    let out = dir.join("bad_out");
    let r = run(
        "pienerf-runtime",
        &[
            "simulate",
            "--scene-file",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
    );
    assert_ne!(r.code, Some(0), "{text}");
    assert!(!out.exists(), "no output on error");
    let lines: Vec<&str> = r.stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line: {}", r.stderr);
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    lines[0].to_string()
}

#[test]
fn each_bad_scene_names_its_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    cube(dir.path());
    let d = dir.path();
    let sim = "dt = 0.01\nsteps = 10";
    let prefix = format!("error: {}:", d.join("bad.toml").display());
    // (scene text, expected "LINE: KEY" and a word of the message)
    let cases: Vec<(String, &str, &str)> = vec![
        (
            scene_text(sim, "colour = 3\n"),
            "22: object[1].colour",
            "unknown field",
        ),
        (
            scene_text("dt = \"fast\"\nsteps = 10", ""),
            "2: simulation.dt",
            "invalid type",
        ),
        (
            scene_text(sim, "").replace(
                "model = \"cube.pien\"\nposition = [1.0",
                "model = \"x.pien\"\nposition = [1.0",
            ),
            "17: object[1].model",
            "no such file 'x.pien'",
        ),
        (
            scene_text(
                sim,
                "\n[[collider]]\ntype = \"sphere\"\ncenter = [0.0, 0.0, 0.0]\nradius = -1.0\n",
            ),
            "26: collider[0].radius",
            "not a positive number",
        ),
        (
            scene_text(sim, "\n[[collider]]\ntype = \"cone\"\n"),
            "24: collider[0].type",
            "unknown collider type",
        ),
        (
            scene_text(
                sim,
                "\n[[poke]]\nobject = 2\npoint = [0.1, 0.1, 0.1]\nforce = [1.0, 0.0, 0.0]\nstart = 0.0\nend = 1.0\n",
            ),
            "24: poke[0].object",
            "out of range",
        ),
        (
            scene_text("dt = 0.01", ""),
            "1: simulation.duration",
            "exactly one",
        ),
        (
            scene_text(sim, "").replace(
                "degrees = 30.0",
                "degrees = 30.0, quaternion = [1.0, 0.0, 0.0, 0.0]",
            ),
            "13: object[0].orientation",
            "either",
        ),
        ("[simulation\ndt = 1".into(), "1:", "unclosed table"),
    ];
    for (text, at, word) in cases {
        let line = error_of(d, &text);
        let expected = format!("{prefix}{at}");
        assert!(
            line.starts_with(&expected),
            "expected {expected:?}, got {line:?}"
        );
        assert!(line.contains(word), "{line:?} lacks {word:?}");
    }
}

#[test]
fn a_long_stress_run_with_large_pokes_and_fast_throws_stays_finite() {
    let dir = tempfile::tempdir().unwrap();
    cube(dir.path());
    // 10⁴ steps at dt = 1/30 under gravity, no ground: the cubes thrown into each other at
    // 4.5 m/s each (a closing speed of 9 m/s: 1.5 cube sizes per step; they meet after
    // ≈ 0.09 s and bounce, the world sub-stepping on the closing speed: docs/CONTACT.md),
    // one spinning at 42 rad/s, then pokes of ≈ 7 g on each, twice.
    let sim = "dt = 0.0333333333333\nsteps = 10000\ngravity = [0.0, -9.81, 0.0]\nframe_every = 500";
    let poke = |object: usize, force: &str, start: f64| {
        format!(
            "\n[[poke]]\nobject = {object}\npoint = [0.2, 0.2, 0.2]\nforce = {force}\n\
             start = {start}\nend = {}\n",
            start + 0.3
        )
    };
    let pokes = [
        poke(0, "[400.0, -600.0, 300.0]", 1.0),
        poke(1, "[-500.0, 700.0, 0.0]", 2.0),
        poke(0, "[-600.0, 0.0, -400.0]", 100.0),
        poke(1, "[0.0, -600.0, 600.0]", 200.0),
    ]
    .concat();
    let text = scene_text(sim, &pokes)
        .replace("ground = 0.0\n", "")
        .replace(
            "linear_velocity = [1.0, 0.0, 0.0]",
            "linear_velocity = [4.5, 0.0, 0.0]",
        )
        .replace(
            "linear_velocity = [-1.0, 0.0, 0.0]",
            "linear_velocity = [-4.5, 0.0, 0.0]",
        )
        .replace("position = [-1.0, 0.4, 0.0]", "position = [-0.5, 0.4, 0.0]")
        .replace("position = [1.0, 0.4, 0.0]", "position = [0.5, 0.4, 0.05]")
        .replace(
            "angular_velocity = [0.0, 0.0, 2.0]",
            "angular_velocity = [0.0, 30.0, 30.0]",
        );
    let scene = write(dir.path(), "stress.toml", &text);
    let out = dir.path().join("stress");
    // No time limit here (the corpus runner's is for bad inputs): 10⁴ steps of two bodies.
    let r = std::process::Command::new(binary("pienerf-runtime"))
        .args(["simulate", "--scene-file", scene.to_str().unwrap()])
        .args(["-o", out.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    let v = json(&String::from_utf8_lossy(&r.stdout));
    assert_eq!(v["steps"], 10000);
    for name in ["left", "right"] {
        let t = trajectory::read(&out.join(format!("{name}.h5"))).unwrap();
        assert_eq!(t.len(), 21);
        assert_eq!(t.first_non_finite(), None, "{name}");
    }
    assert!(v["total"]["final_energy"].as_f64().unwrap().is_finite());
    assert!(
        v["total"]["max_contacts"].as_u64().unwrap() > 0,
        "the throws collide"
    );
}
