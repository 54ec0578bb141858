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

/// An isotropic elastic material in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Young's modulus E, Pa.
    pub young: f64,
    /// Poisson's ratio ν, in (−1, 0.5).
    pub poisson: f64,
    /// Mass density ρ, kg/m³.
    pub density: f64,
}

impl Default for Material {
    /// A soft rubber: E = 1 MPa, ν = 0.45, ρ = 1100 kg/m³.
    fn default() -> Self {
        Self {
            young: 1.0e6,
            poisson: 0.45,
            density: 1100.0,
        }
    }
}

impl Material {
    /// Lamé parameters (μ, λ) in Pa.
    pub fn lame(&self) -> (f64, f64) {
        let (e, nu) = (self.young, self.poisson);
        let mu = e / (2.0 * (1.0 + nu));
        let lambda = e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu));
        (mu, lambda)
    }

    /// Checks that the values are physical.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.young.is_finite() && self.young > 0.0) {
            return Err(format!("Young's modulus {} must be positive", self.young));
        }
        if !(self.poisson > -1.0 && self.poisson < 0.5) {
            return Err(format!(
                "Poisson's ratio {} must lie in (-1, 0.5)",
                self.poisson
            ));
        }
        if !(self.density.is_finite() && self.density > 0.0) {
            return Err(format!("density {} must be positive", self.density));
        }
        Ok(())
    }
}

/// An axis-aligned box, in scene units, whose IPs are pinned (`--pin-box`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl PinBox {
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}
