//! Small numerical building blocks shared across the runtime and the precompute: the CSR
//! exchange matrix ([`sparse`]), central finite differences for derivative tests ([`fd`]), the
//! deterministic random generator ([`rng`]) and the uniform cell grid behind every spatial
//! search ([`cell_grid`]).

pub mod cell_grid;
pub mod fd;
pub mod rng;
pub mod sparse;
