//! PLY triangle meshes → [`TriangleMesh`].
//!
//! Reads a `vertex` element with `x y z` (any scalar type) and optional `red green blue`
//! colours — integer types are scaled by their maximum (uchar: /255, ushort: /65535), float
//! types are taken as [0, 1] values and clamped — and a `face` element with a list property
//! `vertex_indices` (or `vertex_index`). Polygons are fan-triangulated (v0, vᵢ, vᵢ₊₁), keeping
//! the file's winding.

use std::path::Path;

use pienerf_runtime::io::ply::read::read_ply_filtered;
use pienerf_runtime::io::ply::{Ply, PropertyKind, ScalarType};

use crate::error::{Error, Result};
use crate::import::mesh::TriangleMesh;

/// Names under which PLY writers store a face's vertex list.
pub const FACE_INDEX_PROPERTIES: [&str; 2] = ["vertex_indices", "vertex_index"];

/// The vertex properties read (others are skipped).
const VERTEX_PROPERTIES: [&str; 6] = ["x", "y", "z", "red", "green", "blue"];

/// Reads a PLY triangle/polygon mesh.
pub fn read_ply_mesh(path: &Path) -> Result<TriangleMesh> {
    let ply = read_ply_filtered(path, &|e, p| {
        (e == "vertex" && VERTEX_PROPERTIES.contains(&p))
            || (e == "face" && FACE_INDEX_PROPERTIES.contains(&p))
    })?;
    let vertices = read_vertices(&ply)?;
    let vertex_colors = read_colors(&ply)?;
    let triangles = read_triangles(&ply, vertices.len())?;
    if triangles.is_empty() {
        return Err(Error::input(path, "the mesh has no faces"));
    }
    Ok(TriangleMesh {
        vertices,
        triangles,
        vertex_colors,
        ..Default::default()
    })
}

fn read_vertices(ply: &Ply) -> Result<Vec<[f64; 3]>> {
    let [x, y, z] = ["x", "y", "z"].map(|n| ply.finite_scalar("vertex", n));
    let (x, y, z) = (x?, y?, z?);
    if x.is_empty() {
        return Err(Error::input(&ply.path, "the mesh has no vertices"));
    }
    Ok((0..x.len()).map(|i| [x[i], y[i], z[i]]).collect())
}

/// Per-vertex colours in [0, 1] when all of `red green blue` are present.
fn read_colors(ply: &Ply) -> Result<Option<Vec<[f32; 3]>>> {
    let vertex = ply.element("vertex")?;
    let names = ["red", "green", "blue"];
    if !names.iter().all(|n| vertex.property(n).is_some()) {
        return Ok(None);
    }
    let mut channels = Vec::with_capacity(3);
    for n in names {
        let ty = match vertex.property(n).map(|p| p.kind) {
            Some(PropertyKind::Scalar(t)) => t,
            _ => {
                return Err(Error::input(
                    &ply.path,
                    format!("vertex colour '{n}' is a list"),
                ));
            }
        };
        let divisor = colour_divisor(ty);
        let values = ply.finite_scalar("vertex", n)?;
        channels.push(
            values
                .iter()
                .map(move |v| (v / divisor).clamp(0.0, 1.0) as f32)
                .collect::<Vec<_>>(),
        );
    }
    Ok(Some(
        (0..vertex.count)
            .map(|i| [channels[0][i], channels[1][i], channels[2][i]])
            .collect(),
    ))
}

/// Full-scale value of a colour channel stored as `ty`.
fn colour_divisor(ty: ScalarType) -> f64 {
    match ty {
        ScalarType::U8 | ScalarType::I8 => 255.0,
        ScalarType::U16 | ScalarType::I16 => 65535.0,
        ScalarType::U32 | ScalarType::I32 => u32::MAX as f64,
        ScalarType::F32 | ScalarType::F64 => 1.0,
    }
}

fn read_triangles(ply: &Ply, n_vertices: usize) -> Result<Vec<[u32; 3]>> {
    let face = ply.element("face")?;
    let name = FACE_INDEX_PROPERTIES
        .iter()
        .find(|n| face.property(n).is_some())
        .ok_or_else(|| Error::input(&ply.path, "face element has no vertex_indices list"))?;
    let lists = ply.list("face", name)?;
    let mut triangles = Vec::with_capacity(lists.len());
    for (f, row) in lists.iter().enumerate() {
        if row.len() < 3 {
            return Err(Error::input(
                &ply.path,
                format!("face {f} has {} vertices (need ≥ 3)", row.len()),
            ));
        }
        let mut idx = Vec::with_capacity(row.len());
        for &v in row {
            if !(v.fract() == 0.0 && v >= 0.0 && v < n_vertices as f64) {
                return Err(Error::input(
                    &ply.path,
                    format!("face {f}: vertex index {v} out of range ({n_vertices} vertices)"),
                ));
            }
            idx.push(v as u32);
        }
        triangles.extend((1..idx.len() - 1).map(|i| [idx[0], idx[i], idx[i + 1]]));
    }
    Ok(triangles)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::io::ply::write::write_ply;
    use pienerf_runtime::io::ply::{Element, PlyFormat};

    fn write_mesh(
        path: &Path,
        format: PlyFormat,
        colour: Option<ScalarType>,
        faces: &[Vec<f64>],
        list_name: &str,
    ) {
        let x = vec![0.0, 1.0, 1.0, 0.0, 0.5];
        let y = vec![0.0, 0.0, 1.0, 1.0, 0.5];
        let mut vertex = Element::new("vertex", 5)
            .with_scalar("x", ScalarType::F32, x)
            .with_scalar("y", ScalarType::F64, y)
            .with_scalar("z", ScalarType::F32, vec![0.0; 5])
            .with_scalar("nx", ScalarType::F32, vec![0.0; 5]);
        if let Some(t) = colour {
            let full = colour_divisor(t);
            for (n, v) in [("red", full), ("green", 0.0), ("blue", full / 5.0)] {
                let v = if t.is_integer() { v.round() } else { v };
                vertex = vertex.with_scalar(n, t, vec![v; 5]);
            }
        }
        let face = Element::new("face", faces.len()).with_list(
            list_name,
            ScalarType::U8,
            ScalarType::I32,
            faces,
        );
        write_ply(path, format, &[], &[vertex, face]).unwrap();
    }

    #[test]
    fn reads_meshes_with_and_without_colours_and_fans_polygons() {
        let dir = tempfile::tempdir().unwrap();
        let faces = vec![vec![0.0, 1.0, 2.0, 3.0], vec![0.0, 1.0, 4.0]];
        for (i, format) in [
            PlyFormat::Ascii,
            PlyFormat::BinaryLittleEndian,
            PlyFormat::BinaryBigEndian,
        ]
        .into_iter()
        .enumerate()
        {
            let path = dir.path().join(format!("m{i}.ply"));
            let colour = [Some(ScalarType::U8), Some(ScalarType::F32), None][i];
            write_mesh(&path, format, colour, &faces, FACE_INDEX_PROPERTIES[i % 2]);
            let m = read_ply_mesh(&path).unwrap();
            assert_eq!(m.vertices.len(), 5);
            assert_eq!(m.vertices[2], [1.0, 1.0, 0.0]);
            assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
            match colour {
                Some(_) => {
                    let c = m.vertex_colors.unwrap()[0];
                    assert!(
                        (c[0] - 1.0).abs() < 1e-6 && c[1] == 0.0 && (c[2] - 0.2).abs() < 0.003,
                        "{c:?}"
                    );
                }
                None => assert!(m.vertex_colors.is_none()),
            }
        }
    }

    #[test]
    fn bad_faces_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let cases: [(Vec<Vec<f64>>, &str); 4] = [
            (vec![vec![0.0, 1.0, 5.0]], "vertex index 5 out of range"),
            (vec![vec![0.0, -1.0, 2.0]], "out of range"),
            (vec![vec![0.0, 1.0]], "face 0 has 2 vertices"),
            (vec![], "no faces"),
        ];
        for (i, (faces, needle)) in cases.iter().enumerate() {
            let path = dir.path().join(format!("bad{i}.ply"));
            write_mesh(
                &path,
                PlyFormat::BinaryLittleEndian,
                None,
                faces,
                "vertex_indices",
            );
            let msg = read_ply_mesh(&path).unwrap_err().to_string();
            assert!(
                msg.contains(needle) && msg.contains(&format!("bad{i}.ply")),
                "{msg}"
            );
        }
        let path = dir.path().join("nofaces.ply");
        let vertex = Element::new("vertex", 1)
            .with_scalar("x", ScalarType::F32, vec![0.0])
            .with_scalar("y", ScalarType::F32, vec![0.0])
            .with_scalar("z", ScalarType::F32, vec![f64::NAN]);
        write_ply(&path, PlyFormat::Ascii, &[], &[vertex]).unwrap();
        assert!(
            read_ply_mesh(&path)
                .unwrap_err()
                .to_string()
                .contains("must be finite")
        );
    }
}
