//! HDF5 interop against the reference library. Every file kind the project writes (model,
//! scene grid, trajectory) is read by h5py (Debian's python3-h5py, linked to libhdf5) and by
//! `h5dump`, and must give exactly the values we wrote; files written by h5py (libver latest,
//! gzip + shuffle, int64, float64) must read back into the same model, grid and trajectory.
//!
//! Needs `/usr/bin/python3` with h5py and `h5dump`, which `.ci/run` installs. Without them the
//! test says so and passes, except under `CI=true`, where their absence is a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::Point3;
use pienerf_precompute::meshless::kernels::KernelOptions;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::pipeline::{self, BuildOptions, CubatureSettings};
use pienerf_precompute::progress::Reporter;
use pienerf_runtime::field::{Aabb, RadianceGrid};
use pienerf_runtime::io::model_h5::{self, FullSpace};
use pienerf_runtime::io::{grid_h5, trajectory};
use pienerf_runtime::model::state::{RigidFrame, State};
use pienerf_runtime::{ReducedModel, io::trajectory::Trajectory};
use pienerf_tests::{STEEL, write_box_obj};
use serde_json::Value;

const PYTHON: &str = "/usr/bin/python3";

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/h5_interop.py")
}

/// Whether h5py and h5dump are here; under CI their absence fails the test.
fn tools_present() -> bool {
    let h5py = Command::new(PYTHON)
        .args(["-c", "import h5py, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    let h5dump = Command::new("h5dump")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let present = h5py && h5dump;
    if !present {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI needs /usr/bin/python3 with h5py and h5dump (apt-get install python3-h5py hdf5-tools)"
        );
        eprintln!("h5_interop: h5py or h5dump missing, interop not checked");
    }
    present
}

fn run(cmd: &mut Command) {
    let o = cmd.output().expect("run interop tool");
    assert!(
        o.status.success(),
        "{cmd:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn dump(file: &Path) -> Value {
    let out = file.with_extension("json");
    run(Command::new(PYTHON)
        .arg(script())
        .arg("dump")
        .arg(file)
        .arg(&out));
    serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

fn rewrite(src: &Path, dst: &Path) {
    run(Command::new(PYTHON)
        .arg(script())
        .arg("rewrite")
        .arg(src)
        .arg(dst));
}

/// The exact values of a dumped dataset as f64 (floats from their bits, integers converted).
fn values(d: &Value, path: &str) -> Vec<f64> {
    let ds = &d["datasets"][path];
    assert!(ds.is_object(), "h5py does not see {path}");
    ds["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| match v {
            Value::String(hex) => {
                let bytes: Vec<u8> = (0..8)
                    .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
                    .collect();
                f64::from_le_bytes(bytes.try_into().unwrap())
            }
            n => n.as_i64().unwrap() as f64,
        })
        .collect()
}

fn assert_dataset(d: &Value, path: &str, dtype: &str, shape: &[usize], expected: &[f64]) {
    let ds = &d["datasets"][path];
    assert_eq!(ds["dtype"], dtype, "{path} dtype");
    let got: Vec<usize> = ds["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(got, shape, "{path} shape");
    let v = values(d, path);
    assert_eq!(v.len(), expected.len(), "{path} length");
    for (i, (a, b)) in v.iter().zip(expected).enumerate() {
        assert_eq!(
            a.to_bits(),
            b.to_bits(),
            "{path}[{i}]: h5py {a} vs written {b}"
        );
    }
}

fn str_attr<'a>(d: &'a Value, kind: &str, path: &str, name: &str) -> &'a str {
    let a = &d[kind][path]["attrs"][name];
    assert_eq!(
        a["kind"], "str",
        "{path}:{name} is not a str attribute: {a}"
    );
    a["value"].as_str().unwrap()
}

/// `h5dump -b LE` of one dataset: its raw little-endian bytes.
fn h5dump_bytes(file: &Path, dataset: &str) -> Vec<u8> {
    let out = file.with_extension(format!("{}.bin", dataset.replace('/', "_")));
    run(Command::new("h5dump")
        .args(["-b", "LE", "-d", dataset, "-o"])
        .arg(&out)
        .arg(file));
    std::fs::read(out).unwrap()
}

fn le_bytes_f64(v: impl IntoIterator<Item = f64>) -> Vec<u8> {
    v.into_iter().flat_map(f64::to_le_bytes).collect()
}

fn build_model(dir: &Path) -> PathBuf {
    let scene = dir.join("box.obj");
    write_box_obj(&scene, [0.0, 0.0, 0.0], [0.4, 0.2, 0.2]);
    let output = dir.join("model.h5");
    let opts = BuildOptions {
        scene,
        output: output.clone(),
        modes: 9,
        kernels: KernelOptions::default(),
        kernel_count: Some(20),
        ip_spacing: Some(0.04),
        material: STEEL,
        pins: Vec::new(),
        basis: Basis::Quadratic,
        scale: 1.0,
        command_line: "h5_interop".into(),
        progress: Reporter::none(),
        modal_derivatives: false,
        gravity_snapshots: None,
        cubature: Some(CubatureSettings {
            max_points: 12,
            error_target: 1e-3,
        }),
        max_memory: None,
        error_estimate: false,
        capture: Default::default(),
        preview: None,
    };
    pipeline::build(&opts).unwrap();
    output
}

fn check_model(d: &Value, m: &ReducedModel, full: &FullSpace) {
    assert_eq!(str_attr(d, "groups", "/", "format"), "pienerf-model");
    let n = m.ips.len();
    let r = m.modes.count();
    let flat = |v: &[[f64; 3]]| v.iter().flatten().copied().collect::<Vec<f64>>();
    assert_dataset(d, "/ips/position", "<f8", &[n, 3], &flat(&m.ips.position));
    assert_dataset(d, "/ips/volume", "<f8", &[n], &m.ips.volume);
    assert_dataset(d, "/ips/extent", "<f8", &[n, 3], &flat(&m.ips.extent));
    assert_dataset(d, "/ips/mu", "<f8", &[n], &m.ips.mu);
    let pinned: Vec<f64> = m.ips.pinned.iter().map(|&p| p as u8 as f64).collect();
    assert_dataset(d, "/ips/pinned", "|u1", &[n], &pinned);
    assert_dataset(d, "/modes/eigenvalues", "<f8", &[r], &m.modes.eigenvalues);
    let widen = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    assert_dataset(
        d,
        "/modes/ip_hessian",
        "<f4",
        &[n, r, 3, 3, 3],
        &widen(&m.modes.hessian),
    );
    let idx: Vec<f64> = m.cubature.ip_index.iter().map(|&i| i as f64).collect();
    assert!(!idx.is_empty(), "the test model has a cubature");
    assert_dataset(d, "/cubature/ip_index", "<u4", &[idx.len()], &idx);
    assert_dataset(
        d,
        "/cubature/weight",
        "<f8",
        &[idx.len()],
        &m.cubature.weight,
    );
    let k = &full.stiffness;
    assert_dataset(d, "/matrices/stiffness/data", "<f8", &[k.nnz()], &k.data);
    let ind: Vec<f64> = k.indices.iter().map(|&i| i as f64).collect();
    assert_dataset(d, "/matrices/stiffness/indices", "<i4", &[k.nnz()], &ind);
    let ptr: Vec<f64> = k.indptr.iter().map(|&i| i as f64).collect();
    assert_dataset(d, "/matrices/stiffness/indptr", "<i8", &[k.nrows + 1], &ptr);
    assert_dataset(
        d,
        "/matrices/mass/data",
        "<f8",
        &[full.mass.nnz()],
        &full.mass.data,
    );
    let ds = &d["datasets"];
    assert_eq!(
        ds["/matrices/mass/indices"]["address"], ds["/matrices/stiffness/indices"]["address"],
        "M's indices are a hard link to K's"
    );
    assert_eq!(ds["/matrices/stiffness/indices"]["shuffle"], true);
    assert_eq!(ds["/matrices/stiffness/indices"]["compression"], "gzip");
    assert_dataset(d, "/modes/basis", "<f8", &[k.nrows, r], &full.mode_basis);
    for (path, info) in ds.as_object().unwrap() {
        assert!(
            info["attrs"]["unit"]["kind"] == "str" && info["attrs"]["description"]["kind"] == "str",
            "{path} lacks unit/description string attributes"
        );
    }
    let rigid = &d["groups"]["/rigid"]["attrs"];
    assert_eq!(rigid["center_of_mass"]["shape"], serde_json::json!([3]));
    let scale = &d["groups"]["/scene"]["attrs"]["scale"];
    assert_eq!(scale["kind"], "<f8");
}

fn grid_and_trajectory(
    dir: &Path,
    model: &ReducedModel,
) -> (RadianceGrid, PathBuf, Trajectory, PathBuf) {
    let dims = [40, 30, 20];
    let n = dims[0] * dims[1] * dims[2];
    let density: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 * 0.01).collect();
    let rgb: Vec<f32> = (0..3 * n).map(|i| (i % 97) as f32 / 97.0).collect();
    let bbox = Aabb::new(Point3::new(-1.0, -0.5, 0.0), Point3::new(1.0, 0.5, 0.5));
    let grid = RadianceGrid::new(dims, bbox, density, rgb).unwrap();
    let grid_path = dir.join("grid.h5");
    grid_h5::write_grid(&grid_path, &grid).unwrap();
    let r = model.modes.count() - model.modes.rigid_modes;
    let frames = 5;
    let traj = Trajectory {
        time: (0..frames).map(|i| i as f64 / 120.0).collect(),
        states: (0..frames)
            .map(|i| State {
                z: (0..r).map(|m| (i * r + m) as f64 * 1e-4 - 0.3e-3).collect(),
                frame: RigidFrame {
                    translation: [0.1 * i as f64, -0.2, 0.3],
                    rotation: [1.0, 0.0, 0.0, 0.0],
                },
            })
            .collect(),
        kinetic_energy: (0..frames).map(|i| i as f64 * 0.5).collect(),
        elastic_energy: (0..frames).map(|i| i as f64 * 0.25).collect(),
        model: "model.h5".into(),
        integrator: "newmark".into(),
        dt: 1.0 / 120.0,
    };
    let traj_path = dir.join("traj.h5");
    trajectory::write(&traj_path, &traj).unwrap();
    (grid, grid_path, traj, traj_path)
}

#[test]
fn every_file_kind_is_read_exactly_by_h5py_and_h5dump_and_h5py_files_read_back() {
    if !tools_present() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let model_path = build_model(dir.path());
    let model = model_h5::read_model(&model_path).unwrap();
    let full = model_h5::read_full_space(&model_path).unwrap().unwrap();

    // h5py reads the model exactly.
    check_model(&dump(&model_path), &model, &full);
    // h5dump too: a contiguous f64 dataset and a shuffled, deflated i32 one.
    let pos = le_bytes_f64(model.ips.position.iter().flatten().copied());
    assert_eq!(h5dump_bytes(&model_path, "/ips/position"), pos);
    let ind: Vec<u8> = full
        .stiffness
        .indices
        .iter()
        .flat_map(|&i| (i as i32).to_le_bytes())
        .collect();
    assert_eq!(
        h5dump_bytes(&model_path, "/matrices/stiffness/indices"),
        ind
    );
    let attrs = Command::new("h5dump")
        .args(["-A", "-a", "/format"])
        .arg(&model_path)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&attrs.stdout).contains("\"pienerf-model\""));

    let (grid, grid_path, traj, traj_path) = grid_and_trajectory(dir.path(), &model);
    let g = dump(&grid_path);
    assert_eq!(
        str_attr(&g, "groups", "/", "format"),
        "pienerf-radiance-grid"
    );
    let [nx, ny, nz] = grid.dims;
    let widen = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    assert_dataset(&g, "/density", "<f4", &[nz, ny, nx], &widen(&grid.density));
    assert_dataset(&g, "/rgb", "<f4", &[nz, ny, nx, 3], &widen(&grid.rgb));
    assert_eq!(g["datasets"]["/density"]["compression"], "gzip");
    let density_bytes: Vec<u8> = grid.density.iter().flat_map(|v| v.to_le_bytes()).collect();
    assert_eq!(h5dump_bytes(&grid_path, "/density"), density_bytes);

    let t = dump(&traj_path);
    assert_eq!(str_attr(&t, "groups", "/", "format"), "pienerf-trajectory");
    let r = traj.coordinates();
    let z: Vec<f64> = traj.states.iter().flat_map(|s| s.z.clone()).collect();
    assert_dataset(&t, "/z", "<f8", &[traj.len(), r], &z);
    assert_dataset(&t, "/time", "<f8", &[traj.len()], &traj.time);
    assert_eq!(
        h5dump_bytes(&traj_path, "/time"),
        le_bytes_f64(traj.time.clone())
    );

    // Files written by h5py read back into the same objects.
    let copy = dir.path().join("h5py_model.h5");
    rewrite(&model_path, &copy);
    assert_eq!(model_h5::read_model(&copy).unwrap(), model);
    assert_eq!(model_h5::read_full_space(&copy).unwrap().unwrap(), full);
    let copy = dir.path().join("h5py_grid.h5");
    rewrite(&grid_path, &copy);
    let back = grid_h5::read_grid(&copy).unwrap();
    assert_eq!((back.dims, back.bbox), (grid.dims, grid.bbox));
    assert_eq!(
        (back.density, back.rgb),
        (grid.density.clone(), grid.rgb.clone())
    );
    let copy = dir.path().join("h5py_traj.h5");
    rewrite(&traj_path, &copy);
    assert_eq!(trajectory::read(&copy).unwrap(), traj);

    // A grid made from scratch with numpy's float64 defaults, as a user would.
    let scratch = dir.path().join("scratch_grid.h5");
    run(Command::new(PYTHON).arg(script()).arg("grid").arg(&scratch));
    let s = grid_h5::read_grid(&scratch).unwrap();
    assert_eq!(s.dims, [6, 5, 4]);
    assert_eq!(s.bbox.max, Point3::new(1.0, 0.5, 0.75));
    for (i, &v) in s.density.iter().enumerate() {
        let (x, y, z) = (i % 6, (i / 6) % 5, i / 30);
        assert_eq!(v, (0.25 * x as f64 + 0.5 * y as f64 + z as f64) as f32);
    }
}
