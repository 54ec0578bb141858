//! Q-GMLS shape functions (seed §A) evaluated at integration points.
//!
//! # DOF layout (fixed; the assembly, export and tests rely on it)
//! Each kernel i carries S "slots" (S = 10 for [`Basis::Quadratic`], 4 for [`Basis::Linear`]),
//! each slot a 3-vector (x, y, z components), so 3S DOFs per kernel. Global DOF index:
//! `(i·S + a)·3 + c`. Slot meaning, with r_i the kernel's support radius (so every DOF has
//! units of length):
//! - a = 0: displacement u(x_i)
//! - a = 1, 2, 3: r_i ∂u/∂x, r_i ∂u/∂y, r_i ∂u/∂z at x_i
//! - a = 4..9 (quadratic only): r_i² ∂²u/∂x², ∂²u/∂x∂y, ∂²u/∂x∂z, ∂²u/∂y², ∂²u/∂y∂z, ∂²u/∂z²
//!
//! The interpolated field is `u(x) = Σ_i Σ_a N_i^a(x) q_{i,a}`.

/// Polynomial basis of the GMLS fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Basis {
    /// 10 monomials up to degree 2, 30 DOFs per kernel.
    #[default]
    Quadratic,
    /// 4 monomials up to degree 1, 12 DOFs per kernel (for the locking comparison).
    Linear,
}

impl Basis {
    /// Slots (scalar shape functions) per kernel: 10 or 4.
    pub fn slots(self) -> usize {
        match self {
            Basis::Quadratic => 10,
            Basis::Linear => 4,
        }
    }
    /// DOFs per kernel: 3 × slots.
    pub fn dofs_per_kernel(self) -> usize {
        3 * self.slots()
    }
}

/// Shape functions at every IP, stored sparsely: IP k is covered by kernels
/// `kernel_index[offset[k]..offset[k+1]]`; each such (IP, kernel) pair is an *entry* e.
///
/// - `value[e·S + a]` = N_i^a(X_k) (dimensionless)
/// - `gradient[(e·S + a)·3 + j]` = ∂N_i^a/∂x_j (1/m)
/// - `hessian[(e·S + a)·9 + 3j + l]` = ∂²N_i^a/∂x_j∂x_l (1/m², full symmetric 3×3)
#[derive(Clone, Debug, Default)]
pub struct ShapeFunctions {
    pub basis: Basis,
    pub offset: Vec<usize>,
    pub kernel_index: Vec<u32>,
    pub value: Vec<f64>,
    pub gradient: Vec<f64>,
    pub hessian: Vec<f64>,
}

impl ShapeFunctions {
    /// Number of IPs.
    pub fn ip_count(&self) -> usize {
        self.offset.len().saturating_sub(1)
    }
    /// Entry range of IP k.
    pub fn entries(&self, k: usize) -> std::ops::Range<usize> {
        self.offset[k]..self.offset[k + 1]
    }
}
