//! Errors of the generator and of the ground-truth readers.

use std::path::PathBuf;

use thiserror::Error;

/// Why scene generation, writing or reading failed.
#[derive(Debug, Error)]
pub enum SynthError {
    #[error("invalid {field} = {value}: {reason}")]
    InvalidArgument {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error("unknown class {name:?} (known classes: {known})")]
    UnknownClass { name: String, known: String },
    #[error("could not place {objects} objects on the table without overlap after {attempts} attempts; ask for fewer objects")]
    Placement { objects: usize, attempts: usize },
    #[error("{path}: refusing to write into a non-empty folder that is not a clipgrasp synth output (pass --force to write anyway)")]
    NotSynthOutput { path: PathBuf },
    #[error("{path}: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{path}: {cause}")]
    Image {
        path: PathBuf,
        cause: image::ImageError,
    },
    #[error("{path}: {cause}")]
    Json {
        path: PathBuf,
        cause: serde_json::Error,
    },
    #[error("{path}: {reason}")]
    BadFile { path: PathBuf, reason: String },
    #[error(transparent)]
    Write(#[from] clipgrasp_core::CoreError),
    /// An object or part that the scene does not have.
    #[error("{0}")]
    NoTarget(String),
    #[error("pixel ({u}, {v}) is outside the {width}x{height} image")]
    OutOfImage {
        u: u32,
        v: u32,
        width: u32,
        height: u32,
    },
}

impl SynthError {
    pub(crate) fn io(path: impl Into<PathBuf>, cause: std::io::Error) -> Self {
        SynthError::Io {
            path: path.into(),
            cause,
        }
    }
}
