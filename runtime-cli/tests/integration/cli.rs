//! `pienerf-runtime info` and `pack` on both model forms, and their errors.

use std::process::Command;

use pienerf_runtime::io::{model_h5, pack};
use pienerf_runtime::model::testing::synthetic;

use crate::serial;

fn runtime(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pienerf-runtime"))
        .args(args)
        .output()
        .expect("run pienerf-runtime")
}

#[test]
fn info_reads_both_forms_and_pack_converts() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let h5 = dir.path().join("m.h5");
    let model = synthetic(25, 8, 9);
    model_h5::write_model(&h5, &model, None).unwrap();
    let pien = dir.path().join("m.pien");
    let o = runtime(&["pack", h5.to_str().unwrap(), "-o", pien.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(pack::read(&pien).unwrap(), model);
    let mut outs = Vec::new();
    for p in [&h5, &pien] {
        let o = runtime(&["info", p.to_str().unwrap(), "--json"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["ips"], 25);
        assert_eq!(v["modes"], 8);
        outs.push(v);
    }
    assert_eq!(outs[0], outs[1]);
}

#[test]
fn info_rejects_a_corrupt_pack_with_one_line() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.pien");
    std::fs::write(&p, b"PIENERF\0\x01\x00\x00\x00garbage").unwrap();
    let o = runtime(&["info", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("bad.pien"), "{err}");
}

/// A synthetic model with physically sized mode data and no cubature.
fn sim_model(dir: &std::path::Path) -> std::path::PathBuf {
    let mut m = synthetic(40, 10, 4);
    m.modes.gradient.iter_mut().for_each(|v| *v *= 0.1);
    m.modes.displacement.iter_mut().for_each(|v| *v *= 0.01);
    m.cubature = Default::default();
    let p = dir.join("sim.h5");
    model_h5::write_model(&p, &m, None).unwrap();
    p
}

#[test]
fn simulate_writes_a_trajectory_and_a_json_summary() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let model = sim_model(dir.path());
    let traj = dir.path().join("traj.h5");
    let o = runtime(&[
        "simulate",
        model.to_str().unwrap(),
        "-o",
        traj.to_str().unwrap(),
        "--steps",
        "20",
        "--dt",
        "0.01",
        "--gravity",
        "0",
        "-9.81",
        "0",
        "--poke",
        "0.5",
        "0.5",
        "0.5",
        "0",
        "-50",
        "0",
        "0",
        "0.1",
        "--frame-every",
        "5",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "steps_per_second",
        "newton_iterations_mean",
        "max_displacement",
        "final_energy",
    ] {
        assert!(v[key].as_f64().is_some_and(f64::is_finite), "{key}: {v}");
    }
    assert_eq!(v["unconverged_steps"], 0);
    let t = pienerf_runtime::io::trajectory::read(&traj).unwrap();
    assert_eq!(t.len(), 5);
    assert_eq!(t.coordinates(), 4);
    assert!((t.time[4] - 0.2).abs() < 1e-12);
    // The free body falls: ½ g t² = 0.196 m, a little more from the downward poke.
    let drop = t.states[0].frame.translation[1] - t.states[4].frame.translation[1];
    assert!(drop > 0.19 && drop < 0.5, "fell {drop} m");
}

#[test]
fn simulate_rejects_bad_input_with_one_line_and_writes_nothing() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let model = sim_model(dir.path());
    let m = model.to_str().unwrap();
    let traj = dir.path().join("t.h5");
    let out = traj.to_str().unwrap();
    let cases: Vec<Vec<&str>> = vec![
        vec!["simulate", m, "-o", out, "--dt", "0"],
        vec!["simulate", m, "-o", out, "--forces", "cubature"],
        vec!["simulate", m, "-o", out, "--modes", "99"],
        vec![
            "simulate", m, "-o", out, "--poke", "0", "0", "0", "1", "0", "0", "1.0", "0.5",
        ],
        vec!["simulate", "/nonexistent/model.h5", "-o", out],
    ];
    for args in cases {
        let o = runtime(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(!traj.exists(), "{args:?} wrote output");
    }
}

/// A gravity of 10³⁰⁰ m/s² makes the kinetic energy of the first step overflow: `simulate`
/// stops naming the step and its time, and writes no trajectory (an older file survives).
#[test]
fn simulate_stops_at_a_blow_up_and_writes_nothing() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let model = sim_model(dir.path());
    let fresh = dir.path().join("fresh.h5");
    let older = dir.path().join("older.h5");
    std::fs::write(&older, b"an older trajectory").unwrap();
    for traj in [&fresh, &older] {
        let before = std::fs::read(traj).ok();
        let o = runtime(&[
            "simulate",
            model.to_str().unwrap(),
            "-o",
            traj.to_str().unwrap(),
            "--steps",
            "10",
            "--dt",
            "0.5",
            "--gravity",
            "0",
            "-1e300",
            "0",
        ]);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(
            err.starts_with("error: simulation blew up at step 1 (t = 0.500000 s): non-finite"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        assert_eq!(std::fs::read(traj).ok(), before, "{}", traj.display());
    }
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp")), "{names:?}");
}
