//! pienerf precompute: turns a captured scene into a reduced-order elastodynamic model.
//!
//! Modules follow the data flow (DESIGN §3, `docs/ARCHITECTURE.md`): [`import`] of the scene →
//! [`sampling`] of integration points → [`meshless`] kernels, supports and Q-GMLS shape
//! functions → [`mechanics`] (assembly of K and M, the full-space nonlinear reference, statics)
//! → [`reduction`] (modal analysis, modal derivatives, cubature) → [`export`] to `model.h5`
//! and `model.pien`. [`pipeline`] runs the stages in order; [`inspect`] summarises a model;
//! [`bench`] holds the measurement tools behind `deform-bench`; [`linalg`] is the sparse linear
//! algebra (CSR helpers, ordering, the sparse Cholesky factorisation) the stages share; long
//! work reports through [`progress`] callbacks, so the library never prints.

pub mod accuracy;
pub mod adaptive;
pub mod bench;
pub mod capture;
pub mod error;
pub mod export;
pub mod import;
pub mod inspect;
pub mod limits;
pub mod linalg;
pub mod mechanics;
pub mod meshless;
pub mod pipeline;
pub mod progress;
pub mod reduction;
pub mod sampling;

pub use error::{Error, Result};
