//! Q-GMLS kernel placement: centres and support radii, adapted to the integration points.

/// Q-GMLS kernels. Positions and radii in metres.
#[derive(Clone, Debug, Default)]
pub struct Kernels {
    pub position: Vec<[f64; 3]>,
    pub radius: Vec<f64>,
}

impl Kernels {
    pub fn len(&self) -> usize {
        self.position.len()
    }
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }
}
