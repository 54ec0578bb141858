//! Continuum mechanics in kernel-DOF space: assembly of K and M, the full-space nonlinear reference and linear statics.

pub mod assembly;
pub mod fullspace;
pub mod statics;
