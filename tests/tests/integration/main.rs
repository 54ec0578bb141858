//! End-to-end tests across both crates, one binary for all of them.

mod assembly;
mod capi;
mod cubature;
mod dynamics;
mod frequencies;
mod h5_interop;
mod live;
mod mode_shapes;
