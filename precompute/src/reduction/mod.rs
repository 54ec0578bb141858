//! Model reduction: modal analysis of (K, M), modal derivatives and cubature of the reduced forces.

pub mod cubature;
pub mod modal;
pub mod modal_derivatives;
