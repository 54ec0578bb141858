//! pienerf runtime: the reduced-order model, its dynamics, ray warping and a reference renderer.
//!
//! Built with `default-features = false` it is an embeddable core with no HDF5, command-line or
//! image dependencies; it then loads models from the compact `.pien` pack ([`pack`]).

pub mod atomic;
pub mod camera;
pub mod dynamics;
pub mod error;
pub mod fd;
pub mod field;
pub mod forces;
pub mod material;
pub mod model;
pub mod pack;
pub mod ply;
pub mod render;
pub mod sparse;
pub mod state;
pub mod trajectory;
pub mod warp;

#[cfg(feature = "hdf5")]
pub mod h5util;
#[cfg(feature = "hdf5")]
pub mod model_h5;

pub use error::{Error, Result};
pub use model::ReducedModel;
