//! The pipeline's one error type: each stage crate's typed error passed through unchanged
//! (their messages already name the file, shape or value at fault), plus what the pipeline
//! itself checks. Every message reads once: a cause is part of the message, never repeated as
//! a separate error source.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Why a stage did not finish.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Data(#[from] clipgrasp_data::DataError),
    #[error(transparent)]
    Synth(#[from] clipgrasp_synth::SynthError),
    #[error(transparent)]
    Encoder(#[from] clipgrasp_encoder::EncoderError),
    #[error(transparent)]
    ClipTrain(#[from] clipgrasp_cliptrain::TrainError),
    #[error(transparent)]
    Field(Box<clipgrasp_field::FieldError>),
    #[error(transparent)]
    Query(Box<clipgrasp_query::QueryError>),
    #[error(transparent)]
    Eval(Box<clipgrasp_eval::EvalError>),
    #[error(transparent)]
    Grasp(Box<clipgrasp_grasp::GraspError>),
    #[error(transparent)]
    Write(#[from] clipgrasp_core::CoreError),
    /// A file or folder that could not be read.
    #[error("cannot read {}: {cause}", path.display())]
    Read {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// A stale file that could not be removed.
    #[error("cannot remove {}: {cause}", path.display())]
    Remove {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// A folder that could not be created.
    #[error("cannot create {}: {cause}", path.display())]
    CreateDir {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// A JSON settings file that is not the type it should be.
    #[error("{}: not a valid {what}: {cause}", path.display())]
    Config {
        path: PathBuf,
        what: &'static str,
        cause: serde_json::Error,
    },
    /// An image that could not be decoded or encoded.
    #[error("{}: {cause}", path.display())]
    Image {
        path: PathBuf,
        cause: image::ImageError,
    },
    /// The grasp planner found no pick for a query.
    #[error("no pick for {query:?}: {cause}")]
    NoPick {
        query: String,
        cause: Box<clipgrasp_grasp::GraspError>,
    },
    /// The planner cannot be built (no calibration, no geometry); the reason.
    #[error("grasps are off: {0}")]
    GraspsOff(String),
    /// A query that grounds nothing.
    #[error("{query:?}: nothing relevant found in {}", run.display())]
    NothingFound { query: String, run: PathBuf },
    /// A run folder that holds a stage already (and was not asked to resume).
    #[error("{}: already holds {what}; pass --resume to continue it or choose another --out", dir.display())]
    Exists { dir: PathBuf, what: &'static str },
    /// A bad option or input; the message says which and why.
    #[error("{0}")]
    Invalid(String),
}

/// The stage crates' larger errors, boxed so that every `Result` of the pipeline stays small.
macro_rules! boxed_from {
    ($($variant:ident($t:ty)),*) => {$(
        impl From<$t> for PipelineError {
            fn from(e: $t) -> Self {
                PipelineError::$variant(Box::new(e))
            }
        }
    )*};
}
boxed_from!(
    Field(clipgrasp_field::FieldError),
    Query(clipgrasp_query::QueryError),
    Eval(clipgrasp_eval::EvalError),
    Grasp(clipgrasp_grasp::GraspError)
);

/// Result alias of the pipeline.
pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

/// `PipelineError::Invalid` with a formatted message.
macro_rules! invalid {
    ($($t:tt)*) => {
        $crate::error::PipelineError::Invalid(format!($($t)*))
    };
}
pub(crate) use invalid;

/// Creates `dir` and its parents.
pub(crate) fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|cause| PipelineError::CreateDir {
        path: dir.to_path_buf(),
        cause,
    })
}

/// Reads a whole file.
pub(crate) fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|cause| PipelineError::Read {
        path: path.to_path_buf(),
        cause,
    })
}

/// Reads a JSON settings file of type `T` (`what` names it in errors: "RgbConfig").
pub fn read_config<T: DeserializeOwned>(path: &Path, what: &'static str) -> Result<T> {
    let text = read(path)?;
    serde_json::from_slice(&text).map_err(|cause| PipelineError::Config {
        path: path.to_path_buf(),
        what,
        cause,
    })
}

/// An absolute form of `path` (not resolving links), as recorded in run configs.
pub(crate) fn absolute(path: &Path) -> Result<PathBuf> {
    // Cleaned as the run configs' paths are when read back (`clipgrasp_core::paths`), so that
    // `../scene/t.json` and the stored path of the same file compare equal.
    clipgrasp_core::paths::absolute_clean(path).map_err(|cause| PipelineError::Read {
        path: path.to_path_buf(),
        cause,
    })
}
