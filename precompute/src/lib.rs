//! pienerf precompute: turns a captured scene into a reduced-order elastodynamic model.
//!
//! Data flow (DESIGN §3): [`scene`] import → [`sampling`] of integration points → [`kernels`]
//! placement → [`qgmls`] shape functions → [`assembly`] of K and M → [`modal`] analysis →
//! [`export`] to `model.h5` and `model.pien`.

pub mod assembly;
pub mod cubature;
pub mod deform_bench;
pub mod error;
pub mod export;
pub mod fullspace;
pub mod inspect;
pub mod kernels;
pub mod mesh;
pub mod mesh_ply;
pub mod modal;
pub mod modal_derivatives;
pub mod pipeline;
pub mod pointcloud;
pub mod qgmls;
pub mod sampling;
pub mod scene;
pub mod statics;
pub mod supports;
pub mod voxelize;
pub mod winding;

pub use error::{Error, Result};
