//! Typed errors of the encoder crate. Each variant carries the path, name, shape or value at
//! fault so the binary can print one clear line.

use std::path::PathBuf;

/// Everything that can go wrong while loading CLIP, tokenizing, encoding or caching.
#[derive(Debug, thiserror::Error)]
pub enum EncoderError {
    /// A file could not be read or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file at fault.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
    /// `config.json` (or another JSON file) is not what we expect.
    #[error("{path}: invalid JSON: {msg}")]
    Json {
        /// The file at fault.
        path: PathBuf,
        /// What serde said.
        msg: String,
    },
    /// A binary file (weights, a feature file) is not what we read.
    #[error("{path}: {msg}")]
    BadFile {
        /// The file at fault.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// The model folder holds no weights we can read.
    #[error("{dir}: no model.safetensors or pytorch_model.bin found")]
    NoWeights {
        /// The folder searched.
        dir: PathBuf,
    },
    /// Tensors the architecture needs are absent from the checkpoint.
    #[error("{path}: {count} tensor(s) missing from the checkpoint: {names}")]
    MissingTensors {
        /// The checkpoint.
        path: PathBuf,
        /// How many are missing.
        count: usize,
        /// Their names, comma separated (first 20).
        names: String,
    },
    /// A tensor has a shape other than the config implies.
    #[error("tensor {name}: expected shape {expected:?}, found {found:?}")]
    Shape {
        /// The tensor name.
        name: String,
        /// The shape implied by config.json.
        expected: Vec<usize>,
        /// The shape in the checkpoint.
        found: Vec<usize>,
    },
    /// A tensor of a weights file has a shape other than the architecture needs.
    #[error("{path}: tensor {name}: expected shape {expected:?}, found {found:?}")]
    WeightShape {
        /// The weights file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// The shape the architecture needs.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A weights file that cannot be used (not safetensors, another model variant, ...).
    #[error("{path}: {msg}")]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// A config value is unusable.
    #[error("config: {0}")]
    Config(String),
    /// An image could not be decoded.
    #[error("{path}: cannot read image: {msg}")]
    Image {
        /// The file at fault.
        path: PathBuf,
        /// The decoder's message.
        msg: String,
    },
    /// Bad argument value (empty text, zero window, ...).
    #[error("{0}")]
    Invalid(String),
    /// The hub could not deliver the model.
    #[error("{0}")]
    Hub(String),
    /// A failure inside candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A write that did not happen.
    #[error(transparent)]
    Write(#[from] clipgrasp_core::CoreError),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, EncoderError>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> EncoderError {
    let path = path.into();
    move |cause| EncoderError::Io { path, cause }
}
