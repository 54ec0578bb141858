//! Small numerical building blocks shared across the runtime and the precompute: the CSR
//! exchange matrix ([`sparse`]), central finite differences for derivative tests ([`fd`]) and the
//! deterministic random generator ([`rng`]).

pub mod fd;
pub mod rng;
pub mod sparse;
