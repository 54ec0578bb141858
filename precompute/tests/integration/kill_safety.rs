//! SIGKILL during `build`: the output names hold either the older model or a complete new one,
//! never a partial file, wherever the kill lands (before, during and after the write).
//!
//! Behaviour checked and stated: a killed run may leave its temporary files (`.NAME.tmp-PID`)
//! in the output folder; they never sit under an output name, and the next run does not read
//! them.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_runtime::io::{model_h5, pack};

const OLD: [&str; 6] = ["--ip-spacing", "0.04", "--kernels", "20", "--modes", "7"];
const NEW: [&str; 6] = ["--ip-spacing", "0.04", "--kernels", "20", "--modes", "9"];

fn build(scene: &Path, out: &Path, args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_pienerf-precompute"))
        .args([
            "build",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start pienerf-precompute")
}

fn temporaries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect()
}

/// How a file under an output name was found after a kill.
#[derive(Debug, PartialEq, Eq)]
enum Found {
    Old,
    New,
}

/// The file at `path` is the old one byte for byte, or a complete new model with `modes`
/// modes; anything else fails the test.
fn classify(path: &Path, old: &[u8], new_modes: usize, what: &str) -> Found {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{what}: {e}"));
    if bytes == old {
        return Found::Old;
    }
    let model = if path.extension().is_some_and(|e| e == "pien") {
        pack::read(path)
    } else {
        model_h5::read_model(path)
    }
    .unwrap_or_else(|e| panic!("{what}: neither the old file nor a readable model: {e}"));
    assert_eq!(model.modes.count(), new_modes, "{what}");
    Found::New
}

#[test]
fn a_killed_build_leaves_the_old_model_or_the_new_one_never_a_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("box.obj");
    TriangleMesh::cuboid([0.0; 3], [0.4, 0.3, 0.2])
        .write_obj(&scene)
        .unwrap();
    let out = dir.path().join("model.h5");
    let pien = dir.path().join("model.pien");
    assert!(build(&scene, &out, &OLD).wait().unwrap().success());
    let (old_h5, old_pien) = (std::fs::read(&out).unwrap(), std::fs::read(&pien).unwrap());

    // An uninterrupted new build, timed, and the moment its first temporary file appears.
    let t = Instant::now();
    let mut child = build(&scene, &out, &NEW);
    let mut first_temporary = None;
    while child.try_wait().unwrap().is_none() {
        if first_temporary.is_none() && !temporaries(dir.path()).is_empty() {
            first_temporary = Some(t.elapsed());
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let full = t.elapsed();
    let write_start = first_temporary.expect("the build writes through temporary files");
    assert_eq!(classify(&out, &old_h5, 9, "model.h5"), Found::New);
    std::fs::write(&out, &old_h5).unwrap();
    std::fs::write(&pien, &old_pien).unwrap();

    // Kill points: at the start and halfway through the run, then when the first temporary
    // file appears and a little after (the write).
    let mut seen = Vec::new();
    let points = [(None, 0.0), (None, 0.5)]
        .into_iter()
        .chain([0.0, 0.5, 2.0, 5.0, 15.0, 40.0].map(|ms| (Some(ms), 0.0)));
    for (after_temporary, fraction) in points {
        let mut child = build(&scene, &out, &NEW);
        if let Some(ms) = after_temporary {
            while temporaries(dir.path()).is_empty() && child.try_wait().unwrap().is_none() {
                std::thread::sleep(Duration::from_micros(100));
            }
            std::thread::sleep(Duration::from_secs_f64(ms * 1e-3));
        } else {
            std::thread::sleep(full.mul_f64(fraction));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        let left = temporaries(dir.path());
        let what = format!("kill {after_temporary:?} ms after the first temporary / at {fraction}");
        let found = (
            classify(&out, &old_h5, 9, &format!("model.h5, {what}")),
            classify(&pien, &old_pien, 9, &format!("model.pien, {what}")),
        );
        seen.push((what, found, left.len()));
        std::fs::write(&out, &old_h5).unwrap();
        std::fs::write(&pien, &old_pien).unwrap();
        for t in left {
            std::fs::remove_file(dir.path().join(t)).unwrap();
        }
    }
    eprintln!("full build {full:?}, write from {write_start:?}: {seen:?}");
    assert_eq!(seen[0].1, (Found::Old, Found::Old), "{seen:?}");
    // Some kill landed inside the write: temporaries left, the old files in place.
    assert!(
        seen.iter()
            .any(|(_, found, left)| *found == (Found::Old, Found::Old) && *left > 0),
        "{seen:?}"
    );
}
