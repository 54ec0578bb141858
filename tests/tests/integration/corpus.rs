//! The bad-input corpus: every malformed file and parameter, run through the real binaries,
//! ends in a non-zero exit with one `error:` line, no panic, no output file, within
//! [`MAX_SECONDS`] and [`MAX_MEMORY`].
//!
//! Inputs are generated here (a few hundred bytes each) or read from `tests/data/corpus/`
//! (the fuzz findings, kept as files). The binaries are those of the same build, found next to
//! this test's executable (`target/<profile>/`): `cargo test --workspace` builds them first;
//! with `-p pienerf-tests` alone, build them before (`cargo build --release --bins`).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_runtime::io::ply::write::encode_ply;
use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};
use pienerf_runtime::io::{model_h5, pack};
use pienerf_runtime::model::testing::synthetic;
use pienerf_tests::fuzz::targets::gaussian_ply;

/// Wall-clock bound per run, s.
const MAX_SECONDS: f64 = 10.0;
/// Peak resident memory bound per run (VmHWM), bytes.
const MAX_MEMORY: u64 = 2_000_000_000;

/// A binary of this build: `target/<profile>/NAME`.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let profile = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/");
    let path = profile.join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the binaries first (cargo build --release --bins)",
        path.display()
    );
    path
}

/// How a run ended.
pub struct Run {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
    pub seconds: f64,
    /// Peak resident memory seen, bytes.
    pub peak_memory: u64,
}

/// The `VmHWM` line of `/proc/PID/status`, bytes (0 once the process is gone).
fn high_water_mark(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Runs `bin args`, polling its peak memory, killing it after twice [`MAX_SECONDS`].
pub fn run(bin: &str, args: &[&str]) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let (out, err) = (dir.path().join("stdout"), dir.path().join("stderr"));
    let mut child = Command::new(binary(bin))
        .args(args)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .expect("start the binary");
    let start = Instant::now();
    let mut peak = 0;
    let status = loop {
        peak = peak.max(high_water_mark(child.id()));
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed().as_secs_f64() > 2.0 * MAX_SECONDS {
            child.kill().unwrap();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    Run {
        code: status.code(),
        stdout: std::fs::read_to_string(&out).unwrap_or_default(),
        stderr: String::from_utf8_lossy(&std::fs::read(&err).unwrap()).into_owned(),
        seconds: start.elapsed().as_secs_f64(),
        peak_memory: peak,
    }
}

/// The corpus's rule for one run (`what` names the case).
fn assert_clean_rejection(r: &Run, what: &str, outputs: &[&Path]) {
    let context = format!("{what}: exit {:?}, stderr {:?}", r.code, r.stderr);
    assert!(matches!(r.code, Some(c) if c != 0), "{context}");
    assert!(!r.stderr.contains("panicked"), "{context}");
    let lines: Vec<&str> = r.stderr.trim_end().lines().collect();
    let errors = lines.iter().filter(|l| l.starts_with("error:")).count();
    assert_eq!(errors, 1, "{context}");
    assert!(lines.last().unwrap().starts_with("error:"), "{context}");
    // Before the error only the one-line stage reports of finished stages may appear.
    assert!(
        lines[..lines.len() - 1]
            .iter()
            .all(|l| l.starts_with("stage ")),
        "{context}"
    );
    assert!(r.seconds < MAX_SECONDS, "{context}: {:.1} s", r.seconds);
    assert!(
        r.peak_memory < MAX_MEMORY,
        "{context}: {} bytes",
        r.peak_memory
    );
    for o in outputs {
        assert!(!o.exists(), "{context}: {} was written", o.display());
    }
}

/// Writes `bytes` to `dir/name` and returns the path.
fn put(dir: &Path, name: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// A binary 3DGS file of `n` splats in which, for each `(i, name, value)`, vertex `i` gets
/// property `name` = `value`.
fn spoiled_splats(n: usize, changes: &[(usize, &str, f32)]) -> Vec<u8> {
    let mut bytes = gaussian_ply(n, 3);
    let header_end = find(&bytes, b"end_header\n") + 11;
    let names: Vec<String> = String::from_utf8_lossy(&bytes[..header_end])
        .lines()
        .filter_map(|l| l.strip_prefix("property float ").map(str::to_owned))
        .collect();
    for &(i, name, value) in changes {
        let j = names.iter().position(|p| p == name).unwrap();
        let at = header_end + (i * names.len() + j) * 4;
        bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
    }
    bytes
}

fn find(haystack: &[u8], needle: &[u8]) -> usize {
    haystack
        .windows(needle.len())
        .position(|w| w == needle)
        .unwrap()
}

/// The generated scene files, `(name, bytes)`: each malformed in one way.
fn bad_scenes() -> Vec<(&'static str, Vec<u8>)> {
    let splats = gaussian_ply(30, 3);
    let header_end = find(&splats, b"end_header\n") + 11;
    let huge_count = String::from_utf8_lossy(&splats[..header_end])
        .replace("element vertex 30", "element vertex 4000000000")
        .into_bytes();
    let mut huge = huge_count;
    huge.extend_from_slice(&splats[header_end..]);
    let point = |vp: f64| {
        let e = Element::new("vertex", 2)
            .with_scalar("x", ScalarType::F64, vec![0.0, 1.0])
            .with_scalar("y", ScalarType::F64, vec![0.0, 1.0])
            .with_scalar("z", ScalarType::F64, vec![0.0, 1.0])
            .with_scalar("vp", ScalarType::F64, vec![1e-3, vp]);
        encode_ply(PlyFormat::Ascii, &[], &[e]).unwrap()
    };
    let tetra = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n";
    vec![
        ("empty.obj", Vec::new()),
        ("text.ply", b"hello, not a PLY".to_vec()),
        ("splats_nan.ply", spoiled_splats(30, &[(7, "x", f32::NAN)])),
        (
            "splats_inf_scale.ply",
            spoiled_splats(30, &[(2, "scale_1", f32::INFINITY)]),
        ),
        (
            "splats_zero_rotation.ply",
            spoiled_splats(
                30,
                &[
                    (5, "rot_0", 0.0),
                    (5, "rot_1", 0.0),
                    (5, "rot_2", 0.0),
                    (5, "rot_3", 0.0),
                ],
            ),
        ),
        (
            "splats_huge_log_scale.ply",
            spoiled_splats(30, &[(1, "scale_0", 80.0)]),
        ),
        (
            "splats_transparent.ply",
            spoiled_splats(1, &[(0, "opacity", -1e5)]),
        ),
        ("splats_truncated.ply", splats[..splats.len() - 37].to_vec()),
        ("splats_huge_count.ply", huge),
        ("points_negative_volume.ply", point(-1.0)),
        ("points_nan_volume.ply", point(f64::NAN)),
        ("open.obj", format!("{tetra}f 1 2 3\n").into_bytes()),
        (
            "nan_vertex.obj",
            format!("{tetra}v nan 0 0\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\nf 5 1 2\n").into_bytes(),
        ),
        ("bad_index.obj", format!("{tetra}f 1 2 9\n").into_bytes()),
        (
            "bad_index.off",
            b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n".to_vec(),
        ),
        ("text.h5", b"not an HDF5 file at all".to_vec()),
        ("mesh.stl", b"solid x\nendsolid x\n".to_vec()),
    ]
}

fn corpus_files() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/corpus");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("fuzz"))
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    files.sort();
    files
}

fn assert_no_outputs(dir: &Path, inputs: usize) {
    let names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), inputs, "stray files: {names:?}");
}

#[test]
fn bad_scenes_are_refused_by_build_and_voxelize() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path();
    let out = work.join("out").join("model.h5");
    let pien = out.with_extension("pien");
    let grid = work.join("out").join("grid.h5");
    std::fs::create_dir_all(work.join("out")).unwrap();
    let mut inputs: Vec<PathBuf> = bad_scenes()
        .into_iter()
        .map(|(name, bytes)| put(work, name, bytes))
        .collect();
    inputs.extend(corpus_files());
    assert!(inputs.len() >= 18, "{inputs:?}");
    let o = out.to_str().unwrap();
    for scene in &inputs {
        let s = scene.to_str().unwrap();
        let args = [
            "build",
            s,
            "-o",
            o,
            "--ip-spacing",
            "0.05",
            "--kernels",
            "20",
            "--modes",
            "8",
        ];
        let r = run("pienerf-precompute", &args);
        assert_clean_rejection(&r, &format!("build {}", scene.display()), &[&out, &pien]);
        if scene.extension().is_some_and(|e| e == "obj" || e == "off") {
            let r = run(
                "pienerf-precompute",
                &["voxelize", s, "-o", grid.to_str().unwrap()],
            );
            assert_clean_rejection(&r, &format!("voxelize {}", scene.display()), &[&grid]);
        }
    }
    assert_no_outputs(&work.join("out"), 0);
}

#[test]
fn bad_build_parameters_and_limits_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path();
    let scene = work.join("box.obj");
    TriangleMesh::cuboid([0.0; 3], [0.4, 0.3, 0.2])
        .write_obj(&scene)
        .unwrap();
    let out = work.join("model.h5");
    let pien = out.with_extension("pien");
    let (s, o) = (scene.to_str().unwrap(), out.to_str().unwrap());
    let cases: Vec<Vec<&str>> = vec![
        vec!["--ip-spacing", "0"],
        vec!["--ip-spacing", "nan"],
        vec!["--ip-spacing", "1e-5"],
        vec!["--ip-spacing", "0.002", "--max-memory", "1GB"],
        vec!["--max-memory", "1MB"],
        vec!["--max-memory", "lots"],
        vec!["--modes", "0"],
        vec!["--kernels", "100000"],
        vec!["--young", "-1"],
        vec!["--poisson", "0.5"],
        vec!["--scale", "inf"],
        vec!["--pin-box", "0", "0", "0", "1", "1"],
        vec!["--gravity-snapshots", "0", "-9.81", "0"],
        vec![
            "--modal-derivatives",
            "--gravity-snapshots",
            "0",
            "-9.81",
            "0",
        ],
        vec![
            "--modal-derivatives",
            "--pin-box",
            "0",
            "0",
            "0",
            "0.1",
            "0.3",
            "0.2",
            "--gravity-snapshots",
            "0",
            "nan",
            "0",
        ],
    ];
    for extra in cases {
        let mut args = vec!["build", s, "-o", o];
        args.extend(&extra);
        let r = run("pienerf-precompute", &args);
        assert_clean_rejection(&r, &format!("build {extra:?}"), &[&out, &pien]);
    }
    for resolution in ["0", "100000", "2048"] {
        let grid = work.join("grid.h5");
        let r = run(
            "pienerf-precompute",
            &[
                "voxelize",
                s,
                "-o",
                grid.to_str().unwrap(),
                "--resolution",
                resolution,
            ],
        );
        assert_clean_rejection(&r, &format!("voxelize --resolution {resolution}"), &[&grid]);
    }
    assert_no_outputs(work, 1);
}

/// Truncated, bit-flipped and foreign model and trajectory files through `inspect`, `info`,
/// `pack`, `simulate` and `render`.
#[test]
fn bad_models_and_trajectories_are_refused_by_every_command() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path();
    let model = synthetic(12, 7, 5);
    let good = work.join("good.h5");
    model_h5::write_model(&good, &model, None).unwrap();
    let h5 = std::fs::read(&good).unwrap();
    let pien = pack::to_bytes(&model).unwrap();
    let mut flipped = pien.clone();
    // The first length prefix after the magic and version: a vector longer than the file.
    flipped[12..16].copy_from_slice(&[0xff; 4]);
    let models = [
        put(work, "truncated.h5", &h5[..h5.len() / 2]),
        put(work, "text.h5", "plain text"),
        put(work, "truncated.pien", &pien[..pien.len() - 9]),
        put(work, "flipped.pien", &flipped),
        put(work, "empty.pien", ""),
        put(work, "model.obj", "v 0 0 0\n"),
    ];
    let splats = put(work, "splats.ply", gaussian_ply(30, 3));
    let out = work.join("out");
    let o = out.to_str().unwrap();
    for m in &models {
        let p = m.to_str().unwrap();
        let what = |c: &str| format!("{c} {}", m.display());
        for args in [
            vec!["info", p],
            vec!["pack", p, "-o", o],
            vec!["simulate", p, "-o", o, "--steps", "3"],
            vec!["render", p, "--scene", splats.to_str().unwrap(), "-o", o],
        ] {
            let r = run("pienerf-runtime", &args);
            assert_clean_rejection(&r, &what(args[0]), &[&out]);
        }
        let r = run("pienerf-precompute", &["inspect", p]);
        assert_clean_rejection(&r, &what("inspect"), &[]);
    }
    // A good model with a bad trajectory, a bad scene, and a simulation that blows up.
    let g = good.to_str().unwrap();
    let bad_traj = put(work, "traj.h5", &h5[..h5.len() / 3]);
    let bad_scene = put(
        work,
        "scene.ply",
        spoiled_splats(30, &[(4, "opacity", f32::NAN)]),
    );
    let cases: Vec<Vec<&str>> = vec![
        vec![
            "render",
            g,
            "--scene",
            splats.to_str().unwrap(),
            "--trajectory",
            bad_traj.to_str().unwrap(),
            "-o",
            o,
        ],
        vec!["render", g, "--scene", bad_scene.to_str().unwrap(), "-o", o],
        vec!["render", g, "--scene", good.to_str().unwrap(), "-o", o],
        vec![
            "simulate",
            g,
            "-o",
            o,
            "--dt",
            "0.5",
            "--gravity",
            "0",
            "-1e300",
            "0",
        ],
        vec!["simulate", g, "-o", o, "--velocity", "1e300", "0", "0"],
        vec!["simulate", g, "-o", o, "--dt", "nan"],
        vec!["simulate", g, "-o", o, "--damping", "-1", "0"],
    ];
    for args in cases {
        let r = run("pienerf-runtime", &args);
        assert_clean_rejection(&r, &format!("{args:?}"), &[&out]);
    }
    assert_no_outputs(work, models.len() + 4);
}

/// The slow case: splats shifted out of place (one far outside, one wider than the
/// scene) no longer inflate the lattice: the build drops and counts them and stays small.
#[test]
fn absurd_splats_are_dropped_and_counted_and_the_build_stays_small() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = spoiled_splats(
        400,
        &[
            (17, "z", -5.9),
            (33, "scale_0", 0.0),
            (33, "scale_1", 0.0),
            (33, "scale_2", 0.0),
        ],
    );
    let shifted = put(dir.path(), "shifted.ply", bytes);
    let clean = put(dir.path(), "clean.ply", gaussian_ply(400, 3));
    let out = dir.path().join("m.h5");
    let build = |scene: &Path| {
        let r = run(
            "pienerf-precompute",
            &[
                "build",
                scene.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
                "--ip-spacing",
                "0.1",
                "--kernels",
                "20",
                "--modes",
                "8",
                "--json",
            ],
        );
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        assert!(r.seconds < MAX_SECONDS && r.peak_memory < MAX_MEMORY);
        serde_json::from_str::<serde_json::Value>(&r.stdout).unwrap()
    };
    let (shifted, clean) = (build(&shifted), build(&clean));
    assert_eq!(shifted["rejected_splats"], 2, "{shifted}");
    assert_eq!(clean["rejected_splats"], 0, "{clean}");
    // Without the two splats the scene is the clean one: no more IPs than it has (the far
    // splat alone would have stretched the lattice 4× along z).
    let ips = |v: &serde_json::Value| v["ips"].as_u64().unwrap();
    assert!(
        ips(&shifted) <= ips(&clean),
        "{} vs {}",
        ips(&shifted),
        ips(&clean)
    );
    assert!(ips(&shifted) as f64 > 0.95 * ips(&clean) as f64);
}

/// Slow fuzz findings that are valid once their absurd splats are dropped
/// (`tests/data/corpus/slow/`): each builds with the settings within the bounds.
#[test]
fn slow_findings_now_build_within_the_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.h5");
    let slow = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/corpus/slow");
    let mut files: Vec<PathBuf> = std::fs::read_dir(slow)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty());
    for scene in files {
        let r = run(
            "pienerf-precompute",
            &[
                "build",
                scene.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
                "--ip-spacing",
                "0.1",
                "--kernels",
                "20",
                "--modes",
                "8",
                "--json",
            ],
        );
        let what = scene.display();
        assert_eq!(r.code, Some(0), "{what}: {}", r.stderr);
        let v: serde_json::Value = serde_json::from_str(&r.stdout).unwrap();
        assert!(v["rejected_splats"].as_u64().unwrap() > 0, "{what}: {v}");
        assert!(r.seconds < MAX_SECONDS, "{what}: {:.1} s", r.seconds);
        assert!(
            r.peak_memory < MAX_MEMORY,
            "{what}: {} bytes",
            r.peak_memory
        );
    }
}
