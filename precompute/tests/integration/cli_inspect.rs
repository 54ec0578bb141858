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

/// Decodes a PNG into (width, height, RGB bytes).
fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// Distinct pixel values inside the rectangle `[x0, x1) × [y0, y1)`.
fn distinct_colours(rgb: &[u8], width: u32, (x0, y0, x1, y1): (u32, u32, u32, u32)) -> usize {
    let mut seen = std::collections::HashSet::new();
    for y in y0..y1 {
        for x in x0..x1 {
            let i = 3 * (y * width + x) as usize;
            seen.insert([rgb[i], rgb[i + 1], rgb[i + 2]]);
        }
    }
    seen.len()
}

fn assert_plot_has_its_panels(png_path: &Path) {
    use pienerf_precompute::inspect::plot::{HEIGHT, PANELS, WIDTH};
    let (w, h, rgb) = decode_png(png_path);
    assert_eq!((w, h), (WIDTH, HEIGHT));
    assert!(
        distinct_colours(&rgb, w, (0, 0, w, h)) > 10,
        "background is one colour"
    );
    for (name, x0, y0, x1, y1) in PANELS {
        let n = distinct_colours(&rgb, w, (x0, y0, x1, y1));
        assert!(n > 5, "panel {name} is (nearly) uniform: {n} colours");
    }
}

#[test]
fn inspect_plot_writes_a_png_with_its_panels() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    // A real model (kernels in the file) from a small box.
    let obj = dir.path().join("box.obj");
    pienerf_precompute::import::mesh::TriangleMesh::cuboid([0.0; 3], [0.4, 0.3, 0.2])
        .write_obj(&obj)
        .unwrap();
    let model = dir.path().join("box.h5");
    let o = precompute(&[
        "build",
        obj.to_str().unwrap(),
        "-o",
        model.to_str().unwrap(),
        "--ip-spacing",
        "0.04",
        "--kernels",
        "20",
        "--modes",
        "9",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path().join("box.png");
    let o = precompute(&[
        "inspect",
        model.to_str().unwrap(),
        "--plot",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains(&format!("wrote {}", out.display())), "{text}");
    assert_plot_has_its_panels(&out);
    if let Ok(keep) = std::env::var("PIENERF_KEEP_PLOT") {
        std::fs::copy(&out, keep).unwrap();
    }

    // A model without full-space data (no kernels): IPs only, JSON names the plot.
    let bare = dir.path().join("bare.h5");
    model_h5::write_model(&bare, &synthetic(40, 9, 6), None).unwrap();
    let out = dir.path().join("bare.png");
    let o = precompute(&[
        "inspect",
        bare.to_str().unwrap(),
        "--json",
        "--plot",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["plot"], out.to_str().unwrap());
    assert_plot_has_its_panels(&out);

    // A directory as the output: one line, exit 2, nothing left behind.
    let o = precompute(&[
        "inspect",
        bare.to_str().unwrap(),
        "--plot",
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(dir.path().to_str().unwrap()), "{err}");
}
