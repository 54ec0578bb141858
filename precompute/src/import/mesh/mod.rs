//! Triangle meshes as imported from `.obj` (+ `.mtl`, texture), `.ply` and `.off`.
//!
//! Loaders here: [`read_obj`] (Wavefront OBJ with its material library and PNG diffuse texture)
//! and [`read_off`] (OFF / COFF). Every loader validates the mesh ([`TriangleMesh::validate`])
//! and orients it outward ([`TriangleMesh::orient_outward`]) before returning it.
//!
//! Colour convention: colours are stored exactly as the file gives them, scaled to [0, 1]. For
//! PNG textures and 8-bit vertex colours that is normally the sRGB-encoded value; no gamma
//! conversion is made, so a renderer that writes the field's colour to an (sRGB) PNG reproduces
//! the texture as it looks in an image viewer.

pub mod ply;

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use pienerf_runtime::field::Aabb;

use crate::error::{Error, Result};

/// Colour of a mesh that has no texture, vertex colours or `Kd`: a neutral light grey (the
/// default diffuse colour of common modelling tools), in [0, 1].
pub const DEFAULT_GREY: [f32; 3] = [0.8, 0.8, 0.8];

/// A mesh whose |signed volume| is below this fraction of (longest bbox edge)³ is rejected as
/// flat (zero volume): it encloses nothing that could be simulated.
pub const ZERO_VOLUME_RATIO: f64 = 1e-9;

/// An RGB texture image, rows top to bottom: `rgb[(row·width + col)·3 + c]`, values in [0, 1]
/// exactly as stored in the image file (usually sRGB-encoded, see the module docs).
#[derive(Clone, Debug, Default)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<f32>,
}

impl Texture {
    /// Reads a PNG image: 1, 2, 4, 8 or 16 bits per channel; grey, grey + alpha, RGB, RGBA or
    /// palette. Alpha is dropped; grey is replicated to three channels; values are divided by
    /// the largest code (255 or 65535).
    pub fn read_png(path: &Path) -> Result<Texture> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let mut decoder = png::Decoder::new(BufReader::new(file));
        decoder.set_transformations(png::Transformations::EXPAND);
        let bad = |e: png::DecodingError| Error::input(path, format!("PNG decoding failed: {e}"));
        let mut reader = decoder.read_info().map_err(bad)?;
        let mut buf = vec![0u8; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).map_err(bad)?;
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err(Error::input(path, "PNG palette was not expanded"));
            }
        };
        let samples = decode_samples(&buf[..info.buffer_size()], info.bit_depth);
        let (width, height) = (info.width as usize, info.height as usize);
        if width == 0 || height == 0 || samples.len() < width * height * channels {
            return Err(Error::input(path, "PNG image is empty or truncated"));
        }
        let mut rgb = Vec::with_capacity(width * height * 3);
        for px in samples.chunks_exact(channels).take(width * height) {
            let c = if channels < 3 {
                [px[0]; 3]
            } else {
                [px[0], px[1], px[2]]
            };
            rgb.extend_from_slice(&c);
        }
        Ok(Texture { width, height, rgb })
    }

    /// The colour of texel (`row`, `col`), row 0 at the top of the image.
    pub fn texel(&self, row: usize, col: usize) -> [f32; 3] {
        let i = (row * self.width + col) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Bilinearly filtered colour at texture coordinates (u, v), v up (OBJ convention: v = 0 is
    /// the bottom row of the image, v = 1 the top).
    ///
    /// Texel (row, col) has its centre at u = (col + ½)/width, v = 1 − (row + ½)/height.
    /// Coordinates outside [0, 1] repeat (only their fractional part is used); the filter clamps
    /// at the image border, so colours never bleed from one edge of the image to the other.
    /// Non-finite coordinates sample (0, 0).
    pub fn sample_bilinear(&self, u: f32, v: f32) -> [f32; 3] {
        let x = repeat_unit(u) * self.width as f32 - 0.5;
        let y = (1.0 - repeat_unit(v)) * self.height as f32 - 0.5;
        let (c0, c1, fx) = filter_taps(x, self.width);
        let (r0, r1, fy) = filter_taps(y, self.height);
        let (a, b) = (self.texel(r0, c0), self.texel(r0, c1));
        let (c, d) = (self.texel(r1, c0), self.texel(r1, c1));
        std::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (d[k] - c[k]) * fx;
            top + (bottom - top) * fy
        })
    }
}

/// Samples of a decoded PNG buffer as [0, 1] values (16-bit samples are big-endian).
fn decode_samples(bytes: &[u8], depth: png::BitDepth) -> Vec<f32> {
    match depth {
        png::BitDepth::Sixteen => bytes
            .chunks_exact(2)
            .map(|b| f32::from(u16::from_be_bytes([b[0], b[1]])) / 65535.0)
            .collect(),
        _ => bytes.iter().map(|&b| f32::from(b) / 255.0).collect(),
    }
}

/// Maps a texture coordinate into [0, 1]: values already there are kept (so 1 stays 1), others
/// are replaced by their fractional part; NaN/∞ become 0.
fn repeat_unit(t: f32) -> f32 {
    if !t.is_finite() {
        0.0
    } else if (0.0..=1.0).contains(&t) {
        t
    } else {
        t - t.floor()
    }
}

/// The two texel indices and the interpolation weight of the second for a continuous texel
/// coordinate `x` (texel centres at integers), clamped to `0..n`.
fn filter_taps(x: f32, n: usize) -> (usize, usize, f32) {
    let last = (n - 1) as f32;
    let x = x.clamp(0.0, last);
    let i0 = x.floor();
    let i1 = (i0 + 1.0).min(last);
    (i0 as usize, i1 as usize, x - i0)
}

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
        if let Some(c) = &self.vertex_colors {
            if c.len() != self.vertices.len() {
                return Some(format!(
                    "{} vertex colours for {} vertices",
                    c.len(),
                    self.vertices.len()
                ));
            }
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
        if let Some(t) = &self.texture {
            if t.width == 0 || t.height == 0 || t.rgb.len() != t.width * t.height * 3 {
                return Some(format!(
                    "texture of {}×{} has {} values",
                    t.width,
                    t.height,
                    t.rgb.len()
                ));
            }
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
fn finish(path: &Path, mut mesh: TriangleMesh) -> Result<TriangleMesh> {
    if let Some(reason) = mesh.problem() {
        return Err(Error::input(path, reason));
    }
    mesh.orient_outward();
    Ok(mesh)
}

/// Fails unless `path` is an existing regular file (missing → [`Error::Io`], directory →
/// [`Error::Input`]).
fn check_file(path: &Path) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::input(path, "is a directory, expected a mesh file"));
    }
    Ok(())
}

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

/// Reads a texture image; only PNG is supported.
fn read_texture(path: &Path) -> Result<Texture> {
    let is_png = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(Error::input(
            path,
            "unsupported texture format (only PNG textures are read)",
        ));
    }
    check_file(path)?;
    Texture::read_png(path)
}

/// Reads an OFF mesh (`OFF`, or `COFF` with per-vertex colours).
///
/// Layout: the header keyword (the counts may follow on the same line), then
/// `vertex_count face_count edge_count`, the vertices `x y z` (`COFF`: `x y z r g b [a]`), and
/// the faces `n i_0 … i_{n−1}` with 0-based indices; polygons are fan-triangulated
/// (i_0, i_k, i_{k+1}); tokens after a face's indices (face colours) are ignored. `#` starts a
/// comment. COFF colours written with a decimal point are taken as [0, 1] floats, integer ones
/// as 0–255 codes.
pub fn read_off(path: &Path) -> Result<TriangleMesh> {
    check_file(path)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut lines = OffLines::new(BufReader::new(file), path);
    let header = lines.next_line()?;
    let keyword = header.first().map(String::as_str).unwrap_or("");
    let coloured = match keyword {
        "OFF" => false,
        "COFF" => true,
        _ => return Err(lines.error(format!("expected an OFF or COFF header, found '{keyword}'"))),
    };
    let counts = if header.len() > 1 {
        header[1..].to_vec()
    } else {
        lines.next_line()?
    };
    let [nv, nf] = [0, 1].map(|k| counts.get(k).and_then(|s| s.parse::<usize>().ok()));
    let (Some(nv), Some(nf)) = (nv, nf) else {
        return Err(lines.error("expected 'vertex_count face_count edge_count'"));
    };
    let mut mesh = TriangleMesh::default();
    let mut colours = Vec::new();
    for _ in 0..nv {
        let tokens = lines.next_line()?;
        mesh.vertices.push(lines.floats(&tokens, 0)?);
        if coloured {
            colours.push(lines.colour(&tokens)?);
        }
    }
    for _ in 0..nf {
        let tokens = lines.next_line()?;
        fan_triangulate(&lines.face(&tokens)?, &mut mesh.triangles);
    }
    mesh.vertex_colors = coloured.then_some(colours);
    finish(path, mesh)
}

/// Appends the fan triangles (p_0, p_k, p_{k+1}) of polygon `p`.
fn fan_triangulate(p: &[u32], out: &mut Vec<[u32; 3]>) {
    for k in 1..p.len().saturating_sub(1) {
        out.push([p[0], p[k], p[k + 1]]);
    }
}

/// Line reader for OFF files: skips blank lines and `#` comments, tracks line numbers.
struct OffLines<'a, R> {
    reader: R,
    path: &'a Path,
    line: usize,
}

impl<'a, R: BufRead> OffLines<'a, R> {
    fn new(reader: R, path: &'a Path) -> Self {
        Self {
            reader,
            path,
            line: 0,
        }
    }

    fn error(&self, reason: impl std::fmt::Display) -> Error {
        Error::input(self.path, format!("line {}: {reason}", self.line))
    }

    /// The whitespace-separated tokens of the next non-empty, non-comment line.
    fn next_line(&mut self) -> Result<Vec<String>> {
        let mut text = String::new();
        loop {
            text.clear();
            self.line += 1;
            let n = self
                .reader
                .read_line(&mut text)
                .map_err(|e| Error::io(self.path, e))?;
            if n == 0 {
                return Err(self.error("unexpected end of file"));
            }
            let content = text.split('#').next().unwrap_or("");
            let tokens: Vec<String> = content.split_whitespace().map(str::to_owned).collect();
            if !tokens.is_empty() {
                return Ok(tokens);
            }
        }
    }

    /// Three floats from `tokens[first..]`.
    fn floats(&self, tokens: &[String], first: usize) -> Result<[f64; 3]> {
        let mut out = [0.0; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let t = tokens
                .get(first + k)
                .ok_or_else(|| self.error("expected three numbers"))?;
            *o = t
                .parse()
                .map_err(|_| self.error(format!("'{t}' is not a number")))?;
        }
        Ok(out)
    }

    /// The COFF colour after a vertex's coordinates, scaled to [0, 1].
    fn colour(&self, tokens: &[String]) -> Result<[f32; 3]> {
        let c = self.floats(tokens, 3)?;
        let integer_codes = tokens[3..6].iter().all(|t| !t.contains(['.', 'e', 'E']));
        let scale = if integer_codes { 255.0 } else { 1.0 };
        Ok(c.map(|x| (x / scale).clamp(0.0, 1.0) as f32))
    }

    /// The vertex indices of a face line `n i_0 … i_{n−1}` (n ≥ 3).
    fn face(&self, tokens: &[String]) -> Result<Vec<u32>> {
        let n: usize = tokens[0]
            .parse()
            .map_err(|_| self.error("expected a face vertex count"))?;
        if n < 3 || tokens.len() < n + 1 {
            return Err(self.error(format!("a face needs at least 3 indices (got count {n})")));
        }
        tokens[1..=n]
            .iter()
            .map(|t| {
                t.parse::<u32>()
                    .map_err(|_| self.error(format!("'{t}' is not a vertex index")))
            })
            .collect()
    }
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

#[cfg(test)]
pub(crate) mod tests {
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
}
