//! Tests of the mesh loaders, and mesh fixtures (boxes, spheres, Spot) for the other import
//! tests.

use std::path::{Path, PathBuf};

use super::obj::read_obj;
use super::off::read_off;
use super::texture::Texture;
use super::*;
use pienerf_runtime::math::rng::SplitMix64;
use std::io::Write;

#[test]
fn cuboid_round_trips_through_obj_with_exact_volume_and_outward_orientation() {
    let m = TriangleMesh::cuboid([-0.5, 0.0, 1.0], [1.5, 0.25, 1.5]);
    assert!(m.is_closed());
    assert!((m.signed_volume() - 2.0 * 0.25 * 0.5).abs() < 1e-12);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("box.obj");
    m.write_obj(&p).unwrap();
    let back = read_obj(&p).unwrap();
    let sorted = |v: &[[f64; 3]]| {
        let mut v = v.to_vec();
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v
    };
    assert_eq!(sorted(&back.vertices), sorted(&m.vertices));
    assert!((back.signed_volume() - m.signed_volume()).abs() < 1e-12);
}

/// Path of the bundled Spot mesh.
pub(crate) fn spot_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/spot/spot_triangulated.obj")
}

/// Barycentric coordinates uniform on a triangle, each ≥ `min`.
pub(crate) fn barycentric(rng: &mut SplitMix64, min: f64) -> [f64; 3] {
    let (mut a, mut b) = (rng.uniform(), rng.uniform());
    if a + b > 1.0 {
        (a, b) = (1.0 - a, 1.0 - b);
    }
    let s = 1.0 - 3.0 * min;
    [min + s * (1.0 - a - b), min + s * a, min + s * b]
}

/// Axis-aligned box [lo, hi] as 12 outward triangles.
pub(crate) fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> TriangleMesh {
    let vertices: Vec<[f64; 3]> = (0..8)
        .map(|i| std::array::from_fn(|k| if i >> k & 1 == 1 { hi[k] } else { lo[k] }))
        .collect();
    let mut triangles = Vec::new();
    for k in 0..3 {
        let (u, v) = ((k + 1) % 3, (k + 2) % 3);
        for side in 0..2u32 {
            let corner = |a: u32, b: u32| (side << k) | (a << u) | (b << v);
            let quad = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
            let mut tris = [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]];
            let p = tris[0].map(|i| vertices[i as usize]);
            let normal = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            if (normal[k] > 0.0) != (side == 1) {
                tris.iter_mut().for_each(|t| t.swap(1, 2));
            }
            triangles.extend(tris);
        }
    }
    TriangleMesh {
        vertices,
        triangles,
        ..Default::default()
    }
}

/// Unit sphere: an octahedron subdivided `levels` times, vertices projected, outward.
pub(crate) fn sphere_mesh(levels: usize) -> TriangleMesh {
    let mut tris: Vec<[[f64; 3]; 3]> = Vec::new();
    for s in 0..8 {
        let sign = |k: usize| if s >> k & 1 == 1 { -1.0 } else { 1.0 };
        let [x, y, z] = [
            [sign(0), 0.0, 0.0],
            [0.0, sign(1), 0.0],
            [0.0, 0.0, sign(2)],
        ];
        tris.push([x, y, z]);
    }
    let mid =
        |a: [f64; 3], b: [f64; 3]| -> [f64; 3] { std::array::from_fn(|k| 0.5 * (a[k] + b[k])) };
    for _ in 0..levels {
        tris = tris
            .iter()
            .flat_map(|&[a, b, c]| {
                let (ab, bc, ca) = (mid(a, b), mid(b, c), mid(c, a));
                [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]
            })
            .collect();
    }
    let mut mesh = TriangleMesh::default();
    for mut t in tris {
        for p in &mut t {
            let n = dot(*p, *p).sqrt();
            *p = p.map(|x| x / n);
        }
        if dot(cross(sub(t[1], t[0]), sub(t[2], t[0])), t[0]) < 0.0 {
            t.swap(1, 2);
        }
        let base = mesh.vertices.len() as u32;
        mesh.vertices.extend(t);
        mesh.triangles.push([base, base + 1, base + 2]);
    }
    mesh
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::File::create(&p)
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    p
}

fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    colour: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(colour);
    enc.set_depth(depth);
    enc.write_header().unwrap().write_image_data(data).unwrap();
}

/// A unit tetrahedron (outward), OBJ text without colours.
const TETRA_V: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n";
const TETRA_F: &str = "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";

#[test]
fn spot_loads_with_texture_and_reference_volume() {
    let mesh = read_obj(&spot_path()).unwrap();
    assert_eq!(mesh.triangles.len(), 5856);
    assert_eq!(mesh.vertices.len(), 2930);
    assert_eq!(mesh.corner_uvs.as_ref().map(Vec::len), Some(5856));
    let tex = mesh.texture.as_ref().expect("sibling texture found");
    assert_eq!(
        (tex.width, tex.height, tex.rgb.len()),
        (1024, 1024, 1024 * 1024 * 3)
    );
    assert!(tex.rgb.iter().all(|x| (0.0..=1.0).contains(x)));
    let v = mesh.signed_volume();
    println!("Spot signed volume {v:.6}");
    assert!((v - 0.7183).abs() < 0.7183e-3, "volume {v}");
}

#[test]
fn bilinear_sampling_conventions() {
    // 2×2: top row red, green; bottom row blue, white.
    let rgb = vec![1., 0., 0., 0., 1., 0., 0., 0., 1., 1., 1., 1.];
    let tex = Texture {
        width: 2,
        height: 2,
        rgb,
    };
    assert_eq!(tex.sample_bilinear(0.25, 0.75), [1.0, 0.0, 0.0]);
    assert_eq!(tex.sample_bilinear(0.75, 0.25), [1.0, 1.0, 1.0]);
    assert_eq!(
        tex.sample_bilinear(0.0, 1.0),
        [1.0, 0.0, 0.0],
        "clamped at the border"
    );
    assert_eq!(tex.sample_bilinear(1.25, 1.75), [1.0, 0.0, 0.0], "repeats");
    let m = tex.sample_bilinear(0.5, 0.5);
    assert!(m.iter().all(|c| (c - 0.5).abs() < 1e-6), "{m:?}");
    let half = tex.sample_bilinear(0.5, 0.75);
    assert!((half[0] - 0.5).abs() < 1e-6 && (half[1] - 0.5).abs() < 1e-6 && half[2] == 0.0);
    assert!(
        tex.sample_bilinear(f32::NAN, 0.0)
            .iter()
            .all(|c| c.is_finite())
    );
}

#[test]
fn png_formats_decode() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.png");
    write_png(
        &p,
        2,
        1,
        png::ColorType::Rgba,
        png::BitDepth::Eight,
        &[255, 0, 51, 7, 0, 255, 0, 9],
    );
    let t = Texture::read_png(&p).unwrap();
    assert_eq!((t.width, t.height), (2, 1));
    assert_eq!(t.rgb, vec![1.0, 0.0, 0.2, 0.0, 1.0, 0.0]);
    write_png(
        &p,
        1,
        2,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &[0xff, 0xff, 0x80, 0x00],
    );
    let t = Texture::read_png(&p).unwrap();
    assert_eq!(t.texel(0, 0), [1.0; 3]);
    assert!((t.texel(1, 0)[2] - 32768.0 / 65535.0).abs() < 1e-7);
    write(dir.path(), "b.png", "not a png");
    let e = Texture::read_png(&dir.path().join("b.png")).unwrap_err();
    assert!(matches!(e, Error::Input { .. }), "{e}");
}

#[test]
fn obj_with_material_texture() {
    let dir = tempfile::tempdir().unwrap();
    // 2×1 texture: left red, right blue.
    write_png(
        &dir.path().join("t.png"),
        2,
        1,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &[255, 0, 0, 0, 0, 255],
    );
    write(
        dir.path(),
        "m.mtl",
        "newmtl a\nKd 0.1 0.2 0.3\nmap_Kd t.png\n",
    );
    let faces = "f 1/1 3/1 2/1\nf 1/2 2/2 4/2\nf 1/1 4/1 3/1\nf 2/2 3/2 4/2\n";
    let obj = format!("mtllib m.mtl\n{TETRA_V}vt 0.1 0.5\nvt 0.9 0.5\nusemtl a\n{faces}");
    let mesh = read_obj(&write(dir.path(), "t.obj", &obj)).unwrap();
    assert_eq!(mesh.diffuse, Some([0.1, 0.2, 0.3]));
    assert_eq!(mesh.colour_at(0, [0.2, 0.3, 0.5]), [1.0, 0.0, 0.0]);
    assert_eq!(mesh.colour_at(1, [0.2, 0.3, 0.5]), [0.0, 0.0, 1.0]);
    assert!((mesh.signed_volume() - 1.0 / 6.0).abs() < 1e-7);
}

#[test]
fn obj_kd_and_vertex_colours() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "m.mtl", "newmtl a\nKd 0.1 0.2 0.3\n");
    let obj = format!("mtllib m.mtl\nusemtl a\n{TETRA_V}{TETRA_F}");
    let mesh = read_obj(&write(dir.path(), "kd.obj", &obj)).unwrap();
    assert_eq!(mesh.colour_at(2, [0.3, 0.3, 0.4]), [0.1, 0.2, 0.3]);
    let obj = format!("v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nv 0 0 1 1 1 1\n{TETRA_F}");
    let mesh = read_obj(&write(dir.path(), "vc.obj", &obj)).unwrap();
    // Triangle 0 is (1, 3, 2) in the file: red, blue, green corners.
    let c = mesh.colour_at(0, [0.5, 0.25, 0.25]);
    assert!(
        (c[0] - 0.5).abs() < 1e-6 && (c[1] - 0.25).abs() < 1e-6 && (c[2] - 0.25).abs() < 1e-6,
        "{c:?}"
    );
    let plain = read_obj(&write(dir.path(), "p.obj", &format!("{TETRA_V}{TETRA_F}"))).unwrap();
    assert_eq!(plain.colour_at(0, [1.0, 0.0, 0.0]), DEFAULT_GREY);
}

#[test]
fn inside_out_mesh_is_reoriented() {
    let dir = tempfile::tempdir().unwrap();
    let flipped = "f 1 2 3\nf 1 4 2\nf 1 3 4\nf 2 4 3\n";
    let mesh = read_obj(&write(dir.path(), "i.obj", &format!("{TETRA_V}{flipped}"))).unwrap();
    assert!((mesh.signed_volume() - 1.0 / 6.0).abs() < 1e-7);
}

#[test]
fn off_and_coff_with_polygons() {
    let dir = tempfile::tempdir().unwrap();
    let cube = "OFF\n# unit cube\n8 6 12\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n\
                4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 2 3 7 6\n4 1 2 6 5\n4 0 4 7 3\n";
    let mesh = read_off(&write(dir.path(), "c.off", cube)).unwrap();
    assert_eq!(mesh.triangles.len(), 12);
    assert!((mesh.signed_volume() - 1.0).abs() < 1e-12);
    let coff = "COFF 4 4 6\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n0 0 1 255 255 255 255\n\
                3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3 0.5 0.5 0.5\n";
    let mesh = read_off(&write(dir.path(), "c2.off", coff)).unwrap();
    assert_eq!(mesh.vertex_colors.as_ref().unwrap()[1], [0.0, 1.0, 0.0]);
    let floats = "COFF\n4 4 0\n0 0 0 0.5 0 0\n1 0 0 0 1 0\n0 1 0 0 0 1\n0 0 1 1 1 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
    let mesh = read_off(&write(dir.path(), "c3.off", floats)).unwrap();
    assert_eq!(mesh.vertex_colors.as_ref().unwrap()[0], [0.5, 0.0, 0.0]);
}

/// Asserts an [`Error::Input`] for `path` whose one-line message contains `needle`.
fn assert_input_error(r: Result<TriangleMesh>, path: &Path, needle: &str) {
    let e = r.expect_err("bad input must fail");
    let msg = e.to_string();
    println!("{msg}");
    assert!(
        matches!(&e, Error::Input { path: p, .. } if p == path),
        "{msg}"
    );
    assert!(msg.contains(needle) && !msg.contains('\n'), "{msg}");
}

#[test]
fn bad_inputs_are_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let p = write(
        d,
        "nan.obj",
        &format!("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n{TETRA_F}"),
    );
    assert_input_error(read_obj(&p), &p, "non-finite");
    let p = write(d, "range.obj", &format!("{TETRA_V}{TETRA_F}f 1 2 9\n"));
    assert_input_error(read_obj(&p), &p, "out of bounds");
    let p = write(d, "empty.obj", "# nothing\n");
    assert_input_error(read_obj(&p), &p, "empty");
    let p = write(
        d,
        "flat.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n",
    );
    assert_input_error(read_obj(&p), &p, "no volume");
    let p = write(d, "range.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n");
    assert_input_error(read_off(&p), &p, "only 3");
    // Fuzz finding: a face count of usize::MAX overflowed the length check.
    let p = write(
        d,
        "huge_count.off",
        "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n18446744073709551615 0 1 2\n",
    );
    assert_input_error(read_off(&p), &p, "at least 3 indices");
    let p = write(d, "short.off", "OFF\n4 4 0\n0 0 0\n1 0 0\n");
    assert_input_error(read_off(&p), &p, "end of file");
    let p = write(d, "bad.off", "PLY\n");
    assert_input_error(read_off(&p), &p, "header");
    let p = write(
        d,
        "notex.obj",
        &format!("mtllib m2.mtl\n{TETRA_V}{TETRA_F}"),
    );
    assert_input_error(read_obj(&p), &p, "material library");
    write(d, "m3.mtl", "newmtl a\nmap_Kd missing.png\n");
    let p = write(
        d,
        "missingtex.obj",
        &format!("mtllib m3.mtl\nusemtl a\n{TETRA_V}{TETRA_F}"),
    );
    let e = read_obj(&p).unwrap_err();
    assert!(
        matches!(&e, Error::Io { path, .. } if path.ends_with("missing.png")),
        "{e}"
    );
    let missing = d.join("missing.obj");
    assert!(matches!(read_obj(&missing), Err(Error::Io { .. })));
    assert!(matches!(
        read_off(&d.join("missing.off")),
        Err(Error::Io { .. })
    ));
    assert_input_error(read_obj(d), d, "directory");
    assert_input_error(read_off(d), d, "directory");
}

#[test]
fn closed_meshes() {
    let mut cube = box_mesh([0.0; 3], [1.0; 3]);
    assert!(cube.is_closed());
    assert!(read_obj(&spot_path()).unwrap().is_closed());
    cube.triangles[0].swap(1, 2);
    assert!(!cube.is_closed(), "inconsistent orientation");
    cube.triangles.remove(0);
    assert!(!cube.is_closed(), "hole");
    assert!(
        !sphere_mesh(1).is_closed(),
        "unshared vertices: a triangle soup"
    );
}

#[test]
fn validate_in_memory_meshes() {
    assert!(box_mesh([0.0; 3], [1.0; 3]).validate().is_ok());
    assert!((box_mesh([0.0; 3], [1.0, 2.0, 3.0]).signed_volume() - 6.0).abs() < 1e-12);
    let mut m = box_mesh([0.0; 3], [1.0; 3]);
    m.triangles[3][1] = 8;
    assert!(matches!(m.validate(), Err(Error::Invalid(_))));
    assert!(TriangleMesh::default().validate().is_err());
    let s = sphere_mesh(4);
    let exact = 4.0 / 3.0 * std::f64::consts::PI;
    assert!((s.signed_volume() - exact).abs() < 0.01 * exact);
}
