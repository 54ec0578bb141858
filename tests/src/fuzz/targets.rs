//! The readers under fuzzing and their seed files (small valid inputs, generated
//! deterministically).
//!
//! There is no scene-file reader yet (a scene description file is planned, not written), so it
//! has no target.

use std::path::Path;

use nalgebra::Point3;
use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_precompute::import::mesh::{obj, off, ply as mesh_ply};
use pienerf_precompute::import::{pointcloud, scene};
use pienerf_precompute::limits::Budget;
use pienerf_precompute::meshless::qgmls::Basis;
use pienerf_precompute::sampling::Material;
use pienerf_runtime::field::Aabb;
use pienerf_runtime::field::grid::RadianceGrid;
use pienerf_runtime::io::ply::write::encode_ply;
use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};
use pienerf_runtime::io::{grid_h5, model_h5, pack, trajectory};
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::model::state::{RigidFrame, State};
use pienerf_runtime::model::testing::synthetic;

/// A reader: `Ok` when it accepted the file, `Err(reason)` when it rejected it.
pub type Reader = fn(&Path) -> Result<(), String>;

/// One fuzz target: a reader, the extension its files need, and how to make its seeds.
pub struct Target {
    pub name: &'static str,
    pub extension: &'static str,
    pub read: Reader,
    /// Writes the seed files into the folder given and returns their bytes.
    pub seeds: fn(&Path) -> Vec<Vec<u8>>,
}

/// Every target, in the order the fuzzer runs them.
pub const TARGETS: &[Target] = &[
    Target {
        name: "ply",
        extension: "ply",
        read: |p| {
            pienerf_runtime::io::ply::read::read_ply(p)
                .map(drop)
                .map_err(msg)
        },
        seeds: ply_seeds,
    },
    Target {
        name: "scene_ply",
        extension: "ply",
        read: read_scene_ply,
        seeds: ply_seeds,
    },
    Target {
        name: "scene_sample",
        extension: "ply",
        read: sample_scene_ply,
        seeds: ply_seeds,
    },
    Target {
        name: "ply_mesh",
        extension: "ply",
        read: |p| mesh_ply::read_ply_mesh(p).map(drop).map_err(msg),
        seeds: ply_mesh_seeds,
    },
    Target {
        name: "obj",
        extension: "obj",
        read: |p| obj::read_obj(p).map(drop).map_err(msg),
        seeds: obj_seeds,
    },
    Target {
        name: "off",
        extension: "off",
        read: |p| off::read_off(p).map(drop).map_err(msg),
        seeds: off_seeds,
    },
    Target {
        name: "grid_h5",
        extension: "h5",
        read: |p| grid_h5::read_grid(p).map(drop).map_err(msg),
        seeds: grid_seeds,
    },
    Target {
        name: "model_h5",
        extension: "h5",
        read: |p| model_h5::read_model(p).map(drop).map_err(msg),
        seeds: model_seeds,
    },
    Target {
        name: "pien",
        extension: "pien",
        read: |p| pack::read(p).map(drop).map_err(msg),
        seeds: pack_seeds,
    },
    Target {
        name: "trajectory",
        extension: "h5",
        read: |p| trajectory::read(p).map(drop).map_err(msg),
        seeds: trajectory_seeds,
    },
];

fn msg(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// `scene::load` as `build` calls it: classifies the PLY, reads and screens 3DGS splats and
/// builds their field, reads a mesh, or reads a point cloud as IPs.
fn read_scene_ply(path: &Path) -> Result<(), String> {
    match scene::load(path).map_err(msg)? {
        scene::Scene::Points(p) => {
            pointcloud::read_point_cloud(&p.0, 1.0, Material::default(), &[])
                .map(drop)
                .map_err(msg)
        }
        _ => Ok(()),
    }
}

/// What `build SCENE --ip-spacing 0.1 --kernels 20 --modes 8` does before the kernels (the
/// issue's slow case): load, screen, check the memory estimate (2 GB), sample the IPs.
fn sample_scene_ply(path: &Path) -> Result<(), String> {
    let loaded = scene::load(path).map_err(msg)?;
    let settings = scene::SampleSettings {
        spacing: Some(0.1),
        scale: 1.0,
        material: Material::default(),
        pins: Vec::new(),
        budget: Some(Budget {
            max_memory: 2_000_000_000,
            kernels: Some(20),
            min_coverage: 8,
            basis: Basis::Quadratic,
            modes: 8,
        }),
        refine_thin: None,
    };
    scene::integration_points(loaded, path, &settings)
        .map(drop)
        .map_err(msg)
}

fn save(dir: &Path, name: &str, bytes: Vec<u8>) -> Vec<u8> {
    std::fs::write(dir.join(name), &bytes).expect("write seed");
    bytes
}

fn cuboid() -> TriangleMesh {
    TriangleMesh::cuboid([0.0; 3], [0.4, 0.3, 0.2])
}

fn mesh_elements(mesh: &TriangleMesh) -> [Element; 2] {
    let col = |a: usize| mesh.vertices.iter().map(|v| v[a]).collect();
    let faces: Vec<Vec<f64>> = mesh
        .triangles
        .iter()
        .map(|t| t.iter().map(|&i| i as f64).collect())
        .collect();
    [
        Element::new("vertex", mesh.vertices.len())
            .with_scalar("x", ScalarType::F32, col(0))
            .with_scalar("y", ScalarType::F32, col(1))
            .with_scalar("z", ScalarType::F32, col(2)),
        Element::new("face", faces.len()).with_list(
            "vertex_indices",
            ScalarType::U8,
            ScalarType::I32,
            &faces,
        ),
    ]
}

fn ply_mesh_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let e = mesh_elements(&cuboid());
    let ascii = encode_ply(PlyFormat::Ascii, &["box"], &e).unwrap();
    let big = encode_ply(PlyFormat::BinaryBigEndian, &[], &e).unwrap();
    vec![
        save(dir, "mesh_ascii.ply", ascii),
        save(dir, "mesh_be.ply", big),
    ]
}

/// A 3DGS file of `n` splats in a unit ball (Inria layout with normals, no `f_rest`).
pub fn gaussian_ply(n: usize, seed: u64) -> Vec<u8> {
    let mut rng = SplitMix64::new(seed);
    let names = [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0",
        "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
    ];
    let mut cols: Vec<Vec<f64>> = vec![Vec::with_capacity(n); names.len()];
    for _ in 0..n {
        let row: [f64; 17] = std::array::from_fn(|j| match j {
            0..=2 => rng.symmetric() * 0.6,
            3..=5 => 0.0,
            6..=8 => rng.normal() * 0.5,
            9 => 3.0,
            10..=12 => (0.08f64).ln() + 0.2 * rng.symmetric(),
            _ => rng.normal(),
        });
        for (c, v) in cols.iter_mut().zip(row) {
            c.push(v);
        }
    }
    let mut vertex = Element::new("vertex", n);
    for (name, col) in names.iter().zip(cols) {
        vertex = vertex.with_scalar(name, ScalarType::F32, col);
    }
    encode_ply(PlyFormat::BinaryLittleEndian, &["splats"], &[vertex]).unwrap()
}

fn ply_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let mut seeds = ply_mesh_seeds(dir);
    seeds.push(save(dir, "splats.ply", gaussian_ply(40, 11)));
    let h = 0.05;
    let grid: Vec<[f64; 3]> = (0..27)
        .map(|i| {
            [
                (i % 3) as f64 * h,
                (i / 3 % 3) as f64 * h,
                (i / 9) as f64 * h,
            ]
        })
        .collect();
    let col = |a: usize| grid.iter().map(|p| p[a]).collect();
    let cloud = Element::new("vertex", grid.len())
        .with_scalar("x", ScalarType::F64, col(0))
        .with_scalar("y", ScalarType::F64, col(1))
        .with_scalar("z", ScalarType::F64, col(2))
        .with_scalar("vp", ScalarType::F64, vec![h * h * h; grid.len()])
        .with_scalar(
            "pin",
            ScalarType::U8,
            (0..27).map(|i| (i % 2) as f64).collect(),
        );
    let points = encode_ply(PlyFormat::Ascii, &[], &[cloud]).unwrap();
    seeds.push(save(dir, "points.ply", points));
    seeds
}

fn obj_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let path = dir.join("box.obj");
    cuboid().write_obj(&path).unwrap();
    let boxed = std::fs::read(&path).unwrap();
    let quads = "# a unit cube with quads, texture coordinates and normals\n\
        v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
        vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 -1\nvn 0 0 1\n\
        f 1/1/1 4/4/1 3/3/1 2/2/1\nf 5/1/2 6/2/2 7/3/2 8/4/2\nf 1 2 6 5\nf 2 3 7 6\n\
        f 3 4 8 7\nf 4 1 5 8\n";
    vec![boxed, save(dir, "quads.obj", quads.as_bytes().to_vec())]
}

fn off_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let mesh = cuboid();
    let mut text = format!(
        "OFF\n# box\n{} {} 0\n",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    for v in &mesh.vertices {
        text += &format!("{} {} {}\n", v[0], v[1], v[2]);
    }
    for t in &mesh.triangles {
        text += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    vec![save(dir, "box.off", text.into_bytes())]
}

fn read_back(path: &Path) -> Vec<u8> {
    std::fs::read(path).expect("read seed back")
}

fn grid_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let dims = [4, 3, 2];
    let n = 24;
    let density = (0..n).map(|i| (i % 5) as f32 * 20.0).collect();
    let rgb = (0..3 * n).map(|i| (i % 7) as f32 / 7.0).collect();
    let bbox = Aabb::new(Point3::new(0.0, 0.0, 0.0), Point3::new(0.4, 0.3, 0.2));
    let grid = RadianceGrid::new(dims, bbox, density, rgb).unwrap();
    let path = dir.join("grid.h5");
    grid_h5::write_grid(&path, &grid).unwrap();
    vec![read_back(&path)]
}

fn model_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let path = dir.join("model.h5");
    model_h5::write_model(&path, &synthetic(12, 7, 5), None).unwrap();
    vec![read_back(&path)]
}

fn pack_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let path = dir.join("model.pien");
    pack::write(&path, &synthetic(12, 7, 5)).unwrap();
    vec![read_back(&path)]
}

fn trajectory_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let path = dir.join("traj.h5");
    let frames = 4;
    let traj = trajectory::Trajectory {
        time: (0..frames).map(|i| 0.01 * i as f64).collect(),
        states: (0..frames)
            .map(|i| State {
                z: vec![0.1 * i as f64, -0.2],
                frame: RigidFrame::at_rest([0.0, i as f64, 0.0]),
            })
            .collect(),
        kinetic_energy: vec![1.0; frames],
        elastic_energy: vec![0.5; frames],
        model: "model.h5".into(),
        integrator: "newmark".into(),
        dt: 0.01,
    };
    trajectory::write(&path, &traj).unwrap();
    vec![read_back(&path)]
}
