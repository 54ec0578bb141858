//! Small numerical building blocks shared across the runtime and the precompute: the CSR
//! exchange matrix ([`sparse`]) and central finite differences for derivative tests ([`fd`]).

pub mod fd;
pub mod sparse;
