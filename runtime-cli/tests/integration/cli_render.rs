//! `pienerf-runtime render` end to end on a synthetic model and a small radiance grid, and its
//! one-line errors on bad input.

use std::path::Path;
use std::process::Command;

use nalgebra::Point3;
use pienerf_runtime::field::{Aabb, RadianceGrid};
use pienerf_runtime::io::grid_h5;
use pienerf_runtime::io::model_h5;
use pienerf_runtime::model::testing::synthetic;

use crate::serial;

fn runtime(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pienerf-runtime"))
        .args(args)
        .output()
        .expect("run pienerf-runtime")
}

/// A synthetic model (IPs in the unit cube) and a 16³ grid holding a ball inside the cube.
fn fixtures(dir: &Path) -> (String, String) {
    let model = dir.join("m.h5");
    model_h5::write_model(&model, &synthetic(400, 8, 3), None).unwrap();
    let n = 16;
    let b = Aabb::new(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0));
    let mut g =
        RadianceGrid::new([n; 3], b, vec![0.0; n * n * n], vec![0.6; 3 * n * n * n]).unwrap();
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let c = g.cell_center(x, y, z);
                if (c - Point3::new(0.5, 0.5, 0.5)).norm() < 0.3 {
                    let i = g.index(x, y, z);
                    g.density[i] = 300.0;
                }
            }
        }
    }
    let grid = dir.join("g.h5");
    grid_h5::write_grid(&grid, &g).unwrap();
    (
        model.to_str().unwrap().to_string(),
        grid.to_str().unwrap().to_string(),
    )
}

#[test]
fn render_writes_pngs_and_a_gif_atomically() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (model, grid) = fixtures(dir.path());
    let out = dir.path().join("frames");
    let o = runtime(&[
        "render",
        &model,
        "--scene",
        &grid,
        "--orbit",
        "2",
        "--size",
        "24",
        "16",
        "-o",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["images"], 2);
    assert_eq!(v["renderer"], "march");
    let per = &v["seconds_per_frame"];
    let sum: f64 = ["deform", "project", "bin_sort", "shade"]
        .iter()
        .map(|k| per[k].as_f64().unwrap())
        .sum();
    assert!((sum - per["total"].as_f64().unwrap()).abs() < 1e-9, "{per}");
    assert_eq!(per["bin_sort"], 0.0);
    let fps = v["frames_per_second"].as_f64().unwrap();
    assert!(
        (fps * per["total"].as_f64().unwrap() - 1.0).abs() < 1e-9,
        "{v}"
    );
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["frame_0000_view_000.png", "frame_0000_view_001.png"]
    );
    let png = std::fs::read(out.join(&names[0])).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // IHDR width and height, big-endian.
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 24);
    assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 16);

    let gif = dir.path().join("anim.gif");
    let o = runtime(&[
        "render",
        &model,
        "--scene",
        &grid,
        "--orbit",
        "3",
        "--size",
        "16",
        "16",
        "--warp",
        "linear",
        "-o",
        gif.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    // Nothing but the outputs is left behind (temporary files were renamed).
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn render_rejects_bad_input_with_one_line_and_exit_2() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (model, grid) = fixtures(dir.path());
    let out = dir.path().join("o");
    let out = out.to_str().unwrap();
    let bad_json = dir.path().join("t.json");
    std::fs::write(&bad_json, "{\"frames\": []}").unwrap();
    let obj = dir.path().join("s.obj");
    std::fs::write(&obj, "v 0 0 0\n").unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "render",
                &model,
                "--scene",
                obj.to_str().unwrap(),
                "-o",
                out,
            ],
            "s.obj",
        ),
        (
            vec![
                "render", &model, "--scene", &grid, "--size", "0", "8", "-o", out,
            ],
            "--size",
        ),
        (
            vec![
                "render", &model, "--scene", &grid, "--orbit", "0", "-o", out,
            ],
            "--orbit",
        ),
        (
            vec![
                "render",
                &model,
                "--scene",
                &grid,
                "--camera",
                bad_json.to_str().unwrap(),
                "-o",
                out,
            ],
            "t.json",
        ),
        (
            vec!["render", "missing.h5", "--scene", &grid, "-o", out],
            "missing.h5",
        ),
        (
            vec![
                "render",
                &model,
                "--scene",
                &grid,
                "--renderer",
                "splat",
                "-o",
                out,
            ],
            "--renderer splat",
        ),
        (
            vec![
                "render",
                &model,
                "--scene",
                &grid,
                "--trajectory",
                "nope.h5",
                "-o",
                out,
            ],
            "nope.h5",
        ),
    ];
    for (args, needle) in cases {
        let o = runtime(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn render_mode_animates_one_mode_and_all_makes_a_contact_sheet() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (model, grid) = fixtures(dir.path());
    let frames = dir.path().join("mode6");
    let o = runtime(&[
        "render",
        &model,
        "--scene",
        &grid,
        "--mode",
        "6",
        "--cycles",
        "2",
        "--size",
        "24",
        "16",
        "-o",
        frames.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        v["frames"], 33,
        "16 frames per cycle, two cycles, back to rest"
    );
    let sheet = dir.path().join("sheet.png");
    let o = runtime(&[
        "render",
        &model,
        "--scene",
        &grid,
        "--mode",
        "all",
        "--size",
        "24",
        "16",
        "-o",
        sheet.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        v["modes"], 2,
        "the synthetic model has 8 modes, 6 of them rigid"
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&sheet).unwrap(),
    ));
    let info = decoder.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (2 * 24, 16 + 22));
    let out = dir.path().join("x.gif");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["--mode", "3"], "rigid"),
        (vec!["--mode", "8"], "elastic modes are 6..=7"),
        (vec!["--mode", "6", "--amplitude=-1"], "--amplitude"),
    ] {
        let mut all = vec!["render", &model, "--scene", &grid, "-o", out];
        all.extend(args.iter().copied());
        let o = runtime(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    let o = runtime(&[
        "render", &model, "--scene", &grid, "--mode", "all", "-o", out,
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains(".png contact sheet"));
}

/// A 3DGS file of `n` small splats inside the unit cube (degree-0 colour, Inria names).
fn splat_scene(path: &Path, n: usize) {
    use pienerf_runtime::io::ply::write::write_ply;
    use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};
    let names = [
        "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
        "rot_0", "rot_1", "rot_2", "rot_3",
    ];
    let mut vertex = Element::new("vertex", n);
    for (j, name) in names.iter().enumerate() {
        let col = (0..n)
            .map(|i| {
                let t = (i as f64 + 0.5) / n as f64;
                match j {
                    0 => 0.2 + 0.6 * t,
                    1 => 0.2 + 0.6 * ((7.0 * t) % 1.0),
                    2 => 0.2 + 0.6 * ((13.0 * t) % 1.0),
                    3..=5 => -1.0,
                    6 => 3.0,
                    7..=9 => (0.05f64).ln(),
                    10 => 1.0,
                    _ => 0.0,
                }
            })
            .collect();
        vertex = vertex.with_scalar(name, ScalarType::F32, col);
    }
    write_ply(path, PlyFormat::BinaryLittleEndian, &[], &[vertex]).unwrap();
}

#[test]
fn render_draws_a_3dgs_scene_with_the_splat_renderer_by_default() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = fixtures(dir.path());
    let scene = dir.path().join("s.ply");
    splat_scene(&scene, 200);
    let out = dir.path().join("frames");
    let o = runtime(&[
        "render",
        &model,
        "--scene",
        scene.to_str().unwrap(),
        "--size",
        "32",
        "24",
        "-o",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["renderer"], "splat");
    let per = &v["seconds_per_frame"];
    for k in ["deform", "project", "bin_sort", "shade", "total"] {
        assert!(per[k].as_f64().unwrap() > 0.0, "{k}: {per}");
    }
    assert!(v["frames_per_second"].as_f64().unwrap() > 0.0);
    let png = std::fs::read(out.join("frame_0000_view_000.png")).unwrap();
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 32);
}
