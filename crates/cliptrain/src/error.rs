//! Typed errors of the trainer; each names the file or value at fault.

use std::path::PathBuf;

/// What can go wrong while training, checkpointing or evaluating.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file could not be read or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file at fault.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
    /// A JSON or safetensors file is not what we wrote.
    #[error("{path}: {msg}")]
    Format {
        /// The file at fault.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// A configuration value is unusable.
    #[error("config: {0}")]
    Config(String),
    /// The output folder holds a run that must not be overwritten.
    #[error("{0}")]
    Exists(String),
    /// From the encoder (model construction, tokenizer).
    #[error(transparent)]
    Encoder(#[from] clipgrasp_encoder::EncoderError),
    /// From the scene generator.
    #[error(transparent)]
    Synth(#[from] clipgrasp_synth::SynthError),
    /// A failure inside candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A write that did not happen.
    #[error(transparent)]
    Write(#[from] clipgrasp_core::CoreError),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, TrainError>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> TrainError {
    let path = path.into();
    move |cause| TrainError::Io { path, cause }
}

/// Write `bytes` to `path` atomically.
pub(crate) fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    Ok(clipgrasp_core::write_atomic(path, bytes)?)
}

/// Write candle tensors to `path` as safetensors, atomically.
pub(crate) fn save_tensors(
    path: &std::path::Path,
    map: &std::collections::HashMap<String, candle_core::Tensor>,
) -> Result<()> {
    Ok(clipgrasp_core::write_atomic_with(path, |tmp| {
        candle_core::safetensors::save(map, tmp).map_err(std::io::Error::other)
    })?)
}
