//! Errors of the runtime library: one enum, [`Error`], for every fallible call.

use std::path::PathBuf;

/// Everything that can go wrong when loading a model or a scene, or stepping a simulation.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a pienerf file: {reason}")]
    Format { path: PathBuf, reason: String },
    #[error("{path}: unsupported format version {found} (this build reads {supported})")]
    Version {
        path: PathBuf,
        found: u32,
        supported: u32,
    },
    #[error("{path}: invalid data: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[cfg(feature = "hdf5")]
    #[error("{path}: HDF5: {source}")]
    Hdf5 {
        path: PathBuf,
        #[source]
        source: rust_hdf5::Hdf5Error,
    },
    /// A model whose arrays or values are inconsistent (see `ReducedModel::validate`).
    #[error("invalid model: {0}")]
    InvalidModel(String),
    /// A simulation or rendering setting out of its range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// A solver that did not converge.
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// A load or query at a point that is not a finite position.
    #[error("invalid point {0:?}: not finite")]
    InvalidPoint([f64; 3]),
    /// A grab handle that does not name a current grab.
    #[error("no grab with id {0}")]
    UnknownGrab(u64),
    /// A value that must be finite is not (e.g. a trajectory frame after a blow-up); nothing
    /// was written.
    #[error("{path}: non-finite {what} in frame {frame}; nothing written")]
    NonFinite {
        path: PathBuf,
        what: &'static str,
        frame: usize,
    },
    #[error("{0}")]
    Other(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn invalid(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Invalid {
            path: path.into(),
            reason: reason.into(),
        }
    }
    pub fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Format {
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
