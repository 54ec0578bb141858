//! pienerf runtime: the reduced-order model, its dynamics, ray warping and a reference renderer.
//!
//! Modules follow the runtime's data flow (see `docs/ARCHITECTURE.md`):
//! [`model`] (the reduced model and its state) → [`sim`] (material, reduced forces, time
//! stepping) → [`warp`] (deformed space → rest space) → [`field`] (radiance fields) →
//! [`render`] (cameras and the volume renderer); [`io`] reads and writes every file form and
//! [`math`] holds the small numerical building blocks shared by all of them.
//!
//! Built with `default-features = false` it is an embeddable core with no HDF5 dependency;
//! it then loads models from the compact `.pien` pack ([`io::pack`]).

#[cfg(feature = "capi")]
pub mod capi;
pub mod error;
pub mod field;
pub mod io;
pub mod math;
pub mod model;
pub mod render;
pub mod sim;
pub mod warp;

pub use error::{Error, Result};
pub use model::ReducedModel;
