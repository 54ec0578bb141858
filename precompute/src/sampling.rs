//! Integration-point sampling of a radiance field (or import of a PIE-NeRF point cloud).
//!
//! All positions here are in metres (scene units × scale): the physics runs in SI.

/// Integration points, the output of sampling. All arrays have length N.
#[derive(Clone, Debug, Default)]
pub struct IntegrationPoints {
    /// Rest positions, metres.
    pub position: Vec<[f64; 3]>,
    /// Volumes, m³.
    pub volume: Vec<f64>,
    /// Cuboid edge lengths along x, y, z, metres (axis-aligned cuboids).
    pub extent: Vec<[f64; 3]>,
    /// Lamé μ, Pa.
    pub mu: Vec<f64>,
    /// Lamé λ, Pa.
    pub lambda: Vec<f64>,
    /// Mass density ρ, kg/m³.
    pub density: Vec<f64>,
    /// Pinned flags.
    pub pinned: Vec<bool>,
}

impl IntegrationPoints {
    pub fn len(&self) -> usize {
        self.position.len()
    }
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }
}
