//! Simulation: the hyperelastic material at one integration point ([`material`]), the reduced
//! forces and tangents summed over integration points ([`forces`]), and implicit time stepping
//! with a rigid frame, contact and pokes ([`dynamics`]).

pub mod dynamics;
pub mod forces;
pub mod material;
