//! Wavefront OBJ meshes (with their `.mtl` material library and PNG diffuse texture).

use std::path::{Path, PathBuf};

use super::texture::read_texture;
use super::{DEFAULT_GREY, TriangleMesh, check_file, finish};
use crate::error::{Error, Result};

/// Reads a Wavefront OBJ mesh, triangulating polygons (as fans), with its colour information.
///
/// All objects/groups of the file are merged into one mesh. Per-corner UVs are kept from the
/// file's separate texture-coordinate indices (vertices are not duplicated at UV seams).
/// Colour sources: the `map_Kd` PNG of the first material that has one, the `Kd` of the first
/// material that has one, and vertex colours written as `v x y z r g b`. If the file has UVs
/// but no `map_Kd`, a sibling PNG is looked up: `<stem>.png`, `<stem>_texture.png`, then
/// `<prefix>_texture.png` with `<prefix>` the stem up to its first `_` (so Spot's
/// `spot_triangulated.obj` finds `spot_texture.png`). A referenced `.mtl` or texture that
/// cannot be read is an error. Per-material colours of multi-material files are not kept.
pub fn read_obj(path: &Path) -> Result<TriangleMesh> {
    check_file(path)?;
    let options = tobj::LoadOptions {
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let (models, materials) =
        tobj::load_obj(path, &options).map_err(|e| Error::input(path, format!("OBJ: {e}")))?;
    let materials = materials.map_err(|e| Error::input(path, format!("material library: {e}")))?;
    let mut mesh = merge_models(path, &models)?;
    mesh.diffuse = materials
        .iter()
        .find_map(|m| m.diffuse)
        .map(|d| d.map(|x| x.clamp(0.0, 1.0)));
    let dir = path.parent().unwrap_or(Path::new("."));
    let texture_path = match materials.iter().find_map(|m| m.diffuse_texture.as_deref()) {
        Some(name) => Some(resolve_map(dir, name)),
        None if mesh.corner_uvs.is_some() => sibling_texture(path),
        None => None,
    };
    if let Some(tp) = texture_path {
        mesh.texture = Some(read_texture(&tp)?);
    }
    finish(path, mesh)
}

/// Concatenates tobj's models into one mesh (vertex indices offset per model).
fn merge_models(path: &Path, models: &[tobj::Model]) -> Result<TriangleMesh> {
    let mut mesh = TriangleMesh::default();
    let has_colours = models.iter().any(|m| !m.mesh.vertex_color.is_empty());
    let has_uvs = models.iter().any(|m| !m.mesh.texcoord_indices.is_empty());
    let (mut colours, mut uvs) = (Vec::new(), Vec::new());
    for model in models {
        let m = &model.mesh;
        let base = mesh.vertices.len() as u32;
        let count = m.positions.len() / 3;
        mesh.vertices.extend(
            m.positions
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]].map(f64::from)),
        );
        if has_colours {
            colours.extend((0..count).map(|i| vertex_colour(&m.vertex_color, i)));
        }
        for (k, f) in m.indices.chunks_exact(3).enumerate() {
            mesh.triangles.push([f[0] + base, f[1] + base, f[2] + base]);
            if has_uvs {
                uvs.push(corner_uv(m, k).ok_or_else(|| {
                    Error::input(
                        path,
                        format!(
                            "object '{}' has faces without texture coordinates",
                            model.name
                        ),
                    )
                })?);
            }
        }
    }
    mesh.vertex_colors = has_colours.then_some(colours);
    mesh.corner_uvs = has_uvs.then_some(uvs);
    Ok(mesh)
}

/// Vertex colour `i` of a tobj colour array, clamped to [0, 1]; [`DEFAULT_GREY`] where missing.
fn vertex_colour(colours: &[f32], i: usize) -> [f32; 3] {
    match colours.get(3 * i..3 * i + 3) {
        Some(c) => [c[0], c[1], c[2]].map(|x| x.clamp(0.0, 1.0)),
        None => DEFAULT_GREY,
    }
}

/// The three corner UVs of triangle `k` of a tobj mesh (separate texcoord indices).
fn corner_uv(m: &tobj::Mesh, k: usize) -> Option<[[f32; 2]; 3]> {
    let idx = m.texcoord_indices.get(3 * k..3 * k + 3)?;
    let uv = |i: u32| -> Option<[f32; 2]> {
        let j = 2 * i as usize;
        Some([*m.texcoords.get(j)?, *m.texcoords.get(j + 1)?])
    };
    Some([uv(idx[0])?, uv(idx[1])?, uv(idx[2])?])
}

/// The file named by a `map_Kd` value: the whole value if it names a file, else its last
/// whitespace-separated token (the value may start with options such as `-s 1 1 1`).
fn resolve_map(dir: &Path, value: &str) -> PathBuf {
    let whole = dir.join(value.trim());
    if whole.is_file() {
        return whole;
    }
    dir.join(value.split_whitespace().last().unwrap_or(value))
}

/// The sibling-PNG rule of [`read_obj`] for OBJ files without `map_Kd`.
fn sibling_texture(obj: &Path) -> Option<PathBuf> {
    let stem = obj.file_stem()?.to_str()?;
    let prefix = stem.split('_').next().unwrap_or(stem);
    [
        format!("{stem}.png"),
        format!("{stem}_texture.png"),
        format!("{prefix}_texture.png"),
    ]
    .into_iter()
    .map(|name| obj.with_file_name(name))
    .find(|p| p.is_file())
}

impl TriangleMesh {
    /// Writes the geometry (vertices and triangles, no colours) as a Wavefront OBJ file,
    /// atomically.
    pub fn write_obj(&self, path: &Path) -> Result<()> {
        use std::fmt::Write;
        let mut s = String::new();
        for v in &self.vertices {
            let _ = writeln!(s, "v {} {} {}", v[0], v[1], v[2]);
        }
        for t in &self.triangles {
            let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        pienerf_runtime::io::atomic::write_bytes(path, s.as_bytes()).map_err(|e| Error::io(path, e))
    }
}
