//! `pienerf-precompute deform-bench` end to end on a small box model, and its one-line errors.

use std::path::Path;
use std::process::Command;

use pienerf_precompute::import::mesh::TriangleMesh;

fn precompute(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pienerf-precompute"))
        .args(args)
        .output()
        .expect("run pienerf-precompute")
}

fn ok(o: &std::process::Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A box mesh, its 24-cell radiance grid and a small model of it.
fn fixtures(dir: &Path) -> (String, String) {
    let mesh = dir.join("box.obj");
    TriangleMesh::cuboid([0.0; 3], [0.4, 0.3, 0.2])
        .write_obj(&mesh)
        .unwrap();
    let grid = dir.join("box_grid.h5");
    let model = dir.join("box.h5");
    let (m, g) = (mesh.to_str().unwrap(), grid.to_str().unwrap());
    ok(&precompute(&["voxelize", m, "-o", g, "--resolution", "24"]));
    let mo = model.to_str().unwrap();
    ok(&precompute(&[
        "build",
        m,
        "-o",
        mo,
        "--ip-spacing",
        "0.03",
        "--kernels",
        "30",
        "--modes",
        "9",
        "--json",
    ]));
    (mo.to_string(), g.to_string())
}

#[test]
fn deform_bench_scores_warps_and_rejects_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let (model, grid) = fixtures(dir.path());
    let images = dir.path().join("img");
    let mut psnr = Vec::new();
    for warp in ["linear", "quadratic"] {
        let o = precompute(&[
            "deform-bench",
            &model,
            "--scene",
            &grid,
            "--deformation",
            "twist:40",
            "--warp",
            warp,
            "--size",
            "32",
            "24",
            "--views",
            "2",
            "--images",
            images.to_str().unwrap(),
            "--json",
        ]);
        ok(&o);
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        for key in ["psnr", "mse", "warp_points_per_second", "projection_error"] {
            assert!(v[key].as_f64().is_some_and(f64::is_finite), "{key}: {v}");
        }
        assert_eq!(v["per_view"].as_array().unwrap().len(), 2);
        assert_eq!(v["images"].as_array().unwrap().len(), 2);
        psnr.push(v["psnr"].as_f64().unwrap());
    }
    // The second-order warp is at least as faithful as the first-order one.
    assert!(psnr[1] >= psnr[0] - 0.5, "{psnr:?}");
    assert!(psnr[1] > 30.0, "{psnr:?}");
    let png = std::fs::read(images.join("twist_40_quadratic_view0.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");

    let bare = dir.path().join("bare.h5");
    let m = pienerf_runtime::io::model_h5::read_model(Path::new(&model)).unwrap();
    pienerf_runtime::io::model_h5::write_model(&bare, &m, None).unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--deformation", "wobble"], "wobble"),
        (vec!["--deformation", "squash:1.5"], "squash"),
        (vec!["--deformation", "bend", "--views", "0"], "--views"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["deform-bench", model.as_str(), "--scene", grid.as_str()];
        args.extend(extra);
        let o = precompute(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    let o = precompute(&[
        "deform-bench",
        bare.to_str().unwrap(),
        "--scene",
        &grid,
        "--deformation",
        "shear",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("bare.h5") && err.contains("kernels"), "{err}");
}
