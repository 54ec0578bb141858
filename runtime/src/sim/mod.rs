//! Simulation: the hyperelastic material at one integration point ([`material`]), the reduced
//! forces and tangents summed over integration points ([`forces`]), the Newton minimiser with
//! an Armijo line search that every implicit solve uses ([`newton`]), and implicit time
//! stepping with a rigid frame, contact and pokes, plus reduced statics ([`dynamics`]).

pub mod collider;
pub mod dynamics;
pub mod forces;
pub mod material;
pub mod newton;
pub mod world;
