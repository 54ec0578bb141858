//! End-to-end tests across both crates, one binary for all of them.

mod assembly;
mod cubature;
mod dynamics;
mod frequencies;
mod h5_interop;
mod mode_shapes;
mod warped_render;
