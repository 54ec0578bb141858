//! `pienerf-precompute build` and `voxelize` end to end on small scenes of every input kind,
//! and their one-line errors on bad input.

use std::path::Path;
use std::process::Command;

use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_runtime::io::ply::write::write_ply;
use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};

fn precompute(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pienerf-precompute"))
        .args(args)
        .output()
        .expect("run pienerf-precompute")
}

fn write_box_obj(path: &Path, lo: [f64; 3], hi: [f64; 3]) {
    TriangleMesh::cuboid(lo, hi).write_obj(path).unwrap();
}

const SMALL: [&str; 6] = ["--ip-spacing", "0.04", "--kernels", "20", "--modes", "9"];

fn build_json(scene: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "build",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let o = precompute(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("JSON summary")
}

#[test]
fn build_mesh_writes_model_and_pack_and_inspect_agrees() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("box.obj");
    write_box_obj(&scene, [0.0; 3], [0.4, 0.3, 0.2]);
    let out = dir.path().join("model.h5");
    let v = build_json(&scene, &out, &SMALL);
    for key in [
        "ips",
        "kernels",
        "dofs",
        "modes",
        "rigid_modes",
        "frequencies_hz",
        "residuals",
    ] {
        assert!(!v[key].is_null(), "missing {key}");
    }
    for stage in [
        "import", "sample", "kernels", "shape", "assembly", "modal", "export", "total",
    ] {
        assert!(
            v["seconds"][stage].as_f64().unwrap() >= 0.0,
            "missing stage {stage}"
        );
    }
    assert_eq!(v["kernels"], 20);
    assert_eq!(v["dofs"], 600);
    assert_eq!(v["modes"], 9);
    assert_eq!(v["rigid_modes"], 6);
    let volume = v["total_volume_m3"].as_f64().unwrap();
    assert!((volume - 0.024).abs() < 0.024 * 1e-3, "volume {volume}");
    assert!(dir.path().join("model.pien").is_file());
    let o = precompute(&["inspect", out.to_str().unwrap(), "--json"]);
    assert!(o.status.success());
    let i: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(i["frequencies_hz"], v["frequencies_hz"]);
    assert_eq!(i["dofs"], 600);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left behind");
}

#[test]
fn voxelized_grid_and_point_cloud_build_like_the_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = dir.path().join("box.obj");
    write_box_obj(&mesh, [0.0; 3], [0.4, 0.3, 0.2]);
    let grid = dir.path().join("box_grid.h5");
    let o = precompute(&[
        "voxelize",
        mesh.to_str().unwrap(),
        "-o",
        grid.to_str().unwrap(),
        "--resolution",
        "48",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let from_mesh = build_json(&mesh, &dir.path().join("a.h5"), &SMALL);
    let from_grid = build_json(&grid, &dir.path().join("b.h5"), &SMALL);
    let vm = from_mesh["total_volume_m3"].as_f64().unwrap();
    let vg = from_grid["total_volume_m3"].as_f64().unwrap();
    assert!((vg - vm).abs() < 0.03 * vm, "grid volume {vg} vs mesh {vm}");

    // PIE-NeRF sampler form: cell centres with their volumes, pinned by a box at x < 0.05.
    let (mut x, mut y, mut z, mut vp) = (vec![], vec![], vec![], vec![]);
    let h = 0.04;
    for i in 0..10 {
        for j in 0..8 {
            for k in 0..5 {
                x.push((i as f64 + 0.5) * h);
                y.push((j as f64 + 0.5) * h);
                z.push((k as f64 + 0.5) * h);
                vp.push(h * h * h);
            }
        }
    }
    let n = x.len();
    let cloud = dir.path().join("points.ply");
    let vertex = Element::new("vertex", n)
        .with_scalar("x", ScalarType::F64, x)
        .with_scalar("y", ScalarType::F64, y)
        .with_scalar("z", ScalarType::F64, z)
        .with_scalar("vp", ScalarType::F64, vp);
    write_ply(&cloud, PlyFormat::BinaryLittleEndian, &[], &[vertex]).unwrap();
    let pinned = [
        "--pin-box",
        "-1",
        "-1",
        "-1",
        "0.05",
        "1",
        "1",
        "--kernels",
        "20",
        "--modes",
        "4",
    ];
    let v = build_json(&cloud, &dir.path().join("c.h5"), &pinned);
    assert_eq!(v["ips"], n);
    assert_eq!(v["pinned_ips"], 8 * 5);
    assert_eq!(v["rigid_modes"], 0);
    assert!(v["frequencies_hz"][0].as_f64().unwrap() > 0.0);
}

#[test]
fn build_with_modal_derivatives_exports_an_m_orthonormal_pca_basis() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("box.obj");
    write_box_obj(&scene, [0.0; 3], [0.4, 0.3, 0.2]);
    let out = dir.path().join("md.h5");
    let mut args = SMALL.to_vec();
    args.push("--modal-derivatives");
    let v = build_json(&scene, &out, &args);
    assert_eq!(v["basis_kind"], "modal-derivatives-pca");
    assert_eq!(v["modes"], 9);
    assert_eq!(v["rigid_modes"], 6);
    assert_eq!(v["modal_derivatives"]["linear_modes"], 3);
    assert_eq!(v["modal_derivatives"]["derivatives"], 6);
    assert!(
        v["modal_derivatives"]["worst_solve_residual"]
            .as_f64()
            .unwrap()
            <= 1e-7
    );
    assert!(v["seconds"]["modal_derivatives"].as_f64().unwrap() >= 0.0);
    let f: Vec<f64> = v["frequencies_hz"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(f[6..].windows(2).all(|w| w[0] <= w[1]) && f[6] > 0.0);
    let full = pienerf_runtime::io::model_h5::read_full_space(&out)
        .unwrap()
        .expect("full-space data");
    assert_eq!(full.basis_kind, "modal-derivatives-pca");
    // M-orthonormality of the exported basis ([dof][mode], row-major).
    let (n, r) = (full.mass.nrows, 9);
    let col = |j: usize| {
        (0..n)
            .map(|i| full.mode_basis[i * r + j])
            .collect::<Vec<f64>>()
    };
    for a in 0..r {
        let ma = full.mass.mul_vec(&col(a));
        for b in 0..r {
            let g: f64 = col(b).iter().zip(&ma).map(|(x, y)| x * y).sum();
            let want = if a == b { 1.0 } else { 0.0 };
            assert!((g - want).abs() < 1e-9, "Gram[{a}][{b}] = {g}");
        }
    }
    let linear = build_json(&scene, &dir.path().join("lin.h5"), &SMALL);
    assert_eq!(linear["basis_kind"], "linear-modes");
    let f_lin = linear["frequencies_hz"][6].as_f64().unwrap();
    assert!(
        f[6] >= f_lin * (1.0 - 1e-6),
        "Ritz {} below the eigenvalue {f_lin}",
        f[6]
    );
}

fn assert_bad_input(args: &[&str], needle: &str, out: &Path) {
    let o = precompute(args);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    // Off a terminal the binary reports each finished stage on a line of its own.
    let errors: Vec<&str> = err.lines().filter(|l| !l.starts_with("stage ")).collect();
    assert_eq!(errors.len(), 1, "not one line: {err}");
    assert!(errors[0].starts_with("error: "), "{err}");
    assert!(err.contains(needle), "{err} lacks {needle}");
    assert!(!out.exists(), "output written despite the error");
}

#[test]
fn build_rejects_bad_input_with_one_line_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.h5");
    let o = out.to_str().unwrap();
    let missing = dir.path().join("missing.obj");
    assert_bad_input(
        &["build", missing.to_str().unwrap(), "-o", o],
        "missing.obj",
        &out,
    );
    let txt = dir.path().join("scene.txt");
    std::fs::write(&txt, "x").unwrap();
    assert_bad_input(
        &["build", txt.to_str().unwrap(), "-o", o],
        "unsupported",
        &out,
    );
    let mesh = dir.path().join("box.obj");
    write_box_obj(&mesh, [0.0; 3], [0.4, 0.3, 0.2]);
    let m = mesh.to_str().unwrap();
    assert_bad_input(&["build", m, "-o", o, "--poisson", "0.6"], "Poisson", &out);
    assert_bad_input(
        &[
            "build",
            m,
            "-o",
            o,
            "--ip-spacing",
            "0.1",
            "--kernels",
            "50",
        ],
        "per kernel",
        &out,
    );
    assert_bad_input(
        &["build", m, "-o", dir.path().to_str().unwrap()],
        "directory",
        &out,
    );
    let flat = dir.path().join("flat.obj");
    std::fs::write(&flat, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    assert_bad_input(
        &["build", flat.to_str().unwrap(), "-o", o],
        "flat.obj",
        &out,
    );
}
