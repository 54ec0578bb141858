//! Triangle meshes as imported from `.obj` (+ `.mtl`, texture), `.ply` and `.off`.

/// An RGB texture image, rows top to bottom, linear values in [0, 1]: `rgb[(row·width + col)·3 + c]`.
#[derive(Clone, Debug, Default)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<f32>,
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
