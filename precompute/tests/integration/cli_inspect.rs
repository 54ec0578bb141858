//! `pienerf-precompute inspect` end to end: summaries and one-line errors on bad files.

use std::path::Path;
use std::process::Command;

use pienerf_runtime::io::{h5, model_h5};
use pienerf_runtime::model::testing::synthetic;

/// HDF5 opens files without close-on-exec: a file another test thread is writing can stay
/// locked inside a spawned child. The tests of this binary therefore run one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn precompute(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pienerf-precompute"))
        .args(args)
        .output()
        .expect("run pienerf-precompute")
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn inspect_prints_text_and_json() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.h5");
    let model = synthetic(40, 9, 2);
    model_h5::write_model(&p, &model, None).unwrap();
    let o = precompute(&["inspect", p.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("IPs          40"), "{text}");
    assert!(text.contains("9 (6 rigid)"), "{text}");

    let o = precompute(&["inspect", p.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["ips"], 40);
    assert_eq!(v["modes"], 9);
    assert_eq!(v["rigid_modes"], 6);
    let f = v["frequencies_hz"].as_array().unwrap();
    assert_eq!(f.len(), 9);
    let expected = model.modes.eigenvalues[8].sqrt() / (2.0 * std::f64::consts::PI);
    assert!((f[8].as_f64().unwrap() - expected).abs() < 1e-9 * expected);
    assert_eq!(v["seconds"]["modal"], 1.5);
}

fn assert_one_line_error(path: &Path, needle: &str) {
    let o = precompute(&["inspect", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(needle), "{err} lacks {needle}");
}

#[test]
fn inspect_rejects_bad_files_with_one_line() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.h5");
    model_h5::write_model(&good, &synthetic(3000, 10, 3), None).unwrap();
    let bytes = std::fs::read(&good).unwrap();

    let truncated = dir.path().join("truncated.h5");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    assert_one_line_error(&truncated, "truncated.h5");

    let text = dir.path().join("text.h5");
    std::fs::write(&text, "hello").unwrap();
    assert_one_line_error(&text, "not an HDF5 file");

    let foreign = dir.path().join("foreign.h5");
    h5::write_atomically(&foreign, |root| {
        h5::write_str_attr(root, "format", "pienerf-radiance-grid").map_err(h5::h5err(&foreign))
    })
    .unwrap();
    assert_one_line_error(&foreign, "pienerf-radiance-grid");

    let versioned = dir.path().join("versioned.h5");
    h5::write_atomically(&versioned, |root| {
        h5::write_str_attr(root, "format", "pienerf-model").map_err(h5::h5err(&versioned))?;
        h5::write_scalar_attr(root, "format_version", 7u32).map_err(h5::h5err(&versioned))
    })
    .unwrap();
    assert_one_line_error(&versioned, "version 7");
    assert_one_line_error(&dir.path().join("absent.h5"), "absent.h5");
    assert_one_line_error(dir.path(), "directory");
}

#[test]
fn usage_errors_exit_2() {
    let _serial = serial();
    let o = precompute(&["inspect"]);
    assert_eq!(o.status.code(), Some(2));
    let o = precompute(&["no-such-command"]);
    assert_eq!(o.status.code(), Some(2));
}
