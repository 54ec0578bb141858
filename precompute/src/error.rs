//! Errors of the precompute library.

use std::path::PathBuf;

/// Everything that can go wrong in the precompute pipeline.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A malformed or unsupported input file.
    #[error("{path}: {reason}")]
    Input { path: PathBuf, reason: String },
    /// Invalid settings or a problem that cannot be discretised (empty shape, uncovered IP…).
    #[error("{0}")]
    Invalid(String),
    /// A numerical failure (factorisation, non-convergence).
    #[error("numerical failure: {0}")]
    Numerical(String),
    #[error(transparent)]
    Runtime(#[from] pienerf_runtime::Error),
    #[error("HDF5: {0}")]
    Hdf5(#[from] rust_hdf5::Hdf5Error),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn input(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            reason: reason.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
