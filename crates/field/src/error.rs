//! The field crate's one error type: reading checkpoints and run folders, validating and
//! running training, fitting and applying the PCA, and parsing an opacity mode. Every message
//! names the file, shape or value at fault. (The run files are named in the messages as
//! `run::RUN_CONFIG` and `feature_run::FEATURE_CONFIG` name them: this module sits below both.)

use std::path::PathBuf;

/// Why a field operation failed.
#[derive(Debug, thiserror::Error)]
pub enum FieldError {
    /// A checkpoint file that could not be opened or mapped.
    #[error("{path}: cannot read: {cause}")]
    CheckpointIo {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// A checkpoint file whose tensors or metadata are not what a field needs.
    #[error("{path}: not a clipgrasp radiance-field checkpoint: {message}")]
    CheckpointInvalid { path: PathBuf, message: String },
    /// A folder without `rgb_config.json`.
    #[error("{dir}: not a clipgrasp run folder (no rgb_config.json)")]
    NotARun { dir: PathBuf },
    /// A run folder's config file that does not parse or does not match the run.
    #[error("{path}: {message}")]
    BadConfig { path: PathBuf, message: String },
    /// A run folder without `rgb.safetensors`.
    #[error("{dir}: the run has no trained radiance field yet (no rgb.safetensors)")]
    NoRgbField { dir: PathBuf },
    /// A run folder without `feature_config.json`.
    #[error("{dir}: the run has no feature field yet (no feature_config.json); train one with `clipgrasp train feature`")]
    NoFeatureField { dir: PathBuf },
    /// An invalid radiance-field training config.
    #[error("invalid config: {0}")]
    RgbConfig(String),
    /// An invalid feature-field training config (or targets that do not fit it).
    #[error("invalid feature config: {0}")]
    FeatureConfig(String),
    /// No radiance-field training ray crosses the scene box.
    #[error("no training ray crosses the scene box {min:?}..{max:?}: check the poses and the box")]
    NoRays { min: [f32; 3], max: [f32; 3] },
    /// No feature target ray crosses the radiance field's box.
    #[error("no feature target ray crosses the radiance field's box: check the poses")]
    NoFeatureRays,
    /// A checkpoint or run file that could not be written.
    #[error(transparent)]
    Write(#[from] clipgrasp_core::CoreError),
    /// Fewer than two feature vectors to fit a PCA to.
    #[error("PCA needs at least 2 feature vectors, got {0}")]
    PcaTooFew(usize),
    /// More PCA components than feature dimensions (or none).
    #[error("PCA of {dim}-dim features cannot keep {components} components")]
    PcaComponents { dim: usize, components: usize },
    /// A feature vector of the wrong length.
    #[error("feature vector of {got} values where {want} were expected")]
    PcaDim { got: usize, want: usize },
    /// A NaN or infinity among the feature vectors.
    #[error("non-finite value in the feature vectors")]
    PcaNonFinite,
    /// An opacity mode name that is not product, feature or rgb.
    #[error("unknown opacity mode {0:?} (expected product, feature or rgb)")]
    UnknownOpacity(String),
}
