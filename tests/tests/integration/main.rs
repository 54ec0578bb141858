//! End-to-end tests across both crates, one binary for all of them.

mod assembly;
mod background;
mod capi;
mod captures;
mod contact;
mod corpus;
mod cubature;
mod dynamics;
mod frequencies;
mod fuzz_smoke;
mod h5_interop;
mod live;
mod mode_shapes;
mod scenes;
mod splat_deform;
mod splat_reference;
mod validation;
mod warped_render;
