//! Triangle meshes as imported from `.obj` (+ `.mtl`, texture), `.ply` and `.off`.
//!
//! Loaders: [`obj::read_obj`] (Wavefront OBJ with its material library and PNG diffuse
//! texture, [`texture`]), [`off::read_off`] (OFF / COFF) and [`ply::read_ply_mesh`]. Every
//! loader validates the mesh ([`TriangleMesh::validate`]) and orients it outward
//! ([`TriangleMesh::orient_outward`]) before returning it.
//!
//! Colour convention: colours are stored exactly as the file gives them, scaled to [0, 1]. For
//! PNG textures and 8-bit vertex colours that is normally the sRGB-encoded value; no gamma
//! conversion is made, so a renderer that writes the field's colour to an (sRGB) PNG reproduces
//! the texture as it looks in an image viewer.

pub mod obj;
pub mod off;
pub mod ply;
#[cfg(test)]
pub(crate) mod tests;
pub mod texture;

use std::path::Path;

use nalgebra::Point3;
use pienerf_runtime::field::Aabb;

use crate::error::{Error, Result};
use texture::Texture;

/// Colour of a mesh that has no texture, vertex colours or `Kd`: a neutral light grey (the
/// default diffuse colour of common modelling tools), in [0, 1].
pub const DEFAULT_GREY: [f32; 3] = [0.8, 0.8, 0.8];

/// A mesh whose |signed volume| is below this fraction of (longest bbox edge)³ is rejected as
/// flat (zero volume): it encloses nothing that could be simulated.
pub const ZERO_VOLUME_RATIO: f64 = 1e-9;

/// A triangle mesh with optional colour information (scene units).
#[derive(Clone, Debug, Default)]
pub struct TriangleMesh {
    pub vertices: Vec<[f64; 3]>,
    /// Counter-clockwise (outward normal by the right-hand rule) vertex indices.
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex colours in [0, 1], if the file has them.
    pub vertex_colors: Option<Vec<[f32; 3]>>,
    /// Per-triangle-corner texture coordinates (u, v), v up (OBJ convention), if present.
    pub corner_uvs: Option<Vec<[[f32; 2]; 3]>>,
    /// Diffuse texture map (`map_Kd`), if present.
    pub texture: Option<Texture>,
    /// Constant diffuse colour (`Kd`), if present.
    pub diffuse: Option<[f32; 3]>,
}

impl TriangleMesh {
    /// The closed, outward-oriented triangulation (12 triangles) of the box `[min, max]`.
    pub fn cuboid(min: [f64; 3], max: [f64; 3]) -> Self {
        // Vertex index = 4·ix + 2·iy + iz; each face counter-clockwise seen from outside.
        let vertices = (0..8)
            .map(|v| {
                let bit = |b: usize| (v >> b) & 1;
                [
                    [min[0], max[0]][bit(2)],
                    [min[1], max[1]][bit(1)],
                    [min[2], max[2]][bit(0)],
                ]
            })
            .collect();
        let quads = [
            [0, 1, 3, 2],
            [4, 6, 7, 5],
            [0, 4, 5, 1],
            [2, 3, 7, 6],
            [0, 2, 6, 4],
            [1, 5, 7, 3],
        ];
        let triangles = quads
            .iter()
            .flat_map(|&[a, b, c, d]| [[a, b, c], [a, c, d]])
            .collect();
        Self {
            vertices,
            triangles,
            ..Self::default()
        }
    }

    /// The three corner positions of triangle `t`.
    pub fn triangle_points(&self, t: usize) -> [[f64; 3]; 3] {
        self.triangles[t].map(|i| self.vertices[i as usize])
    }

    /// Signed enclosed volume Σ_t (a · (b × c)) / 6 over triangles (a, b, c), scene units³;
    /// positive for a closed mesh with outward (counter-clockwise) triangles. Computed about the
    /// bbox centre to limit cancellation.
    pub fn signed_volume(&self) -> f64 {
        let o = self.bbox().center();
        let sum: f64 = (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.triangle_points(t).map(|p| sub(p, o.coords.into()));
                dot(a, cross(b, c))
            })
            .sum();
        sum / 6.0
    }

    /// Axis-aligned bounds of the vertices (all of them, referenced or not); a degenerate box at
    /// the origin for a mesh without vertices.
    pub fn bbox(&self) -> Aabb {
        let Some(first) = self.vertices.first() else {
            return Aabb::new(Point3::origin(), Point3::origin());
        };
        let (mut lo, mut hi) = (*first, *first);
        for v in &self.vertices {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        Aabb::new(lo.into(), hi.into())
    }

    /// The surface colour at the point of triangle `t` with barycentric coordinates
    /// `bary` (weights of its corners 0, 1, 2, summing to 1), in [0, 1].
    ///
    /// Priority: the texture at the interpolated corner UV (if both exist), else the
    /// interpolated vertex colours, else the constant `Kd`, else [`DEFAULT_GREY`].
    pub fn colour_at(&self, t: usize, bary: [f64; 3]) -> [f32; 3] {
        let w = bary.map(|b| b as f32);
        if let (Some(tex), Some(uvs)) = (&self.texture, &self.corner_uvs) {
            let uv = uvs[t];
            let u = w[0] * uv[0][0] + w[1] * uv[1][0] + w[2] * uv[2][0];
            let v = w[0] * uv[0][1] + w[1] * uv[1][1] + w[2] * uv[2][1];
            return tex.sample_bilinear(u, v);
        }
        if let Some(colours) = &self.vertex_colors {
            let c = self.triangles[t].map(|i| colours[i as usize]);
            return std::array::from_fn(|k| {
                (w[0] * c[0][k] + w[1] * c[1][k] + w[2] * c[2][k]).clamp(0.0, 1.0)
            });
        }
        self.diffuse.unwrap_or(DEFAULT_GREY)
    }

    /// Checks that the mesh can be voxelized: non-empty, finite coordinates, face indices in
    /// range, colour/UV arrays of matching lengths, non-zero enclosed volume
    /// (|V| ≥ [`ZERO_VOLUME_RATIO`]·L³, L the longest bbox edge).
    pub fn validate(&self) -> Result<()> {
        match self.problem() {
            Some(reason) => Err(Error::Invalid(format!("mesh: {reason}"))),
            None => Ok(()),
        }
    }

    /// The first problem [`TriangleMesh::validate`] finds, as a one-line reason.
    fn problem(&self) -> Option<String> {
        if self.vertices.is_empty() || self.triangles.is_empty() {
            return Some(format!(
                "mesh is empty ({} vertices, {} triangles)",
                self.vertices.len(),
                self.triangles.len()
            ));
        }
        if let Some(i) = self
            .vertices
            .iter()
            .position(|v| v.iter().any(|c| !c.is_finite()))
        {
            return Some(format!(
                "vertex {i} has a non-finite coordinate {:?}",
                self.vertices[i]
            ));
        }
        let n = self.vertices.len();
        for (t, tri) in self.triangles.iter().enumerate() {
            if let Some(&i) = tri.iter().find(|&&i| i as usize >= n) {
                return Some(format!(
                    "triangle {t} uses vertex {i}, but there are only {n}"
                ));
            }
        }
        self.attribute_problem().or_else(|| self.volume_problem())
    }

    /// Length mismatches and non-finite values in the colour attributes.
    fn attribute_problem(&self) -> Option<String> {
        if let Some(c) = &self.vertex_colors
            && c.len() != self.vertices.len()
        {
            return Some(format!(
                "{} vertex colours for {} vertices",
                c.len(),
                self.vertices.len()
            ));
        }
        if let Some(uv) = &self.corner_uvs {
            if uv.len() != self.triangles.len() {
                return Some(format!(
                    "{} UV triples for {} triangles",
                    uv.len(),
                    self.triangles.len()
                ));
            }
            if uv.iter().flatten().flatten().any(|x| !x.is_finite()) {
                return Some("a texture coordinate is not finite".into());
            }
        }
        if let Some(t) = &self.texture
            && (t.width == 0 || t.height == 0 || t.rgb.len() != t.width * t.height * 3)
        {
            return Some(format!(
                "texture of {}×{} has {} values",
                t.width,
                t.height,
                t.rgb.len()
            ));
        }
        None
    }

    /// A reason if the mesh encloses (numerically) no volume.
    fn volume_problem(&self) -> Option<String> {
        let longest = self.bbox().extent().max();
        let volume = self.signed_volume();
        (volume.abs() < ZERO_VOLUME_RATIO * longest.powi(3)).then(|| {
            format!("mesh encloses no volume (signed volume {volume:.3e}, bbox edge {longest:.3e}): flat or degenerate")
        })
    }

    /// Whether the mesh is closed and consistently oriented: every directed edge (a, b) of a
    /// triangle occurs once and its reverse (b, a) occurs once. Then the winding number is an
    /// integer away from the surface (constant on each connected region of space it leaves).
    pub fn is_closed(&self) -> bool {
        let mut edges: Vec<(u32, u32)> = self
            .triangles
            .iter()
            .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
            .collect();
        edges.sort_unstable();
        let unique = edges.windows(2).all(|w| w[0] != w[1]);
        unique
            && edges
                .iter()
                .all(|&(a, b)| edges.binary_search(&(b, a)).is_ok())
    }

    /// Reverses every triangle (and its corner UVs) if the signed volume is negative, so that an
    /// inside-out mesh gets the documented outward orientation. Returns whether it flipped.
    pub fn orient_outward(&mut self) -> bool {
        if self.signed_volume() >= 0.0 {
            return false;
        }
        for t in &mut self.triangles {
            t.swap(1, 2);
        }
        if let Some(uvs) = &mut self.corner_uvs {
            for uv in uvs {
                uv.swap(1, 2);
            }
        }
        true
    }
}

/// Validates and orients a freshly read mesh; problems become [`Error::Input`] naming `path`.
pub(super) fn finish(path: &Path, mut mesh: TriangleMesh) -> Result<TriangleMesh> {
    if let Some(reason) = mesh.problem() {
        return Err(Error::input(path, reason));
    }
    mesh.orient_outward();
    Ok(mesh)
}

/// Fails unless `path` is an existing regular file (missing → [`Error::Io`], directory →
/// [`Error::Input`]).
pub(super) fn check_file(path: &Path) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::input(path, "is a directory, expected a mesh file"));
    }
    Ok(())
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
