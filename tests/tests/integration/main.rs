//! End-to-end tests across both crates, one binary for all of them.

mod assembly;
mod corpus;
mod cubature;
mod dynamics;
mod frequencies;
mod fuzz_smoke;
mod h5_interop;
mod mode_shapes;
