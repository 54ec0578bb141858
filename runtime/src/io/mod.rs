//! Every file form the runtime reads or writes: the model (HDF5 and the `.pien` pack),
//! trajectories, scene grids, PLY files, and the atomic-write helper they all use.

pub mod atomic;
#[cfg(feature = "hdf5")]
pub mod capture_h5;
#[cfg(feature = "hdf5")]
pub mod grid_h5;
#[cfg(feature = "hdf5")]
pub mod h5;
#[cfg(feature = "hdf5")]
pub mod model_h5;
pub mod pack;
pub mod ply;
pub mod trajectory;
