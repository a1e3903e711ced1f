use std::path::PathBuf;

use thiserror::Error;

/// Why a checkpoint (or a network's configuration) was refused.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum NetsError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a checkpoint in JSON.
    #[error("{path}: not a checkpoint: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// The checkpoint's format version is not this crate's.
    #[error("{path}: format_version {found}, this build reads version {expected}")]
    Version {
        /// The file.
        path: PathBuf,
        /// Version in the file.
        found: u32,
        /// Version this crate writes and reads.
        expected: u32,
    },
    /// The checkpoint holds another kind of network.
    #[error("{path}: checkpoint of a '{found}' network, expected '{expected}'")]
    Kind {
        /// The file.
        path: PathBuf,
        /// Kind in the file.
        found: String,
        /// Kind expected.
        expected: String,
    },
    /// The checkpoint has the wrong number of parameter tensors.
    #[error("{path}: {found} parameter tensors, the network has {expected}")]
    Count {
        /// The file.
        path: PathBuf,
        /// Tensors in the file.
        found: usize,
        /// Tensors in the network.
        expected: usize,
    },
    /// A tensor has the wrong shape.
    #[error("{path}: params[{index}] is {found}, the network needs {expected}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// Which tensor.
        index: usize,
        /// Shape in the file.
        found: String,
        /// Shape in the network.
        expected: String,
    },
    /// A tensor holds a NaN or an infinity.
    #[error("{path}: params[{index}] holds a non-finite value at entry {entry}")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Which tensor.
        index: usize,
        /// Which entry (column-major).
        entry: usize,
    },
    /// A network configuration is invalid.
    #[error("invalid network configuration: {0}")]
    Config(String),
}
