//! End-to-end tests across both crates, one binary for all of them.

mod assembly;
mod capi;
mod captures;
mod corpus;
mod cubature;
mod dynamics;
mod frequencies;
mod fuzz_smoke;
mod h5_interop;
mod live;
mod mode_shapes;
mod splat_deform;
mod splat_reference;
mod warped_render;
